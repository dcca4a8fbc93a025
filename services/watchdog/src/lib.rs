//! The watchdog: subscribes to the force samples directly (never through the
//! controller) and latches a STOP the moment a sample reaches F_T, a sample
//! is invalid, the readings freeze, samples stop arriving or the sensor
//! process is gone. It starts latched, and clears only when asked and only
//! once the force has been calm for the dwell time.
//!
//! This crate holds the decision ([`decision`]) and its loop (here) and
//! nothing else: its binary links no image, camera or controller code.
//!
//! The loop publishes the [`SafetyState`] on every change, on every answer
//! to a clear request and at `watchdog.publish_hz` regardless (that steady
//! publication is the heartbeat the arm bridge watches), and rings
//! [`ipc::STOP_EVENT`] right after publishing a newly latched STOP. A state
//! is published only once every sample that arrived before it was judged,
//! and is stamped with the time of that judgement.
//!
//! A withdrawal stopped by a rising pull is kept on disk ([`memory`]), so
//! that a restart holds the STOP for the operator as its predecessor did.
//!
//! Where the arm has a force estimate of its own (a Franka FR3), it is a
//! second source ([`second`]): either at F_T is a STOP, and the two
//! disagreeing beyond `franka.disagreement_n` is one of its own.
//!
//! Whether the sensor process is alive is looked at on a thread of its own
//! ([`liveness`]): iceoryx2's cleanup of a dead node can block for seconds,
//! and it must never delay a sample's judgement.

pub mod decision;
pub mod liveness;
pub mod memory;
pub mod second;
pub mod stuck;

use std::error::Error;
use std::time::Duration;

use detangle_shared::clock;
use detangle_shared::config::{ArmFamily, WaitMode};
use detangle_shared::ipc::{self, Service};
use detangle_shared::messages::{
    ClearRefusal, ClearRequest, ForceSample, Role, SafetyState, Stamp, Stamper, StopCause,
    StopRequest,
};
use detangle_shared::process::Context;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use decision::{Limits, State, Trip, Watchdog};
use liveness::Liveness;
use memory::Memory;
use second::SecondSource;
use stuck::{LineKind, Readings};

/// Longest a WaitSet wait lasts before the loop looks at the shutdown flag.
const MAX_WAIT: Duration = Duration::from_millis(50);

/// Runs the watchdog until shutdown.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    let mut watch = Watch::open(ctx)?;
    let limits = *watch.watchdog.limits();
    tracing::info!(
        pain_threshold_n = limits.pain_threshold_n,
        release_n = limits.release_n,
        stale_after_ms = limits.stale_after_ns as f64 / 1e6,
        wait_mode = ?ctx.config.ipc.wait_mode,
        "watching, latched until cleared"
    );
    watch.step(Due {
        publish: true,
        sensor_check: true,
    });
    match ctx.config.ipc.wait_mode {
        WaitMode::Event => wait_for_events(ctx, &mut watch)?,
        WaitMode::Spin => spin(ctx, &mut watch),
    }
    watch.liveness.stop();
    tracing::info!(
        longest_gap_ms = watch.watchdog.longest_gap_ns() as f64 / 1e6,
        stale_after_ms = limits.stale_after_ns as f64 / 1e6,
        latched = watch.watchdog.is_latched(),
        "watchdog done"
    );
    Ok(())
}

/// Event mode: sleep in a WaitSet until the sensor rings [`ipc::FORCE_EVENT`],
/// a requester rings [`ipc::REQUEST_EVENT`], the samples' ring stays away
/// for the staleness bound, or a timer is due.
fn wait_for_events(ctx: &mut Context, watch: &mut Watch) -> Result<(), Box<dyn Error>> {
    let listener = ipc::listener(&ctx.node, &ipc::FORCE_EVENT)?;
    let requests = ipc::listener(&ctx.node, &ipc::REQUEST_EVENT)?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Service>()?;
    let stale_after = Duration::from_nanos(watch.watchdog.limits().stale_after_ns);
    let samples = waitset.attach_deadline(&listener, stale_after)?;
    let requested = waitset.attach_notification(&requests)?;
    let publish_timer = waitset.attach_interval(watch.publish_every)?;
    let check_timer = waitset.attach_interval(watch.check_every)?;
    while !ctx.shutdown.requested() {
        let mut due = Due::default();
        waitset.wait_and_process_once_with_timeout(
            |id| {
                // Consume the rings, or the WaitSet wakes again at once.
                for (attachment, events) in [(&samples, &listener), (&requested, &requests)] {
                    if id.has_event_from(attachment)
                        && let Err(e) = events.try_wait(|_| {})
                    {
                        tracing::warn!(error = ?e, "draining an event failed");
                    }
                }
                due.publish |= id.has_event_from(&publish_timer);
                due.sensor_check |= id.has_event_from(&check_timer);
                CallbackProgression::Continue
            },
            MAX_WAIT,
        )?;
        watch.step(due);
        ctx.heartbeat.tick();
    }
    Ok(())
}

/// Spin mode: poll without sleeping, for a reserved core. It yields each
/// turn so that on a machine without one the other processes still run.
fn spin(ctx: &mut Context, watch: &mut Watch) {
    let publish_every = watch.publish_every.as_nanos() as u64;
    let check_every = watch.check_every.as_nanos() as u64;
    let start = clock::now_ns();
    let (mut next_publish, mut next_check) = (start + publish_every, start + check_every);
    while !ctx.shutdown.requested() {
        let now = clock::now_ns();
        let due = Due {
            publish: now >= next_publish,
            sensor_check: now >= next_check,
        };
        if due.publish {
            next_publish = now + publish_every;
        }
        if due.sensor_check {
            next_check = now + check_every;
        }
        watch.step(due);
        ctx.heartbeat.tick();
        std::hint::spin_loop();
        std::thread::yield_now();
    }
}

/// Which timers ran out since the last step.
#[derive(Debug, Default, Clone, Copy)]
struct Due {
    publish: bool,
    sensor_check: bool,
}

/// The last clear request answered.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
struct Answer {
    request: u64,
    refusal: Option<ClearRefusal>,
}

/// The decision and its ports.
struct Watch {
    watchdog: Watchdog,
    forces: Subscriber<Service, ForceSample, ()>,
    /// The arm's own force estimate, where the arm has one.
    arm_forces: Option<Subscriber<Service, ForceSample, ()>>,
    second: SecondSource,
    clears: Subscriber<Service, ClearRequest, ()>,
    stop_requests: Subscriber<Service, StopRequest, ()>,
    safety: Publisher<Service, SafetyState, ()>,
    stop: Notifier<Service>,
    stamper: Stamper,
    answer: Answer,
    liveness: Liveness,
    /// What the load cell's line was last known to be like.
    line: LineKind,
    /// A stopped withdrawal, kept across restarts.
    memory: Memory,
    /// When every sample received so far was last judged.
    judged_ns: u64,
    publish_every: Duration,
    check_every: Duration,
}

impl Watch {
    fn open(ctx: &Context) -> Result<Watch, Box<dyn Error>> {
        let config = &ctx.config;
        let check_every = Duration::from_secs_f64(config.watchdog.sensor_check_ms / 1e3);
        let now = clock::now_ns();
        let mut watchdog = Watchdog::new(Limits::from_config(config), now);
        let memory = Memory::open(std::path::Path::new(&config.ipc.root_path));
        if memory.held() {
            tracing::warn!(
                "a withdrawal stopped by a rising pull before this start holds the STOP: no leave, \
                 and only the operator clears it"
            );
            watchdog.remember_stopped_withdrawal();
        }
        Ok(Watch {
            watchdog,
            memory,
            forces: ipc::subscriber(&ctx.node, &ipc::FORCE)?,
            arm_forces: match config.arm.family {
                ArmFamily::Franka => Some(ipc::subscriber(&ctx.node, &ipc::ARM_FORCE)?),
                ArmFamily::Grbl => None,
            },
            second: SecondSource::new(
                config.session.pain_threshold_n,
                config.franka.disagreement_n,
            ),
            clears: ipc::subscriber(&ctx.node, &ipc::CLEAR_REQUEST)?,
            stop_requests: ipc::subscriber(&ctx.node, &ipc::STOP_REQUEST)?,
            safety: ipc::publisher(&ctx.node, &ipc::SAFETY)?,
            stop: ipc::notifier(&ctx.node, &ipc::STOP_EVENT)?,
            stamper: Stamper::default(),
            answer: Answer::default(),
            liveness: liveness::spawn(
                &config.ipc,
                format!("detangle-{}", Role::Sensor.name()),
                check_every,
            )?,
            line: LineKind {
                counted: false,
                readings: Readings::Unknown,
            },
            judged_ns: now,
            publish_every: Duration::from_secs_f64(1.0 / config.watchdog.publish_hz),
            check_every,
        })
    }

    /// One look at everything: the stop requests, the samples that
    /// arrived, the staleness bound, the sensor's liveness (when due, as the
    /// liveness thread last saw it), the clear requests, the periodic
    /// publication (when due).
    fn step(&mut self, due: Due) {
        while let Ok(Some(request)) = self.stop_requests.receive() {
            let request = *request.payload();
            self.judged_ns = clock::now_ns();
            let trip = self
                .watchdog
                .on_stop_request(request.cause, request.stamp.timestamp_ns);
            if let Some(trip) = trip {
                self.latched(trip);
            }
            tracing::warn!(
                requester = request.requester.name(),
                cause = request.cause.describe(),
                "STOP requested"
            );
        }
        self.judge_samples();
        let line = self.watchdog.line_kind();
        if line != self.line {
            if line.readings == Readings::Quiet && !line.counted {
                tracing::warn!(
                    "the load cell repeats its readings and sends no counter: a frozen board cannot be told from a quiet one (a format with the board's counter can)"
                );
            } else {
                tracing::info!(?line, "the load cell's line, for the stuck test");
            }
            self.line = line;
        }
        if due.sensor_check
            && let Some(alive) = self.liveness.alive()
            && let Some(trip) = self.watchdog.on_sensor_check(alive, self.judged_ns)
        {
            self.latched(trip);
        }
        loop {
            let request = match self.clears.receive() {
                Ok(Some(request)) => *request.payload(),
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(error = ?e, "receiving clear requests failed");
                    break;
                }
            };
            self.answer(&request);
        }
        if due.publish {
            self.publish();
        }
        self.memory.keep(self.watchdog.withdrawal_held());
    }

    /// Judges every sample received, then the staleness bound at the time
    /// that ends; that time is the stamp of what is published next.
    fn judge_samples(&mut self) {
        loop {
            let sample = match self.forces.receive() {
                Ok(Some(sample)) => *sample.payload(),
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(error = ?e, "receiving force samples failed");
                    break;
                }
            };
            let now = clock::now_ns();
            if let Some(trip) = self.watchdog.on_sample(&sample, now) {
                // A STOP goes out at once, stamped when it was judged.
                self.judged_ns = now;
                self.latched(trip);
            }
            // Kept for the second source's comparison, after the stop path.
            self.second.on_cell(&sample);
        }
        while let Some(Ok(Some(sample))) = self.arm_forces.as_ref().map(|s| s.receive()) {
            let sample = *sample.payload();
            if let Some((cause, force_n)) = self.second.on_arm(&sample)
                && let Some(trip) =
                    self.watchdog
                        .on_second_source(cause, force_n, sample.stamp.timestamp_ns)
            {
                self.judged_ns = clock::now_ns();
                tracing::warn!(force_n, "the arm's force estimate calls for a STOP");
                self.latched(trip);
            }
        }
        self.judged_ns = clock::now_ns();
        if let Some(trip) = self.watchdog.on_tick(self.judged_ns) {
            self.latched(trip);
        }
    }

    /// Publishes a newly latched STOP and rings the stop event, nothing in
    /// between; then gives up the CPU once, so that an arm stop thread
    /// woken onto this core runs before the log line is written.
    fn latched(&mut self, trip: Trip) {
        self.publish();
        ipc::notify(&self.stop);
        std::thread::yield_now();
        tracing::warn!(
            cause = trip.cause.describe(),
            force_n = trip.force_n,
            latency_us = clock::since_ns(trip.at_ns) / 1000,
            "STOP latched"
        );
    }

    fn answer(&mut self, request: &ClearRequest) {
        // Judged on every sample that arrived before the request was read.
        self.judge_samples();
        let result = if request.withdraw {
            self.watchdog.on_withdraw_request(self.judged_ns)
        } else {
            self.watchdog
                .on_clear_request(request.requester, self.judged_ns)
        };
        let asked = if request.withdraw {
            "withdrawal"
        } else {
            "clear"
        };
        self.answer = Answer {
            request: request.stamp.sequence,
            refusal: result.err(),
        };
        self.publish();
        match result {
            Ok(()) => tracing::info!(
                request = request.stamp.sequence,
                requester = request.requester.name(),
                asked,
                "granted"
            ),
            Err(refusal) => tracing::info!(
                request = request.stamp.sequence,
                requester = request.requester.name(),
                asked,
                reason = refusal.describe(),
                "refused"
            ),
        }
    }

    /// Publishes the state as judged at `judged_ns`.
    fn publish(&mut self) {
        let state = safety_state(
            self.watchdog.state(),
            self.watchdog.is_withdrawing(),
            self.answer,
            self.stamper.stamp_at(self.judged_ns),
        );
        ipc::send(&self.safety, state);
    }
}

/// What the watchdog publishes for `state`, with whether a withdrawal is
/// allowed and the last answer to a request.
fn safety_state(state: State, withdrawing: bool, answer: Answer, stamp: Stamp) -> SafetyState {
    let (latched, trip) = match state {
        State::Armed => (false, None),
        State::Latched(trip) => (true, Some(trip)),
    };
    SafetyState {
        stamp,
        latched,
        cause: trip.map_or(StopCause::None, |t| t.cause),
        force_n: trip.map_or(0.0, |t| t.force_n),
        sample_timestamp_ns: trip.map_or(0, |t| t.at_ns),
        clear_request: answer.request,
        clear_refusal: answer.refusal.unwrap_or(ClearRefusal::None),
        withdraw_allowed: latched && withdrawing,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STAMP: Stamp = Stamp {
        timestamp_ns: 5,
        sequence: 3,
    };

    #[test]
    fn armed_maps_to_no_stop() {
        let state = safety_state(State::Armed, false, Answer::default(), STAMP);
        assert_eq!(
            state,
            SafetyState {
                stamp: STAMP,
                latched: false,
                cause: StopCause::None,
                force_n: 0.0,
                sample_timestamp_ns: 0,
                clear_request: 0,
                clear_refusal: ClearRefusal::None,
                withdraw_allowed: false,
            }
        );
    }

    #[test]
    fn a_latch_carries_its_trip_and_the_last_answer() {
        let trip = Trip {
            cause: StopCause::ForceThreshold,
            force_n: 10.5,
            at_ns: 1234,
        };
        let answer = Answer {
            request: 9,
            refusal: Some(ClearRefusal::DwellNotMet),
        };
        let state = safety_state(State::Latched(trip), false, answer, STAMP);
        assert_eq!(
            state,
            SafetyState {
                stamp: STAMP,
                latched: true,
                cause: StopCause::ForceThreshold,
                force_n: 10.5,
                sample_timestamp_ns: 1234,
                clear_request: 9,
                clear_refusal: ClearRefusal::DwellNotMet,
                withdraw_allowed: false,
            }
        );
    }

    #[test]
    fn a_granted_clear_names_its_request_without_refusal() {
        let answer = Answer {
            request: 4,
            refusal: None,
        };
        let state = safety_state(State::Armed, false, answer, STAMP);
        assert_eq!(
            (state.latched, state.clear_request, state.clear_refusal),
            (false, 4, ClearRefusal::None)
        );
    }
}
