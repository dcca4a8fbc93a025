//! The checks that several sections share: a number in its range, a baud
//! rate, a serial device, a directory, a name. Each fails with the
//! [`ConfigError::Invalid`] that names the key, the value and what was allowed.

use super::ConfigError;

/// The error for `key = value`, saying what is `allowed`.
pub(super) fn invalid<T>(key: String, value: String, allowed: String) -> Result<T, ConfigError> {
    Err(ConfigError::Invalid {
        key,
        value,
        allowed,
        file: None,
    })
}

/// `value` is a finite number from `min` to `max`, both included.
pub(super) fn range(key: &str, value: f64, min: f64, max: f64) -> Result<(), ConfigError> {
    if value.is_finite() && (min..=max).contains(&value) {
        Ok(())
    } else {
        invalid(
            key.into(),
            value.to_string(),
            format!("must be between {min} and {max}"),
        )
    }
}

/// `baud` is a rate serial adapters and GRBL boards run at.
pub(super) fn check_baud(key: &str, baud: u32) -> Result<(), ConfigError> {
    const ALLOWED: [u32; 10] = [
        9600, 19_200, 38_400, 57_600, 115_200, 230_400, 250_000, 460_800, 921_600, 1_000_000,
    ];
    if ALLOWED.contains(&baud) {
        Ok(())
    } else {
        invalid(
            key.into(),
            baud.to_string(),
            format!("must be one of {ALLOWED:?}"),
        )
    }
}

/// `path` names a serial device at all (whether it exists is seen when it opens).
pub(super) fn check_path(key: &str, path: &str) -> Result<(), ConfigError> {
    if path.is_empty() {
        invalid(
            key.into(),
            "\"\"".into(),
            "must name a serial device, such as /dev/ttyUSB0".into(),
        )
    } else {
        Ok(())
    }
}

/// `path` is an absolute directory written with its trailing `/`, as
/// iceoryx2 joins file names straight onto it.
pub(super) fn check_absolute(key: &str, path: &str) -> Result<(), ConfigError> {
    if path.starts_with('/') && path.ends_with('/') {
        Ok(())
    } else {
        invalid(
            key.into(),
            format!("{path:?}"),
            "must be an absolute directory path ending in '/'".into(),
        )
    }
}

/// `name` is short and safe unquoted in file names, CSV files and plots.
pub(super) fn check_name(key: &str, name: &str) -> Result<(), ConfigError> {
    let allowed = |c: char| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.';
    if (1..=32).contains(&name.len()) && name.chars().all(allowed) {
        Ok(())
    } else {
        invalid(
            key.into(),
            format!("{name:?}"),
            "must be 1 to 32 characters of A-Z, a-z, 0-9, '_', '-' or '.'".into(),
        )
    }
}
