//! Turns one text line from the load-cell board into a reading, in each of
//! the text formats a board may print.

use detangle_shared::config::{ForceUnit, SensorConfig, SensorFormat};
use detangle_shared::messages::BadInput;
use detangle_shared::wire;

/// One reading, before the calibration: counts for the count formats,
/// newtons for the others.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// The value in the format's reading unit.
    pub value: f64,
    /// The board's sample counter, where the format carries one.
    pub counter: Option<u64>,
}

/// How to read a text line, taken from the configuration once.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TextFormat {
    /// A bare number in a unit.
    Number(ForceUnit),
    /// A raw ADC count.
    Counts,
    /// A value with its unit after a label; the unit when the line gives none.
    Labelled(ForceUnit),
    /// A field of a comma-separated line (0-based here), in a unit, with
    /// the counter's field if there is one.
    Csv {
        /// Index of the reading's field.
        field: usize,
        /// Index of the counter's field.
        counter: Option<usize>,
        /// Unit of the reading.
        unit: ForceUnit,
    },
}

impl TextFormat {
    /// The text format `config` names; `None` for the binary format.
    pub fn of(config: &SensorConfig) -> Option<TextFormat> {
        let index = |field: u32| (field as usize).checked_sub(1);
        Some(match config.format {
            SensorFormat::Number => TextFormat::Number(config.unit),
            SensorFormat::Counts => TextFormat::Counts,
            SensorFormat::Labelled => TextFormat::Labelled(config.unit),
            SensorFormat::Csv => TextFormat::Csv {
                field: index(config.csv_field).unwrap_or(0),
                counter: index(config.csv_counter_field),
                unit: config.unit,
            },
            SensorFormat::Binary => return None,
        })
    }

    /// Parses one line, without its line end.
    pub fn parse(self, line: &[u8]) -> Result<Reading, BadInput> {
        if line.iter().all(u8::is_ascii_whitespace) {
            return Err(BadInput::Empty);
        }
        let text = std::str::from_utf8(line).map_err(|_| BadInput::NotUtf8)?;
        let reading = |value| Reading {
            value,
            counter: None,
        };
        match self {
            TextFormat::Number(unit) => number(text).map(|v| reading(v * unit.newtons_per_unit())),
            TextFormat::Counts => counts(text).map(reading),
            TextFormat::Labelled(unit) => labelled(text, unit).map(reading),
            TextFormat::Csv {
                field,
                counter,
                unit,
            } => {
                let field_text =
                    |index: usize| text.split(',').nth(index).ok_or(BadInput::MissingField);
                let value = number(field_text(field)?)? * unit.newtons_per_unit();
                let counter = match counter {
                    Some(index) => Some(
                        field_text(index)?
                            .trim()
                            .parse::<u64>()
                            .map_err(|_| BadInput::NotANumber)?,
                    ),
                    None => None,
                };
                Ok(Reading { value, counter })
            }
        }
    }
}

/// What boards print instead of a number when the input is out of range.
fn is_not_finite_word(text: &str) -> bool {
    ["nan", "ovf", "inf", "-inf", "+inf", "overflow", "infinity"]
        .iter()
        .any(|word| text.eq_ignore_ascii_case(word))
}

/// A finite decimal number.
fn number(text: &str) -> Result<f64, BadInput> {
    let text = text.trim();
    if is_not_finite_word(text) {
        return Err(BadInput::NotFinite);
    }
    let value: f64 = text.parse().map_err(|_| BadInput::NotANumber)?;
    if value.is_finite() {
        Ok(value)
    } else {
        Err(BadInput::NotFinite)
    }
}

/// A signed ADC count; one pinned at full scale is no reading.
fn counts(text: &str) -> Result<f64, BadInput> {
    let text = text.trim();
    if is_not_finite_word(text) {
        return Err(BadInput::NotFinite);
    }
    let count: i64 = text.parse().map_err(|_| BadInput::NotANumber)?;
    if wire::saturated(count) {
        Err(BadInput::NotFinite)
    } else {
        Ok(count as f64)
    }
}

/// `w=1.52kg`, `Reading: 12.3 g`, `F 3.1 N`: the value after the last `=`
/// or `:` (or the whole line), then its unit, or `default` when none follows.
fn labelled(text: &str, default: ForceUnit) -> Result<f64, BadInput> {
    let (labelled, value) = match text.rfind(['=', ':']) {
        Some(at) => (true, text[at + 1..].trim()),
        None => (false, text.trim()),
    };
    let split = value
        .find(|c: char| !(c.is_ascii_digit() || matches!(c, '+' | '-' | '.' | 'e' | 'E')))
        .unwrap_or(value.len());
    let (digits, unit) = value.split_at(split);
    if digits.is_empty() {
        return Err(if is_not_finite_word(unit.trim()) {
            BadInput::NotFinite
        } else if labelled && unit.trim().is_empty() {
            BadInput::MissingField
        } else {
            BadInput::NotANumber
        });
    }
    let value = number(digits)?;
    let newtons_per_unit = match unit.trim() {
        "" => default.newtons_per_unit(),
        "N" | "n" => 1.0,
        "mN" => 1e-3,
        "g" | "gr" => ForceUnit::Grams.newtons_per_unit(),
        "kg" | "KG" | "Kg" => ForceUnit::Kilograms.newtons_per_unit(),
        "lb" | "lbs" => 4.448_221_615_260_5,
        "oz" => 0.278_013_850_953_78,
        _ => return Err(BadInput::UnknownUnit),
    };
    Ok(value * newtons_per_unit)
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: f64 = 9.806_65;

    fn value(format: TextFormat, line: &str) -> Result<f64, BadInput> {
        format.parse(line.as_bytes()).map(|r| r.value)
    }

    fn close(a: Result<f64, BadInput>, b: f64) -> bool {
        a.is_ok_and(|a| (a - b).abs() < 1e-9)
    }

    #[test]
    fn bare_numbers_are_converted_to_newtons() {
        let n = TextFormat::Number(ForceUnit::Newtons);
        assert_eq!(value(n, "3.25"), Ok(3.25));
        assert_eq!(value(n, " -0.5 "), Ok(-0.5));
        assert!(close(
            value(TextFormat::Number(ForceUnit::Grams), "1000"),
            G
        ));
        assert!(close(
            value(TextFormat::Number(ForceUnit::Kilograms), "0.5"),
            G / 2.0
        ));
    }

    #[test]
    fn counts_are_kept_as_counts_and_full_scale_is_no_reading() {
        assert_eq!(value(TextFormat::Counts, "-83412"), Ok(-83412.0));
        assert_eq!(value(TextFormat::Counts, "+12"), Ok(12.0));
        assert_eq!(
            value(TextFormat::Counts, "8388607"),
            Err(BadInput::NotFinite)
        );
        assert_eq!(
            value(TextFormat::Counts, "-8388608"),
            Err(BadInput::NotFinite)
        );
        assert_eq!(value(TextFormat::Counts, "12.5"), Err(BadInput::NotANumber));
    }

    #[test]
    fn labelled_values_carry_their_unit() {
        let l = TextFormat::Labelled(ForceUnit::Newtons);
        assert!(close(value(l, "w=1.52kg"), 1.52 * G));
        assert!(close(value(l, "Reading: 12.3 g"), 12.3e-3 * G));
        assert!(close(value(l, "F: -0.25 N"), -0.25));
        assert!(close(value(l, "load=250mN"), 0.25));
        assert!(close(value(l, "Reading: 2.5"), 2.5));
        assert!(close(value(l, "7.5 N"), 7.5));
        assert_eq!(value(l, "w=1.52furlong"), Err(BadInput::UnknownUnit));
        assert_eq!(value(l, "Reading: "), Err(BadInput::MissingField));
        assert_eq!(value(l, "Reading: ovf"), Err(BadInput::NotFinite));
        assert_eq!(value(l, "HX711 scale ready"), Err(BadInput::NotANumber));
        assert_eq!(value(l, "w=1.2.3kg"), Err(BadInput::NotANumber));
    }

    #[test]
    fn csv_fields_are_picked_by_position() {
        let csv = TextFormat::Csv {
            field: 2,
            counter: Some(0),
            unit: ForceUnit::Grams,
        };
        let reading = csv.parse(b"17,1034,500.0").unwrap();
        assert_eq!(reading.counter, Some(17));
        assert!((reading.value - 0.5 * G).abs() < 1e-9);
        assert_eq!(csv.parse(b"17,1034"), Err(BadInput::MissingField));
        assert_eq!(csv.parse(b"n,ms,grams"), Err(BadInput::NotANumber));
        assert_eq!(csv.parse(b"x,1034,500.0"), Err(BadInput::NotANumber));
        assert_eq!(csv.parse(b"18,1035,nan"), Err(BadInput::NotFinite));
    }

    #[test]
    fn each_kind_of_bad_line_is_named() {
        let n = TextFormat::Number(ForceUnit::Newtons);
        assert_eq!(value(n, ""), Err(BadInput::Empty));
        assert_eq!(value(n, "  \t"), Err(BadInput::Empty));
        assert_eq!(value(n, "HX711 ready"), Err(BadInput::NotANumber));
        assert_eq!(n.parse(&[0xff, 0xfe, b'1']), Err(BadInput::NotUtf8));
        for word in ["nan", "OVF", "inf", "-inf", "1e999"] {
            assert_eq!(value(n, word), Err(BadInput::NotFinite), "{word}");
        }
    }
}
