//! From readings to newtons: the configured scale, a zero that a tare may
//! move, and the device counter's gaps.

use detangle_shared::config::SensorConfig;
use detangle_shared::messages::TareOutcome;

/// The calibration in use, with a tare in progress if one was asked for.
#[derive(Debug, Clone)]
pub struct Calibration {
    scale: f64,
    /// The zero from the configuration, which a tare may not stray far from.
    calibrated_zero: f64,
    zero: f64,
    samples_needed: u32,
    limit_n: f64,
    tare: Option<TareRun>,
}

#[derive(Debug, Clone)]
struct TareRun {
    sum: f64,
    min: f64,
    max: f64,
    taken: u32,
}

impl Calibration {
    /// The calibration `config` gives, untared.
    pub fn new(config: &SensorConfig) -> Calibration {
        Calibration {
            scale: config.scale,
            calibrated_zero: config.zero,
            zero: config.zero,
            samples_needed: config.tare_samples,
            limit_n: config.tare_limit_n,
            tare: None,
        }
    }

    /// Newtons for one reading.
    pub fn newtons(&self, reading: f64) -> f64 {
        self.scale * (reading - self.zero)
    }

    /// The zero in use, in the reading's unit.
    pub fn zero(&self) -> f64 {
        self.zero
    }

    /// Starts a tare over the next readings (a tare in progress starts over).
    pub fn start_tare(&mut self) {
        self.tare = Some(TareRun {
            sum: 0.0,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            taken: 0,
        });
    }

    /// True while a tare collects readings.
    pub fn taring(&self) -> bool {
        self.tare.is_some()
    }

    /// Feeds one reading to the tare in progress; its outcome once it has
    /// all its readings.
    pub fn observe(&mut self, reading: f64) -> Option<TareOutcome> {
        let run = self.tare.as_mut()?;
        run.sum += reading;
        run.min = run.min.min(reading);
        run.max = run.max.max(reading);
        run.taken += 1;
        if run.taken < self.samples_needed {
            return None;
        }
        let mean = run.sum / f64::from(run.taken);
        let spread_n = (self.scale * (run.max - run.min)).abs();
        let offset_n = (self.scale * (mean - self.calibrated_zero)).abs();
        self.tare = None;
        Some(if offset_n > self.limit_n {
            TareOutcome::TooFar
        } else if spread_n > self.limit_n {
            TareOutcome::Unsteady
        } else {
            self.zero = mean;
            TareOutcome::Done
        })
    }

    /// Gives up a tare in progress, as when the device vanishes.
    pub fn abandon_tare(&mut self) -> Option<TareOutcome> {
        self.tare.take().map(|_| TareOutcome::NoSamples)
    }
}

/// Counts samples the board numbered but the host never saw.
#[derive(Debug, Clone, Default)]
pub struct CounterGaps {
    last: Option<u64>,
    lost: u64,
}

impl CounterGaps {
    /// Notes `counter`; `modulus` is where the format's counter wraps
    /// (`None`: it never does). A counter that goes back is a board that
    /// restarted, not a loss.
    pub fn observe(&mut self, counter: u64, modulus: Option<u64>) {
        if let Some(last) = self.last.replace(counter) {
            let step = match modulus {
                Some(m) => Some((counter + m - last % m) % m).filter(|&d| d < m / 2),
                None => counter.checked_sub(last),
            };
            if let Some(step) = step {
                self.lost += step.saturating_sub(1);
            }
        }
    }

    /// Forgets the last counter, as after a reopen (the board may have restarted).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// Samples lost so far.
    pub fn lost(&self) -> u64 {
        self.lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> SensorConfig {
        SensorConfig {
            zero: 1000.0,
            scale: 0.01,
            tare_samples: 4,
            tare_limit_n: 0.5,
            ..SensorConfig::default()
        }
    }

    #[test]
    fn force_is_scale_times_reading_less_zero() {
        let calibration = Calibration::new(&config());
        assert_eq!(calibration.newtons(1250.0), 2.5);
        assert_eq!(calibration.newtons(1000.0), 0.0);
    }

    #[test]
    fn a_steady_tare_near_zero_moves_the_zero() {
        let mut calibration = Calibration::new(&config());
        calibration.start_tare();
        let outcomes: Vec<_> = [1010.0, 1020.0, 1030.0, 1020.0]
            .into_iter()
            .map(|r| calibration.observe(r))
            .collect();
        assert_eq!(outcomes, [None, None, None, Some(TareOutcome::Done)]);
        assert_eq!(calibration.zero(), 1020.0);
        assert_eq!(calibration.newtons(1020.0), 0.0);
        assert!(!calibration.taring());
    }

    #[test]
    fn a_tare_under_load_or_unsteady_is_refused_and_the_zero_stays() {
        let mut calibration = Calibration::new(&config());
        calibration.start_tare();
        let far = [1100.0; 4].map(|r| calibration.observe(r));
        assert_eq!(far[3], Some(TareOutcome::TooFar));
        calibration.start_tare();
        let unsteady = [960.0, 1040.0, 960.0, 1040.0].map(|r| calibration.observe(r));
        assert_eq!(unsteady[3], Some(TareOutcome::Unsteady));
        assert_eq!(calibration.zero(), 1000.0);
        calibration.start_tare();
        assert_eq!(calibration.abandon_tare(), Some(TareOutcome::NoSamples));
        assert_eq!(calibration.abandon_tare(), None);
    }

    #[test]
    fn gaps_count_the_missing_counters_across_a_wrap() {
        let mut gaps = CounterGaps::default();
        for counter in [65533, 65534, 1, 2, 5] {
            gaps.observe(counter, Some(65536));
        }
        // 65535 and 0 are missing, then 3 and 4.
        assert_eq!(gaps.lost(), 4);
        // A board that restarted counts from 0 again: no loss.
        gaps.observe(0, Some(65536));
        gaps.observe(1, Some(65536));
        assert_eq!(gaps.lost(), 4);
        let mut csv = CounterGaps::default();
        for counter in [10, 11, 13, 2, 3] {
            csv.observe(counter, None);
        }
        assert_eq!(csv.lost(), 1);
    }
}
