//! `detangle calibrate`: finds the load cell's zero with nothing on the
//! brush and its scale from a known mass, and writes both into the
//! configuration file, leaving every other line of it as it was.
//!
//! It reads the port itself, through the sensor's own decoder, so the
//! sensor service must be stopped while it runs (the port is exclusive).

use std::fmt;
use std::io::{ErrorKind, Read};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use detangle_sensor::decode::{Decoded, Decoder};
use detangle_shared::Config;
use detangle_shared::config::{ConfigError, SensorConfig};
use detangle_shared::messages::BadInput;

/// Standard gravity, metres per second squared: a mass of `m` kilograms
/// hanging from the brush pulls `m · G` newtons.
pub const G: f64 = 9.806_65;

/// Why a calibration could not be made.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The port could not be opened.
    #[error("cannot open the load cell at {port}{hint}")]
    Open {
        /// `sensor.port`.
        port: String,
        /// What to do about it.
        hint: &'static str,
        /// What the system said.
        source: serialport::Error,
    },
    /// Too few readings came in time.
    #[error(
        "only {got} of {wanted} readings from {port} in {seconds:.1} s; rejected: {rejected} (check sensor.format, sensor.baud and sensor.rate_hz)"
    )]
    TooFew {
        /// `sensor.port`.
        port: String,
        /// Readings decoded.
        got: usize,
        /// Readings asked for.
        wanted: usize,
        /// How long it waited, seconds.
        seconds: f64,
        /// What the decoder rejected meanwhile, by kind.
        rejected: String,
    },
    /// The port closed while reading.
    #[error("{port} closed")]
    Closed {
        /// `sensor.port`.
        port: String,
    },
    /// Reading the port failed.
    #[error("reading {port}")]
    Read {
        /// `sensor.port`.
        port: String,
        /// What the system said.
        source: std::io::Error,
    },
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
    /// The readings of one measurement spread more than
    /// `sensor.tare_limit_n`: a swinging mass or a touched brush.
    #[error(
        "the readings {what} spread {spread_n:.2} N, more than sensor.tare_limit_n ({limit_n} N): let the brush settle and calibrate again; nothing was written"
    )]
    Unsettled {
        /// Which measurement: with nothing on the brush, or with the mass.
        what: &'static str,
        /// Their spread, newtons.
        spread_n: f64,
        /// `sensor.tare_limit_n`.
        limit_n: f64,
    },
    /// The operator's input closed before the calibration was done.
    #[error("the input closed before Enter was pressed; nothing was written")]
    InputClosed,
    /// The operator's terminal could not be written or read.
    #[error("waiting for Enter")]
    Prompt(#[source] std::io::Error),
    /// The configuration file could not be read, replaced or written.
    #[error("{}", .path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The configuration file's text could not take the calibration.
    #[error("{}", .path.display())]
    Edit {
        /// The file.
        path: PathBuf,
        /// What is wrong with its text.
        source: EditError,
    },
    /// The calibrated file would not load, so it was not written.
    #[error("{}: the calibrated file would not load", .path.display())]
    WouldNotLoad {
        /// The file.
        path: PathBuf,
        /// Why it would not load (boxed: it is large, and rare).
        source: Box<ConfigError>,
    },
}

/// Why a configuration's text could not take `sensor.zero` and `sensor.scale`.
#[derive(Debug, thiserror::Error)]
pub enum EditError {
    /// The text is not TOML.
    #[error(transparent)]
    Toml(#[from] toml_edit::TomlError),
    /// `sensor` is there but is not a table.
    #[error("[sensor] is not a table")]
    SensorNotATable,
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
            .map_err(|source| CalibrateError::Open {
                port: config.port.clone(),
                hint: if source.to_string().contains("busy") || source.to_string().contains("EBUSY")
                {
                    " (stop the sensor service first: systemctl stop detangle-sensor)"
                } else {
                    ""
                },
                source,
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
                return Err(CalibrateError::TooFew {
                    port: self.config.port.clone(),
                    got: readings.len(),
                    wanted: count,
                    seconds: timeout.as_secs_f64(),
                    rejected: describe_rejected(&rejected),
                });
            }
            let n = match self.port.read(&mut buffer) {
                Ok(0) => {
                    return Err(CalibrateError::Closed {
                        port: self.config.port.clone(),
                    });
                }
                Ok(n) => n,
                Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::Interrupted) => 0,
                Err(source) => {
                    return Err(CalibrateError::Read {
                        port: self.config.port.clone(),
                        source,
                    });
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

/// The rejected inputs by kind, `3 banner, 1 not-a-number`, or `nothing`;
/// `detangle check` names them the same way.
pub fn describe_rejected(rejected: &[u64]) -> String {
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
pub fn with_calibration(text: &str, zero: f64, scale: f64) -> Result<String, EditError> {
    let mut document: toml_edit::DocumentMut = text.parse()?;
    let sensor = document
        .entry("sensor")
        .or_insert_with(|| toml_edit::Item::Table(toml_edit::Table::new()))
        .as_table_like_mut()
        .ok_or(EditError::SensorNotATable)?;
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
    let file = |source| CalibrateError::File {
        path: path.to_path_buf(),
        source,
    };
    let text = std::fs::read_to_string(path).map_err(file)?;
    let edited = with_calibration(&text, zero, scale).map_err(|source| CalibrateError::Edit {
        path: path.to_path_buf(),
        source,
    })?;
    Config::parse(&edited, &path.display().to_string()).map_err(|source| {
        CalibrateError::WouldNotLoad {
            path: path.to_path_buf(),
            source: Box::new(source),
        }
    })?;
    let temporary = path.with_extension("toml.calibrating");
    std::fs::write(&temporary, edited).map_err(file)?;
    std::fs::rename(&temporary, path).map_err(file)
}

/// Refuses a calibration whose measurements spread more than
/// `sensor.tare_limit_n` once in newtons: a swinging mass or a touched
/// brush spreads the readings, and a calibration taken that way is off.
pub fn check_settled(
    empty: &Measured,
    loaded: &Measured,
    scale: f64,
    limit_n: f64,
) -> Result<(), CalibrateError> {
    for (what, measured) in [
        ("with nothing on the brush", empty),
        ("with the mass", loaded),
    ] {
        let spread_n = (scale * measured.spread).abs();
        if spread_n > limit_n {
            return Err(CalibrateError::Unsettled {
                what,
                spread_n,
                limit_n,
            });
        }
    }
    Ok(())
}

/// `detangle calibrate`: asks the operator to empty the brush, then to hang
/// `mass_g` grams from it, averaging `samples` readings each time, and
/// writes the calibration into the configuration file `path` (which
/// `config` was loaded from) only if both measurements were settled.
pub fn run(
    config: &Config,
    path: &Path,
    mass_g: f64,
    samples: usize,
) -> Result<(), CalibrateError> {
    let mut port = Port::open(&config.sensor)?;
    println!(
        "calibrating the load cell at {} ({:?} format)",
        config.sensor.port, config.sensor.format
    );
    prompt("Take everything off the brush, then press Enter.")?;
    let empty = port.measure(samples)?;
    println!("  no load: {empty}");
    prompt(&format!(
        "Hang {mass_g} g from the brush, then press Enter."
    ))?;
    let loaded = port.measure(samples)?;
    println!("  {mass_g} g: {loaded}");
    let (zero, scale) = calibration(empty.mean, loaded.mean, mass_g)?;
    check_settled(&empty, &loaded, scale, config.sensor.tare_limit_n)?;
    write_calibration(path, zero, scale)?;
    println!(
        "wrote sensor.zero = {zero} and sensor.scale = {scale} to {}",
        path.display()
    );
    Ok(())
}

/// Shows `text` and waits for Enter; an input that closes first ends the
/// calibration before anything is written.
fn prompt(text: &str) -> Result<(), CalibrateError> {
    use std::io::Write as _;
    println!("{text}");
    std::io::stdout().flush().map_err(CalibrateError::Prompt)?;
    let mut line = String::new();
    match std::io::stdin().read_line(&mut line) {
        Ok(0) => Err(CalibrateError::InputClosed),
        Ok(_) => Ok(()),
        Err(e) => Err(CalibrateError::Prompt(e)),
    }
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
        let config = Config::parse(&edited, "edited").unwrap();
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
        let config = Config::parse(&edited, "edited").unwrap();
        assert_eq!((config.sensor.zero, config.sensor.scale), (1.0, 2.0));
        assert_eq!(config.session.pain_threshold_n, 8.0);
    }

    #[test]
    fn a_spread_above_the_tare_limit_in_newtons_refuses_the_calibration() {
        let measured = |spread: f64| Measured {
            mean: 0.0,
            spread,
            count: 500,
        };
        // At 1e-3 N per reading unit, 0.2 N is 200 units.
        assert!(check_settled(&measured(150.0), &measured(190.0), 1e-3, 0.2).is_ok());
        let err = check_settled(&measured(100.0), &measured(201.0), 1e-3, 0.2).unwrap_err();
        assert!(
            err.to_string().starts_with(
                "the readings with the mass spread 0.20 N, more than sensor.tare_limit_n (0.2 N)"
            ),
            "{err}"
        );
        // A negative scale (the cell mounted the other way) spreads the same.
        let err = check_settled(&measured(300.0), &measured(0.0), -1e-3, 0.2).unwrap_err();
        assert!(
            matches!(
                err,
                CalibrateError::Unsettled {
                    what: "with nothing on the brush",
                    ..
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn a_file_that_is_not_toml_is_named_and_left_alone() {
        let path =
            std::env::temp_dir().join(format!("detangle-calibrate-{}.toml", std::process::id()));
        std::fs::write(&path, "[sensor\n").unwrap();
        let err = write_calibration(&path, 1.0, 2.0).unwrap_err();
        assert!(
            matches!(
                err,
                CalibrateError::Edit {
                    source: EditError::Toml(_),
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(err.to_string(), path.display().to_string());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "[sensor\n");
        let _ = std::fs::remove_file(&path);
    }
}
