//! The load-cell amplifier's firmware: one ASCII line per sample, at a fixed
//! rate, in the configured unit.

use detangle_shared::config::SensorConfig;

/// When samples are due and how each is printed.
#[derive(Debug, Clone)]
pub struct LoadCell {
    start_ns: u64,
    period_ns: f64,
    sent: u64,
    newtons_per_unit: f64,
}

impl LoadCell {
    /// Firmware for `config` whose first sample is due at `start_ns`.
    pub fn new(config: &SensorConfig, start_ns: u64) -> LoadCell {
        LoadCell {
            start_ns,
            period_ns: 1e9 / config.rate_hz,
            sent: 0,
            newtons_per_unit: config.unit.newtons_per_unit(),
        }
    }

    /// When the next sample is due. Deadlines are counted from the start,
    /// so the number of samples over any span is exact and never drifts.
    pub fn next_due_ns(&self) -> u64 {
        self.start_ns + (self.sent as f64 * self.period_ns).round() as u64
    }

    /// True, and the sample counted as taken, if one is due at `now_ns`.
    /// Call until false: samples missed while the rig was behind are all due.
    pub fn take_due(&mut self, now_ns: u64) -> bool {
        let due = self.next_due_ns() <= now_ns;
        if due {
            self.sent += 1;
        }
        due
    }

    /// The line the board prints for `force_n` newtons, such as `3.1416\n`.
    pub fn line(&self, force_n: f64) -> String {
        format!("{:.4}\n", force_n / self.newtons_per_unit)
    }

    /// Bytes of unread lines beyond which a client counts as gone: about a
    /// quarter of a second of samples, within the terminal's 4 KiB queue.
    pub fn backlog_limit_bytes(&self) -> usize {
        let bytes_per_second = 10.0 * 1e9 / self.period_ns;
        ((bytes_per_second / 4.0) as usize).clamp(64, 2048)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::config::ForceUnit;

    #[test]
    fn the_count_over_time_is_exact() {
        let mut config = SensorConfig::default();
        for rate in [1000.0, 300.0, 10.0] {
            config.rate_hz = rate;
            let mut cell = LoadCell::new(&config, 5);
            let mut count = 0;
            // Polled at irregular moments over exactly one second.
            let mut now = 5;
            while now < 5 + 1_000_000_000 {
                while cell.take_due(now) {
                    count += 1;
                }
                now += 777_777;
            }
            while cell.take_due(5 + 999_999_999) {
                count += 1;
            }
            assert_eq!(count, rate as u64, "{rate} Hz");
        }
    }

    #[test]
    fn lines_are_printed_in_the_configured_unit() {
        let mut config = SensorConfig::default();
        assert_eq!(
            LoadCell::new(&config, 0).line(std::f64::consts::PI),
            "3.1416\n"
        );
        assert_eq!(LoadCell::new(&config, 0).line(-0.02), "-0.0200\n");
        config.unit = ForceUnit::Grams;
        assert_eq!(LoadCell::new(&config, 0).line(1.0), "101.9716\n");
        config.unit = ForceUnit::Kilograms;
        assert_eq!(LoadCell::new(&config, 0).line(9.80665), "1.0000\n");
    }

    #[test]
    fn the_backlog_limit_is_a_quarter_second_within_the_queue() {
        let mut config = SensorConfig::default();
        assert_eq!(LoadCell::new(&config, 0).backlog_limit_bytes(), 2048);
        config.rate_hz = 100.0;
        assert_eq!(LoadCell::new(&config, 0).backlog_limit_bytes(), 250);
        config.rate_hz = 10.0;
        assert_eq!(LoadCell::new(&config, 0).backlog_limit_bytes(), 64);
    }
}
