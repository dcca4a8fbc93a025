//! Is the load cell's line frozen? A board that stops converting but keeps
//! printing repeats its last line; a live one does not, but only two signs
//! of life can be trusted, and only where the line has them:
//!
//! - **The board's counter**, where the format carries one (a CSV counter
//!   field, the binary frame's counter): a live board counts every sample,
//!   so a counter that does not advance is a frozen board, at once.
//! - **The last printed digit**, where the line is noisy at it: readings
//!   exactly equal for `watchdog.stuck_after_ms` and
//!   `watchdog.stuck_after_samples` are then a frozen amplifier, counter or
//!   not: a board can count on while its reading is frozen (a non-blocking
//!   HX711 loop reprinting its cached value when the chip stops
//!   converting). A quiet board (a well-filtered HX711 printing two
//!   decimals over 2 mN of noise) repeats its reading for ever at rest, and
//!   for seconds while a brush slides through detangled hair, where the
//!   pull is friction and barely changes; there, equal readings prove
//!   nothing, and the test by value is off. A line is quiet once it has
//!   shown a run of equal readings longer than the stuck window that ended
//!   in a change without having tripped (a quiet board shows one at rest,
//!   before the first stroke), and it stays quiet: brushing makes any line
//!   look noisy for a while.
//!
//! So a quiet line without a counter has no stuck test: the watchdog says so
//! once, and the remedy is a board format with a counter.
//!
//! A test that starts on a line already frozen (a board frozen from
//! power-up, or a watchdog restarted after it froze) has no evidence to
//! trip on: it only knows that the line has not yet shown life. The
//! watchdog grants nothing until it has ([`StuckTest::shown_life`]).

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
    /// The reading stayed at this value on a line noisy at its last digit.
    Value(f64),
}

/// What the line's readings are known to be like, for the test by value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Readings {
    /// Not enough seen yet.
    Unknown,
    /// Noisy at the last digit: judged by value.
    Noisy,
    /// Quiet: equal readings prove nothing, and are not judged.
    Quiet,
}

/// What the line is known to be like.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LineKind {
    /// It carries the board's counter.
    pub counted: bool,
    /// What its readings are like.
    pub readings: Readings,
}

/// Follows the line for a frozen board.
#[derive(Debug, Clone, PartialEq)]
pub struct StuckTest {
    after_ns: u64,
    after_samples: u64,
    last_counter: Option<u64>,
    /// The counter has advanced since the test started.
    counted_on: bool,
    run: Option<Run>,
    /// Samples in completed runs, up to [`HISTORY_SAMPLES`].
    history: u64,
    /// A run longer than the stuck window ended in a change without
    /// tripping: the line is quiet.
    quiet: bool,
    /// What froze, until a sign of life of that kind.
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
            counted_on: false,
            run: None,
            history: 0,
            quiet: false,
            frozen: None,
        }
    }

    /// What froze, from the moment it was found until the line showed life
    /// of that kind again (the counter advanced, or the reading changed).
    pub fn frozen(&self) -> Option<Frozen> {
        self.frozen
    }

    /// True once the line has shown life since the test started: its
    /// counter advanced, or its reading changed (a run of equal readings
    /// ended). A line frozen before the test started has not: a constant
    /// is no sign of life, however calm it looks.
    pub fn shown_life(&self) -> bool {
        self.counted_on || self.history > 0
    }

    /// What the line is known to be like.
    pub fn kind(&self) -> LineKind {
        let readings = if self.quiet {
            Readings::Quiet
        } else if self.history < HISTORY_SAMPLES {
            Readings::Unknown
        } else {
            Readings::Noisy
        };
        LineKind {
            counted: self.last_counter.is_some(),
            readings,
        }
    }

    /// True when `run`, still the same at `at_ns`, has lasted the stuck window.
    fn outlasts_the_window(&self, run: &Run, at_ns: u64) -> bool {
        run.samples >= self.after_samples && at_ns.saturating_sub(run.since_ns) >= self.after_ns
    }

    /// Takes one valid sample read at `at_ns`; true if it shows the line
    /// frozen: its counter standing, or its reading unchanged for the stuck
    /// window on a noisy line (with a counter or without).
    pub fn observe(&mut self, sample: &ForceSample, at_ns: u64) -> bool {
        let force_n = sample.force_n;
        let counter =
            (sample.device_counter != ForceSample::NO_COUNTER).then_some(sample.device_counter);
        let counter_stuck = counter.is_some() && self.last_counter == counter;
        if counter.is_some() && !counter_stuck {
            self.counted_on |= self.last_counter.is_some();
            if matches!(self.frozen, Some(Frozen::Counter(_))) {
                self.frozen = None;
            }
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
                    if tripped {
                        self.frozen = None;
                    }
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
        if value_stuck && self.kind().readings == Readings::Noisy {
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
        assert_eq!(test.kind().readings, Readings::Noisy);
        // Frozen at 1.234: the first equal reading starts the run.
        assert_eq!(feed(&mut test, &mut t, 200, |_| (1.234, NONE)), Some(100));
        assert_eq!(test.frozen(), Some(Frozen::Value(1.234)));
        assert_eq!(feed(&mut test, &mut t, 1, |_| (1.235, NONE)), None);
        assert_eq!(test.frozen(), None, "a change is a sign of life");
        assert_eq!(
            test.kind().readings,
            Readings::Noisy,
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
            test.kind().readings,
            Readings::Unknown,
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
        assert_eq!(test.kind().readings, Readings::Quiet);
    }

    #[test]
    fn a_counter_that_does_not_advance_is_a_frozen_board_at_once() {
        let mut test = StuckTest::new(100 * MS, 5);
        let mut t = 0;
        // A quiet board with a counter: equal readings are fine while it counts.
        assert_eq!(feed(&mut test, &mut t, 1000, |i| (0.0, i)), None);
        assert!(test.kind().counted);
        assert_eq!(feed(&mut test, &mut t, 3, |_| (0.0, 999)), Some(0));
        assert_eq!(test.frozen(), Some(Frozen::Counter(999)));
        assert_eq!(feed(&mut test, &mut t, 1, |_| (0.0, 1000)), None);
        assert_eq!(test.frozen(), None, "counting again");
    }

    #[test]
    fn a_counted_noisy_line_whose_reading_freezes_trips_while_the_counter_counts() {
        // A non-blocking HX711 loop: the MCU counts on, reprinting the last
        // conversion once the chip stops converting.
        let mut test = StuckTest::new(100 * MS, 5);
        let mut t = 0;
        let noisy = |i: u64| (1.0 + 0.001 * (i % 7) as f64, i);
        assert_eq!(feed(&mut test, &mut t, 500, noisy), None);
        let frozen = |i: u64| (1.234, 500 + i);
        assert_eq!(feed(&mut test, &mut t, 200, frozen), Some(100));
        assert_eq!(test.frozen(), Some(Frozen::Value(1.234)));
        assert_eq!(
            feed(&mut test, &mut t, 1, |_| (1.234, 700)),
            Some(0),
            "the counter counting on is no sign of life of the reading"
        );
        assert_eq!(feed(&mut test, &mut t, 1, |_| (1.235, 701)), None);
        assert_eq!(test.frozen(), None, "converting again");
    }

    #[test]
    fn a_quiet_counted_line_is_not_judged_by_its_value() {
        // The quiet board of the test above, with its counter.
        let mut test = StuckTest::new(100 * MS, 5);
        let mut t = 0;
        let mut n = 0;
        let mut counted = |force_n: f64| {
            n += 1;
            (force_n, n)
        };
        for _ in 0..20 {
            for _ in 0..5000 {
                let (f, c) = counted(0.0);
                assert_eq!(feed(&mut test, &mut t, 1, |_| (f, c)), None);
            }
            for i in 0..3100 {
                let f = if i < 3000 {
                    0.33
                } else {
                    0.30 + 0.01 * (i % 3) as f64
                };
                let (f, c) = counted(f);
                assert_eq!(feed(&mut test, &mut t, 1, |_| (f, c)), None);
            }
        }
    }

    #[test]
    fn a_line_has_shown_life_once_it_counted_or_changed_since_the_start() {
        // Frozen before the test started: one line repeated, counter and all.
        let mut test = StuckTest::new(100 * MS, 5);
        let mut t = 0;
        assert_eq!(feed(&mut test, &mut t, 5000, |_| (1.234, NONE)), None);
        assert!(!test.shown_life(), "a constant is no sign of life");
        assert_eq!(feed(&mut test, &mut t, 1, |_| (1.235, NONE)), None);
        assert!(test.shown_life());

        // A quiet board with a counter at rest: its counter is its life.
        let mut test = StuckTest::new(100 * MS, 5);
        assert_eq!(feed(&mut test, &mut t, 1, |_| (0.0, 7)), None);
        assert!(!test.shown_life(), "one count is no advance");
        assert_eq!(feed(&mut test, &mut t, 1, |_| (0.0, 8)), None);
        assert!(test.shown_life());
    }
}
