//! The watchdog's decision, as a plain struct: given force samples, the
//! sensor's liveness and the passing of time, must the arm stop, and may a
//! STOP be cleared?
//!
//! It starts latched ([`StopCause::Startup`]). Any trip latches, and a latch
//! keeps its first cause. Nothing clears itself: only
//! [`Watchdog::on_clear_request`] does, and only once the samples have been
//! calm for the dwell time. Every time is monotonic nanoseconds on the
//! machine-wide clock the sensor stamps its samples with; a sample is dated
//! no later than the watchdog received it.
//!
//! The force is judged by its size: a push (a brush pressed into the head, or
//! a calibration of the wrong sign) trips as a pull does.
//!
//! A brush snagged in the hair can keep pulling above the release level after
//! a STOP, so no clear would ever come. While latched, the watchdog may allow
//! a withdrawal ([`Watchdog::on_withdraw_request`]): the arm may back the brush
//! out, and the allowance ends, with a STOP, the moment the pull rises above
//! the lowest seen since (by more than the noise allowance) or any trip
//! condition holds. A withdrawal stopped by a rising pull is not allowed
//! again, nor is the STOP cleared, until the operator clears it: each new
//! leave would start from the higher pull, and ratchet it up to F_T. A
//! watchdog under its start-up latch allows none either: it cannot know
//! whether one was stopped before it started.
//!
//! Nothing is granted, clear or leave, before the load cell has shown life
//! since the watchdog started ([`StuckTest::shown_life`]): a line frozen
//! before then looks calm, and the stuck test has no evidence against it.

use detangle_shared::config::Config;
use detangle_shared::messages::{ClearRefusal, ForceSample, Role, StopCause};

use crate::stuck::{LineKind, StuckTest};

/// The limits the watchdog enforces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// The pain threshold F_T, newtons: a sample at or above it trips.
    pub pain_threshold_n: f64,
    /// The sensor's range, newtons: a reading beyond ±range is invalid.
    pub range_n: f64,
    /// Longest allowed time without a valid sample, nanoseconds.
    pub stale_after_ns: u64,
    /// Largest allowed step between consecutive sequence numbers.
    pub max_sequence_gap: u64,
    /// Readings exactly unchanged this long, on a line noisy at its last
    /// digit, mean a stuck sensor, nanoseconds…
    pub stuck_after_ns: u64,
    /// …and over at least this many samples.
    pub stuck_after_samples: u64,
    /// A STOP clears only while the force stays below this, newtons…
    pub release_n: f64,
    /// …and has done so for this long, nanoseconds.
    pub release_dwell_ns: u64,
    /// How far the pull may rise above its lowest during a withdrawal, newtons.
    pub withdraw_rise_n: f64,
}

impl Limits {
    /// The limits a checked configuration sets.
    pub fn from_config(config: &Config) -> Limits {
        let w = &config.watchdog;
        let pain_threshold_n = config.session.pain_threshold_n;
        Limits {
            pain_threshold_n,
            range_n: config.sensor.range_n,
            stale_after_ns: config.stale_after_ns(),
            max_sequence_gap: w.max_sequence_gap,
            stuck_after_ns: (w.stuck_after_ms * 1e6) as u64,
            stuck_after_samples: w.stuck_after_samples,
            release_n: w.release_fraction * pain_threshold_n,
            release_dwell_ns: (w.release_dwell_ms * 1e6) as u64,
            withdraw_rise_n: w.withdraw_rise_n,
        }
    }
}

/// A latched STOP and what caused it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trip {
    /// Why.
    pub cause: StopCause,
    /// The force of the offending sample, newtons (0 when no sample was at
    /// fault: startup, staleness, sensor gone).
    pub force_n: f64,
    /// When the offending sample was read, when the staleness bound ran
    /// out, or when the fault was seen, monotonic nanoseconds; the stop
    /// latency is measured from here.
    pub at_ns: u64,
}

/// Where the watchdog stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum State {
    /// Cleared: samples are flowing and within limits, motion is allowed.
    Armed,
    /// A STOP is latched; motion is refused.
    Latched(Trip),
}

/// The decision logic.
#[derive(Debug)]
pub struct Watchdog {
    limits: Limits,
    state: State,
    sensor_alive: bool,
    /// Sequence number of the last sample, whatever it was: the baseline
    /// the next one is checked against.
    last_sequence: Option<u64>,
    /// When the last valid sample was read.
    last_valid_ns: Option<u64>,
    /// The force of the last sample, valid or not.
    latest_force_n: Option<f64>,
    /// Since when every sample was valid, in sequence, fresh and below the
    /// release level; `None` right after one that was not.
    calm_since_ns: Option<u64>,
    /// Whether the line is frozen (see [`crate::stuck`]).
    stuck: StuckTest,
    /// While latched, a withdrawal is allowed: the largest pull allowed now
    /// (the lowest since, plus the noise allowance), newtons.
    withdrawal_ceiling_n: Option<f64>,
    /// A withdrawal was stopped by a rising pull since the operator last
    /// cleared: no other is allowed, and only the operator clears.
    withdrawal_stopped: bool,
    /// When [`Watchdog::on_tick`] last ran.
    last_tick_ns: Option<u64>,
    longest_gap_ns: u64,
}

impl Watchdog {
    /// A watchdog that has just started at `now_ns`: latched with
    /// [`StopCause::Startup`], with the sensor not yet seen alive.
    pub fn new(limits: Limits, now_ns: u64) -> Watchdog {
        Watchdog {
            limits,
            state: State::Latched(Trip {
                cause: StopCause::Startup,
                force_n: 0.0,
                at_ns: now_ns,
            }),
            sensor_alive: false,
            last_sequence: None,
            last_valid_ns: None,
            latest_force_n: None,
            calm_since_ns: None,
            stuck: StuckTest::new(limits.stuck_after_ns, limits.stuck_after_samples),
            withdrawal_ceiling_n: None,
            withdrawal_stopped: false,
            last_tick_ns: None,
            longest_gap_ns: 0,
        }
    }

    /// True while a withdrawal stopped by a rising pull holds the STOP for
    /// the operator: what the watchdog keeps on disk, so that a restart
    /// does not forget it.
    pub fn withdrawal_held(&self) -> bool {
        self.withdrawal_stopped
    }

    /// Takes over a predecessor's stopped withdrawal (a restart after it):
    /// no leave, and only the operator clears, as if this watchdog had
    /// stopped it.
    pub fn remember_stopped_withdrawal(&mut self) {
        self.withdrawal_stopped = true;
    }

    /// The limits it enforces.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Where it stands now.
    pub fn state(&self) -> State {
        self.state
    }

    /// True while a STOP is latched.
    pub fn is_latched(&self) -> bool {
        matches!(self.state, State::Latched(_))
    }

    /// What the load cell's line is known to be like, for the stuck test.
    pub fn line_kind(&self) -> LineKind {
        self.stuck.kind()
    }

    /// True while latched with a withdrawal allowed.
    pub fn is_withdrawing(&self) -> bool {
        self.withdrawal_ceiling_n.is_some()
    }

    /// Since when the samples have been calm (valid, in sequence, fresh and
    /// below the release level), or `None` if the last one was not.
    pub fn calm_since_ns(&self) -> Option<u64> {
        self.calm_since_ns
    }

    /// The longest gap seen between two valid samples, nanoseconds: how
    /// close the line came to the staleness bound.
    pub fn longest_gap_ns(&self) -> u64 {
        self.longest_gap_ns
    }

    /// The arm's own force estimate called for a STOP ([`crate::second`]),
    /// at `at_ns`: latched as any other, unless a STOP already holds (a
    /// disagreement still replaces one the controller could clear, since
    /// only a person can tell which sensor lies).
    pub fn on_second_source(&mut self, cause: StopCause, force_n: f64, at_ns: u64) -> Option<Trip> {
        if let State::Latched(held) = self.state
            && (held.cause.operator_clears() || !cause.operator_clears())
        {
            return None;
        }
        let trip = Trip {
            cause,
            force_n,
            at_ns,
        };
        self.withdrawal_ceiling_n = None;
        self.state = State::Latched(trip);
        Some(trip)
    }

    /// Judges one sample, received at `received_ns`; returns the trip if
    /// this sample latched a STOP or ended a withdrawal.
    ///
    /// The sample counts as read at its own stamp, but never later than it
    /// was received: a sample dated in the future cannot keep the line fresh.
    ///
    /// While latched, samples are still judged, to know whether a clear may
    /// be granted; there a lower sequence number (a restarted sensor counts
    /// from 1 again) becomes the new baseline instead of an invalid sample.
    pub fn on_sample(&mut self, sample: &ForceSample, received_ns: u64) -> Option<Trip> {
        let force_n = sample.force_n;
        let at_ns = sample.stamp.timestamp_ns.min(received_ns);
        let sequence = sample.stamp.sequence;
        let limits = self.limits;

        let restarted = self.last_sequence.is_some_and(|last| sequence < last);
        let in_sequence = match self.last_sequence {
            None => true,
            Some(last) if sequence > last => sequence - last <= limits.max_sequence_gap,
            Some(_) => restarted && self.is_latched(),
        };
        self.last_sequence = Some(sequence);
        self.latest_force_n = Some(force_n);
        let valid = in_sequence && force_n.is_finite() && force_n.abs() <= limits.range_n;

        let fresh = match self.last_valid_ns {
            Some(last) => at_ns.saturating_sub(last) <= limits.stale_after_ns,
            None => false,
        };
        if valid {
            if let Some(last) = self.last_valid_ns {
                let gap = at_ns.saturating_sub(last);
                self.longest_gap_ns = self.longest_gap_ns.max(gap);
            }
            self.last_valid_ns = Some(at_ns);
        }

        let stuck = valid && self.stuck.observe(sample, at_ns);
        let calm = valid && force_n.abs() < limits.release_n;
        self.calm_since_ns = match self.calm_since_ns {
            _ if !calm => None,
            Some(since) if fresh && !restarted => Some(since),
            _ => Some(at_ns),
        };

        let cause = if !valid {
            StopCause::InvalidSample
        } else if force_n.abs() >= limits.pain_threshold_n {
            StopCause::ForceThreshold
        } else if stuck {
            StopCause::StuckSensor
        } else {
            return self.follow_withdrawal(force_n, at_ns);
        };
        let trip = Trip {
            cause,
            force_n,
            at_ns,
        };
        self.latch(trip).or_else(|| self.end_withdrawal(trip))
    }

    /// Checks the staleness bound at `now_ns`; returns the trip if it ran
    /// out, timed at the deadline itself.
    ///
    /// The watchdog's own ticks count too: if it was not looking for longer
    /// than the bound (frozen, or starved of CPU), the samples that piled up
    /// meanwhile were not judged in time, however fresh the last one is.
    pub fn on_tick(&mut self, now_ns: u64) -> Option<Trip> {
        let stale_after_ns = self.limits.stale_after_ns;
        let last_tick = self.last_tick_ns.replace(now_ns);
        if self.is_latched() && !self.is_withdrawing() {
            return None;
        }
        let sample_deadline = self.last_valid_ns.unwrap_or(0) + stale_after_ns;
        let tick_deadline = last_tick.map_or(u64::MAX, |t| t + stale_after_ns);
        let deadline = sample_deadline.min(tick_deadline);
        if now_ns <= deadline {
            return None;
        }
        let trip = Trip {
            cause: StopCause::StaleSamples,
            force_n: 0.0,
            at_ns: deadline,
        };
        self.latch(trip).or_else(|| self.end_withdrawal(trip))
    }

    /// Takes the result of a look at the sensor process at `now_ns`; returns
    /// the trip if its absence latched a STOP. A missing sensor also breaks
    /// the calm.
    pub fn on_sensor_check(&mut self, alive: bool, now_ns: u64) -> Option<Trip> {
        self.sensor_alive = alive;
        if alive {
            return None;
        }
        self.calm_since_ns = None;
        let trip = Trip {
            cause: StopCause::SensorGone,
            force_n: 0.0,
            at_ns: now_ns,
        };
        self.latch(trip).or_else(|| self.end_withdrawal(trip))
    }

    /// Latches the STOP a person (`detangle stop`) or the arm bridge (a
    /// firmware alarm) asked for at `at_ns`, with `cause` if it is one a
    /// person clears ([`StopCause::operator_clears`]) and as the operator's
    /// stop otherwise. It takes the place of a latch of another cause, so
    /// that only the operator clears it; a latch a person must clear keeps
    /// its first cause. A withdrawal under way ends. Returns the trip when
    /// the latch is new or changed, for the arm to be stopped again.
    pub fn on_stop_request(&mut self, cause: StopCause, at_ns: u64) -> Option<Trip> {
        let cause = if cause.operator_clears() {
            cause
        } else {
            StopCause::OperatorStop
        };
        self.withdrawal_ceiling_n = None;
        if let State::Latched(held) = self.state
            && held.cause.operator_clears()
        {
            return None;
        }
        let trip = Trip {
            cause,
            force_n: 0.0,
            at_ns,
        };
        self.state = State::Latched(trip);
        Some(trip)
    }

    /// Answers `requester`'s request, at `now_ns`, to clear the latched
    /// STOP. A refusal leaves everything as it was; a grant arms the
    /// watchdog. A STOP a person must clear, or one after a stopped
    /// withdrawal, is cleared for the operator only, and by the same rules
    /// as any other.
    ///
    /// The dwell is the calm the samples showed: from the first calm
    /// sample to the last, not to now, so that silence within the
    /// staleness bound (200 ms of it at 10 Hz) never counts as calm.
    pub fn on_clear_request(&mut self, requester: Role, now_ns: u64) -> Result<(), ClearRefusal> {
        if requester != Role::Operator {
            if self.needs_operator() {
                return Err(ClearRefusal::OperatorClears);
            }
            if self.withdrawal_stopped {
                return Err(ClearRefusal::WithdrawalStopped);
            }
        }
        self.judgeable(now_ns)?;
        let limits = &self.limits;
        if self
            .latest_force_n
            .is_some_and(|f| f.abs() >= limits.release_n)
        {
            return Err(ClearRefusal::ForceTooHigh);
        }
        self.trusted_line()?;
        // While the calm lasts, the last valid sample is the last calm one.
        let calm_until_ns = self.last_valid_ns.unwrap_or(0);
        if self
            .calm_since_ns
            .is_none_or(|since| calm_until_ns.saturating_sub(since) < limits.release_dwell_ns)
        {
            return Err(ClearRefusal::DwellNotMet);
        }
        self.state = State::Armed;
        self.withdrawal_ceiling_n = None;
        self.withdrawal_stopped &= requester != Role::Operator;
        Ok(())
    }

    /// Answers a request, at `now_ns`, to allow a withdrawal of the brush
    /// while the STOP stays latched. It is allowed only on readings that can
    /// be trusted (the sensor alive, a fresh valid sample, a load cell that
    /// has shown life and is not stuck) and below F_T. Never under a STOP a
    /// person must clear, or after a withdrawal stopped by a rising pull
    /// (until the operator clears), even one a predecessor remembered
    /// ([`Watchdog::remember_stopped_withdrawal`]).
    pub fn on_withdraw_request(&mut self, now_ns: u64) -> Result<(), ClearRefusal> {
        if self.needs_operator() {
            return Err(ClearRefusal::OperatorClears);
        }
        if self.withdrawal_stopped {
            return Err(ClearRefusal::WithdrawalStopped);
        }
        self.judgeable(now_ns)?;
        self.trusted_line()?;
        let Some(force_n) = self.latest_force_n.filter(|f| f.is_finite()) else {
            return Err(ClearRefusal::NoSamples);
        };
        if force_n.abs() >= self.limits.pain_threshold_n {
            return Err(ClearRefusal::ForceTooHigh);
        }
        let ceiling_n = force_n.abs() + self.limits.withdraw_rise_n;
        if !self.is_withdrawing() {
            self.withdrawal_ceiling_n = Some(ceiling_n);
        }
        Ok(())
    }

    /// True while latched with a cause only a person clears.
    fn needs_operator(&self) -> bool {
        matches!(self.state, State::Latched(trip) if trip.cause.operator_clears())
    }

    /// What a grant needs of the load cell's line: not frozen, and shown
    /// life since the watchdog started.
    fn trusted_line(&self) -> Result<(), ClearRefusal> {
        if self.stuck.frozen().is_some() {
            return Err(ClearRefusal::SensorStuck);
        }
        if !self.stuck.shown_life() {
            return Err(ClearRefusal::LoadCellUnproven);
        }
        Ok(())
    }

    /// What any answer to a request needs: a STOP to answer for, a live
    /// sensor and fresh samples.
    fn judgeable(&self, now_ns: u64) -> Result<(), ClearRefusal> {
        if !self.is_latched() {
            return Err(ClearRefusal::NotLatched);
        }
        if !self.sensor_alive {
            return Err(ClearRefusal::SensorGone);
        }
        if self
            .last_valid_ns
            .is_none_or(|last| now_ns.saturating_sub(last) > self.limits.stale_after_ns)
        {
            return Err(ClearRefusal::NoSamples);
        }
        Ok(())
    }

    /// Follows a calm sample during a withdrawal: the allowance ends when the
    /// pull rises above the lowest seen since by more than the allowance.
    fn follow_withdrawal(&mut self, force_n: f64, at_ns: u64) -> Option<Trip> {
        let ceiling_n = self.withdrawal_ceiling_n?;
        let pull_n = force_n.abs();
        if pull_n > ceiling_n {
            self.withdrawal_stopped = true;
            return self.end_withdrawal(Trip {
                cause: StopCause::PullRose,
                force_n,
                at_ns,
            });
        }
        self.withdrawal_ceiling_n = Some(ceiling_n.min(pull_n + self.limits.withdraw_rise_n));
        None
    }

    /// Ends a withdrawal under way, for `trip`: the arm must stop again.
    fn end_withdrawal(&mut self, trip: Trip) -> Option<Trip> {
        self.withdrawal_ceiling_n.take().map(|_| trip)
    }

    fn latch(&mut self, trip: Trip) -> Option<Trip> {
        if self.is_latched() {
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

    const MS: u64 = 1_000_000;

    const LIMITS: Limits = Limits {
        pain_threshold_n: 10.0,
        range_n: 50.0,
        stale_after_ns: 20 * MS,
        max_sequence_gap: 16,
        stuck_after_ns: 100 * MS,
        stuck_after_samples: 5,
        release_n: 5.0,
        release_dwell_ns: 200 * MS,
        withdraw_rise_n: 0.25,
    };

    fn sample(sequence: u64, timestamp_ns: u64, force_n: f64) -> ForceSample {
        ForceSample::new(
            Stamp {
                timestamp_ns,
                sequence,
            },
            force_n,
        )
    }

    /// A simulated load cell: one sample per millisecond, counting up.
    struct Line {
        sequence: u64,
        t: u64,
    }

    impl Line {
        fn new() -> Line {
            Line { sequence: 0, t: 0 }
        }

        /// The next sample, `force_n`, one millisecond after the last.
        fn send(&mut self, w: &mut Watchdog, force_n: f64) -> Option<Trip> {
            self.sequence += 1;
            self.t += MS;
            w.on_sample(&sample(self.sequence, self.t, force_n), self.t)
        }

        /// `ms` calm samples with a little noise, none of which may trip.
        fn calm(&mut self, w: &mut Watchdog, ms: u64) {
            for i in 0..ms {
                let force_n = 1.0 + 0.01 * (i % 3) as f64;
                assert_eq!(self.send(w, force_n), None, "calm sample {i}");
            }
        }

        /// A restart of the sensor: it counts from 1 again.
        fn restart(&mut self) {
            self.sequence = 0;
        }
    }

    /// A new watchdog with a live sensor, not yet cleared.
    fn started() -> (Watchdog, Line) {
        let mut w = Watchdog::new(LIMITS, 0);
        assert_eq!(w.on_sensor_check(true, 0), None);
        (w, Line::new())
    }

    /// A watchdog cleared after calm samples for longer than the dwell.
    fn armed() -> (Watchdog, Line) {
        let (mut w, mut line) = started();
        line.calm(&mut w, 250);
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));
        assert_eq!(w.state(), State::Armed);
        (w, line)
    }

    fn cause(w: &Watchdog) -> Option<StopCause> {
        match w.state() {
            State::Latched(trip) => Some(trip.cause),
            State::Armed => None,
        }
    }

    #[test]
    fn limits_come_from_the_configuration() {
        let limits = Limits::from_config(&Config::default());
        assert_eq!(limits.pain_threshold_n, 10.0);
        assert_eq!(limits.release_n, 5.0);
        assert_eq!(limits.stale_after_ns, 20 * MS);
        assert_eq!(limits.stuck_after_ns, 100 * MS);
        assert_eq!(limits.release_dwell_ns, 200 * MS);
        assert_eq!(limits.max_sequence_gap, 16);
        assert_eq!(limits.stuck_after_samples, 5);
        assert_eq!(limits.withdraw_rise_n, 0.5);
    }

    #[test]
    fn it_starts_latched_and_stays_latched_until_a_clear() {
        let mut w = Watchdog::new(LIMITS, 7);
        let startup = Trip {
            cause: StopCause::Startup,
            force_n: 0.0,
            at_ns: 7,
        };
        assert_eq!(w.state(), State::Latched(startup));
        assert_eq!(w.on_sensor_check(true, 1), None);
        let mut line = Line::new();
        line.calm(&mut w, 1000);
        assert_eq!(w.on_tick(line.t + 1), None);
        assert_eq!(w.state(), State::Latched(startup));
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));
        assert_eq!(w.state(), State::Armed);
    }

    #[test]
    fn a_sample_at_the_threshold_latches() {
        let (mut w, mut line) = armed();
        assert_eq!(line.send(&mut w, 9.99), None);
        let trip = line.send(&mut w, 10.0).unwrap();
        assert_eq!(
            trip,
            Trip {
                cause: StopCause::ForceThreshold,
                force_n: 10.0,
                at_ns: line.t
            }
        );
        assert_eq!(w.state(), State::Latched(trip));
    }

    #[test]
    fn silence_past_the_bound_latches_at_the_deadline() {
        let (mut w, line) = armed();
        let deadline = line.t + LIMITS.stale_after_ns;
        assert_eq!(w.on_tick(deadline), None);
        let trip = w.on_tick(deadline + 5 * MS).unwrap();
        assert_eq!(
            trip,
            Trip {
                cause: StopCause::StaleSamples,
                force_n: 0.0,
                at_ns: deadline
            }
        );
    }

    #[test]
    fn a_watchdog_that_was_not_looking_latches_though_samples_look_fresh() {
        let (mut w, mut line) = armed();
        assert_eq!(w.on_tick(line.t), None);
        // Frozen for 50 ms: the samples piled up and arrive all at once.
        let frozen_at = line.t;
        line.calm(&mut w, 50);
        let trip = w.on_tick(line.t).unwrap();
        assert_eq!(trip.cause, StopCause::StaleSamples);
        assert_eq!(trip.at_ns, frozen_at + LIMITS.stale_after_ns);
    }

    #[test]
    fn regular_ticks_never_trip_while_samples_flow() {
        let (mut w, mut line) = armed();
        for _ in 0..100 {
            line.calm(&mut w, 5);
            assert_eq!(w.on_tick(line.t), None);
        }
    }

    #[test]
    fn invalid_readings_latch() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 50.5, -60.0] {
            let (mut w, mut line) = armed();
            let trip = line.send(&mut w, bad).unwrap();
            assert_eq!(trip.cause, StopCause::InvalidSample, "{bad}");
            assert_eq!(trip.at_ns, line.t);
        }
        let (mut w, mut line) = armed();
        let trip = line.send(&mut w, -50.0).unwrap();
        assert_eq!(
            trip.cause,
            StopCause::ForceThreshold,
            "the range's edge is valid, and a push is judged by its size"
        );
    }

    #[test]
    fn a_push_trips_as_a_pull_does_and_keeps_the_stop() {
        let (mut w, mut line) = armed();
        assert_eq!(line.send(&mut w, -9.99), None);
        let trip = line.send(&mut w, -10.0).unwrap();
        assert_eq!(
            (trip.cause, trip.force_n),
            (StopCause::ForceThreshold, -10.0)
        );
        // A push above the release level is no calm.
        for i in 0..300 {
            assert_eq!(line.send(&mut w, -6.0 + 0.01 * f64::from(i % 3)), None);
        }
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::ForceTooHigh)
        );
        for i in 0..300 {
            assert_eq!(line.send(&mut w, -4.0 + 0.01 * f64::from(i % 3)), None);
        }
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));
    }

    #[test]
    fn a_sample_dated_in_the_future_cannot_keep_the_line_fresh() {
        let (mut w, line) = armed();
        assert_eq!(w.on_tick(line.t), None);
        // A sensor whose stamps run ten seconds ahead: received now, dated later.
        let received = line.t + MS;
        let ahead = sample(line.sequence + 1, received + 10_000 * MS, 1.0);
        assert_eq!(w.on_sample(&ahead, received), None);
        assert_eq!(w.on_tick(received), None);
        let deadline = received + LIMITS.stale_after_ns;
        assert_eq!(w.on_tick(deadline), None);
        let trip = w.on_tick(deadline + MS).unwrap();
        assert_eq!(
            (trip.cause, trip.at_ns),
            (StopCause::StaleSamples, deadline)
        );
    }

    #[test]
    fn a_sequence_not_counting_up_latches() {
        for step in [0i64, -1, -5] {
            let (mut w, line) = armed();
            let sequence = (line.sequence as i64 + step) as u64;
            let trip = w
                .on_sample(&sample(sequence, line.t + MS, 1.0), line.t + MS)
                .unwrap();
            assert_eq!(trip.cause, StopCause::InvalidSample, "step {step}");
        }
    }

    #[test]
    fn a_sequence_jump_beyond_the_allowed_gap_latches() {
        let (mut w, mut line) = armed();
        line.sequence += LIMITS.max_sequence_gap - 1;
        assert_eq!(line.send(&mut w, 1.0), None, "a jump of exactly the gap");
        line.sequence += LIMITS.max_sequence_gap;
        let trip = line.send(&mut w, 1.0).unwrap();
        assert_eq!(trip.cause, StopCause::InvalidSample);
    }

    #[test]
    fn identical_readings_on_a_noisy_line_latch_as_stuck() {
        let (mut w, mut line) = armed();
        let start = line.t + MS;
        loop {
            if let Some(trip) = line.send(&mut w, 2.5) {
                assert_eq!(trip.cause, StopCause::StuckSensor);
                assert_eq!(trip.force_n, 2.5);
                assert_eq!(trip.at_ns - start, LIMITS.stuck_after_ns);
                break;
            }
            assert!(line.t - start < LIMITS.stuck_after_ns, "never tripped");
        }
    }

    #[test]
    fn identical_readings_at_rest_are_a_quiet_cell_not_a_stuck_one() {
        // 10 Hz, two decimals, 2 mN of noise: at rest nearly every reading
        // is 0.00; now and then the noise crosses the last digit, the one
        // sign of life such a board gives without a counter.
        let mut w = Watchdog::new(LIMITS, 0);
        assert_eq!(w.on_sensor_check(true, 0), None);
        let slow = Limits {
            stale_after_ns: 300 * MS,
            ..LIMITS
        };
        w.limits = slow;
        for i in 1..=30 {
            let t = i * 100 * MS;
            let force_n = if i == 15 { 0.01 } else { 0.0 };
            assert_eq!(w.on_sample(&sample(i, t, force_n), t), None, "sample {i}");
            assert_eq!(w.on_tick(t), None);
        }
        assert_eq!(w.on_clear_request(Role::Controller, 3000 * MS), Ok(()));
        for i in 31..=60 {
            let t = i * 100 * MS;
            assert_eq!(
                w.on_sample(&sample(i, t, 0.0), t),
                None,
                "armed, sample {i}"
            );
        }
        assert_eq!(w.state(), State::Armed);
    }

    #[test]
    fn a_slow_line_is_stuck_only_after_enough_equal_samples() {
        let (mut w, line) = armed();
        w.limits.stale_after_ns = 300 * MS;
        // 10 Hz on a line noisy at its last digit: five equal readings span 400 ms.
        let mut tripped = None;
        for i in 0..10 {
            let t = line.t + (i + 1) * 100 * MS;
            if let Some(trip) = w.on_sample(&sample(line.sequence + i + 1, t, 0.53), t) {
                tripped = Some((i, trip));
                break;
            }
        }
        let (i, trip) = tripped.expect("a value frozen on a noisy line trips");
        assert_eq!((i, trip.cause), (4, StopCause::StuckSensor));
    }

    #[test]
    fn a_quiet_board_with_a_counter_is_stuck_when_its_counter_stops() {
        let mut w = Watchdog::new(LIMITS, 0);
        assert_eq!(w.on_sensor_check(true, 0), None);
        w.limits.stale_after_ns = 300 * MS;
        let counted = |sequence: u64, counter: u64, t: u64| ForceSample {
            device_counter: counter,
            ..sample(sequence, t, 0.0)
        };
        // 10 Hz, 0.00 for ever, but counting.
        for i in 1..=50 {
            let t = i * 100 * MS;
            assert_eq!(w.on_sample(&counted(i, 1000 + i, t), t), None);
        }
        assert_eq!(w.on_clear_request(Role::Controller, 5000 * MS), Ok(()));
        assert!(w.line_kind().counted);
        // The board repeats its last line: the counter stands still.
        let trip = w
            .on_sample(&counted(51, 1050, 5100 * MS), 5100 * MS)
            .unwrap();
        assert_eq!(
            (trip.cause, trip.at_ns),
            (StopCause::StuckSensor, 5100 * MS)
        );
        assert_eq!(
            w.on_clear_request(Role::Controller, 5100 * MS),
            Err(ClearRefusal::SensorStuck)
        );
        for i in 52..=60 {
            let t = i * 100 * MS;
            assert_eq!(w.on_sample(&counted(i, 1000 + i, t), t), None);
        }
        assert_eq!(
            w.on_clear_request(Role::Controller, 6000 * MS),
            Ok(()),
            "counting again"
        );
    }

    #[test]
    fn changing_readings_are_never_stuck() {
        let (mut w, mut line) = armed();
        for i in 0..5000u64 {
            // Mostly equal, changing by the smallest step now and then.
            let force_n = if i % 90 == 0 {
                2.0 + f64::EPSILON * 2.0
            } else {
                2.0
            };
            assert_eq!(line.send(&mut w, force_n), None, "sample {i}");
        }
        assert_eq!(w.state(), State::Armed);
    }

    #[test]
    fn a_gone_sensor_latches_when_seen() {
        let (mut w, _) = armed();
        assert_eq!(w.on_sensor_check(true, 300 * MS), None);
        let trip = w.on_sensor_check(false, 301 * MS).unwrap();
        assert_eq!(
            trip,
            Trip {
                cause: StopCause::SensorGone,
                force_n: 0.0,
                at_ns: 301 * MS
            }
        );
    }

    #[test]
    fn a_sensor_never_seen_is_gone_and_the_startup_cause_stays() {
        let mut w = Watchdog::new(LIMITS, 0);
        assert_eq!(w.on_sensor_check(false, MS), None);
        assert_eq!(cause(&w), Some(StopCause::Startup));
        let mut line = Line::new();
        line.calm(&mut w, 300);
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::SensorGone)
        );
    }

    #[test]
    fn a_latch_keeps_its_first_cause() {
        let (mut w, mut line) = armed();
        let first = line.send(&mut w, 12.0).unwrap();
        assert_eq!(line.send(&mut w, f64::NAN), None);
        line.sequence += 100;
        assert_eq!(line.send(&mut w, 1.0), None);
        assert_eq!(w.on_tick(line.t + 10 * LIMITS.stale_after_ns), None);
        assert_eq!(w.on_sensor_check(false, line.t + 1), None);
        assert_eq!(w.state(), State::Latched(first));
    }

    #[test]
    fn a_clear_is_refused_when_not_latched() {
        let (mut w, line) = armed();
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::NotLatched)
        );
        assert_eq!(w.state(), State::Armed);
    }

    #[test]
    fn a_clear_is_refused_while_the_sensor_is_gone() {
        let (mut w, mut line) = started();
        line.calm(&mut w, 250);
        assert_eq!(w.on_sensor_check(false, line.t), None);
        line.calm(&mut w, 250);
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::SensorGone)
        );
        assert_eq!(cause(&w), Some(StopCause::Startup));
    }

    #[test]
    fn a_clear_is_refused_without_fresh_samples() {
        let (mut w, mut line) = started();
        assert_eq!(
            w.on_clear_request(Role::Controller, 0),
            Err(ClearRefusal::NoSamples)
        );
        line.calm(&mut w, 250);
        let late = line.t + LIMITS.stale_after_ns + 1;
        assert_eq!(
            w.on_clear_request(Role::Controller, late),
            Err(ClearRefusal::NoSamples)
        );
        assert_eq!(cause(&w), Some(StopCause::Startup));
    }

    #[test]
    fn a_clear_is_refused_while_the_force_is_high() {
        let (mut w, mut line) = started();
        line.calm(&mut w, 250);
        assert_eq!(line.send(&mut w, 5.0), None);
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::ForceTooHigh)
        );
        let (mut w, mut line) = started();
        line.calm(&mut w, 250);
        assert_eq!(line.send(&mut w, 60.0), None, "already latched");
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::ForceTooHigh)
        );
        assert_eq!(cause(&w), Some(StopCause::Startup));
    }

    #[test]
    fn a_clear_is_refused_before_the_dwell() {
        let (mut w, mut line) = started();
        line.calm(&mut w, 150);
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::DwellNotMet)
        );
        assert!(w.is_latched());
    }

    #[test]
    fn a_clear_is_granted_once_calm_for_the_dwell() {
        let (mut w, mut line) = started();
        line.calm(&mut w, 1);
        let since = line.t;
        assert_eq!(w.calm_since_ns(), Some(since));
        line.calm(&mut w, 199);
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::DwellNotMet)
        );
        line.calm(&mut w, 1);
        assert_eq!(line.t, since + LIMITS.release_dwell_ns);
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));
        assert_eq!(w.state(), State::Armed);
    }

    #[test]
    fn the_calm_is_reset_by_a_spike_a_gap_or_an_invalid_sample() {
        type Upset = fn(&mut Watchdog, &mut Line);
        let upsets: [(&str, Upset); 6] = [
            ("spike below F_T", |w, line| {
                assert_eq!(line.send(w, 7.0), None);
            }),
            ("spike above F_T", |w, line| {
                assert_eq!(line.send(w, 30.0), None);
            }),
            ("gap", |w, line| {
                line.t += LIMITS.stale_after_ns + MS;
                assert_eq!(line.send(w, 1.0), None);
            }),
            ("not a number", |w, line| {
                assert_eq!(line.send(w, f64::NAN), None);
            }),
            ("sequence jump", |w, line| {
                line.sequence += LIMITS.max_sequence_gap + 1;
                assert_eq!(line.send(w, 1.0), None);
            }),
            ("sensor gone", |w, line| {
                assert_eq!(w.on_sensor_check(false, line.t), None);
                assert_eq!(w.on_sensor_check(true, line.t), None);
            }),
        ];
        for (name, upset) in upsets {
            let (mut w, mut line) = started();
            line.calm(&mut w, 150);
            upset(&mut w, &mut line);
            line.calm(&mut w, 150);
            assert_eq!(
                w.on_clear_request(Role::Controller, line.t),
                Err(ClearRefusal::DwellNotMet),
                "{name}"
            );
            line.calm(&mut w, 60);
            assert_eq!(
                w.on_clear_request(Role::Controller, line.t),
                Ok(()),
                "{name}"
            );
        }
    }

    #[test]
    fn a_stale_line_while_latched_refuses_and_resets_the_calm() {
        let (mut w, mut line) = started();
        line.calm(&mut w, 150);
        line.t += 500 * MS;
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::NoSamples)
        );
        line.calm(&mut w, 150);
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::DwellNotMet)
        );
    }

    #[test]
    fn after_a_stuck_trip_the_clear_names_the_stuck_sensor_until_the_reading_changes() {
        let (mut w, mut line) = armed();
        let trip = (0..200).find_map(|_| line.send(&mut w, 1.0)).unwrap();
        assert_eq!(trip.cause, StopCause::StuckSensor);
        for _ in 0..400 {
            assert_eq!(line.send(&mut w, 1.0), None);
        }
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::SensorStuck)
        );
        assert_eq!(
            w.on_withdraw_request(line.t),
            Err(ClearRefusal::SensorStuck),
            "no motion on a stuck sensor's word"
        );
        line.calm(&mut w, 210);
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));
    }

    /// Latched at F_T with the brush snagged: the pull stays at 6 N.
    fn snagged() -> (Watchdog, Line) {
        let (mut w, mut line) = armed();
        line.send(&mut w, 10.5).unwrap();
        for i in 0..300 {
            assert_eq!(line.send(&mut w, 6.0 - 0.01 * f64::from(i % 3)), None);
        }
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::ForceTooHigh)
        );
        (w, line)
    }

    #[test]
    fn a_snagged_brush_may_be_withdrawn_while_the_pull_falls() {
        let (mut w, mut line) = snagged();
        assert!(!w.is_withdrawing());
        assert_eq!(w.on_withdraw_request(line.t), Ok(()));
        assert!(w.is_withdrawing() && w.is_latched());
        // Backing out: the pull falls, with noise below the allowance.
        for i in 0..600 {
            let pull = 6.0 - 0.01 * f64::from(i) + 0.1 * f64::from(i % 2);
            assert_eq!(line.send(&mut w, pull.max(0.0)), None, "sample {i}");
        }
        assert!(w.is_withdrawing(), "still allowed");
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));
        assert!(!w.is_withdrawing(), "a clear ends the withdrawal");
    }

    #[test]
    fn a_rising_pull_ends_the_withdrawal_with_a_stop() {
        let (mut w, mut line) = snagged();
        assert_eq!(w.on_withdraw_request(line.t), Ok(()));
        for _ in 0..50 {
            assert_eq!(line.send(&mut w, 5.0), None);
        }
        assert_eq!(line.send(&mut w, 5.25), None, "within the allowance");
        let trip = line.send(&mut w, 5.26).unwrap();
        assert_eq!((trip.cause, trip.force_n), (StopCause::PullRose, 5.26));
        assert!(!w.is_withdrawing());
        assert_eq!(line.send(&mut w, 5.5), None, "once");
        assert!(
            matches!(
                w.state(),
                State::Latched(Trip {
                    cause: StopCause::ForceThreshold,
                    ..
                })
            ),
            "the latch keeps its first cause"
        );
    }

    #[test]
    fn a_withdrawal_ends_on_any_fault_and_needs_a_trusted_reading() {
        let (mut w, line) = snagged();
        assert_eq!(w.on_withdraw_request(line.t), Ok(()));
        let trip = w.on_tick(line.t + LIMITS.stale_after_ns + 1).unwrap();
        assert_eq!(trip.cause, StopCause::StaleSamples);
        assert!(!w.is_withdrawing());

        let (mut w, mut line) = snagged();
        assert_eq!(w.on_withdraw_request(line.t), Ok(()));
        assert_eq!(
            line.send(&mut w, f64::NAN).unwrap().cause,
            StopCause::InvalidSample
        );
        assert_eq!(w.on_withdraw_request(line.t), Err(ClearRefusal::NoSamples));
        assert_eq!(line.send(&mut w, 5.9), None);
        assert_eq!(
            w.on_withdraw_request(line.t),
            Ok(()),
            "asked again on a valid reading"
        );
        assert_eq!(
            w.on_sensor_check(false, line.t).unwrap().cause,
            StopCause::SensorGone
        );
        assert_eq!(w.on_withdraw_request(line.t), Err(ClearRefusal::SensorGone));

        let (mut w, mut line) = snagged();
        assert_eq!(line.send(&mut w, 10.0), None);
        assert_eq!(
            w.on_withdraw_request(line.t),
            Err(ClearRefusal::ForceTooHigh)
        );
        let (mut w, line) = armed();
        assert_eq!(w.on_withdraw_request(line.t), Err(ClearRefusal::NotLatched));
    }

    #[test]
    fn a_restarted_sensor_while_latched_becomes_the_new_baseline() {
        let (mut w, mut line) = armed();
        line.send(&mut w, 11.0).unwrap();
        line.calm(&mut w, 100);
        line.restart();
        line.calm(&mut w, 150);
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::DwellNotMet),
            "the calm starts again with the restarted sensor"
        );
        line.calm(&mut w, 60);
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));
        assert_eq!(line.sequence, 210);
    }

    #[test]
    fn after_a_clear_the_sequence_is_checked_from_the_new_baseline() {
        let (mut w, mut line) = armed();
        line.send(&mut w, 11.0).unwrap();
        let old = line.sequence;
        line.restart();
        line.calm(&mut w, 250);
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));
        line.calm(&mut w, 10);
        // The old sensor's numbering is now a jump far beyond the gap.
        let trip = w
            .on_sample(&sample(old + 1, line.t + MS, 1.0), line.t + MS)
            .unwrap();
        assert_eq!(trip.cause, StopCause::InvalidSample);

        let (mut w, mut line) = armed();
        line.send(&mut w, 11.0).unwrap();
        line.restart();
        line.calm(&mut w, 250);
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));
        // Once armed, a second restart is invalid again.
        line.restart();
        let trip = line.send(&mut w, 1.0).unwrap();
        assert_eq!(trip.cause, StopCause::InvalidSample);
    }

    #[test]
    fn a_restart_while_armed_trips_then_serves_as_baseline() {
        let (mut w, mut line) = armed();
        line.restart();
        let trip = line.send(&mut w, 1.0).unwrap();
        assert_eq!(trip.cause, StopCause::InvalidSample);
        line.calm(&mut w, 250);
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));
    }

    #[test]
    fn the_longest_gap_between_valid_samples_is_kept() {
        let (mut w, mut line) = armed();
        line.t += 7 * MS;
        line.calm(&mut w, 1);
        line.t += 3 * MS;
        line.calm(&mut w, 1);
        assert_eq!(w.longest_gap_ns(), 8 * MS);
    }

    #[test]
    fn the_operators_stop_latches_at_once_and_only_the_operator_clears_it() {
        let (mut w, mut line) = armed();
        let trip = w.on_stop_request(StopCause::OperatorStop, line.t).unwrap();
        assert_eq!((trip.cause, trip.at_ns), (StopCause::OperatorStop, line.t));
        line.calm(&mut w, 250);
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::OperatorClears)
        );
        assert_eq!(
            w.on_withdraw_request(line.t),
            Err(ClearRefusal::OperatorClears)
        );
        assert_eq!(cause(&w), Some(StopCause::OperatorStop));
        // The operator's clear follows the usual rules: the pull must be calm.
        line.send(&mut w, 6.0);
        assert_eq!(
            w.on_clear_request(Role::Operator, line.t),
            Err(ClearRefusal::ForceTooHigh)
        );
        line.calm(&mut w, 250);
        assert_eq!(w.on_clear_request(Role::Operator, line.t), Ok(()));
        assert_eq!(w.state(), State::Armed);
    }

    #[test]
    fn a_stop_a_person_must_clear_takes_the_place_of_another_latch() {
        let (mut w, mut line) = armed();
        line.send(&mut w, 11.0).unwrap();
        let trip = w.on_stop_request(StopCause::ArmAlarm, line.t).unwrap();
        assert_eq!(trip.cause, StopCause::ArmAlarm);
        // The first cause a person must clear stays.
        assert_eq!(w.on_stop_request(StopCause::OperatorStop, line.t), None);
        assert_eq!(cause(&w), Some(StopCause::ArmAlarm));
        line.calm(&mut w, 250);
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::OperatorClears)
        );
    }

    #[test]
    fn a_stop_request_naming_another_cause_latches_as_the_operators() {
        let (mut w, line) = armed();
        let trip = w
            .on_stop_request(StopCause::ForceThreshold, line.t)
            .unwrap();
        assert_eq!(trip.cause, StopCause::OperatorStop);
    }

    #[test]
    fn a_restarted_watchdog_on_a_frozen_line_grants_no_clear_and_no_leave() {
        // The line froze before this watchdog started: one line repeated.
        let (mut w, mut line) = started();
        for _ in 0..2000 {
            assert_eq!(line.send(&mut w, 1.234), None, "no evidence to trip on");
        }
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::LoadCellUnproven)
        );
        assert_eq!(
            w.on_clear_request(Role::Operator, line.t),
            Err(ClearRefusal::LoadCellUnproven)
        );
        assert_eq!(
            w.on_withdraw_request(line.t),
            Err(ClearRefusal::LoadCellUnproven)
        );
        // It converts again: the calm it showed counts once it has changed.
        line.calm(&mut w, 2);
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));
    }

    #[test]
    fn a_quiet_board_shows_life_by_its_counter_or_its_first_change() {
        // Two decimals over 2 mN at rest: 0.00 for ever.
        let (mut w, mut line) = started();
        for _ in 0..2000 {
            assert_eq!(line.send(&mut w, 0.0), None);
        }
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::LoadCellUnproven)
        );
        assert_eq!(line.send(&mut w, 0.01), None);
        assert_eq!(line.send(&mut w, 0.0), None);
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));

        // The same board with its counter: alive from its second sample.
        let (mut w, mut line) = started();
        for _ in 0..300 {
            line.sequence += 1;
            line.t += MS;
            let mut reading = sample(line.sequence, line.t, 0.0);
            reading.device_counter = line.sequence;
            assert_eq!(w.on_sample(&reading, line.t), None);
        }
        assert_eq!(w.on_clear_request(Role::Controller, line.t), Ok(()));
    }

    #[test]
    fn a_stopped_withdrawal_is_not_tried_again_until_the_operator_clears() {
        let (mut w, mut line) = snagged();
        assert_eq!(w.on_withdraw_request(line.t), Ok(()));
        assert_eq!(line.send(&mut w, 6.0), None);
        let trip = line.send(&mut w, 6.3).unwrap();
        assert_eq!(trip.cause, StopCause::PullRose);
        // A restarted controller asks again: no second leave, at any pull.
        for pull in [6.3, 5.9, 9.0] {
            assert_eq!(line.send(&mut w, pull), None);
            assert_eq!(
                w.on_withdraw_request(line.t),
                Err(ClearRefusal::WithdrawalStopped),
                "{pull} N"
            );
        }
        // A person frees the brush: the pull is calm, but only the operator clears.
        line.calm(&mut w, 250);
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::WithdrawalStopped)
        );
        assert_eq!(
            w.on_withdraw_request(line.t),
            Err(ClearRefusal::WithdrawalStopped)
        );
        assert_eq!(w.on_clear_request(Role::Operator, line.t), Ok(()));
        // A new snag after the operator's clear may be withdrawn again.
        line.send(&mut w, 10.5).unwrap();
        for i in 0..300 {
            assert_eq!(line.send(&mut w, 6.0 - 0.01 * f64::from(i % 3)), None);
        }
        assert_eq!(w.on_withdraw_request(line.t), Ok(()));
    }

    #[test]
    fn the_operators_clear_of_a_stopped_withdrawal_waits_for_a_calm_pull() {
        let (mut w, mut line) = snagged();
        assert_eq!(w.on_withdraw_request(line.t), Ok(()));
        line.send(&mut w, 6.6).unwrap();
        assert_eq!(
            w.on_clear_request(Role::Operator, line.t),
            Err(ClearRefusal::ForceTooHigh)
        );
        assert_eq!(
            w.on_withdraw_request(line.t),
            Err(ClearRefusal::WithdrawalStopped),
            "a refused clear keeps the stopped withdrawal"
        );
    }

    #[test]
    fn a_restarted_watchdog_that_remembers_a_stopped_withdrawal_gives_no_leave() {
        // Snagged when the watchdog restarted: with no memory, a leave.
        let (mut w, mut line) = started();
        for i in 0..300 {
            assert_eq!(line.send(&mut w, 6.0 - 0.01 * f64::from(i % 3)), None);
        }
        assert_eq!(w.on_withdraw_request(line.t), Ok(()));
        // Remembering its predecessor's stopped withdrawal: none, and only
        // the operator clears.
        let (mut w, mut line) = started();
        w.remember_stopped_withdrawal();
        for i in 0..300 {
            assert_eq!(line.send(&mut w, 6.0 - 0.01 * f64::from(i % 3)), None);
        }
        assert_eq!(
            w.on_withdraw_request(line.t),
            Err(ClearRefusal::WithdrawalStopped)
        );
        assert!(!w.is_withdrawing() && w.withdrawal_held());
        line.calm(&mut w, 300);
        assert_eq!(
            w.on_clear_request(Role::Controller, line.t),
            Err(ClearRefusal::WithdrawalStopped)
        );
        assert_eq!(w.on_clear_request(Role::Operator, line.t), Ok(()));
        assert!(!w.withdrawal_held());
    }

    #[test]
    fn the_dwell_counts_only_to_the_last_calm_sample() {
        // 10 Hz, with the staleness bound of three periods.
        let limits = Limits {
            stale_after_ns: 300 * MS,
            ..LIMITS
        };
        let mut w = Watchdog::new(limits, 0);
        assert_eq!(w.on_sensor_check(true, 0), None);
        let mut t = 0;
        for sequence in 1..=2 {
            t += 100 * MS;
            let force_n = 1.0 + 0.01 * sequence as f64;
            assert_eq!(w.on_sample(&sample(sequence, t, force_n), t), None);
        }
        // One calm period, then 200 ms of silence, still fresh.
        let asked = t + 200 * MS;
        assert_eq!(
            w.on_clear_request(Role::Controller, asked),
            Err(ClearRefusal::DwellNotMet)
        );
        for sequence in 3..=4 {
            t += 100 * MS;
            assert_eq!(w.on_sample(&sample(sequence, t, 1.0), t), None);
        }
        // Calm samples over 300 ms now.
        assert_eq!(w.on_clear_request(Role::Controller, t), Ok(()));
    }

    #[test]
    fn the_operators_stop_ends_a_withdrawal() {
        let (mut w, mut line) = armed();
        line.send(&mut w, 11.0).unwrap();
        line.send(&mut w, 4.0);
        assert_eq!(w.on_withdraw_request(line.t), Ok(()));
        assert!(w.is_withdrawing());
        w.on_stop_request(StopCause::OperatorStop, line.t).unwrap();
        assert!(!w.is_withdrawing());
    }
}
