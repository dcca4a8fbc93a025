//! `[sensor]`: the load cell on its serial line, what its board sends and
//! how that becomes newtons.

use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::{check_baud, check_path, invalid, range};

/// The load cell on its serial line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// Serial device of the load-cell amplifier.
    pub port: String,
    /// Baud rate of that line.
    pub baud: u32,
    /// Unit of the numbers the board prints.
    pub unit: ForceUnit,
    /// Samples per second the board sends.
    pub rate_hz: f64,
    /// Largest force the load cell measures, newtons; beyond it a reading is invalid.
    pub range_n: f64,
    /// What the board sends for each sample.
    pub format: SensorFormat,
    /// For `csv`: the field holding the reading (in `unit`), counted from 1.
    pub csv_field: u32,
    /// For `csv`: the field holding the board's sample counter, counted
    /// from 1; 0 when the board sends none.
    pub csv_counter_field: u32,
    /// Calibration: the reading at no load, in the format's reading unit
    /// (counts for `counts` and `binary`, newtons for the others). Force is
    /// `scale * (reading - zero)`. Written by `detangle calibrate`.
    pub zero: f64,
    /// Calibration: newtons per count for `counts` and `binary`, a
    /// correction factor for the others (1 trusts the board). It may be
    /// negative: many boards count down under tension, and `detangle
    /// calibrate` measures the sign with a known pull. A wrong sign cannot
    /// hide a pull from the watchdog, which judges the force's size.
    pub scale: f64,
    /// Tare at the start of each session: the controller asks for it with
    /// the brush clear of the hair, and the sensor takes the mean reading as
    /// zero.
    pub tare_at_session_start: bool,
    /// Samples averaged by a tare.
    pub tare_samples: u32,
    /// A tare whose mean lies farther than this from the calibrated zero, or
    /// whose samples spread wider, is refused, newtons: something touches
    /// the brush, and taring it away would hide that much pull.
    pub tare_limit_n: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            port: "/tmp/detangle/loadcell".into(),
            baud: 115_200,
            unit: ForceUnit::Newtons,
            rate_hz: 1000.0,
            range_n: 50.0,
            format: SensorFormat::Number,
            csv_field: 1,
            csv_counter_field: 0,
            zero: 0.0,
            scale: 1.0,
            tare_at_session_start: true,
            tare_samples: 100,
            tare_limit_n: 0.5,
        }
    }
}

impl SensorConfig {
    /// Checks the section's keys: the line, a baud rate that carries binary
    /// frames at `rate_hz`, distinct CSV fields and a usable calibration
    /// (`range_n` and `tare_limit_n` against the pain threshold are checked
    /// with the session, in `Config::validate`).
    pub(super) fn check(&self) -> Result<(), ConfigError> {
        check_path("sensor.port", &self.port)?;
        check_baud("sensor.baud", self.baud)?;
        range("sensor.rate_hz", self.rate_hz, 10.0, 2000.0)?;
        range("sensor.range_n", self.range_n, 1.0, 10_000.0)?;
        if self.format == SensorFormat::Binary {
            let bits_per_second = self.rate_hz * (crate::wire::FRAME_LEN * 10) as f64;
            if bits_per_second > f64::from(self.baud) {
                return invalid(
                    "sensor.baud".into(),
                    self.baud.to_string(),
                    format!(
                        "must carry {} binary frames a second (sensor.rate_hz), at least {bits_per_second} baud",
                        self.rate_hz
                    ),
                );
            }
        }
        range("sensor.csv_field", f64::from(self.csv_field), 1.0, 64.0)?;
        range(
            "sensor.csv_counter_field",
            f64::from(self.csv_counter_field),
            0.0,
            64.0,
        )?;
        if self.csv_counter_field == self.csv_field {
            return invalid(
                "sensor.csv_counter_field".into(),
                self.csv_counter_field.to_string(),
                "must differ from sensor.csv_field (or be 0 for none)".into(),
            );
        }
        range("sensor.zero", self.zero, -16_777_216.0, 16_777_216.0)?;
        range("sensor.scale", self.scale.abs(), 1e-9, 1000.0).or_else(|_| {
            invalid(
                "sensor.scale".into(),
                self.scale.to_string(),
                "must be a number between 1e-9 and 1000 in size, either sign".into(),
            )
        })?;
        range(
            "sensor.tare_samples",
            f64::from(self.tare_samples),
            1.0,
            100_000.0,
        )
    }
}

/// What a load-cell board sends for each sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SensorFormat {
    /// One number per line, in `sensor.unit`: `1.2345`.
    Number,
    /// One raw ADC reading per line, a signed 24-bit count as HX711-class
    /// boards print it: `-83412`. Needs the calibration.
    Counts,
    /// A value with its unit after a label: `w=1.52kg`, `Reading: 12.3 g`.
    /// A value without a unit is in `sensor.unit`.
    Labelled,
    /// One field of a comma-separated line (`sensor.csv_field`), in
    /// `sensor.unit`, with the board's counter in another field if it sends one.
    Csv,
    /// Frames of [`crate::wire::FRAME_LEN`] bytes with a sync word, a 16-bit
    /// counter, a 24-bit count and a CRC-8, for rates where text is too slow.
    /// Needs the calibration.
    Binary,
}

impl SensorFormat {
    /// True for formats that carry raw ADC counts, which only the
    /// calibration turns into newtons.
    pub fn is_counts(self) -> bool {
        matches!(self, SensorFormat::Counts | SensorFormat::Binary)
    }
}

/// Units a load-cell board may print its readings in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ForceUnit {
    /// Newtons.
    Newtons,
    /// Grams-force.
    Grams,
    /// Kilograms-force.
    Kilograms,
}

impl ForceUnit {
    /// Newtons per unit.
    pub fn newtons_per_unit(self) -> f64 {
        const G: f64 = 9.806_65;
        match self {
            ForceUnit::Newtons => 1.0,
            ForceUnit::Grams => G / 1000.0,
            ForceUnit::Kilograms => G,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::refused;

    #[test]
    fn sensor_range_must_cover_the_pain_threshold() {
        assert_eq!(
            refused("[sensor]\nrange_n = 5\n"),
            "sensor.range_n = 5: must exceed session.pain_threshold_n (10), or a painful pull could not be measured"
        );
    }

    #[test]
    fn sensor_errors_name_the_key_and_what_is_allowed() {
        assert_eq!(
            refused("[sensor]\nformat = \"binary\"\nrate_hz = 2000\nbaud = 9600\n"),
            "sensor.baud = 9600: must carry 2000 binary frames a second (sensor.rate_hz), at least 160000 baud"
        );
        assert_eq!(
            refused("[sensor]\ncsv_counter_field = 1\n"),
            "sensor.csv_counter_field = 1: must differ from sensor.csv_field (or be 0 for none)"
        );
        assert_eq!(
            refused("[sensor]\nscale = 0\n"),
            "sensor.scale = 0: must be a number between 1e-9 and 1000 in size, either sign"
        );
        assert_eq!(
            refused("[sensor]\ntare_limit_n = 6\n"),
            "sensor.tare_limit_n = 6: must be between 0 and 5"
        );
        assert_eq!(
            refused("[sensor]\nbaud = 1234\n"),
            "sensor.baud = 1234: must be one of [9600, 19200, 38400, 57600, 115200, 230400, 250000, 460800, 921600, 1000000]"
        );
        assert_eq!(
            refused("[sensor]\nport = \"\"\n"),
            "sensor.port = \"\": must name a serial device, such as /dev/ttyUSB0"
        );
    }
}
