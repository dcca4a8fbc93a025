//! Is the load cell's line frozen? A board that stops converting but keeps
//! printing repeats its last line; a live one does not, but only two signs
//! of life can be trusted, and only where the line has them:
//!
//! - **The board's counter**, where the format carries one (a CSV counter
//!   field, the binary frame's counter): a live board counts every sample,
//!   so a counter that does not advance is a frozen board, at once.
//! - **The last printed digit**, where the line is noisy at it: readings
//!   exactly equal for `watchdog.stuck_after_ms` and
//!   `watchdog.stuck_after_samples` are then a frozen amplifier. A quiet
//!   board (a well-filtered HX711 printing two decimals over 2 mN of noise)
//!   repeats its reading for ever at rest, and for seconds while a brush
//!   slides through detangled hair, where the pull is friction and barely
//!   changes; there, equal readings prove nothing, and the test by value is
//!   off. A line is quiet once it has shown a run of equal readings longer
//!   than the stuck window that ended in a change without having tripped
//!   (a quiet board shows one at rest, before the first stroke), and it
//!   stays quiet: brushing makes any line look noisy for a while.
//!
//! So a quiet line without a counter has no stuck test: the watchdog says so
//! once, and the remedy is a board format with a counter.

use detangle_shared::messages::ForceSample;

/// Samples in completed runs before the line's noise is judged.
const HISTORY_SAMPLES: u64 = 100;

/// A run of exactly equal readings.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Run {
    value: f64,
    since_ns: u64,
    samples: u64,
}

/// Why the line counts as frozen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Frozen {
    /// The board's counter did not advance.
    Counter(u64),
    /// The reading stayed at this value on a noisy line.
    Value(f64),
}

/// What the line is known to be like.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineKind {
    /// Not enough seen yet.
    Unknown,
    /// It carries the board's counter.
    Counted,
    /// No counter, noisy at its last digit: judged by value.
    Noisy,
    /// No counter and quiet: no stuck test is possible.
    Quiet,
}

/// Follows the line for a frozen board.
#[derive(Debug, Clone, PartialEq)]
pub struct StuckTest {
    after_ns: u64,
    after_samples: u64,
    last_counter: Option<u64>,
    run: Option<Run>,
    /// Samples in completed runs, up to [`HISTORY_SAMPLES`].
    history: u64,
    /// A run longer than the stuck window ended in a change without
    /// tripping: the line is quiet.
    quiet: bool,
    /// What froze, until a sign of life.
    frozen: Option<Frozen>,
}

impl StuckTest {
    /// A test that calls equal readings on a noisy line frozen after
    /// `after_ns` and `after_samples`.
    pub fn new(after_ns: u64, after_samples: u64) -> StuckTest {
        StuckTest {
            after_ns,
            after_samples,
            last_counter: None,
            run: None,
            history: 0,
            quiet: false,
            frozen: None,
        }
    }

    /// What froze, from the moment it was found until the line showed life
    /// again (the counter advanced, or the value changed).
    pub fn frozen(&self) -> Option<Frozen> {
        self.frozen
    }

    /// What the line is known to be like.
    pub fn kind(&self) -> LineKind {
        if self.last_counter.is_some() {
            LineKind::Counted
        } else if self.quiet {
            LineKind::Quiet
        } else if self.history < HISTORY_SAMPLES {
            LineKind::Unknown
        } else {
            LineKind::Noisy
        }
    }

    /// True when `run`, still the same at `at_ns`, has lasted the stuck window.
    fn outlasts_the_window(&self, run: &Run, at_ns: u64) -> bool {
        run.samples >= self.after_samples && at_ns.saturating_sub(run.since_ns) >= self.after_ns
    }

    /// Takes one valid sample read at `at_ns`; true if it shows the line frozen.
    pub fn observe(&mut self, sample: &ForceSample, at_ns: u64) -> bool {
        let force_n = sample.force_n;
        let counter =
            (sample.device_counter != ForceSample::NO_COUNTER).then_some(sample.device_counter);
        let counter_stuck = counter.is_some() && self.last_counter == counter;
        if counter.is_some() && !counter_stuck {
            self.frozen = None;
        }
        if counter.is_some() {
            self.last_counter = counter;
        }
        let value_stuck = match self.run.as_mut() {
            Some(run) if run.value == force_n => {
                run.samples += 1;
                let run = *run;
                self.outlasts_the_window(&run, at_ns)
            }
            _ => {
                if let Some(run) = self.run {
                    self.history = (self.history + run.samples).min(HISTORY_SAMPLES);
                    let tripped = matches!(self.frozen, Some(Frozen::Value(_)));
                    self.quiet |= !tripped && self.outlasts_the_window(&run, at_ns);
                }
                if counter.is_none() {
                    self.frozen = None;
                }
                self.run = Some(Run {
                    value: force_n,
                    since_ns: at_ns,
                    samples: 1,
                });
                false
            }
        };
        if counter_stuck {
            self.frozen = counter.map(Frozen::Counter);
            return true;
        }
        if value_stuck && self.kind() == LineKind::Noisy {
            self.frozen = Some(Frozen::Value(force_n));
            return true;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::messages::Stamp;

    const MS: u64 = 1_000_000;

    fn sample(force_n: f64, counter: u64) -> ForceSample {
        ForceSample {
            stamp: Stamp::default(),
            force_n,
            device_counter: counter,
        }
    }

    /// Feeds `n` samples 1 ms apart from `t`; the index of the first that tripped.
    fn feed(
        test: &mut StuckTest,
        t: &mut u64,
        n: u64,
        reading: impl Fn(u64) -> (f64, u64),
    ) -> Option<u64> {
        let mut tripped = None;
        for i in 0..n {
            *t += MS;
            let (force_n, counter) = reading(i);
            if test.observe(&sample(force_n, counter), *t) && tripped.is_none() {
                tripped = Some(i);
            }
        }
        tripped
    }

    const NONE: u64 = ForceSample::NO_COUNTER;

    #[test]
    fn a_noisy_line_that_freezes_trips_after_the_window() {
        let mut test = StuckTest::new(100 * MS, 5);
        let mut t = 0;
        let noisy = |i: u64| (1.0 + 0.001 * (i % 7) as f64, NONE);
        assert_eq!(feed(&mut test, &mut t, 500, noisy), None);
        assert_eq!(test.kind(), LineKind::Noisy);
        // Frozen at 1.234: the first equal reading starts the run.
        assert_eq!(feed(&mut test, &mut t, 200, |_| (1.234, NONE)), Some(100));
        assert_eq!(test.frozen(), Some(Frozen::Value(1.234)));
        assert_eq!(feed(&mut test, &mut t, 1, |_| (1.235, NONE)), None);
        assert_eq!(test.frozen(), None, "a change is a sign of life");
        assert_eq!(
            test.kind(),
            LineKind::Noisy,
            "a frozen run is no sign of a quiet line"
        );
        assert_eq!(feed(&mut test, &mut t, 200, |_| (2.0, NONE)), Some(100));
    }

    #[test]
    fn a_quiet_line_is_never_called_stuck_by_its_value() {
        // Two decimals over 2 mN: at rest it reads 0.00 for ever, and
        // brushing detangled hair it reads 0.33 for seconds.
        let mut test = StuckTest::new(100 * MS, 5);
        let mut t = 0;
        assert_eq!(feed(&mut test, &mut t, 20_000, |_| (0.0, NONE)), None);
        assert_eq!(
            test.kind(),
            LineKind::Unknown,
            "a run still going is no history"
        );
        let stroke = |i: u64| {
            (
                if i < 3000 {
                    0.33
                } else {
                    0.30 + 0.01 * (i % 3) as f64
                },
                NONE,
            )
        };
        for _ in 0..20 {
            assert_eq!(feed(&mut test, &mut t, 3100, stroke), None);
            assert_eq!(feed(&mut test, &mut t, 5000, |_| (0.0, NONE)), None);
        }
        assert_eq!(test.kind(), LineKind::Quiet);
    }

    #[test]
    fn a_counter_that_does_not_advance_is_a_frozen_board_at_once() {
        let mut test = StuckTest::new(100 * MS, 5);
        let mut t = 0;
        // A quiet board with a counter: equal readings are fine while it counts.
        assert_eq!(feed(&mut test, &mut t, 1000, |i| (0.0, i)), None);
        assert_eq!(test.kind(), LineKind::Counted);
        assert_eq!(feed(&mut test, &mut t, 3, |_| (0.0, 999)), Some(0));
        assert_eq!(test.frozen(), Some(Frozen::Counter(999)));
        assert_eq!(feed(&mut test, &mut t, 1, |_| (0.0, 1000)), None);
        assert_eq!(test.frozen(), None, "counting again");
    }
}
