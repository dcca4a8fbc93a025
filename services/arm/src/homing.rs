//! GRBL's homing and alarm lock as the bridge meets them when it connects,
//! without I/O: whether a board's homing settings and build give the
//! machine space detangle works in, where GRBL 1.1h puts the machine
//! after `$H`, how long the cycle may take, and what the bridge says when
//! it will not go on.
//!
//! GRBL 1.1h's `limits_go_home` (limits.c), per cycle of axes (by default
//! Z, then X and Y together): an approach at the seek rate `$25` towards
//! the switch, up to 1.5 × the largest `$13x` of the cycle; a pull-off of
//! `$27` at `$25`; a locate approach at the feed `$24`, up to 5 × `$27`;
//! a second pull-off; a debounce delay `$26` after each of the four. An
//! axis whose bit is set in `$23` approaches in the negative direction.
//! Then each homed axis is set to 0 when the firmware was built with
//! `HOMING_FORCE_SET_ORIGIN` (`$I` lists `Z` among its options), otherwise
//! to `-$27` (homed towards +) or `-$13x + $27` (towards −): stock GRBL puts
//! the whole machine space below zero. detangle jogs to positive machine
//! coordinates, from X = 0 clear of the hair, so it can home only a
//! firmware built with `HOMING_FORCE_SET_ORIGIN` and `$23=7`: every axis
//! homes towards its low end, which becomes machine 0, and the travel
//! `[0, $13x]` is positive.

use detangle_shared::grbl::{alarm_meaning, error_meaning};

use crate::board::Board;

/// The line that runs GRBL's homing cycle.
pub const HOME: &str = "$H";
/// The line that asks GRBL for its version and build options.
pub const BUILD_INFO: &str = "$I";
/// GRBL's `HOMING_AXIS_SEARCH_SCALAR`: the approach seeks up to this many times the travel.
const SEARCH_SCALAR: f64 = 1.5;
/// GRBL's `HOMING_AXIS_LOCATE_SCALAR`: the locate approach seeks up to this many pull-offs.
const LOCATE_SCALAR: f64 = 5.0;
/// GRBL 1.1h's default homing cycles (`HOMING_CYCLE_0`, `HOMING_CYCLE_1` in config.h), as axis indices.
const CYCLES: [&[usize]; 2] = [&[2], &[0, 1]];
/// How far the reported home may lie from the expected one: a report's
/// three decimals and a step's rounding, millimetres.
pub const HOME_TOLERANCE_MM: f64 = 0.01;
/// The derived wait for `$H` is this many times the longest cycle the settings allow.
const TIMEOUT_MARGIN: f64 = 2.0;
/// The derived wait is never shorter than this, seconds.
const SHORTEST_TIMEOUT_S: f64 = 10.0;

/// What the bridge says of a board in Alarm when it does not home it.
pub const ALARM_AT_CONNECT: &str = "GRBL is in Alarm, locked: a board with homing enabled ($22=1) powers up so, and an alarm leaves it so. With arm.home = false detangle does not home it and never unlocks a board: with the brush clear of the hair, home it ($H) or unlock it ($X) by hand, or set $22=0 (no homing), or set arm.home = true";

/// `$22`–`$27` and `$130`–`$132` of a board's `$$`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomingSettings {
    /// `$22`: homing is enabled (and the board powers up in Alarm).
    pub enabled: bool,
    /// `$23`: the axes (bit 0 X, 1 Y, 2 Z) that approach their switch in the negative direction.
    pub direction_invert: u8,
    /// `$24`: the locate feed, mm/min.
    pub feed_mm_per_min: f64,
    /// `$25`: the seek rate, mm/min.
    pub seek_mm_per_min: f64,
    /// `$26`: the debounce delay after each move, milliseconds.
    pub debounce_ms: f64,
    /// `$27`: the pull-off from the switch, millimetres.
    pub pulloff_mm: f64,
    /// `$130`–`$132`: each axis's travel, millimetres.
    pub travel_mm: [f64; 3],
}

impl HomingSettings {
    /// Reads the homing settings from `$$`; the error names a setting it lacks.
    pub fn read(board: &Board) -> Result<HomingSettings, String> {
        let get = |number: u16| {
            board
                .setting(number)
                .ok_or_else(|| format!("GRBL's $$ did not report ${number}, which homing needs"))
        };
        Ok(HomingSettings {
            enabled: get(22)? != 0.0,
            direction_invert: get(23)? as u8,
            feed_mm_per_min: get(24)?,
            seek_mm_per_min: get(25)?,
            debounce_ms: get(26)?,
            pulloff_mm: get(27)?,
            travel_mm: [get(130)?, get(131)?, get(132)?],
        })
    }

    /// Where GRBL 1.1h sets the machine position after `$H` (the end of
    /// `limits_go_home`), for a build with `HOMING_FORCE_SET_ORIGIN` or without.
    pub fn home_position(&self, force_origin: bool) -> [f64; 3] {
        std::array::from_fn(|axis| {
            if force_origin {
                0.0
            } else if self.direction_invert & (1 << axis) != 0 {
                -self.travel_mm[axis] + self.pulloff_mm
            } else {
                -self.pulloff_mm
            }
        })
    }

    /// The longest GRBL's homing cycles can run with these settings before
    /// they fail, seconds: each cycle's approach over 1.5 × its largest
    /// travel at `$25`, two pull-offs at `$25`, the locate over 5 × `$27`
    /// at `$24`, and four debounce delays (every axis of a cycle moves at
    /// the rate given, GRBL scaling the path's feed by √n).
    pub fn longest_cycle_s(&self) -> f64 {
        let minutes = |mm: f64, feed: f64| if feed > 0.0 { mm / feed } else { 0.0 };
        CYCLES
            .iter()
            .map(|axes| {
                let travel = axes.iter().map(|&a| self.travel_mm[a]).fold(0.0, f64::max);
                let moves = minutes(SEARCH_SCALAR * travel, self.seek_mm_per_min)
                    + 2.0 * minutes(self.pulloff_mm, self.seek_mm_per_min)
                    + minutes(LOCATE_SCALAR * self.pulloff_mm, self.feed_mm_per_min);
                moves * 60.0 + 4.0 * self.debounce_ms / 1000.0
            })
            .sum()
    }

    /// How long to wait for `$H`'s answer: `configured_s`, or with 0
    /// twice the longest cycle (at least 10 s), seconds.
    pub fn timeout_s(&self, configured_s: f64) -> f64 {
        if configured_s > 0.0 {
            configured_s
        } else {
            (TIMEOUT_MARGIN * self.longest_cycle_s()).max(SHORTEST_TIMEOUT_S)
        }
    }

    /// Checks, before `$H`, that homing is on and leaves the machine where
    /// detangle works: machine 0 at the low end of every axis. Returns the
    /// home position to expect; the error names the setting or build option
    /// to change.
    pub fn check(&self, force_origin: bool) -> Result<[f64; 3], String> {
        if !self.enabled {
            return Err(format!(
                "arm.home = true, but $22=0: GRBL's homing is off ($H would answer error:5, {}): set $22=1, or arm.home = false",
                error_meaning(5)
            ));
        }
        let home = self.home_position(force_origin);
        let at = format!("X={:.3} Y={:.3} Z={:.3}", home[0], home[1], home[2]);
        if !force_origin {
            return Err(format!(
                "arm.home = true, but this GRBL build lacks HOMING_FORCE_SET_ORIGIN ($I lists no Z among its options): after $H it would stand at {at}, with the whole machine space below zero, and detangle jogs to positive machine coordinates from X = 0 clear of the hair: build GRBL with HOMING_FORCE_SET_ORIGIN (config.h) and $23=7, or set arm.home = false"
            ));
        }
        if self.direction_invert & 0b111 != 0b111 {
            return Err(format!(
                "arm.home = true, but $23={}: an axis without its bit set homes towards its high end, which HOMING_FORCE_SET_ORIGIN makes machine 0, leaving its travel below zero; detangle needs machine 0 at the low end of every axis (X = 0 clear of the hair): set $23=7, with $3 such that +X moves the brush into the hair",
                self.direction_invert
            ));
        }
        Ok(home)
    }
}

/// True when a `[OPT:…]` message of `$I` lists `HOMING_FORCE_SET_ORIGIN`
/// (the letter `Z` before the first comma); `None` for any other message.
pub fn forces_origin(message: &str) -> Option<bool> {
    let options = message.strip_prefix("OPT:")?;
    let letters = options.split(',').next().unwrap_or_default();
    Some(letters.contains('Z'))
}

/// Why the bridge stops after `$H` failed with `ALARM:code`.
pub fn homing_alarm(code: u16) -> String {
    format!(
        "$H failed with ALARM:{code} ({}): the board stays in Alarm; check the switches and $23-$27, then home it by hand or restart the bridge",
        alarm_meaning(code)
    )
}

/// Why the bridge stops after `line` was refused with `error:code` at connect.
pub fn refused(line: &str, code: u16) -> String {
    format!(
        "GRBL refused {line} with error:{code} ({})",
        error_meaning(code)
    )
}

/// Checks the position GRBL reports after `$H` against `expected`.
pub fn check_home(reported: [f64; 3], expected: [f64; 3]) -> Result<(), String> {
    let off = reported
        .iter()
        .zip(expected)
        .any(|(r, e)| (r - e).abs() > HOME_TOLERANCE_MM);
    if off {
        return Err(format!(
            "after $H GRBL reports MPos {:.3},{:.3},{:.3}, not the home {:.3},{:.3},{:.3} its settings and build give: check $23, $27 and the build's HOMING_FORCE_SET_ORIGIN",
            reported[0], reported[1], reported[2], expected[0], expected[1], expected[2]
        ));
    }
    Ok(())
}

/// Where the bridge stands in bringing a board into service with `arm.home = true`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stage {
    /// Nothing asked yet: the settings are being read.
    Settings,
    /// `$I` was sent; the build's options are awaited.
    Build {
        /// What `[OPT:…]` said, once it came.
        force_origin: Option<bool>,
    },
    /// Ready to home, once GRBL is at rest and the watchdog is heard with
    /// no STOP but its startup latch: homing moves the arm.
    Ready {
        /// The home position to expect.
        expected: [f64; 3],
        /// How long `$H` may take, nanoseconds.
        timeout_ns: u64,
    },
    /// `$H` was written at `since_ns`; GRBL answers nothing, not even `?`,
    /// until the cycle ends.
    Cycle {
        /// The home position to expect.
        expected: [f64; 3],
        /// How long `$H` may take, nanoseconds.
        timeout_ns: u64,
        /// When `$H` was written.
        since_ns: u64,
    },
    /// `$H` was answered `ok`: the next idle report must show `expected`.
    Check {
        /// The home position to expect.
        expected: [f64; 3],
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    /// GRBL 1.1h's default homing settings, with the rig's travel.
    fn defaults() -> HomingSettings {
        HomingSettings {
            enabled: true,
            direction_invert: 0,
            feed_mm_per_min: 25.0,
            seek_mm_per_min: 500.0,
            debounce_ms: 250.0,
            pulloff_mm: 1.0,
            travel_mm: [200.0, 1000.0, 1000.0],
        }
    }

    #[test]
    fn the_home_position_follows_limits_c() {
        let mut s = defaults();
        assert_eq!(s.home_position(false), [-1.0, -1.0, -1.0]);
        s.direction_invert = 0b101;
        assert_eq!(s.home_position(false), [-199.0, -1.0, -999.0]);
        assert_eq!(s.home_position(true), [0.0; 3]);
    }

    #[test]
    fn only_a_forced_origin_at_the_low_end_is_accepted() {
        let mut s = defaults();
        let stock = s.check(false).unwrap_err();
        assert!(stock.contains("HOMING_FORCE_SET_ORIGIN"), "{stock}");
        assert!(stock.contains("X=-1.000 Y=-1.000 Z=-1.000"), "{stock}");
        let high = s.check(true).unwrap_err();
        assert!(high.starts_with("arm.home = true, but $23=0:"), "{high}");
        s.direction_invert = 7;
        assert_eq!(s.check(true), Ok([0.0; 3]));
        s.enabled = false;
        assert!(s.check(true).unwrap_err().contains("$22=0"));
    }

    #[test]
    fn the_wait_for_homing_is_derived_from_the_settings() {
        let s = defaults();
        // Z: 1500 mm at 500 mm/min, 2 mm at 500, 5 mm at 25, and 1 s of debounce;
        // X and Y: the same over Y's 1000 mm.
        let cycle = 180.0 + 0.24 + 12.0 + 1.0;
        assert!((s.longest_cycle_s() - 2.0 * cycle).abs() < 1e-9);
        assert!((s.timeout_s(0.0) - 4.0 * cycle).abs() < 1e-9);
        assert_eq!(s.timeout_s(90.0), 90.0);
    }

    #[test]
    fn build_options_say_whether_the_origin_is_forced() {
        assert_eq!(forces_origin("OPT:VZ,15,128"), Some(true));
        assert_eq!(forces_origin("OPT:V,15,128"), Some(false));
        assert_eq!(forces_origin("OPT:,15,128"), Some(false));
        assert_eq!(forces_origin("VER:1.1h.20190830:"), None);
    }

    #[test]
    fn the_reported_home_is_checked_to_a_hundredth() {
        assert!(check_home([0.004, 0.0, -0.004], [0.0; 3]).is_ok());
        let off = check_home([-1.0, 0.0, 0.0], [0.0; 3]).unwrap_err();
        assert!(off.contains("MPos -1.000,0.000,0.000"), "{off}");
    }

    #[test]
    fn refusals_name_the_settings_and_the_meaning() {
        for needed in ["$22", "$H", "$X", "arm.home"] {
            assert!(ALARM_AT_CONNECT.contains(needed), "{needed}");
        }
        assert!(homing_alarm(8).contains("ALARM:8 (homing fail: the pull-off"));
        assert!(refused(HOME, 5).contains("error:5 (setting disabled"));
    }
}
