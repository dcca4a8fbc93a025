//! The arm bridge: the only process that talks to the arm, a GRBL 1.1
//! controller on a serial line.
//!
//! It turns each [`StrokeCommand`] from the controller into short absolute
//! jogs, streams them with flow control, reports the arm's progress as
//! [`ArmState`](detangle_shared::messages::ArmState), and acts on the
//! watchdog's latched STOP before anything else.
//!
//! The logic lives in plain structs with no IPC, each unit-tested on its own:
//! [`grbl`] (the protocol), [`plan`] (commands into jogs, and phases),
//! [`streamer`] (flow control) and [`bridge`] (all of it, plus the STOP).
//! [`link`] is the serial line, and [`run`] is the thin loop that connects
//! them to iceoryx2.
#![deny(missing_docs)]

pub mod bridge;
pub mod grbl;
pub mod link;
pub mod plan;
pub mod streamer;

use std::error::Error;
use std::time::{Duration, Instant};

use detangle_shared::clock;
use detangle_shared::ipc;
use detangle_shared::messages::{ArmPhase, SafetyState, StrokeCommand};
use detangle_shared::process::Context;
use tracing::{error, info, warn};

use crate::bridge::{ANSWER_TIMEOUT_NS, Bridge};
use crate::link::{Link, LinkError};

/// First wait before reopening the serial line, doubled after each failure.
const FIRST_RETRY: Duration = Duration::from_millis(50);
/// Longest wait between attempts to open the serial line.
const LONGEST_RETRY: Duration = Duration::from_secs(1);
/// Failures to open the line are logged at most this often.
const LOG_EVERY: Duration = Duration::from_secs(1);

/// One pass of the main loop over an open serial line, without IPC: act on
/// `safety` first (writing the STOP byte at once), then read and handle what
/// the arm sent, then take `commands`, then poll and stream. Everything the
/// bridge emits is written before the next stage.
pub fn cycle(
    bridge: &mut Bridge,
    link: &mut Link,
    safety: &[SafetyState],
    commands: &[StrokeCommand],
) -> Result<(), LinkError> {
    for state in safety {
        bridge.on_safety(state, clock::now_ns());
        link.write(&bridge.take_output())?;
    }
    let lines = link.read_lines()?;
    let read_at = clock::now_ns();
    for line in &lines {
        bridge.on_line(line, read_at);
        link.write(&bridge.take_output())?;
    }
    for command in commands {
        bridge.on_command(command, clock::now_ns());
    }
    let now = clock::now_ns();
    bridge.poll(now);
    link.write(&bridge.take_output())?;
    if bridge.is_silent(now) {
        return Err(LinkError::Silent {
            port: link.name().to_string(),
            seconds: ANSWER_TIMEOUT_NS as f64 / 1e9,
        });
    }
    Ok(())
}

/// Runs the arm bridge until shutdown: subscribes to the STOP and the
/// commands, publishes the arm's state, keeps the serial line open
/// (reopening it with backoff whenever it fails) and sends the heartbeat once
/// the arm has answered.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    let arm = ctx.config.arm.clone();
    let safety = ipc::subscriber(&ctx.node, &ipc::SAFETY)?;
    let commands = ipc::subscriber(&ctx.node, &ipc::STROKE_COMMAND)?;
    let states = ipc::publisher(&ctx.node, &ipc::ARM_STATE)?;
    let mut bridge = Bridge::new(&arm);
    let mut link: Option<Link> = None;
    let mut retry = Retry::default();
    let mut answered = false;
    info!(port = arm.port, baud = arm.baud, stop_action = ?arm.stop_action, "arm bridge starting");
    loop {
        let mut stops = Vec::new();
        ipc::drain(&safety, |s| stops.push(*s));
        let mut motions = Vec::new();
        ipc::drain(&commands, |c| motions.push(*c));
        if ctx.shutdown.requested() {
            bridge.shutdown();
            if let Some(open) = link.as_mut()
                && let Err(e) = open.write(&bridge.take_output())
            {
                warn!(error = %e, "could not cancel jogs on shutdown");
            }
            return Ok(());
        }
        match link.as_mut() {
            Some(open) => {
                if let Err(e) = cycle(&mut bridge, open, &stops, &motions) {
                    error!(error = %e, "serial line to the arm failed; reopening");
                    bridge.link_lost(clock::now_ns());
                    link = None;
                    retry.failed_at(Instant::now());
                }
            }
            None => {
                let now = clock::now_ns();
                for state in &stops {
                    bridge.on_safety(state, now);
                }
                for command in &motions {
                    bridge.on_command(command, now);
                }
                link = retry.attempt(&arm.port, arm.baud, &mut bridge);
            }
        }
        for state in bridge.take_states() {
            ipc::send(&states, state);
        }
        if bridge.phase() != ArmPhase::Connecting {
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
    /// Opens the line if an attempt is due (and tells the bridge), otherwise waits a little.
    fn attempt(&mut self, port: &str, baud: u32, bridge: &mut Bridge) -> Option<Link> {
        let now = Instant::now();
        if self.next_attempt.is_some_and(|t| now < t) {
            std::thread::sleep(link::READ_TIMEOUT);
            return None;
        }
        match Link::open(port, baud) {
            Ok(mut open) => {
                info!(port, "serial line open; waiting for the arm to answer");
                bridge.link_opened(clock::now_ns());
                match open.write(&bridge.take_output()) {
                    Ok(()) => Some(open),
                    Err(e) => {
                        error!(error = %e, "serial line to the arm failed; reopening");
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
