//! `[watchdog]`: the independent stop, what it judges a sample by and when
//! a STOP clears.

use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::range;

/// The floor of the automatic staleness bound, milliseconds.
///
/// Serial data reaches a process without real-time scheduling in bursts: on
/// a pseudo-terminal the kernel hands bytes over from a worker thread, and a
/// USB serial adapter delivers whole frames. Gaps of 4–6 ms were measured at
/// 1 kHz on an idle two-core machine, so a 3 ms bound would STOP sessions
/// for nothing. 20 ms is 2 mm of travel at the default brushing speed; a
/// robot PC with a reserved core can set `watchdog.stale_after_ms` lower.
pub const MIN_AUTO_STALE_MS: f64 = 20.0;

/// The independent stop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WatchdogConfig {
    /// Longest gap between valid samples before a STOP, milliseconds.
    /// 0: three sample periods of `sensor.rate_hz`, never less than
    /// [`MIN_AUTO_STALE_MS`].
    pub stale_after_ms: f64,
    /// How often the safety state is published even when nothing changes,
    /// hertz: it is the watchdog's heartbeat, which the arm bridge watches.
    pub publish_hz: f64,
    /// Largest allowed jump in the sensor's sequence numbers (1 = no sample
    /// may be lost); a larger one is an invalid sample.
    pub max_sequence_gap: u64,
    /// How often the watchdog checks that the sensor process is alive, milliseconds.
    pub sensor_check_ms: f64,
    /// A board whose counter stops advancing is frozen at once. Without a
    /// counter, readings that stay exactly the same this long, on a line
    /// noisy at its last printed digit, mean a stuck sensor, milliseconds…
    /// (On a quiet line, one that repeats its readings, equal readings
    /// prove nothing and are not judged: see the README's safety contract.)
    pub stuck_after_ms: f64,
    /// …and over at least this many samples, so that a slow line (10 Hz)
    /// is not called stuck for two equal readings.
    pub stuck_after_samples: u64,
    /// A STOP clears only once the force stayed below this share of F_T…
    pub release_fraction: f64,
    /// …for this long, milliseconds (at least [`MIN_RELEASE_DWELL_MS`]).
    pub release_dwell_ms: f64,
    /// During a withdrawal of a snagged brush, how far the pull may rise
    /// above the lowest seen since before the withdrawal is stopped, newtons:
    /// the load cell's noise and the friction of a brush that starts to
    /// move (0.3 N in the rig's hair, for a twitch of a few micrometres),
    /// not a pull.
    pub withdraw_rise_n: f64,
}

/// The shortest release dwell: a clear must rest on more than one calm
/// sample, and 50 ms is five samples at the paper's 100 Hz.
pub const MIN_RELEASE_DWELL_MS: f64 = 50.0;

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            stale_after_ms: 0.0,
            publish_hz: 100.0,
            max_sequence_gap: 16,
            sensor_check_ms: 10.0,
            stuck_after_ms: 100.0,
            stuck_after_samples: 5,
            release_fraction: 0.5,
            release_dwell_ms: 200.0,
            withdraw_rise_n: 0.5,
        }
    }
}

impl WatchdogConfig {
    /// Checks the section's keys against their ranges; `stale_after_ms` is
    /// 0 (automatic) or a bound of its own.
    pub(super) fn check(&self) -> Result<(), ConfigError> {
        if self.stale_after_ms != 0.0 {
            range("watchdog.stale_after_ms", self.stale_after_ms, 2.0, 1000.0)?;
        }
        range("watchdog.publish_hz", self.publish_hz, 10.0, 1000.0)?;
        range(
            "watchdog.max_sequence_gap",
            self.max_sequence_gap as f64,
            1.0,
            1e6,
        )?;
        range(
            "watchdog.sensor_check_ms",
            self.sensor_check_ms,
            1.0,
            1000.0,
        )?;
        range(
            "watchdog.stuck_after_ms",
            self.stuck_after_ms,
            10.0,
            10_000.0,
        )?;
        range(
            "watchdog.stuck_after_samples",
            self.stuck_after_samples as f64,
            2.0,
            10_000.0,
        )?;
        range(
            "watchdog.release_fraction",
            self.release_fraction,
            0.05,
            0.95,
        )?;
        range(
            "watchdog.release_dwell_ms",
            self.release_dwell_ms,
            MIN_RELEASE_DWELL_MS,
            10_000.0,
        )?;
        range("watchdog.withdraw_rise_n", self.withdraw_rise_n, 0.01, 2.0)
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Config, refused};
    use super::*;

    #[test]
    fn a_release_dwell_below_its_floor_is_refused() {
        assert_eq!(
            refused("[watchdog]\nrelease_dwell_ms = 0\n"),
            "watchdog.release_dwell_ms = 0: must be between 50 and 10000"
        );
        let config = Config::parse("[watchdog]\nrelease_dwell_ms = 50\n", "test").unwrap();
        assert_eq!(config.watchdog.release_dwell_ms, MIN_RELEASE_DWELL_MS);
    }
}
