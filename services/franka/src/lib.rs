//! The arm bridge's Franka FR3 backend (`arm.family = "franka"`): the only
//! process that talks to the robot, through libfranka's network protocol
//! ([`protocol`], [`connection`]), with the GRBL bridge's contract
//! (docs/franka.md).
//!
//! One loop, paced by the robot: every millisecond it waits for the
//! robot's state, takes in the watchdog's safety state (through the GRBL
//! bridge's own [`StopDecider`]), the leases and the commands, and answers
//! with the next velocity command of the motion under way
//! ([`follower`]). A new STOP sends `StopMove` before anything else, so the
//! robot brakes with its own deceleration; the loop waits at most a
//! millisecond for the robot, so a STOP is carried out within one period
//! of reaching the bridge, and no velocity command follows it. At connect
//! the bridge sets Franka's collision thresholds at
//! `franka.collision_force_n`, under F_T: the robot's reflex is a second,
//! independent layer, and a reflex is asked of the watchdog as a STOP
//! ([`StopCause::ArmReflex`]). Franka's external force estimate is
//! published on [`ipc::ARM_FORCE`] beside the load cell's.

pub mod bridge;
pub mod connection;
pub mod follower;
pub mod protocol;
pub mod realtime;

use std::error::Error;
use std::time::{Duration, Instant};

use detangle_arm::stop::{Change, StopDecider, StopState};
use detangle_shared::clock;
use detangle_shared::ipc;
use detangle_shared::messages::{
    ForceSample, Role, SafetyState, Stamper, StopCause, StopReport, StopRequest,
};
use detangle_shared::process::Context;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use tracing::{error, info, warn};

use crate::bridge::{Bridge, Request};
use crate::connection::Connection;

/// Longest wait for the robot's state before the loop goes on without it.
const STATE_WAIT: Duration = Duration::from_millis(1);
/// The robot is lost after this long without a state.
const SILENT: Duration = Duration::from_millis(500);
/// Wait between attempts to connect.
const RETRY: Duration = Duration::from_millis(200);
/// How often the loop's periods are logged.
const REPORT_EVERY: Duration = Duration::from_secs(10);
/// Collision thresholds of the joints, newton metres: generous, so that
/// the Cartesian force is what trips (a brush pulls on the TCP).
const JOINT_THRESHOLDS_NM: [f64; 7] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];

/// Runs the Franka bridge until shutdown.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    let config = ctx.config.clone();
    let host = config.franka.hostname.clone();
    let leases = ipc::subscriber(&ctx.node, &ipc::LEASE)?;
    let commands = ipc::subscriber(&ctx.node, &ipc::STROKE_COMMAND)?;
    let safety = ipc::subscriber(&ctx.node, &ipc::SAFETY)?;
    let states = ipc::publisher(&ctx.node, &ipc::ARM_STATE)?;
    let forces = ipc::publisher(&ctx.node, &ipc::ARM_FORCE)?;
    let reports = ipc::publisher(&ctx.node, &ipc::STOP_REPORT)?;
    let stop_requests = ipc::publisher(&ctx.node, &ipc::STOP_REQUEST)?;
    let watchdog_request = ipc::notifier(&ctx.node, &ipc::REQUEST_EVENT)?;
    let mut stampers = (Stamper::default(), Stamper::default(), Stamper::default());
    realtime::raise(config.franka.realtime_priority);
    let mut decider = StopDecider::new((config.arm.watchdog_timeout_ms * 1e6) as u64);
    let mut stop = StopState::INITIAL;
    let mut bridge = Bridge::new(&config);
    let mut link: Option<Connection> = None;
    let mut last_state = Instant::now();
    let mut last_attempt: Option<Instant> = None;
    let mut periods = realtime::Periods::default();
    let mut last_report = Instant::now();
    let mut last_pass = Instant::now();
    info!(host, "Franka bridge starting");
    loop {
        if ctx.shutdown.requested() {
            if let Some(open) = link.as_mut() {
                let _ = open.send_with(protocol::stop_move);
            }
            return Ok(());
        }
        let Some(open) = link.as_mut() else {
            if last_attempt.is_some_and(|t| t.elapsed() < RETRY) {
                std::thread::sleep(STATE_WAIT);
            } else {
                last_attempt = Some(Instant::now());
                link = connect(&host, config.franka.collision_force_n);
                if link.is_some() {
                    last_state = Instant::now();
                    bridge.connected(clock::now_ns());
                }
            }
            take_safety(
                &safety,
                &mut decider,
                &mut stop,
                &mut bridge,
                None,
                &reports,
                &mut stampers.0,
            );
            for state in bridge.take_states() {
                ipc::send(&states, state);
            }
            continue;
        };
        let result = (|| -> Result<(), connection::LinkError> {
            let state = open.next_state(STATE_WAIT)?;
            take_safety(
                &safety,
                &mut decider,
                &mut stop,
                &mut bridge,
                Some(open),
                &reports,
                &mut stampers.0,
            );
            let now = clock::now_ns();
            ipc::drain(&leases, |lease| bridge.on_lease(lease, now));
            ipc::drain(&commands, |command| bridge.on_command(command, now));
            for answer in open.answers()? {
                bridge.on_answer(&answer, now);
            }
            if let Some(state) = state {
                last_state = Instant::now();
                if let Some(command) = bridge.on_state(state, now) {
                    open.send_command(&command)?;
                }
                let sample = ForceSample {
                    stamp: stampers.1.stamp_at(now),
                    force_n: state.force_n(),
                    device_counter: state.message_id,
                };
                ipc::send(&forces, sample);
            } else if last_state.elapsed() > SILENT {
                return Err(connection::LinkError::Silent {
                    host: open.host().to_string(),
                    ms: last_state.elapsed().as_millis(),
                });
            }
            send_requests(open, &mut bridge)
        })();
        if let Err(e) = result {
            error!(error = %e, "the link to the robot failed; reconnecting");
            link = None;
            bridge.disconnected(clock::now_ns());
        }
        for reflex in bridge.take_reflexes() {
            warn!(
                reflex,
                "asking the watchdog to latch a STOP for the robot's reflex"
            );
            let request = StopRequest {
                stamp: stampers.2.stamp(),
                requester: Role::Arm,
                cause: StopCause::ArmReflex,
            };
            ipc::send(&stop_requests, request);
            ipc::notify(&watchdog_request);
        }
        for state in bridge.take_states() {
            ipc::send(&states, state);
        }
        if link.is_some() {
            ctx.heartbeat.tick();
        }
        periods.record(last_pass.elapsed());
        last_pass = Instant::now();
        if last_report.elapsed() >= REPORT_EVERY {
            periods.report();
            last_report = Instant::now();
        }
    }
}

/// Opens the session and sets the collision thresholds; `None`, logged,
/// when the robot cannot be reached yet.
fn connect(host: &str, collision_force_n: f64) -> Option<Connection> {
    let opened = Connection::open(host).and_then(|mut link| {
        link.send_with(|id| {
            protocol::set_collision_behavior(id, collision_force_n, JOINT_THRESHOLDS_NM)
        })?;
        Ok(link)
    });
    match opened {
        Ok(link) => {
            info!(
                host,
                collision_force_n, "connected to the robot; collision thresholds set"
            );
            Some(link)
        }
        Err(e) => {
            warn!(error = %e, "cannot reach the robot yet; retrying");
            None
        }
    }
}

/// Takes in the watchdog's states and the time: a new STOP ends the
/// motion, `StopMove` is written at once and the STOP is reported.
fn take_safety(
    safety: &Subscriber<ipc::Service, SafetyState, ()>,
    decider: &mut StopDecider,
    stop: &mut StopState,
    bridge: &mut Bridge,
    mut link: Option<&mut Connection>,
    reports: &Publisher<ipc::Service, StopReport, ()>,
    stamper: &mut Stamper,
) {
    let mut changes = Vec::new();
    ipc::drain(safety, |state| {
        changes.push(decider.on_safety(state, clock::now_ns()))
    });
    changes.push(decider.on_time(clock::now_ns()));
    for change in changes {
        let trip = match change {
            Change::Same => continue,
            Change::Trip(trip) => Some(trip),
            Change::Cause => None,
        };
        if let Some(trip) = trip {
            stop.count += 1;
            stop.tripped = trip.cause;
        }
        stop.cause = decider.cause();
        stop.withdraw = decider.withdraw();
        let stopped = bridge.on_stop(*stop, clock::now_ns());
        let Some(trip) = trip else { continue };
        let written_ns = if stopped && let Some(open) = link.as_deref_mut() {
            match send_requests(open, bridge) {
                Ok(()) => Some(clock::now_ns()),
                Err(e) => {
                    error!(error = %e, "cannot send StopMove");
                    None
                }
            }
        } else {
            None
        };
        warn!(
            cause = trip.cause.describe(),
            stop_move = written_ns.is_some(),
            "STOP"
        );
        if let Some(written_ns) = written_ns {
            let report = StopReport {
                stamp: stamper.stamp(),
                cause: trip.cause,
                trigger_ns: trip.trigger_ns,
                latched_ns: trip.latched_ns,
                received_ns: trip.received_ns,
                written_ns,
                stop_byte: 0,
            };
            ipc::send(reports, report);
        }
    }
}

/// Sends the bridge's TCP requests, `StopMove` first.
fn send_requests(link: &mut Connection, bridge: &mut Bridge) -> Result<(), connection::LinkError> {
    let mut requests = bridge.take_requests();
    requests.sort_by_key(|r| *r != Request::StopMove);
    for request in requests {
        let id = link.send_with(|id| request.encode(id))?;
        if request == Request::Move {
            bridge.move_sent(id);
        }
    }
    Ok(())
}
