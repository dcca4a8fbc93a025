//! The arm bridge: the only process that talks to the arm, a GRBL 1.1
//! controller on a serial line.
//!
//! It turns each [`StrokeCommand`] from the controller into short absolute
//! jogs, streams them with flow control while the controller's [`Lease`]
//! holds, reports the arm's progress as
//! [`ArmState`](detangle_shared::messages::ArmState), and stops the arm the
//! moment the watchdog latches a STOP or falls silent.
//!
//! Two threads. The STOP thread ([`stop_thread`]) has its own iceoryx2 node
//! and nothing else to do: it waits on the watchdog and writes the stop byte
//! through a duplicate of the serial line ([`stop_link`]). The main loop
//! ([`run`]) owns the serial line and everything else, and follows the stop
//! thread's decision for the bookkeeping. An `ALARM:n` from the board in
//! service is published in the arm's state with its code, and asked of
//! the watchdog as a STOP with [`StopCause::ArmAlarm`], which only the
//! operator's `detangle clear` clears.
//!
//! The logic lives in plain structs with no IPC, each unit-tested on its own:
//! [`grbl`] (the protocol), [`board`] (the board's `$$` settings against
//! the configuration), [`homing`] (homing and the alarm lock at connect), [`plan`] (commands into jogs, and phases),
//! [`planner`] (the size of the board's planner, from its reports),
//! [`streamer`] (flow control), [`lease`] (motion permits), [`stop`] (when
//! to stop) and [`bridge`] (all of the main loop's decisions). [`link`] is
//! the serial line.

pub mod board;
pub mod bridge;
pub mod grbl;
pub mod homing;
pub mod lease;
pub mod link;
pub mod plan;
pub mod planner;
pub mod stop;
pub mod stop_link;
pub mod stop_thread;
pub mod streamer;

use std::error::Error;
use std::sync::Arc;
use std::time::{Duration, Instant};

use detangle_shared::clock;
use detangle_shared::ipc;
use detangle_shared::messages::{Lease, Role, Stamper, StopCause, StopRequest, StrokeCommand};
use detangle_shared::process::Context;
use tracing::{error, info, warn};

use crate::bridge::{ANSWER_TIMEOUT_NS, Bridge};
use crate::link::{Link, LinkError};
use crate::stop_link::StopLink;
use crate::stop_thread::{StopSettings, Watch};

/// First wait before reopening the serial line, doubled after each failure.
const FIRST_RETRY: Duration = Duration::from_millis(50);
/// Longest wait between attempts to open the serial line.
const LONGEST_RETRY: Duration = Duration::from_secs(1);
/// Failures to open the line are logged at most this often.
const LOG_EVERY: Duration = Duration::from_secs(1);

/// One pass of the main loop over an open serial line, without IPC: take
/// in the stop thread's decision first, then read and handle what the arm
/// sent, then take `leases` and `commands`, then poll, and last stream jog
/// lines through the stop thread's gate. Everything the bridge emits is
/// written before the next stage.
pub fn cycle(
    bridge: &mut Bridge,
    link: &mut Link,
    stop: &StopLink,
    leases: &[Lease],
    commands: &[StrokeCommand],
) -> Result<(), LinkError> {
    bridge.on_stop(stop.state(), clock::now_ns());
    link.write(&bridge.take_output())?;
    let lines = link.read_lines()?;
    let read_at = clock::now_ns();
    for line in &lines {
        bridge.on_line(line, read_at);
        link.write(&bridge.take_output())?;
    }
    let now = clock::now_ns();
    for lease in leases {
        bridge.on_lease(lease, now);
    }
    for command in commands {
        bridge.on_command(command, now);
    }
    bridge.poll(now);
    link.write(&bridge.take_output())?;
    let stops_seen = bridge.stops_seen();
    bridge
        .stream(now, |line| stop.write_line(line, stops_seen))
        .map_err(|source| link.error(source))?;
    if bridge.is_silent(now) {
        return Err(LinkError::Silent {
            port: link.name().to_string(),
            seconds: ANSWER_TIMEOUT_NS as f64 / 1e9,
        });
    }
    Ok(())
}

/// Runs the arm bridge until shutdown: starts the STOP thread, subscribes
/// to the leases and commands, publishes the arm's state, keeps the serial
/// line open (reopening it with backoff whenever it fails, and handing each
/// new line to the stop thread) and sends the heartbeat once the arm has
/// answered. On shutdown it cancels any jog before it returns.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    let arm = ctx.config.arm.clone();
    let stop_link = Arc::new(StopLink::default());
    let stop_settings = StopSettings::from(&ctx.config);
    let mut watch = Watch::new(stop_settings.stall_ns(), stop_link.beats(), clock::now_ns());
    let stop_thread = stop_thread::spawn(stop_settings, stop_link.clone())?;
    let leases = ipc::subscriber(&ctx.node, &ipc::LEASE)?;
    let commands = ipc::subscriber(&ctx.node, &ipc::STROKE_COMMAND)?;
    let states = ipc::publisher(&ctx.node, &ipc::ARM_STATE)?;
    let stop_requests = ipc::publisher(&ctx.node, &ipc::STOP_REQUEST)?;
    let watchdog_request = ipc::notifier(&ctx.node, &ipc::REQUEST_EVENT)?;
    let mut stop_requests_stamper = Stamper::default();
    let mut bridge = Bridge::new(&ctx.config);
    let mut link: Option<Link> = None;
    let mut retry = Retry::default();
    let mut answered = false;
    info!(port = arm.port, baud = arm.baud, stop_action = ?arm.stop_action, "arm bridge starting");
    loop {
        let mut granted = Vec::new();
        ipc::drain(&leases, |l| granted.push(*l));
        let mut motions = Vec::new();
        ipc::drain(&commands, |c| motions.push(*c));
        let stop_thread_failed = stop_thread.is_finished();
        if ctx.shutdown.requested() || stop_thread_failed {
            bridge.shutdown();
            if let Some(open) = link.as_mut()
                && let Err(e) = open.write(&bridge.take_output())
            {
                warn!(error = %e, "could not cancel jogs on shutdown");
            }
            stop_thread.stop();
            return if stop_thread_failed {
                Err("the stop thread ended: the arm cannot be stopped in time".into())
            } else {
                Ok(())
            };
        }
        if let Some(quiet_ns) = watch.hung_for(stop_link.beats(), clock::now_ns()) {
            // The stop thread may be parked anywhere, even holding its
            // side of the line: the main loop stops the arm on its own
            // descriptor, and leaves without waiting for the thread.
            bridge.shutdown();
            let written = link.as_mut().map(|open| open.write(&bridge.take_output()));
            let quiet_ms = quiet_ns as f64 / 1e6;
            error!(
                quiet_ms,
                stop_byte_written = matches!(written, Some(Ok(()))),
                "the stop thread stopped responding: the arm is stopped and the bridge exits"
            );
            return Err(format!(
                "the stop thread made no pass for {quiet_ms:.0} ms (at most {} ms allowed): a STOP would not reach the arm; the stop byte was sent and the bridge exits",
                watch.stall_ns() / 1_000_000
            )
            .into());
        }
        match link.as_mut() {
            Some(open) => {
                if let Err(e) = cycle(&mut bridge, open, &stop_link, &granted, &motions) {
                    error!(error = %e, "serial line to the arm failed; reopening");
                    stop_link.detach();
                    bridge.link_lost(clock::now_ns());
                    link = None;
                    retry.failed_at(Instant::now());
                }
            }
            None => {
                let now = clock::now_ns();
                bridge.on_stop(stop_link.state(), now);
                for lease in &granted {
                    bridge.on_lease(lease, now);
                }
                for command in &motions {
                    bridge.on_command(command, now);
                }
                link = retry.attempt(&arm.port, arm.baud, &mut bridge, &stop_link);
            }
        }
        for state in bridge.take_states() {
            ipc::send(&states, state);
        }
        if let Some(reason) = bridge.refusal().map(str::to_string) {
            bridge.shutdown();
            if let Some(open) = link.as_mut() {
                let _ = open.write(&bridge.take_output());
            }
            stop_thread.stop();
            return Err(format!("arm.port {}: {reason}", arm.port).into());
        }
        if let Some(code) = bridge.take_alarm() {
            // The bridge refuses motion while the board stays in Alarm; the
            // watchdog's latch holds the whole system until the operator clears it.
            error!(
                code,
                meaning = detangle_shared::grbl::alarm_meaning(code),
                "GRBL alarm: asking the watchdog to latch a STOP"
            );
            let request = StopRequest {
                stamp: stop_requests_stamper.stamp(),
                requester: Role::Arm,
                cause: StopCause::ArmAlarm,
            };
            ipc::send(&stop_requests, request);
            ipc::notify(&watchdog_request);
        }
        if bridge.board_answered() {
            retry.succeeded();
            if !answered {
                answered = true;
                info!(port = arm.port, "arm connected");
            }
        }
        if answered {
            ctx.heartbeat.tick();
        }
    }
}

/// When to try opening the serial line again, and when to say so in the log.
#[derive(Debug)]
struct Retry {
    delay: Duration,
    next_attempt: Option<Instant>,
    last_logged: Option<Instant>,
    unlogged_failures: u32,
}

impl Default for Retry {
    fn default() -> Self {
        Retry {
            delay: FIRST_RETRY,
            next_attempt: None,
            last_logged: None,
            unlogged_failures: 0,
        }
    }
}

impl Retry {
    /// Opens the line if an attempt is due, hands a duplicate to the stop
    /// thread and tells the bridge; otherwise waits a little.
    fn attempt(
        &mut self,
        port: &str,
        baud: u32,
        bridge: &mut Bridge,
        stop: &StopLink,
    ) -> Option<Link> {
        let now = Instant::now();
        if self.next_attempt.is_some_and(|t| now < t) {
            std::thread::sleep(link::READ_TIMEOUT);
            return None;
        }
        match Link::open(port, baud) {
            Ok(mut open) => {
                info!(port, "serial line open; waiting for the arm to answer");
                let started = open.duplicate().and_then(|duplicate| {
                    stop.attach(duplicate);
                    bridge.link_opened(clock::now_ns());
                    open.write(&bridge.take_output())
                });
                match started {
                    Ok(()) => Some(open),
                    Err(e) => {
                        error!(error = %e, "serial line to the arm failed; reopening");
                        stop.detach();
                        bridge.link_lost(clock::now_ns());
                        self.failed_at(now);
                        None
                    }
                }
            }
            Err(e) => {
                self.unlogged_failures += 1;
                if self
                    .last_logged
                    .is_none_or(|t| now.duration_since(t) >= LOG_EVERY)
                {
                    warn!(error = %e, attempts = self.unlogged_failures, "cannot open the arm's serial line; retrying");
                    self.last_logged = Some(now);
                    self.unlogged_failures = 0;
                }
                self.failed_at(now);
                None
            }
        }
    }

    /// The arm answered: the next failure starts the backoff afresh.
    fn succeeded(&mut self) {
        *self = Retry::default();
    }

    /// Schedules the next attempt after the current delay, and lengthens the delay.
    fn failed_at(&mut self, now: Instant) {
        self.next_attempt = Some(now + self.delay);
        self.delay = (self.delay * 2).min(LONGEST_RETRY);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retries_back_off_to_a_second() {
        let mut retry = Retry::default();
        let start = Instant::now();
        let mut waits = Vec::new();
        for _ in 0..7 {
            retry.failed_at(start);
            waits.push(retry.next_attempt.unwrap() - start);
        }
        let ms: Vec<u128> = waits.iter().map(Duration::as_millis).collect();
        assert_eq!(ms, [50, 100, 200, 400, 800, 1000, 1000]);
    }
}
