//! Turns one line from the load-cell board into a force in newtons.

use detangle_shared::config::ForceUnit;

/// Why a line gave no sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    /// Not a number (a banner, garbage from a wrong baud rate, non-UTF-8 bytes).
    NotANumber,
    /// The board reported `nan`, `inf` or an overflow.
    NotFinite,
}

/// Parses a bare number printed in `unit` and returns newtons.
pub fn parse_force(line: &[u8], unit: ForceUnit) -> Result<f64, Reject> {
    let text = std::str::from_utf8(line)
        .map_err(|_| Reject::NotANumber)?
        .trim();
    let lower = text.to_ascii_lowercase();
    if matches!(lower.as_str(), "nan" | "ovf" | "inf" | "-inf" | "+inf") {
        return Err(Reject::NotFinite);
    }
    let value: f64 = text.parse().map_err(|_| Reject::NotANumber)?;
    if !value.is_finite() {
        return Err(Reject::NotFinite);
    }
    Ok(value * unit.newtons_per_unit())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_converted_to_newtons() {
        assert_eq!(parse_force(b"3.25", ForceUnit::Newtons), Ok(3.25));
        assert_eq!(parse_force(b" -0.5 ", ForceUnit::Newtons), Ok(-0.5));
        let grams = parse_force(b"1000", ForceUnit::Grams).unwrap();
        assert!((grams - 9.806_65).abs() < 1e-9);
        let kilograms = parse_force(b"0.5", ForceUnit::Kilograms).unwrap();
        assert!((kilograms - 4.903_325).abs() < 1e-9);
    }

    #[test]
    fn garbage_is_rejected() {
        assert_eq!(
            parse_force(b"HX711 ready", ForceUnit::Newtons),
            Err(Reject::NotANumber)
        );
        assert_eq!(
            parse_force(&[0xff, 0xfe, b'1'], ForceUnit::Newtons),
            Err(Reject::NotANumber)
        );
        assert_eq!(
            parse_force(b"nan", ForceUnit::Newtons),
            Err(Reject::NotFinite)
        );
        assert_eq!(
            parse_force(b"OVF", ForceUnit::Newtons),
            Err(Reject::NotFinite)
        );
        assert_eq!(
            parse_force(b"1e999", ForceUnit::Newtons),
            Err(Reject::NotFinite)
        );
    }
}
