//! GRBL 1.1h's `$` settings (`settings.c`, `report.c`): the table `$$`
//! prints and `$N=value` changes, stored and checked as the firmware
//! stores them (single precision; `$N` flags and integers truncated to a
//! byte). The motion settings (`$100`–`$132`, `$11`), the status report
//! mask (`$10`), inch reports (`$13`), soft limits (`$20`), hard limits
//! (`$21`) and homing (`$22`–`$27`) drive the model; the rest are stored
//! and reported only.

use detangle_shared::config::RigConfig;

use crate::gcode::read_float;
use crate::homing::HomingSetup;
use crate::motion::{Machine, Vec3};
use crate::status::GrblError;

/// Machine travel of X, Y and Z the rig sets, millimetres (`$130`–`$132`).
const TRAVEL_MM: [f32; 3] = [200.0, 1000.0, 1000.0];
/// `$23` homing every axis towards its low end.
const HOMING_LOW_END: u8 = 0b111;
/// `$10` bit 0: positions as `MPos` (else `WPos`).
const REPORT_MACHINE_POSITION: u8 = 1 << 0;
/// `$10` bit 1: the buffer state `Bf:`.
const REPORT_BUFFER_STATE: u8 = 1 << 1;

/// The flags of `settings.flags`, one bit per on/off setting.
const FLAG_REPORT_INCHES: u8 = 1 << 0; // $13
const FLAG_LASER_MODE: u8 = 1 << 1; // $32
const FLAG_INVERT_ST_ENABLE: u8 = 1 << 2; // $4
const FLAG_HARD_LIMIT_ENABLE: u8 = 1 << 3; // $21
const FLAG_HOMING_ENABLE: u8 = 1 << 4; // $22
const FLAG_SOFT_LIMIT_ENABLE: u8 = 1 << 5; // $20
const FLAG_INVERT_LIMIT_PINS: u8 = 1 << 6; // $5
const FLAG_INVERT_PROBE_PIN: u8 = 1 << 7; // $6

/// The simulated controller's settings, as GRBL keeps them.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    pulse_microseconds: u8,
    stepper_idle_lock_time: u8,
    step_invert_mask: u8,
    dir_invert_mask: u8,
    flags: u8,
    status_report_mask: u8,
    junction_deviation: f32,
    arc_tolerance: f32,
    homing_dir_mask: u8,
    homing_feed_rate: f32,
    homing_seek_rate: f32,
    homing_debounce_delay: u8,
    homing_pulloff: f32,
    rpm_max: f32,
    rpm_min: f32,
    steps_per_mm: [f32; 3],
    max_rate: [f32; 3],
    /// Millimetres per minute squared, as GRBL stores `$120`–`$122`.
    acceleration: [f32; 3],
    /// Negative, as GRBL stores `$130`–`$132`.
    max_travel: [f32; 3],
    /// A build option, not a setting: the firmware was built with
    /// `HOMING_FORCE_SET_ORIGIN`, so homing sets machine 0 where it ends.
    force_origin: bool,
    /// A build option too: the blocks the planner holds (`rig.planner_blocks`).
    planner_blocks: usize,
}

impl Settings {
    /// GRBL 1.1h's defaults (`defaults.h`, generic machine), as `$$` prints
    /// them on a fresh EEPROM, except what an operator sets for the rig:
    /// its maximum feed (`$110`–`$112`) and acceleration (`$120`–`$122`)
    /// on every axis, and the travel of X, Y, Z (`$130`–`$132`); with
    /// `rig.homing`, hard limits (`$21=1`) and homing on (`$22=1`) towards
    /// the low end of every axis (`$23=7`), on a build with
    /// `HOMING_FORCE_SET_ORIGIN`.
    pub fn new(rig: &RigConfig) -> Settings {
        let feed = rig.max_feed_mm_per_min as f32;
        let accel = rig.accel_mm_per_s2 as f32 * 60.0 * 60.0;
        Settings {
            pulse_microseconds: 10,
            stepper_idle_lock_time: 25,
            step_invert_mask: 0,
            dir_invert_mask: 0,
            flags: if rig.homing {
                FLAG_HOMING_ENABLE | FLAG_HARD_LIMIT_ENABLE
            } else {
                0
            },
            status_report_mask: REPORT_MACHINE_POSITION,
            junction_deviation: 0.01,
            arc_tolerance: 0.002,
            homing_dir_mask: if rig.homing { HOMING_LOW_END } else { 0 },
            homing_feed_rate: 25.0,
            homing_seek_rate: 500.0,
            homing_debounce_delay: 250,
            homing_pulloff: 1.0,
            rpm_max: 1000.0,
            rpm_min: 0.0,
            steps_per_mm: [250.0; 3],
            max_rate: [feed; 3],
            acceleration: [accel; 3],
            max_travel: TRAVEL_MM.map(|t| -t),
            force_origin: rig.homing,
            planner_blocks: rig.planner_blocks as usize,
        }
    }

    /// What a homing cycle reads: `$23`–`$27`, the travel, and the build's
    /// `HOMING_FORCE_SET_ORIGIN`.
    pub fn homing_setup(&self) -> HomingSetup {
        HomingSetup {
            direction_invert: self.homing_dir_mask,
            feed_mm_per_min: f64::from(self.homing_feed_rate),
            seek_mm_per_min: f64::from(self.homing_seek_rate),
            debounce_s: f64::from(self.homing_debounce_delay) / 1000.0,
            pulloff_mm: f64::from(self.homing_pulloff),
            travel_mm: self.travel_mm(),
            force_origin: self.force_origin,
        }
    }

    /// Whether the build sets the origin at home (`$I` lists `Z`).
    pub fn forces_origin(&self) -> bool {
        self.force_origin
    }

    /// Blocks the build's planner holds (`BLOCK_BUFFER_SIZE` − 1): what an
    /// idle `Bf:` reports free and `$I` prints.
    pub fn planner_blocks(&self) -> usize {
        self.planner_blocks
    }

    /// What the planner needs: per-axis steps per millimetre (`$100`–`$102`),
    /// maximum rate (`$110`–`$112`), acceleration (`$120`–`$122`), and the
    /// junction deviation (`$11`).
    pub fn machine(&self) -> Machine {
        Machine {
            steps_per_mm: self.steps_per_mm.map(f64::from),
            max_rate_mm_per_min: self.max_rate.map(f64::from),
            accel_mm_per_s2: self.acceleration.map(|a| f64::from(a) / 3600.0),
            junction_deviation_mm: f64::from(self.junction_deviation),
        }
    }

    /// Machine travel per axis (`$130`–`$132`), millimetres, positive.
    pub fn travel_mm(&self) -> Vec3 {
        self.max_travel.map(|t| -f64::from(t))
    }

    /// Whether jogs are checked against the travel (`$20`).
    pub fn soft_limits(&self) -> bool {
        self.flags & FLAG_SOFT_LIMIT_ENABLE != 0
    }

    /// Whether `target` is outside the travel soft limits allow
    /// (`system_check_travel_limits`): GRBL's machine space runs from
    /// `-$13x` to 0 on each axis, or with `HOMING_FORCE_SET_ORIGIN` from 0
    /// to `$13x` on an axis homed towards its low end (`$23` bit set).
    pub fn exceeds_travel(&self, target: Vec3) -> bool {
        (0..3).any(|i| {
            let travel = f64::from(self.max_travel[i]);
            if self.force_origin && self.homing_dir_mask & (1 << i) != 0 {
                target[i] < 0.0 || target[i] > -travel
            } else {
                target[i] > 0.0 || target[i] < travel
            }
        })
    }

    /// Whether a limit switch's change raises an alarm (`$21`).
    pub fn hard_limits(&self) -> bool {
        self.flags & FLAG_HARD_LIMIT_ENABLE != 0
    }

    /// Whether homing is enabled (`$22`).
    pub fn homing(&self) -> bool {
        self.flags & FLAG_HOMING_ENABLE != 0
    }

    /// Whether status reports give `MPos` (`$10` bit 0), else `WPos`.
    pub fn report_machine_position(&self) -> bool {
        self.status_report_mask & REPORT_MACHINE_POSITION != 0
    }

    /// Whether status reports give the buffer state `Bf:` (`$10` bit 1).
    pub fn report_buffer_state(&self) -> bool {
        self.status_report_mask & REPORT_BUFFER_STATE != 0
    }

    /// Whether positions and rates are reported in inches (`$13`).
    pub fn report_inches(&self) -> bool {
        self.flags & FLAG_REPORT_INCHES != 0
    }

    /// The `$$` report: one `$N=value` line per setting, as `report_grbl_settings` prints them.
    pub fn report(&self) -> String {
        enum V {
            Int(u8),
            Float(f32, u8),
        }
        let mut table = vec![
            (0, V::Int(self.pulse_microseconds)),
            (1, V::Int(self.stepper_idle_lock_time)),
            (2, V::Int(self.step_invert_mask)),
            (3, V::Int(self.dir_invert_mask)),
            (4, V::Int(self.flag(FLAG_INVERT_ST_ENABLE))),
            (5, V::Int(self.flag(FLAG_INVERT_LIMIT_PINS))),
            (6, V::Int(self.flag(FLAG_INVERT_PROBE_PIN))),
            (10, V::Int(self.status_report_mask)),
            (11, V::Float(self.junction_deviation, 3)),
            (12, V::Float(self.arc_tolerance, 3)),
            (13, V::Int(self.flag(FLAG_REPORT_INCHES))),
            (20, V::Int(self.flag(FLAG_SOFT_LIMIT_ENABLE))),
            (21, V::Int(self.flag(FLAG_HARD_LIMIT_ENABLE))),
            (22, V::Int(self.flag(FLAG_HOMING_ENABLE))),
            (23, V::Int(self.homing_dir_mask)),
            (24, V::Float(self.homing_feed_rate, 3)),
            (25, V::Float(self.homing_seek_rate, 3)),
            (26, V::Int(self.homing_debounce_delay)),
            (27, V::Float(self.homing_pulloff, 3)),
            (30, V::Float(self.rpm_max, 0)),
            (31, V::Float(self.rpm_min, 0)),
            (32, V::Int(self.flag(FLAG_LASER_MODE))),
        ];
        let axes = [
            self.steps_per_mm,
            self.max_rate,
            self.acceleration.map(|a| a / (60.0 * 60.0)),
            self.max_travel.map(|t| -t),
        ];
        for (group, values) in (100u16..).step_by(10).zip(axes) {
            for (axis, value) in (0u16..).zip(values) {
                table.push((group + axis, V::Float(value, 3)));
            }
        }
        table
            .into_iter()
            .map(|(n, v)| match v {
                V::Int(v) => format!("${n}={v}\r\n"),
                V::Float(v, decimals) => format!("${n}={}\r\n", print_float(v, decimals)),
            })
            .collect()
    }

    /// Applies a `$` line's `N=value` (the line without its `$`), as
    /// `system_execute_line` and `settings_store_global_setting` check and
    /// store it.
    pub fn set(&mut self, statement: &str) -> Result<(), GrblError> {
        let line = statement.as_bytes();
        let mut at = 0;
        let parameter = read_float(line, &mut at).ok_or(GrblError::BadNumberFormat)?;
        if line.get(at) != Some(&b'=') {
            return Err(GrblError::InvalidStatement);
        }
        at += 1;
        let value = read_float(line, &mut at).ok_or(GrblError::BadNumberFormat)?;
        if at != line.len() || parameter > 255.0 {
            return Err(GrblError::InvalidStatement);
        }
        self.store(parameter as i32 as u8, value)
    }

    fn store(&mut self, parameter: u8, value: f32) -> Result<(), GrblError> {
        if value < 0.0 {
            return Err(GrblError::NegativeValue);
        }
        if parameter >= 100 {
            let (group, axis) = ((parameter - 100) / 10, usize::from((parameter - 100) % 10));
            if axis >= 3 || group >= 4 {
                return Err(GrblError::InvalidStatement);
            }
            match group {
                0 => self.steps_per_mm[axis] = value,
                1 => self.max_rate[axis] = value,
                2 => self.acceleration[axis] = value * 60.0 * 60.0,
                _ => self.max_travel[axis] = -value,
            }
            return Ok(());
        }
        let int = value.trunc() as i32 as u8;
        match parameter {
            0 => {
                if int < 3 {
                    return Err(GrblError::StepPulseMin);
                }
                self.pulse_microseconds = int;
            }
            1 => self.stepper_idle_lock_time = int,
            2 => self.step_invert_mask = int,
            3 => self.dir_invert_mask = int,
            4 => self.set_flag(FLAG_INVERT_ST_ENABLE, int),
            5 => self.set_flag(FLAG_INVERT_LIMIT_PINS, int),
            6 => self.set_flag(FLAG_INVERT_PROBE_PIN, int),
            10 => self.status_report_mask = int,
            11 => self.junction_deviation = value,
            12 => self.arc_tolerance = value,
            13 => self.set_flag(FLAG_REPORT_INCHES, int),
            20 => {
                if int != 0 && !self.homing() {
                    return Err(GrblError::SoftLimitError);
                }
                self.set_flag(FLAG_SOFT_LIMIT_ENABLE, int);
            }
            21 => self.set_flag(FLAG_HARD_LIMIT_ENABLE, int),
            22 => {
                self.set_flag(FLAG_HOMING_ENABLE, int);
                if int == 0 {
                    self.set_flag(FLAG_SOFT_LIMIT_ENABLE, 0);
                }
            }
            23 => self.homing_dir_mask = int,
            24 => self.homing_feed_rate = value,
            25 => self.homing_seek_rate = value,
            26 => self.homing_debounce_delay = int,
            27 => self.homing_pulloff = value,
            30 => self.rpm_max = value,
            31 => self.rpm_min = value,
            32 => self.set_flag(FLAG_LASER_MODE, int),
            _ => return Err(GrblError::InvalidStatement),
        }
        Ok(())
    }

    fn flag(&self, flag: u8) -> u8 {
        u8::from(self.flags & flag != 0)
    }

    fn set_flag(&mut self, flag: u8, on: u8) {
        if on != 0 {
            self.flags |= flag;
        } else {
            self.flags &= !flag;
        }
    }
}

/// GRBL's `printFloat`: `decimals` places, rounded half up, computed in
/// single precision as the firmware computes it.
pub fn print_float(value: f32, decimals: u8) -> String {
    let (sign, mut n) = if value < 0.0 {
        ("-", -value)
    } else {
        ("", value)
    };
    let mut left = decimals;
    while left >= 2 {
        n *= 100.0;
        left -= 2;
    }
    if left > 0 {
        n *= 10.0;
    }
    // `n += 0.5` adds a double; `(long)n` truncates.
    let a = (f64::from(n) + 0.5) as f32 as u32;
    let places = usize::from(decimals);
    let digits = format!("{a:0width$}", width = places + 1);
    let (whole, fraction) = digits.split_at(digits.len() - places);
    if places == 0 {
        format!("{sign}{whole}")
    } else {
        format!("{sign}{whole}.{fraction}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `$$` of the firmware on a fresh EEPROM.
    const FIRMWARE_DEFAULTS: &str = "$0=10 $1=25 $2=0 $3=0 $4=0 $5=0 $6=0 $10=1 $11=0.010 \
        $12=0.002 $13=0 $20=0 $21=0 $22=0 $23=0 $24=25.000 $25=500.000 $26=250 $27=1.000 \
        $30=1000 $31=0 $32=0 $100=250.000 $101=250.000 $102=250.000 $110=500.000 \
        $111=500.000 $112=500.000 $120=10.000 $121=10.000 $122=10.000 $130=200.000 \
        $131=200.000 $132=200.000";

    #[test]
    fn defaults_are_the_firmware_s_with_the_rig_s_motion() {
        let settings = Settings::new(&RigConfig::default());
        let expected: String = FIRMWARE_DEFAULTS
            .split_whitespace()
            .map(|s| match s.split_once('=').unwrap().0 {
                "$110" | "$111" | "$112" => format!("{}=20000.000\r\n", &s[..4]),
                "$120" | "$121" | "$122" => format!("{}=2000.000\r\n", &s[..4]),
                "$131" | "$132" => format!("{}=1000.000\r\n", &s[..4]),
                _ => format!("{s}\r\n"),
            })
            .collect();
        assert_eq!(settings.report(), expected);
        assert!(!settings.soft_limits() && !settings.homing());
        assert_eq!(settings.travel_mm(), [200.0, 1000.0, 1000.0]);
        let machine = settings.machine();
        assert_eq!(machine.accel_mm_per_s2, [2000.0; 3]);
        assert_eq!(machine.steps_per_mm, [250.0; 3]);
    }

    #[test]
    fn writes_are_stored_as_grbl_stores_them() {
        let mut settings = Settings::new(&RigConfig::default());
        settings.set("120=500").unwrap();
        assert_eq!(settings.machine().accel_mm_per_s2, [500.0, 2000.0, 2000.0]);
        settings.set("1=300").unwrap();
        settings.set("10=1.9").unwrap();
        settings.set("1.5=3").unwrap();
        settings.set("4=5").unwrap();
        settings.set("110=0").unwrap();
        let report = settings.report();
        for line in ["$1=3\r\n", "$10=1\r\n", "$4=1\r\n", "$110=0.000\r\n"] {
            assert!(report.contains(line), "{line} in {report}");
        }
    }

    #[test]
    fn soft_limits_need_homing() {
        let mut settings = Settings::new(&RigConfig::default());
        assert_eq!(settings.set("20=1"), Err(GrblError::SoftLimitError));
        settings.set("22=1").unwrap();
        settings.set("20=1").unwrap();
        assert!(settings.soft_limits());
        assert!(!settings.exceeds_travel([-200.0, 0.0, -1000.0]));
        assert!(settings.exceeds_travel([0.001, 0.0, 0.0]));
        assert!(settings.exceeds_travel([-200.1, 0.0, 0.0]));
        // Homing off turns soft limits off.
        settings.set("22=0").unwrap();
        assert!(!settings.soft_limits());
    }

    /// The codes the firmware gave for these lines (see tests/differential.rs).
    #[test]
    fn bad_writes_get_the_firmware_codes() {
        let mut settings = Settings::new(&RigConfig::default());
        let cases = [
            ("999=1", GrblError::InvalidStatement),
            ("256=1", GrblError::InvalidStatement),
            ("33=1", GrblError::InvalidStatement),
            ("103=1", GrblError::InvalidStatement),
            ("110=1e3", GrblError::InvalidStatement),
            ("AB=1", GrblError::BadNumberFormat),
            ("=1", GrblError::BadNumberFormat),
            ("1=", GrblError::BadNumberFormat),
            ("110=fast", GrblError::BadNumberFormat),
            ("120=-5", GrblError::NegativeValue),
            ("0=2", GrblError::StepPulseMin),
        ];
        for (statement, error) in cases {
            assert_eq!(settings.set(statement), Err(error), "{statement}");
        }
    }

    #[test]
    fn floats_print_as_print_float() {
        assert_eq!(print_float(0.01, 3), "0.010");
        assert_eq!(print_float(20000.0, 3), "20000.000");
        assert_eq!(print_float(1000.0, 0), "1000");
        assert_eq!(print_float(0.0, 0), "0");
        assert_eq!(print_float(-1.25, 1), "-1.3");
        assert_eq!(print_float(0.4, 0), "0");
        assert_eq!(print_float(99.5, 0), "100");
    }
}
