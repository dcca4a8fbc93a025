//! The g-code words of a line and the `$J=` jog command GRBL 1.1 builds
//! from them (see GRBL's `jogging.md`).

use crate::motion::Vec3;
use crate::status::GrblError;

/// Millimetres per inch, for `G20`.
const MM_PER_INCH: f64 = 25.4;

/// A valid jog: where to go and how fast.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jog {
    /// The X, Y and Z words given, millimetres.
    pub axes: [Option<f64>; 3],
    /// `G91`: the words are distances from the planned position, not targets.
    pub incremental: bool,
    /// The F word, millimetres per minute.
    pub feed_mm_per_min: f64,
}

impl Jog {
    /// The machine position this jog ends at when it starts from `from`.
    pub fn target(&self, from: Vec3) -> Vec3 {
        let mut target = from;
        for (axis, word) in self.axes.iter().enumerate() {
            if let Some(value) = word {
                target[axis] = if self.incremental {
                    from[axis] + value
                } else {
                    *value
                };
            }
        }
        target
    }
}

/// Parses the body of a `$J=` line (upper case, no spaces), as GRBL does:
/// X, Y, Z and F words, with optional `G20`/`G21`, `G90`/`G91`, `G53` and a
/// line number; F and at least one axis are required.
pub fn parse_jog(body: &str) -> Result<Jog, GrblError> {
    let mut axes = [None; 3];
    let mut feed = None;
    let mut line_number = None;
    let mut distance = None;
    let mut units = None;
    let mut non_modal = None;
    for (letter, value) in words(body)? {
        match letter {
            b'X' | b'Y' | b'Z' => {
                let slot = &mut axes[usize::from(letter - b'X')];
                set_once(slot, value)?;
            }
            b'F' => set_once(&mut feed, value)?,
            b'N' => set_once(&mut line_number, value)?,
            b'G' => {
                // G53 (machine coordinates) changes nothing: the rig has no work offsets.
                let group = match value {
                    20.0 | 21.0 => &mut units,
                    90.0 | 91.0 => &mut distance,
                    53.0 => &mut non_modal,
                    _ => return Err(GrblError::InvalidJogCommand),
                };
                if group.replace(value).is_some() {
                    return Err(GrblError::ModalGroupViolation);
                }
            }
            _ => return Err(GrblError::InvalidJogCommand),
        }
    }
    let scale = if units == Some(20.0) {
        MM_PER_INCH
    } else {
        1.0
    };
    let feed = feed
        .filter(|f| *f > 0.0)
        .ok_or(GrblError::InvalidJogCommand)?;
    if axes.iter().all(Option::is_none) {
        return Err(GrblError::InvalidJogCommand);
    }
    Ok(Jog {
        axes: axes.map(|a| a.map(|v| v * scale)),
        incremental: distance == Some(91.0),
        feed_mm_per_min: feed * scale,
    })
}

/// Splits a cleaned line into its words, letter and number, with GRBL's
/// errors for a missing letter (`error:1`) or a bad number (`error:2`).
pub fn words(line: &str) -> Result<Vec<(u8, f64)>, GrblError> {
    let bytes = line.as_bytes();
    let mut words = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let letter = bytes[i];
        if !letter.is_ascii_uppercase() {
            return Err(GrblError::ExpectedCommandLetter);
        }
        i += 1;
        let (value, used) = read_number(&bytes[i..]).ok_or(GrblError::BadNumberFormat)?;
        i += used;
        words.push((letter, value));
    }
    Ok(words)
}

/// Reads a whole string as a GRBL number, or `None`.
pub fn number(text: &str) -> Option<f64> {
    match read_number(text.as_bytes()) {
        Some((value, used)) if used == text.len() => Some(value),
        _ => None,
    }
}

/// Reads a number at the start of `bytes` as GRBL's `read_float` does: an
/// optional sign, then digits with at most one decimal point, at least one
/// digit. Returns the value and the bytes used.
fn read_number(bytes: &[u8]) -> Option<(f64, usize)> {
    let mut end = usize::from(matches!(bytes.first(), Some(b'+' | b'-')));
    let mut digits = 0;
    let mut point = false;
    while let Some(&c) = bytes.get(end) {
        if c.is_ascii_digit() {
            digits += 1;
        } else if c == b'.' && !point {
            point = true;
        } else {
            break;
        }
        end += 1;
    }
    if digits == 0 {
        return None;
    }
    let text = std::str::from_utf8(&bytes[..end]).ok()?;
    text.parse().ok().map(|value| (value, end))
}

fn set_once(slot: &mut Option<f64>, value: f64) -> Result<(), GrblError> {
    if slot.replace(value).is_some() {
        Err(GrblError::WordRepeated)
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absolute_and_incremental_jogs() {
        let jog = parse_jog("G90X10Z50F600").unwrap();
        assert_eq!(jog.target([1.0, 2.0, 3.0]), [10.0, 2.0, 50.0]);
        assert_eq!(jog.feed_mm_per_min, 600.0);
        let jog = parse_jog("G91Z-5F6000").unwrap();
        assert_eq!(jog.target([1.0, 2.0, 30.0]), [1.0, 2.0, 25.0]);
        // Without G90/G91 the parser's state, G90, applies.
        assert_eq!(
            parse_jog("X10F100").unwrap().target([0.0; 3]),
            [10.0, 0.0, 0.0]
        );
    }

    #[test]
    fn inches_scale_targets_and_feed() {
        let jog = parse_jog("G20G91X1F10").unwrap();
        assert_eq!(jog.target([0.0; 3]), [25.4, 0.0, 0.0]);
        assert!((jog.feed_mm_per_min - 254.0).abs() < 1e-9);
        assert!(parse_jog("G53N12X1F10").is_ok());
    }

    #[test]
    fn invalid_jogs_get_grbl_codes() {
        use GrblError::*;
        let cases = [
            ("X10", InvalidJogCommand),
            ("F100", InvalidJogCommand),
            ("X10F0", InvalidJogCommand),
            ("G1X10F100", InvalidJogCommand),
            ("X10F100M3", InvalidJogCommand),
            ("X10X20F100", WordRepeated),
            ("G90G91X1F1", ModalGroupViolation),
            ("X1.2.3F1", ExpectedCommandLetter),
            ("10F100", ExpectedCommandLetter),
            ("XF100", BadNumberFormat),
            ("X-F100", BadNumberFormat),
        ];
        for (body, error) in cases {
            assert_eq!(parse_jog(body), Err(error), "{body}");
        }
    }

    #[test]
    fn numbers_follow_read_float() {
        assert_eq!(number("-1.5"), Some(-1.5));
        assert_eq!(number("+.5"), Some(0.5));
        assert_eq!(number("3."), Some(3.0));
        assert_eq!(number("."), None);
        assert_eq!(number("1e3"), None);
        assert_eq!(number(""), None);
    }
}
