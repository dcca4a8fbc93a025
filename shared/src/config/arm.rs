//! `[arm]`: how the arm bridge drives a GRBL controller and stops it.

use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::{check_baud, check_path, range};

/// How the arm bridge drives a GRBL controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmConfig {
    /// Which arm the bridge drives: a GRBL board on `arm.port`, or a
    /// Franka FR3 at `franka.hostname`.
    pub family: ArmFamily,
    /// Serial device of the GRBL board.
    pub port: String,
    /// Baud rate of that line.
    pub baud: u32,
    /// The realtime byte sent on STOP.
    pub stop_action: StopAction,
    /// Feed rate for moves clear of the hair, millimetres per minute.
    pub travel_feed_mm_per_min: f64,
    /// Machine X at which the brush is in the hair (X = 0 is clear of it), millimetres.
    pub engage_x_mm: f64,
    /// Longest single jog of a stroke, millimetres.
    pub segment_mm: f64,
    /// A snagged brush, withdrawn while a STOP is latched, first backs up
    /// this far along the stroke (the way that slackens the hair),
    /// millimetres…
    pub withdraw_back_mm: f64,
    /// …then leaves the hair, both at this slow feed, millimetres per minute.
    pub withdraw_feed_mm_per_min: f64,
    /// How often the arm's status is polled, hertz.
    pub status_hz: f64,
    /// How long the watchdog's safety state may be missing before the arm
    /// bridge treats the watchdog as dead and stops, milliseconds.
    pub watchdog_timeout_ms: f64,
    /// The bridge homes the board (`$H`) when it connects: the arm moves
    /// at the bridge's start, with no session asked for. Off, a board in
    /// Alarm (as one with homing enabled, `$22=1`, powers up) is refused,
    /// and the bridge jogs from wherever the arm powered up.
    pub home: bool,
    /// Longest wait for `$H` to be answered, seconds; 0 derives it from
    /// the board's homing settings (`$24`–`$27`, `$13x`): twice the
    /// firmware's longest cycle.
    pub home_timeout_s: f64,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            family: ArmFamily::Grbl,
            port: "/tmp/detangle/arm".into(),
            baud: 115_200,
            stop_action: StopAction::FeedHold,
            travel_feed_mm_per_min: 15_000.0,
            engage_x_mm: 30.0,
            segment_mm: 5.0,
            withdraw_back_mm: 10.0,
            withdraw_feed_mm_per_min: 300.0,
            status_hz: 50.0,
            watchdog_timeout_ms: 50.0,
            home: false,
            home_timeout_s: 0.0,
        }
    }
}

/// The arm families the bridge drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ArmFamily {
    /// A gantry on a GRBL 1.1 board (docs/firmware.md).
    Grbl,
    /// A Franka FR3 through libfranka's network protocol (docs/franka.md).
    Franka,
}

/// How GRBL is told to stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StopAction {
    /// `0x85`: cancels a running jog (decelerate, flush the planner); GRBL
    /// ignores it in any other state.
    JogCancel,
    /// `!`: cancels a running jog as `0x85` does; at rest GRBL holds, and a
    /// jog line that reaches it then waits instead of starting.
    FeedHold,
}

impl ArmConfig {
    /// Checks the section's keys against their ranges (the watchdog timeout
    /// against the watchdog's heartbeat, and the travel feed against the
    /// rig's, are checked with those sections, in `Config::validate`).
    pub(super) fn check(&self) -> Result<(), ConfigError> {
        check_path("arm.port", &self.port)?;
        check_baud("arm.baud", self.baud)?;
        range(
            "arm.travel_feed_mm_per_min",
            self.travel_feed_mm_per_min,
            60.0,
            30_000.0,
        )?;
        range("arm.engage_x_mm", self.engage_x_mm, 1.0, 200.0)?;
        range("arm.segment_mm", self.segment_mm, 0.5, 50.0)?;
        range("arm.withdraw_back_mm", self.withdraw_back_mm, 0.0, 100.0)?;
        range(
            "arm.withdraw_feed_mm_per_min",
            self.withdraw_feed_mm_per_min,
            10.0,
            3000.0,
        )?;
        range("arm.status_hz", self.status_hz, 5.0, 200.0)?;
        range(
            "arm.watchdog_timeout_ms",
            self.watchdog_timeout_ms,
            5.0,
            5000.0,
        )?;
        if self.home_timeout_s != 0.0 {
            range("arm.home_timeout_s", self.home_timeout_s, 1.0, 3600.0)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Config, refused};

    #[test]
    fn out_of_range_value_names_key_and_range() {
        assert_eq!(
            refused("[arm]\nsegment_mm = 0\n"),
            "arm.segment_mm = 0: must be between 0.5 and 50"
        );
    }

    #[test]
    fn a_homing_timeout_is_derived_or_within_an_hour() {
        assert!(Config::parse("[arm]\nhome = true\nhome_timeout_s = 90\n", "test").is_ok());
        assert_eq!(
            refused("[arm]\nhome_timeout_s = 0.5\n"),
            "arm.home_timeout_s = 0.5: must be between 1 and 3600"
        );
    }

    #[test]
    fn wrong_enum_value_lists_what_is_allowed() {
        let err = Config::parse("[arm]\nstop_action = \"brake\"\n", "test").unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("jog-cancel") && text.contains("feed-hold"),
            "{text}"
        );
    }

    #[test]
    fn the_watchdog_timeout_must_span_two_safety_periods() {
        assert_eq!(
            refused("[arm]\nwatchdog_timeout_ms = 15\n"),
            "arm.watchdog_timeout_ms = 15: must be at least two periods of watchdog.publish_hz (20 ms), or a live watchdog would look dead"
        );
    }

    #[test]
    fn a_travel_feed_beyond_the_rig_is_refused() {
        assert_eq!(
            super::super::rig_refused("[rig]\nmax_feed_mm_per_min = 10000\n"),
            "arm.travel_feed_mm_per_min = 15000: must not exceed rig.max_feed_mm_per_min (10000)"
        );
    }
}
