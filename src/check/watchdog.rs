//! The watchdog's items: its staleness bound and its stuck window against
//! the load cell as measured, not as configured. An HX711 board at 10 Hz
//! under the default `sensor.rate_hz = 1000` gets a 20 ms staleness bound
//! (`Config::stale_after_ns`) and a STOP between every two readings.

use detangle_shared::Config;
use detangle_shared::config::MIN_AUTO_STALE_MS;

use super::loadcell::{
    Capture, RATE_TOLERANCE, has_counter, longest_run, max_gap_ms, measured_rate,
    outlasts_stuck_window,
};
use super::{Device, Item, significant};

/// The staleness bound must cover this many of the board's periods, as
/// the automatic bound does. The longest gap seen is shown, not judged: it
/// is as much this process's scheduling (no real-time priority) as the
/// board's.
pub const STALE_PERIODS: f64 = 3.0;

/// The watchdog's items: staleness and stuck.
pub fn items(capture: &Capture, config: &Config) -> Vec<Item> {
    vec![staleness(capture, config), stuck(capture, config)]
}

/// The staleness bound a line of `rate_hz` needs, milliseconds.
pub fn stale_needed_ms(rate_hz: f64) -> f64 {
    STALE_PERIODS * 1000.0 / rate_hz
}

/// The automatic bound (`watchdog.stale_after_ms = 0`) at `rate_hz`, milliseconds.
pub fn auto_stale_ms(rate_hz: f64) -> f64 {
    (3000.0 / rate_hz).max(MIN_AUTO_STALE_MS)
}

fn staleness(capture: &Capture, config: &Config) -> Item {
    let bound_ms = config.stale_after_ns() as f64 / 1e6;
    let rate = measured_rate(capture, config);
    let gap = max_gap_ms(&capture.samples.iter().map(|s| s.at_ns).collect::<Vec<_>>());
    let needed = stale_needed_ms(rate);
    let how = if config.watchdog.stale_after_ms > 0.0 {
        "watchdog.stale_after_ms".to_string()
    } else {
        format!("automatic from sensor.rate_hz = {}", config.sensor.rate_hz)
    };
    let text = format!(
        "bound {bound_ms:.0} ms ({how}); the line at {rate:.1} Hz needs {needed:.0} ms (longest gap seen {gap:.1} ms)"
    );
    // Within the rate's tolerance: a board measured 1 % slower than
    // `sensor.rate_hz` under the automatic bound is fine.
    let covers = |bound_ms: f64| bound_ms >= needed * (1.0 - RATE_TOLERANCE);
    if covers(bound_ms) {
        return Item::pass(Device::Watchdog, "staleness", text);
    }
    let suggested_rate = significant(rate.clamp(10.0, 2000.0), 2);
    if config.watchdog.stale_after_ms == 0.0 && covers(auto_stale_ms(suggested_rate)) {
        return Item::fail(
            Device::Watchdog,
            "staleness",
            format!("{text}: false STOPs between readings"),
            "sensor.rate_hz",
            suggested_rate.to_string(),
            format!(
                "the automatic bound is then {:.0} ms",
                auto_stale_ms(suggested_rate)
            ),
        );
    }
    Item::fail(
        Device::Watchdog,
        "staleness",
        format!("{text}: false STOPs between readings"),
        "watchdog.stale_after_ms",
        (needed.ceil().clamp(2.0, 1000.0)).to_string(),
        "the longest wait for a reading that is not yet a dead line",
    )
}

fn stuck(capture: &Capture, config: &Config) -> Item {
    let watchdog = &config.watchdog;
    let window = format!(
        "window {} ms and {} readings",
        watchdog.stuck_after_ms, watchdog.stuck_after_samples
    );
    if has_counter(capture) {
        return Item::pass(
            Device::Watchdog,
            "stuck",
            format!("by the board's counter, at once ({window} unused)"),
        );
    }
    let run = longest_run(&capture.samples);
    if outlasts_stuck_window(run, config) {
        return Item::pass(
            Device::Watchdog,
            "stuck",
            format!("not judged by value: the line is quiet (see load cell repeats); {window}"),
        );
    }
    let text = format!(
        "{window}; the longest run of equal readings at rest {} ({:.0} ms)",
        run.0, run.1
    );
    // A natural run half the window long leaves no margin: a slower
    // moment of the line would be called a frozen board.
    let half = (run.0 * 2, run.1 * 2.0);
    if !outlasts_stuck_window(half, config) {
        return Item::pass(Device::Watchdog, "stuck", text);
    }
    let ms = ((run.1 * 4.0 / 10.0).ceil() * 10.0).clamp(10.0, 10_000.0);
    Item::fail(
        Device::Watchdog,
        "stuck",
        format!("{text}: too near the window, a false STOP"),
        "watchdog.stuck_after_ms",
        ms.to_string(),
        "four times the longest run the live line shows",
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_slow_board_needs_three_of_its_periods() {
        // HX711 at 10 Hz: 300 ms; at 80 Hz: 37.5 ms.
        assert_eq!(stale_needed_ms(10.0), 300.0);
        assert_eq!(stale_needed_ms(80.0), 37.5);
        assert_eq!(auto_stale_ms(10.0), 300.0);
        assert_eq!(auto_stale_ms(1000.0), MIN_AUTO_STALE_MS);
    }

    #[test]
    fn an_hx711_at_10_hz_under_the_default_rate_is_told_its_rate() {
        use super::super::loadcell::Sample;
        let capture = Capture {
            samples: (0..20)
                .map(|i| Sample {
                    at_ns: i * 100_000_000,
                    force_n: 0.01 * (i % 3) as f64,
                    counter: None,
                })
                .collect(),
            rejected: Default::default(),
            lost: 0,
            bytes: vec![],
            link: None,
            published: None,
        };
        let item = staleness(&capture, &Config::default());
        assert!(!item.pass);
        let fix = item.fix.unwrap();
        assert_eq!(
            (fix.setting.as_str(), fix.value.as_str()),
            ("sensor.rate_hz", "10")
        );
        let mut explicit = Config::default();
        explicit.watchdog.stale_after_ms = 50.0;
        let fix = staleness(&capture, &explicit).fix.unwrap();
        assert_eq!(
            (fix.setting.as_str(), fix.value.as_str()),
            ("watchdog.stale_after_ms", "300")
        );
    }
}
