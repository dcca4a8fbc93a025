//! `detangle calibrate`: finds the load cell's zero with nothing on the
//! brush and its scale from a known mass, and writes both into the
//! configuration file, leaving every other line of it as it was.
//!
//! It reads the port itself, through the sensor's own decoder, so the
//! sensor service must be stopped while it runs (the port is exclusive).

use std::fmt;
use std::io::{ErrorKind, Read};
use std::path::Path;
use std::time::{Duration, Instant};

use detangle_sensor::decode::{Decoded, Decoder};
use detangle_shared::config::SensorConfig;
use detangle_shared::messages::BadInput;

/// Standard gravity, metres per second squared: a mass of `m` kilograms
/// hanging from the brush pulls `m · G` newtons.
pub const G: f64 = 9.806_65;

/// Why a calibration could not be made.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The port could not be opened.
    #[error("cannot open the load cell at {port}: {reason}{hint}")]
    Open {
        /// `sensor.port`.
        port: String,
        /// What the system said.
        reason: String,
        /// What to do about it.
        hint: &'static str,
    },
    /// Reading failed, or too few readings came in time.
    #[error("{0}")]
    Read(String),
    /// The readings with the mass did not differ from those without.
    #[error(
        "the reading changed by {change} with {mass_g} g on the brush: is the mass hanging from it, and is sensor.format right?"
    )]
    NoChange {
        /// Loaded minus unloaded mean, in the format's reading unit.
        change: f64,
        /// The mass, grams.
        mass_g: f64,
    },
    /// The configuration file could not be read, edited or written.
    #[error("{path}: {reason}")]
    File {
        /// The file.
        path: String,
        /// What went wrong.
        reason: String,
    },
}

/// The mean of a run of readings and how far they spread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    /// Mean reading, in the format's reading unit.
    pub mean: f64,
    /// Largest minus smallest reading.
    pub spread: f64,
    /// Readings averaged.
    pub count: usize,
}

impl fmt::Display for Measured {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "mean {:.6} over {} readings (spread {:.6})",
            self.mean, self.count, self.spread
        )
    }
}

/// The load cell's port, opened for calibration.
pub struct Port {
    port: serialport::TTYPort,
    decoder: Decoder,
    config: SensorConfig,
}

impl Port {
    /// Opens `config.port`; a port in use is most likely held by the sensor service.
    pub fn open(config: &SensorConfig) -> Result<Port, CalibrateError> {
        let port = serialport::new(&config.port, config.baud)
            .timeout(Duration::from_millis(50))
            .open_native()
            .map_err(|e| CalibrateError::Open {
                port: config.port.clone(),
                hint: if e.to_string().contains("busy") || e.to_string().contains("EBUSY") {
                    " (stop the sensor service first: systemctl stop detangle-sensor)"
                } else {
                    ""
                },
                reason: e.to_string(),
            })?;
        let mut decoder = Decoder::new(config);
        decoder.reset();
        Ok(Port {
            port,
            decoder,
            config: config.clone(),
        })
    }

    /// Averages the next `count` readings, after dropping whatever the
    /// board sent before now.
    pub fn measure(&mut self, count: usize) -> Result<Measured, CalibrateError> {
        let _ = serialport::SerialPort::clear(&self.port, serialport::ClearBuffer::Input);
        self.decoder.reset();
        let timeout = Duration::from_secs_f64(count as f64 / self.config.rate_hz * 2.0 + 3.0);
        let deadline = Instant::now() + timeout;
        let mut readings = Vec::with_capacity(count);
        let mut rejected = [0u64; BadInput::ALL.len()];
        let mut buffer = [0u8; 512];
        while readings.len() < count {
            if Instant::now() > deadline {
                return Err(CalibrateError::Read(format!(
                    "only {} of {count} readings from {} in {:.1} s; rejected: {} (check sensor.format, sensor.baud and sensor.rate_hz)",
                    readings.len(),
                    self.config.port,
                    timeout.as_secs_f64(),
                    describe_rejected(&rejected)
                )));
            }
            let n = match self.port.read(&mut buffer) {
                Ok(0) => return Err(CalibrateError::Read(format!("{} closed", self.config.port))),
                Ok(n) => n,
                Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::Interrupted) => 0,
                Err(e) => {
                    return Err(CalibrateError::Read(format!(
                        "reading {}: {e}",
                        self.config.port
                    )));
                }
            };
            self.decoder.feed(&buffer[..n], |decoded| match decoded {
                Decoded::Reading(reading) => readings.push(reading.value),
                Decoded::NotFinite => rejected[BadInput::NotFinite.index()] += 1,
                Decoded::Rejected(kind) => rejected[kind.index()] += 1,
            });
        }
        readings.truncate(count);
        let mean = readings.iter().sum::<f64>() / count as f64;
        let (min, max) = readings
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &r| {
                (lo.min(r), hi.max(r))
            });
        Ok(Measured {
            mean,
            spread: max - min,
            count,
        })
    }
}

fn describe_rejected(rejected: &[u64]) -> String {
    let kinds: Vec<String> = BadInput::ALL
        .iter()
        .filter(|kind| rejected[kind.index()] > 0)
        .map(|kind| format!("{} {}", rejected[kind.index()], kind.name()))
        .collect();
    if kinds.is_empty() {
        "nothing".into()
    } else {
        kinds.join(", ")
    }
}

/// The calibration (zero, scale) from the mean reading with nothing on the
/// brush and with `mass_g` grams hanging from it, so that
/// `scale · (reading − zero)` gives newtons.
pub fn calibration(empty: f64, loaded: f64, mass_g: f64) -> Result<(f64, f64), CalibrateError> {
    let change = loaded - empty;
    let force_n = mass_g / 1000.0 * G;
    let scale = force_n / change;
    if !scale.is_finite() || !(1e-9..=1000.0).contains(&scale.abs()) {
        return Err(CalibrateError::NoChange { change, mass_g });
    }
    Ok((empty, scale))
}

/// `text` (a configuration file) with `sensor.zero` and `sensor.scale` set,
/// and every other line, comment and blank as it was.
pub fn with_calibration(text: &str, zero: f64, scale: f64) -> Result<String, String> {
    let mut document: toml_edit::DocumentMut = text.parse().map_err(|e| format!("{e}"))?;
    let sensor = document
        .entry("sensor")
        .or_insert_with(|| toml_edit::Item::Table(toml_edit::Table::new()))
        .as_table_like_mut()
        .ok_or("[sensor] is not a table")?;
    for (key, value) in [("zero", zero), ("scale", scale)] {
        match sensor.get_mut(key).and_then(|item| item.as_value_mut()) {
            // Keeps the comments around the old value.
            Some(old) => {
                let decor = old.decor().clone();
                *old = toml_edit::Value::from(value);
                *old.decor_mut() = decor;
            }
            None => {
                sensor.insert(key, toml_edit::value(value));
            }
        }
    }
    Ok(document.to_string())
}

/// Writes the calibration into the configuration file at `path`: the new
/// text goes to a temporary file beside it, which then replaces the file,
/// so a crash leaves the old file or the new one, never half of either.
pub fn write_calibration(path: &Path, zero: f64, scale: f64) -> Result<(), CalibrateError> {
    let fail = |reason: String| CalibrateError::File {
        path: path.display().to_string(),
        reason,
    };
    let text = std::fs::read_to_string(path).map_err(|e| fail(e.to_string()))?;
    let edited = with_calibration(&text, zero, scale).map_err(fail)?;
    detangle_shared::Config::parse(&edited, &path.display().to_string())
        .map_err(|e| fail(format!("the calibrated file would not load: {e}")))?;
    let temporary = path.with_extension("toml.calibrating");
    std::fs::write(&temporary, edited).map_err(|e| fail(e.to_string()))?;
    std::fs::rename(&temporary, path).map_err(|e| fail(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SHIPPED: &str = include_str!("../deploy/detangle.toml");

    #[test]
    fn the_scale_turns_the_masss_change_into_its_weight() {
        let (zero, scale) = calibration(8000.0, 8000.0 + 42_000.0 * 4.903_325, 500.0).unwrap();
        assert_eq!(zero, 8000.0);
        assert!((scale - 1.0 / 42_000.0).abs() < 1e-12, "{scale}");
        let err = calibration(100.0, 100.0, 500.0).unwrap_err();
        assert!(err.to_string().contains("changed by 0 with 500 g"), "{err}");
    }

    #[test]
    fn only_the_calibration_lines_change() {
        let edited = with_calibration(SHIPPED, 8123.5, 2.5e-5).unwrap();
        let changed: Vec<(&str, &str)> = SHIPPED
            .lines()
            .zip(edited.lines())
            .filter(|(a, b)| a != b)
            .collect();
        assert_eq!(
            changed,
            [
                ("zero = 0.0", "zero = 8123.5"),
                ("scale = 1.0", "scale = 0.000025")
            ]
        );
        assert_eq!(SHIPPED.lines().count(), edited.lines().count());
        let config = detangle_shared::Config::parse(&edited, "edited").unwrap();
        assert_eq!((config.sensor.zero, config.sensor.scale), (8123.5, 2.5e-5));
    }

    #[test]
    fn a_file_without_the_keys_gains_them() {
        let edited =
            with_calibration("# mine\n[session]\npain_threshold_n = 8.0\n", 1.0, 2.0).unwrap();
        assert!(
            edited.starts_with("# mine\n[session]\npain_threshold_n = 8.0\n"),
            "{edited}"
        );
        let config = detangle_shared::Config::parse(&edited, "edited").unwrap();
        assert_eq!((config.sensor.zero, config.sensor.scale), (1.0, 2.0));
        assert_eq!(config.session.pain_threshold_n, 8.0);
    }
}
