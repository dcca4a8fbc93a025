//! GRBL's `$` settings: the table `$$` prints and `$N=value` changes. The
//! motion settings (`$110`–`$132`) and soft limits (`$20`) drive the
//! simulation; the others are stored and reported only.

use detangle_shared::config::RigConfig;

use crate::motion::{AxisLimits, Vec3};
use crate::status::GrblError;

/// Machine travel of X, Y and Z, millimetres (`$130`–`$132`).
const TRAVEL_MM: Vec3 = [200.0, 1000.0, 1000.0];

/// One setting: its number, value and whether GRBL prints it as an integer.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Setting {
    number: u16,
    value: f64,
    integer: bool,
}

/// The simulated controller's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    table: Vec<Setting>,
}

impl Settings {
    /// GRBL 1.1h's defaults, with soft limits on and the rig's acceleration,
    /// maximum feed and travel on every axis.
    pub fn new(rig: &RigConfig) -> Settings {
        let int = |number, value| Setting {
            number,
            value,
            integer: true,
        };
        let float = |number, value| Setting {
            number,
            value,
            integer: false,
        };
        let mut table = vec![
            int(0, 10.0),
            int(1, 25.0),
            int(2, 0.0),
            int(3, 0.0),
            int(4, 0.0),
            int(5, 0.0),
            int(6, 0.0),
            int(10, 3.0),
            float(11, 0.010),
            float(12, 0.002),
            int(13, 0.0),
            int(20, 1.0),
            int(21, 0.0),
            int(22, 1.0),
            int(23, 0.0),
            float(24, 25.0),
            float(25, 500.0),
            int(26, 250.0),
            float(27, 1.0),
            int(30, 1000.0),
            int(31, 0.0),
            int(32, 0.0),
        ];
        for axis in 0..3u16 {
            table.push(float(100 + axis, 250.0));
        }
        for axis in 0..3u16 {
            table.push(float(110 + axis, rig.max_feed_mm_per_min));
        }
        for axis in 0..3u16 {
            table.push(float(120 + axis, rig.accel_mm_per_s2));
        }
        for (axis, travel) in (0..3u16).zip(TRAVEL_MM) {
            table.push(float(130 + axis, travel));
        }
        Settings { table }
    }

    /// Per-axis maximum rate (`$110`–`$112`) and acceleration (`$120`–`$122`).
    pub fn limits(&self) -> AxisLimits {
        AxisLimits {
            max_rate_mm_per_min: self.axes(110),
            accel_mm_per_s2: self.axes(120),
        }
    }

    /// Machine travel per axis (`$130`–`$132`): each axis may go from 0 to it.
    pub fn travel_mm(&self) -> Vec3 {
        self.axes(130)
    }

    /// Whether jogs are checked against the travel (`$20`).
    pub fn soft_limits(&self) -> bool {
        self.value(20) != 0.0
    }

    /// The `$$` report: one `$N=value` line per setting.
    pub fn report(&self) -> String {
        self.table
            .iter()
            .map(|s| {
                if s.integer {
                    format!("${}={}\r\n", s.number, s.value as i64)
                } else {
                    format!("${}={:.3}\r\n", s.number, s.value)
                }
            })
            .collect()
    }

    /// Applies `N=value` (a `$` line without its `$`).
    pub fn set(&mut self, statement: &str) -> Result<(), GrblError> {
        let (number, value) = statement
            .split_once('=')
            .ok_or(GrblError::InvalidStatement)?;
        let number: u16 = number.parse().map_err(|_| GrblError::InvalidStatement)?;
        let value: f64 = crate::gcode::number(value).ok_or(GrblError::BadNumberFormat)?;
        let setting = self
            .table
            .iter_mut()
            .find(|s| s.number == number)
            .ok_or(GrblError::InvalidStatement)?;
        let needs_positive = (110..=132).contains(&number);
        if value < 0.0 || (needs_positive && value == 0.0) {
            return Err(GrblError::NegativeValue);
        }
        setting.value = if setting.integer {
            value.trunc()
        } else {
            value
        };
        Ok(())
    }

    fn value(&self, number: u16) -> f64 {
        self.table
            .iter()
            .find(|s| s.number == number)
            .map_or(0.0, |s| s.value)
    }

    fn axes(&self, first: u16) -> Vec3 {
        [
            self.value(first),
            self.value(first + 1),
            self.value(first + 2),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_carry_the_rig_configuration() {
        let settings = Settings::new(&RigConfig::default());
        let report = settings.report();
        assert!(report.starts_with("$0=10\r\n$1=25\r\n"), "{report}");
        assert!(report.contains("$11=0.010\r\n"), "{report}");
        assert!(
            report.contains("$110=20000.000\r\n$111=20000.000\r\n"),
            "{report}"
        );
        assert!(report.contains("$120=2000.000\r\n"), "{report}");
        assert!(
            report.contains("$130=200.000\r\n$131=1000.000\r\n$132=1000.000\r\n"),
            "{report}"
        );
        assert!(settings.soft_limits());
        assert_eq!(settings.travel_mm(), [200.0, 1000.0, 1000.0]);
    }

    #[test]
    fn writes_change_what_the_simulation_uses() {
        let mut settings = Settings::new(&RigConfig::default());
        settings.set("120=500").unwrap();
        settings.set("20=0").unwrap();
        assert_eq!(settings.limits().accel_mm_per_s2, [500.0, 2000.0, 2000.0]);
        assert!(!settings.soft_limits());
    }

    #[test]
    fn bad_writes_get_grbl_codes() {
        let mut settings = Settings::new(&RigConfig::default());
        assert_eq!(settings.set("999=1"), Err(GrblError::InvalidStatement));
        assert_eq!(settings.set("AB=1"), Err(GrblError::InvalidStatement));
        assert_eq!(settings.set("110=fast"), Err(GrblError::BadNumberFormat));
        assert_eq!(settings.set("120=-5"), Err(GrblError::NegativeValue));
        assert_eq!(settings.set("110=0"), Err(GrblError::NegativeValue));
    }
}
