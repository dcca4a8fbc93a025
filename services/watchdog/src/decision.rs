//! The watchdog's decision, as a plain struct: given force samples and the
//! passing of time, when must the arm stop?
//!
//! It starts unarmed and counts as stopped until the first valid sample, so
//! the arm never moves before the force is watched. Once armed, any trip
//! latches: nothing here ever clears a STOP.

use detangle_shared::messages::{ForceSample, StopCause};

/// The limits the watchdog enforces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// The pain threshold F_T, newtons: a sample at or above it trips.
    pub pain_threshold_n: f64,
    /// The sensor's range, newtons: a reading beyond ±range is invalid.
    pub range_n: f64,
    /// Longest allowed gap after the last valid sample, nanoseconds.
    pub stale_after_ns: u64,
}

/// A latched STOP and what caused it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trip {
    /// Why.
    pub cause: StopCause,
    /// The force of the offending sample, newtons (0 for staleness).
    pub force_n: f64,
    /// When the offending sample was read, or when the staleness bound ran
    /// out, monotonic nanoseconds; the stop latency is measured from here.
    pub at_ns: u64,
}

/// Where the watchdog stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum State {
    /// No valid sample yet: motion is not allowed.
    Unarmed,
    /// Samples are flowing and within limits.
    Armed,
    /// A STOP is latched.
    Latched(Trip),
}

/// The decision logic.
#[derive(Debug)]
pub struct Watchdog {
    limits: Limits,
    state: State,
    last_valid_ns: u64,
    last_sequence: u64,
    longest_gap_ns: u64,
}

impl Watchdog {
    /// A watchdog that waits, unarmed, for its first sample.
    pub fn new(limits: Limits) -> Watchdog {
        Watchdog {
            limits,
            state: State::Unarmed,
            last_valid_ns: 0,
            last_sequence: 0,
            longest_gap_ns: 0,
        }
    }

    /// Where it stands now.
    pub fn state(&self) -> State {
        self.state
    }

    /// The longest gap seen between two valid samples since arming,
    /// nanoseconds: how close the line came to the staleness bound.
    pub fn longest_gap_ns(&self) -> u64 {
        self.longest_gap_ns
    }

    /// Judges one sample; returns the trip if this sample latched a STOP.
    pub fn on_sample(&mut self, sample: &ForceSample) -> Option<Trip> {
        let force_n = sample.force_n;
        let at_ns = sample.stamp.timestamp_ns;
        let sequence_ok = sample.stamp.sequence > self.last_sequence;
        self.last_sequence = self.last_sequence.max(sample.stamp.sequence);
        let cause = if !force_n.is_finite() || force_n.abs() > self.limits.range_n || !sequence_ok {
            StopCause::InvalidSample
        } else if force_n >= self.limits.pain_threshold_n {
            StopCause::ForceThreshold
        } else {
            if self.state == State::Unarmed {
                self.state = State::Armed;
            } else {
                self.longest_gap_ns = self
                    .longest_gap_ns
                    .max(at_ns.saturating_sub(self.last_valid_ns));
            }
            self.last_valid_ns = at_ns;
            return None;
        };
        self.latch(Trip {
            cause,
            force_n,
            at_ns,
        })
    }

    /// Checks the staleness bound at `now_ns`; returns the trip if it ran out.
    pub fn on_tick(&mut self, now_ns: u64) -> Option<Trip> {
        let deadline = self.last_valid_ns + self.limits.stale_after_ns;
        if self.state == State::Armed && now_ns > deadline {
            return self.latch(Trip {
                cause: StopCause::StaleSamples,
                force_n: 0.0,
                at_ns: deadline,
            });
        }
        None
    }

    fn latch(&mut self, trip: Trip) -> Option<Trip> {
        if matches!(self.state, State::Latched(_)) {
            return None;
        }
        self.state = State::Latched(trip);
        Some(trip)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::messages::Stamp;

    const LIMITS: Limits = Limits {
        pain_threshold_n: 10.0,
        range_n: 50.0,
        stale_after_ns: 3_000_000,
    };

    fn sample(sequence: u64, timestamp_ns: u64, force_n: f64) -> ForceSample {
        ForceSample {
            stamp: Stamp {
                timestamp_ns,
                sequence,
            },
            force_n,
        }
    }

    fn armed() -> Watchdog {
        let mut w = Watchdog::new(LIMITS);
        assert_eq!(w.on_sample(&sample(1, 1_000, 0.5)), None);
        assert_eq!(w.state(), State::Armed);
        w
    }

    #[test]
    fn unarmed_until_the_first_valid_sample_and_never_stale_before_it() {
        let mut w = Watchdog::new(LIMITS);
        assert_eq!(w.on_tick(u64::MAX / 2), None);
        assert_eq!(w.state(), State::Unarmed);
    }

    #[test]
    fn a_sample_at_the_threshold_latches() {
        let mut w = armed();
        assert_eq!(w.on_sample(&sample(2, 2_000, 9.99)), None);
        let trip = w.on_sample(&sample(3, 3_000, 10.0)).unwrap();
        assert_eq!(
            trip,
            Trip {
                cause: StopCause::ForceThreshold,
                force_n: 10.0,
                at_ns: 3_000
            }
        );
        assert_eq!(w.state(), State::Latched(trip));
    }

    #[test]
    fn a_latch_never_clears_itself_and_keeps_its_first_cause() {
        let mut w = armed();
        let trip = w.on_sample(&sample(2, 2_000, 12.0)).unwrap();
        assert_eq!(w.on_sample(&sample(3, 3_000, 0.1)), None);
        assert_eq!(w.on_tick(1_000_000_000), None);
        assert_eq!(w.state(), State::Latched(trip));
    }

    #[test]
    fn silence_past_the_bound_latches_at_the_deadline() {
        let mut w = armed();
        assert_eq!(w.on_tick(1_000 + 3_000_000), None);
        let trip = w.on_tick(1_000 + 3_000_001).unwrap();
        assert_eq!(trip.cause, StopCause::StaleSamples);
        assert_eq!(trip.at_ns, 1_000 + 3_000_000);
    }

    #[test]
    fn the_longest_gap_between_valid_samples_is_kept() {
        let mut w = armed();
        assert_eq!(w.on_sample(&sample(2, 1_500_000, 1.0)), None);
        assert_eq!(w.on_sample(&sample(3, 2_000_000, 1.0)), None);
        assert_eq!(w.longest_gap_ns(), 1_499_000);
    }

    #[test]
    fn invalid_samples_latch() {
        for bad in [f64::NAN, f64::INFINITY, 50.5, -60.0] {
            let mut w = armed();
            let trip = w.on_sample(&sample(2, 2_000, bad)).unwrap();
            assert_eq!(trip.cause, StopCause::InvalidSample, "{bad}");
        }
    }

    #[test]
    fn a_sequence_going_backwards_latches() {
        let mut w = armed();
        assert_eq!(w.on_sample(&sample(5, 2_000, 1.0)), None);
        let trip = w.on_sample(&sample(5, 3_000, 1.0)).unwrap();
        assert_eq!(trip.cause, StopCause::InvalidSample);
    }
}
