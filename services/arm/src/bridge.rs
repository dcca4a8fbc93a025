//! The arm bridge's logic without any I/O: what to write to GRBL and which
//! [`ArmState`] to publish, given the STOP state, the commands and the lines
//! GRBL sends.
//!
//! The caller feeds events in ([`Bridge::on_safety`], [`Bridge::on_line`],
//! [`Bridge::on_command`], [`Bridge::poll`]) and, after each call, writes
//! [`Bridge::take_output`] to the serial line and publishes
//! [`Bridge::take_states`]. Because the caller writes after every call and
//! handles the STOP state first, the STOP byte always reaches the arm before
//! any line written after the STOP was seen.

use detangle_shared::config::{ArmConfig, StopAction};
use detangle_shared::messages::{
    ArmPhase, ArmState, SafetyState, Stamper, StopCause, StrokeCommand,
};
use tracing::{debug, error, info, warn};

use crate::grbl::{
    FEED_HOLD, JOG_CANCEL, MachineState, Position, Response, STATUS_QUERY, Status, parse_line,
};
use crate::plan::{MotionPlan, MotionSettings};
use crate::streamer::Streamer;

/// How long the arm may leave `?` unanswered before the line counts as failed, nanoseconds.
pub const ANSWER_TIMEOUT_NS: u64 = 2_000_000_000;

/// What the arm bridge knows and decides, independent of how bytes and
/// messages travel.
#[derive(Debug)]
pub struct Bridge {
    settings: MotionSettings,
    stop_action: StopAction,
    status_period_ns: u64,
    /// A serial line is open: bytes may be written.
    online: bool,
    /// The arm answered a status query on this line.
    connected: bool,
    last_heard_ns: u64,
    next_poll_ns: u64,
    latched: Option<StopCause>,
    hold_cancel_pending: bool,
    /// A stop byte or jog cancel was written and the arm has not yet been seen not jogging.
    cancelling: bool,
    plan: Option<MotionPlan>,
    /// A motion was accepted but waits for a status report showing the arm at rest.
    waiting_for_rest: bool,
    /// The last motion was abandoned; the phase is Fault until the next one.
    faulted: bool,
    /// The motion a Connecting, Stopped or Fault phase refers to.
    subject: u32,
    last_completed: u32,
    position: Position,
    streamer: Streamer,
    stamper: Stamper,
    published: Option<(ArmPhase, u32, StopCause)>,
    output: Vec<u8>,
    states: Vec<ArmState>,
}

impl Bridge {
    /// A bridge not yet connected to the arm.
    pub fn new(arm: &ArmConfig) -> Bridge {
        Bridge {
            settings: MotionSettings::from(arm),
            stop_action: arm.stop_action,
            status_period_ns: (1e9 / arm.status_hz) as u64,
            online: false,
            connected: false,
            last_heard_ns: 0,
            next_poll_ns: 0,
            latched: None,
            hold_cancel_pending: false,
            cancelling: false,
            plan: None,
            waiting_for_rest: false,
            faulted: false,
            subject: 0,
            last_completed: 0,
            position: Position::default(),
            streamer: Streamer::default(),
            stamper: Stamper::default(),
            published: None,
            output: Vec::new(),
            states: Vec::new(),
        }
    }

    /// The phase the bridge reports now.
    pub fn phase(&self) -> ArmPhase {
        self.current().0
    }

    /// Bytes to write to the arm, in order; the caller writes them before the next call.
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.output)
    }

    /// States to publish, oldest first.
    pub fn take_states(&mut self) -> Vec<ArmState> {
        std::mem::take(&mut self.states)
    }

    /// A serial line to the arm was opened: wake GRBL up and ask where it is.
    pub fn link_opened(&mut self, now_ns: u64) {
        self.online = true;
        self.connected = false;
        self.streamer.reset();
        self.hold_cancel_pending = false;
        self.cancelling = false;
        self.last_heard_ns = now_ns;
        self.next_poll_ns = now_ns + self.status_period_ns;
        self.output.extend_from_slice(b"\r\n");
        self.output.push(STATUS_QUERY);
    }

    /// The serial line failed: nothing more is written, a running motion is
    /// reported as Fault, then the bridge reports Connecting (for the same
    /// motion) until a new line answers.
    pub fn link_lost(&mut self, now_ns: u64) {
        if let Some(plan) = self.plan.take() {
            error!(
                stroke = plan.stroke(),
                "serial line lost during a motion: motion abandoned"
            );
            self.faulted = true;
            self.subject = plan.stroke();
            self.publish(now_ns, false);
        }
        self.faulted = false;
        self.online = false;
        self.connected = false;
        self.waiting_for_rest = false;
        self.hold_cancel_pending = false;
        self.output.clear();
        self.streamer.reset();
        self.publish(now_ns, false);
    }

    /// True when the arm has not answered a status query for [`ANSWER_TIMEOUT_NS`].
    pub fn is_silent(&self, now_ns: u64) -> bool {
        self.online && now_ns.saturating_sub(self.last_heard_ns) > ANSWER_TIMEOUT_NS
    }

    /// The watchdog's verdict. A new latched STOP writes the realtime stop
    /// byte at once, discards every jog not yet written and reports Stopped;
    /// a released STOP returns to Idle.
    pub fn on_safety(&mut self, safety: &SafetyState, now_ns: u64) {
        if safety.latched {
            if self.latched.is_some() {
                return;
            }
            let stop_byte = match self.stop_action {
                StopAction::JogCancel => JOG_CANCEL,
                StopAction::FeedHold => FEED_HOLD,
            };
            if self.online {
                // First of anything not yet written, though the caller writes after every call.
                self.output.insert(0, stop_byte);
                self.cancelling = true;
            }
            self.hold_cancel_pending = self.online && self.stop_action == StopAction::FeedHold;
            self.latched = Some(safety.cause);
            let cancelled = self.plan.take();
            if let Some(plan) = &cancelled {
                self.subject = plan.stroke();
            } else if self.connected && !self.faulted {
                self.subject = self.last_completed;
            }
            self.streamer.abandon();
            self.waiting_for_rest = false;
            self.faulted = false;
            warn!(
                cause = safety.cause.describe(),
                force_n = safety.force_n,
                stroke = self.subject,
                cancelled_motion = cancelled.is_some(),
                stop_byte = format_args!("{stop_byte:#04x}"),
                "STOP latched"
            );
            self.publish(now_ns, false);
        } else if self.latched.take().is_some() {
            info!("STOP released");
            self.publish(now_ns, false);
        }
    }

    /// A motion from the controller: refused while a STOP is latched or the
    /// arm is not connected, ignored while another motion runs, otherwise
    /// planned and started once the arm reports itself at rest.
    pub fn on_command(&mut self, command: &StrokeCommand, now_ns: u64) {
        let stroke = command.stroke;
        if !self.connected {
            warn!(stroke, "the arm is not connected: refusing the motion");
            self.subject = stroke;
            self.publish(now_ns, true);
            return;
        }
        if let Some(cause) = self.latched {
            warn!(
                stroke,
                cause = cause.describe(),
                "STOP latched: refusing the motion"
            );
            self.subject = stroke;
            self.publish(now_ns, true);
            return;
        }
        if let Some(plan) = &self.plan {
            warn!(
                stroke,
                running = plan.stroke(),
                "a motion is running: ignoring the command"
            );
            return;
        }
        match MotionPlan::new(command, &self.settings) {
            Ok(plan) => {
                info!(
                    stroke,
                    kind = ?command.kind,
                    start_z_mm = command.start_z_mm,
                    end_z_mm = command.end_z_mm,
                    feed_mm_per_min = command.feed_mm_per_min,
                    jogs = plan.jogs().len(),
                    "motion accepted"
                );
                self.plan = Some(plan);
                self.faulted = false;
                self.subject = stroke;
                self.waiting_for_rest = true;
                // Ask at once whether the arm is at rest rather than wait a poll period.
                self.next_poll_ns = now_ns;
                self.publish(now_ns, false);
            }
            Err(e) => {
                error!(error = %e, "refusing the motion");
                self.faulted = true;
                self.subject = stroke;
                self.publish(now_ns, true);
            }
        }
    }

    /// One line from GRBL, read at `now_ns`.
    pub fn on_line(&mut self, line: &str, now_ns: u64) {
        match parse_line(line) {
            Ok(Response::Ok) => match self.streamer.answered() {
                Some(answered) if answered.abandoned => {
                    debug!(
                        line = answered.line,
                        "an abandoned jog entered the planner: cancelling it"
                    );
                    self.cancel_jogs();
                }
                Some(_) => {
                    if let Some(plan) = self.plan.as_mut() {
                        plan.mark_accepted();
                    }
                }
                None => debug!("ok with no line outstanding (the wake-up line)"),
            },
            Ok(Response::Error(code)) => match self.streamer.answered() {
                Some(answered) if !answered.abandoned => {
                    error!(
                        line = answered.line,
                        code, "GRBL refused a line: motion abandoned"
                    );
                    self.abandon(now_ns);
                }
                Some(answered) => {
                    debug!(line = answered.line, code, "GRBL refused an abandoned jog")
                }
                None => warn!(code, "GRBL reported an error with no line outstanding"),
            },
            Ok(Response::Alarm(code)) => {
                let running = self
                    .plan
                    .as_ref()
                    .and_then(|p| p.first_unreached())
                    .map(|j| j.line());
                error!(
                    code,
                    running = running.as_deref().unwrap_or("none"),
                    "GRBL alarm"
                );
                self.abandon(now_ns);
            }
            Ok(Response::Status(status)) => self.on_status(&status, now_ns),
            Ok(Response::Welcome(version)) => {
                warn!(version, "GRBL (re)started: its buffers are empty");
                self.streamer.reset();
                self.hold_cancel_pending = false;
                self.abandon(now_ns);
            }
            Ok(Response::Feedback(message)) => info!(message, "GRBL message"),
            Err(e) => warn!(error = %e, "ignoring a line from the arm"),
        }
    }

    /// Time passes: ask for a status report when one is due, and write every
    /// jog that flow control allows.
    pub fn poll(&mut self, now_ns: u64) {
        if !self.online {
            return;
        }
        if now_ns >= self.next_poll_ns {
            self.output.push(STATUS_QUERY);
            self.next_poll_ns = now_ns + self.status_period_ns;
        }
        if !self.connected || self.latched.is_some() || self.waiting_for_rest {
            return;
        }
        let Some(plan) = self.plan.as_mut() else {
            return;
        };
        while let Some(jog) = plan.next_unsent() {
            let line = jog.line();
            if !self.streamer.may_send(line.len() + 1, plan.in_flight()) {
                break;
            }
            self.output.extend_from_slice(line.as_bytes());
            self.output.push(b'\n');
            self.streamer.sent(line.clone());
            plan.mark_sent();
            debug!(
                line,
                unanswered_bytes = self.streamer.unanswered_bytes(),
                "jog sent"
            );
        }
    }

    /// The process is ending: cancel any jog so that the arm never keeps moving without its bridge.
    pub fn shutdown(&mut self) {
        self.plan = None;
        self.cancel_jogs();
    }

    fn on_status(&mut self, status: &Status, now_ns: u64) {
        self.last_heard_ns = now_ns;
        self.position = status.position;
        self.streamer.on_report(status.buffers);
        if !self.connected {
            self.connected = true;
            info!(
                state = ?status.state,
                x_mm = status.position.x,
                z_mm = status.position.z,
                "the arm answered"
            );
        }
        if status.state != MachineState::Jog {
            self.cancelling = false;
        } else if self.latched.is_some() && !self.cancelling {
            // Jogging while STOP is latched, with no cancel under way (such
            // as motion left by an earlier bridge): cancel it.
            self.cancel_jogs();
        }
        if self.hold_cancel_pending && status.state == (MachineState::Hold { complete: true }) {
            // The hold has stopped the axes: flush the queue so the arm returns to Idle.
            self.cancel_jogs();
            self.hold_cancel_pending = false;
        }
        self.track_motion(status, now_ns);
        self.publish(now_ns, true);
    }

    fn track_motion(&mut self, status: &Status, now_ns: u64) {
        let Some(plan) = self.plan.as_mut() else {
            return;
        };
        if status.state == MachineState::Alarm {
            error!(
                stroke = plan.stroke(),
                "the arm is in alarm: motion abandoned"
            );
            self.abandon(now_ns);
            return;
        }
        let at_rest = status.at_rest() && self.streamer.all_answered();
        if self.waiting_for_rest {
            self.waiting_for_rest = !at_rest;
            return;
        }
        plan.observe(&status.position, status.buffers.map(|b| b.blocks_queued()));
        if !at_rest {
            return;
        }
        if plan.all_reached() && plan.ends_at(&status.position) {
            info!(stroke = plan.stroke(), "motion done");
            self.last_completed = plan.stroke();
            self.plan = None;
        } else {
            let line = plan
                .first_unreached()
                .map(|jog| jog.line())
                .unwrap_or_default();
            error!(
                stroke = plan.stroke(),
                line,
                x_mm = status.position.x,
                z_mm = status.position.z,
                "the arm came to rest short of a jog's target: motion abandoned"
            );
            self.abandon(now_ns);
        }
    }

    /// Gives up the running motion: cancel what GRBL has, forget what was not sent, report Fault.
    fn abandon(&mut self, now_ns: u64) {
        let Some(plan) = self.plan.take() else {
            return;
        };
        self.cancel_jogs();
        self.streamer.abandon();
        self.waiting_for_rest = false;
        self.faulted = true;
        self.subject = plan.stroke();
        self.publish(now_ns, false);
    }

    /// Writes a jog cancel; no other is sent for a running jog until the arm is seen not jogging.
    fn cancel_jogs(&mut self) {
        if self.online {
            self.output.push(JOG_CANCEL);
            self.cancelling = true;
        }
    }

    fn current(&self) -> (ArmPhase, u32, StopCause) {
        if !self.connected {
            (ArmPhase::Connecting, self.subject, StopCause::None)
        } else if let Some(cause) = self.latched {
            (ArmPhase::Stopped, self.subject, cause)
        } else if let Some(plan) = &self.plan {
            (plan.phase(), plan.stroke(), StopCause::None)
        } else if self.faulted {
            (ArmPhase::Fault, self.subject, StopCause::None)
        } else {
            (ArmPhase::Idle, self.last_completed, StopCause::None)
        }
    }

    /// Queues the current state if it changed, or in any case when `always`.
    fn publish(&mut self, now_ns: u64, always: bool) {
        let current = self.current();
        if !always && self.published == Some(current) {
            return;
        }
        self.published = Some(current);
        let (phase, stroke, stop_cause) = current;
        self.states.push(ArmState {
            stamp: self.stamper.stamp_at(now_ns),
            stroke,
            phase,
            z_mm: self.position.z,
            x_mm: self.position.x,
            stop_cause,
        });
    }
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;

    use detangle_shared::messages::MotionKind;

    use super::*;
    use crate::grbl::Axis;

    const IDLE: &str = "<Idle|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0>";

    fn connected(stop_action: StopAction) -> Bridge {
        let config = ArmConfig {
            stop_action,
            ..ArmConfig::default()
        };
        let mut bridge = Bridge::new(&config);
        bridge.link_opened(0);
        assert_eq!(bridge.take_output(), b"\r\n?");
        bridge.on_line(IDLE, 1);
        bridge.take_states();
        bridge
    }

    fn command(stroke: u32, kind: MotionKind) -> StrokeCommand {
        StrokeCommand {
            stamp: Stamper::default().stamp_at(1),
            stroke,
            kind,
            start_z_mm: 20.0,
            end_z_mm: 5.0,
            feed_mm_per_min: 6000.0,
        }
    }

    fn stop(latched: bool) -> SafetyState {
        SafetyState {
            stamp: Stamper::default().stamp_at(1),
            latched,
            cause: if latched {
                StopCause::ForceThreshold
            } else {
                StopCause::None
            },
            force_n: 10.2,
            sample_timestamp_ns: 1,
        }
    }

    /// The jog lines in a chunk of output, realtime bytes left out.
    fn lines(output: &[u8]) -> Vec<String> {
        let text: String = output
            .iter()
            .filter(|b| b.is_ascii() && **b != b'?' && **b != b'!')
            .map(|b| *b as char)
            .collect();
        text.lines().map(str::to_string).collect()
    }

    /// A GRBL that accepts every jog at once and finishes one block per status report.
    #[derive(Default)]
    struct FakeArm {
        planner: VecDeque<(Axis, f64)>,
        position: Position,
        deepest: usize,
        received: Vec<String>,
    }

    impl FakeArm {
        /// Takes the bridge's output, answers each jog with `ok`, then sends a status report.
        fn exchange(&mut self, bridge: &mut Bridge, now: u64) {
            self.deliver(bridge, now);
            self.report(bridge, now);
        }

        /// Takes the bridge's output and answers each jog with `ok`.
        fn deliver(&mut self, bridge: &mut Bridge, now: u64) {
            for line in lines(&bridge.take_output()) {
                let rest = line.strip_prefix("$J=G90 ").unwrap();
                let axis = if rest.starts_with('X') {
                    Axis::X
                } else {
                    Axis::Z
                };
                let target: f64 = rest[1..].split(' ').next().unwrap().parse().unwrap();
                self.planner.push_back((axis, target));
                self.deepest = self.deepest.max(self.planner.len());
                self.received.push(line);
                bridge.on_line("ok", now);
            }
        }

        /// Finishes the oldest block, sends a status report and lets the bridge stream.
        fn report(&mut self, bridge: &mut Bridge, now: u64) {
            if let Some((axis, target)) = self.planner.pop_front() {
                match axis {
                    Axis::X => self.position.x = target,
                    Axis::Z => self.position.z = target,
                }
            }
            let state = if self.planner.is_empty() {
                "Idle"
            } else {
                "Jog"
            };
            let report = format!(
                "<{state}|MPos:{:.3},0.000,{:.3}|Bf:{},128|FS:0,0>",
                self.position.x,
                self.position.z,
                15 - self.planner.len()
            );
            bridge.on_line(&report, now);
            bridge.poll(now);
        }
    }

    fn distinct_phases(states: &[ArmState]) -> Vec<(ArmPhase, u32)> {
        let mut phases: Vec<(ArmPhase, u32)> = Vec::new();
        for s in states {
            if phases.last() != Some(&(s.phase, s.stroke)) {
                phases.push((s.phase, s.stroke));
            }
        }
        phases
    }

    #[test]
    fn connecting_until_the_arm_answers_then_idle() {
        let mut bridge = Bridge::new(&ArmConfig::default());
        assert_eq!(bridge.phase(), ArmPhase::Connecting);
        bridge.link_opened(0);
        assert_eq!(bridge.take_output(), b"\r\n?");
        // GRBL answers the wake-up line with `ok`s no line of ours asked for.
        bridge.on_line("ok", 1);
        bridge.on_line("ok", 1);
        assert!(bridge.take_states().is_empty());
        bridge.on_line("<Idle|MPos:0.000,0.000,42.000|Bf:15,128|FS:0,0>", 7);
        let states = bridge.take_states();
        assert_eq!(states.len(), 1);
        assert_eq!(
            (states[0].phase, states[0].stroke, states[0].z_mm),
            (ArmPhase::Idle, 0, 42.0)
        );
        assert_eq!(states[0].stamp.timestamp_ns, 7);
        assert!(bridge.take_output().is_empty());
    }

    #[test]
    fn a_stroke_goes_through_its_phases_as_the_arm_reports_progress() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_command(&command(7, MotionKind::Stroke), 10);
        let mut arm = FakeArm::default();
        bridge.poll(10);
        let mut now = 10;
        while bridge.phase() != ArmPhase::Idle {
            now += 1;
            arm.exchange(&mut bridge, now);
            assert!(now < 1000, "stuck in {:?}", bridge.phase());
        }
        let expected: Vec<String> = MotionPlan::new(
            &command(7, MotionKind::Stroke),
            &MotionSettings::from(&ArmConfig::default()),
        )
        .unwrap()
        .jogs()
        .iter()
        .map(|j| j.line())
        .collect();
        assert_eq!(arm.received, expected);
        assert_eq!(arm.deepest, 2, "at most two blocks in the planner");
        let states = bridge.take_states();
        assert_eq!(
            distinct_phases(&states),
            [
                (ArmPhase::Approaching, 7),
                (ArmPhase::Stroking, 7),
                (ArmPhase::Retracting, 7),
                (ArmPhase::Idle, 7)
            ]
        );
        let last = states.last().unwrap();
        assert_eq!(
            (last.x_mm, last.z_mm, last.stop_cause),
            (0.0, 5.0, StopCause::None)
        );
    }

    #[test]
    fn stroking_begins_only_once_the_engage_has_finished() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_command(&command(1, MotionKind::Stroke), 10);
        bridge.poll(10);
        bridge.on_line(IDLE, 11);
        bridge.poll(11);
        assert_eq!(lines(&bridge.take_output()).len(), 2);
        bridge.on_line("ok", 12);
        bridge.on_line("ok", 12);
        bridge.on_line("<Jog|MPos:0.000,0.000,20.000|Bf:14,128|FS:15000,0>", 13);
        bridge.poll(13);
        assert_eq!(lines(&bridge.take_output()), ["$J=G90 X30.000 F15000.000"]);
        bridge.on_line("ok", 14);
        bridge.on_line("<Jog|MPos:29.900,0.000,20.000|Bf:13,128|FS:15000,0>", 15);
        assert_eq!(bridge.phase(), ArmPhase::Approaching);
        bridge.on_line("<Jog|MPos:29.960,0.000,20.000|Bf:14,128|FS:15000,0>", 16);
        assert_eq!(bridge.phase(), ArmPhase::Stroking);
    }

    #[test]
    fn a_motion_waits_until_the_arm_is_at_rest() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_command(&command(1, MotionKind::Park), 10);
        bridge.poll(10);
        assert_eq!(
            bridge.take_output(),
            b"?",
            "the status query is brought forward"
        );
        bridge.on_line("<Jog|MPos:0.000,0.000,3.000|Bf:14,128|FS:100,0>", 11);
        bridge.poll(11);
        assert!(lines(&bridge.take_output()).is_empty());
        bridge.on_line(IDLE, 12);
        bridge.poll(12);
        assert_eq!(lines(&bridge.take_output()).len(), 2);
    }

    #[test]
    fn park_ends_idle_with_its_stroke_number() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_command(&command(3, MotionKind::Park), 10);
        let mut arm = FakeArm::default();
        bridge.poll(10);
        for now in 11..20 {
            arm.exchange(&mut bridge, now);
        }
        assert_eq!(
            arm.received,
            ["$J=G90 X0.000 F15000.000", "$J=G90 Z20.000 F15000.000"]
        );
        assert_eq!(bridge.phase(), ArmPhase::Idle);
        assert_eq!(bridge.take_states().last().unwrap().stroke, 3);
    }

    fn mid_stroke(stop_action: StopAction) -> (Bridge, FakeArm) {
        let mut bridge = connected(stop_action);
        bridge.on_command(&command(7, MotionKind::Stroke), 10);
        bridge.poll(10);
        let mut arm = FakeArm::default();
        let mut now = 10;
        while bridge.phase() != ArmPhase::Stroking {
            now += 1;
            arm.exchange(&mut bridge, now);
        }
        arm.exchange(&mut bridge, now + 1);
        // As the main loop does, everything emitted so far has been written.
        arm.deliver(&mut bridge, now + 1);
        bridge.take_states();
        (bridge, arm)
    }

    #[test]
    fn stop_writes_the_jog_cancel_first_and_discards_the_queue() {
        let (mut bridge, mut arm) = mid_stroke(StopAction::JogCancel);
        bridge.on_safety(&stop(true), 100);
        let output = bridge.take_output();
        assert_eq!(output, [JOG_CANCEL]);
        let state = *bridge.take_states().last().unwrap();
        assert_eq!(
            (state.phase, state.stroke, state.stop_cause),
            (ArmPhase::Stopped, 7, StopCause::ForceThreshold)
        );
        let sent_before = arm.received.len();
        for now in 101..200 {
            bridge.poll(now * 1_000_000_000);
            arm.exchange(&mut bridge, now);
        }
        assert_eq!(
            arm.received.len(),
            sent_before,
            "nothing sent after the STOP"
        );
        assert_eq!(bridge.phase(), ArmPhase::Stopped);
    }

    #[test]
    fn feed_hold_stops_then_cancels_once_the_hold_is_complete() {
        let (mut bridge, _arm) = mid_stroke(StopAction::FeedHold);
        bridge.on_safety(&stop(true), 100);
        assert_eq!(bridge.take_output(), [FEED_HOLD]);
        bridge.on_line("<Hold:1|MPos:30.000,0.000,12.000|Bf:13,128|FS:0,0>", 101);
        assert!(bridge.take_output().is_empty());
        bridge.on_line("<Hold:0|MPos:30.000,0.000,11.800|Bf:13,128|FS:0,0>", 102);
        assert_eq!(bridge.take_output(), [JOG_CANCEL]);
        bridge.on_line("<Hold:0|MPos:30.000,0.000,11.800|Bf:13,128|FS:0,0>", 103);
        assert!(bridge.take_output().is_empty(), "cancelled once");
    }

    #[test]
    fn a_jog_accepted_after_the_stop_is_cancelled_again() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_command(&command(7, MotionKind::Park), 10);
        bridge.on_line(IDLE, 11);
        bridge.poll(11);
        assert_eq!(lines(&bridge.take_output()).len(), 2);
        bridge.on_safety(&stop(true), 12);
        assert_eq!(bridge.take_output(), [JOG_CANCEL]);
        // Both lines were still in GRBL's receive buffer; each `ok` means a jog was planned.
        bridge.on_line("ok", 13);
        assert_eq!(bridge.take_output(), [JOG_CANCEL]);
        bridge.on_line("error:8", 13);
        assert!(bridge.take_output().is_empty());
        // Decelerating after that cancel: nothing more is sent.
        let jogging = "<Jog|MPos:0.000,0.000,3.000|Bf:14,128|FS:100,0>";
        bridge.on_line(jogging, 14);
        assert!(bridge.take_output().is_empty());
        // Jogging again after the arm was seen at rest: cancelled again, once.
        bridge.on_line(IDLE, 15);
        bridge.on_line(jogging, 16);
        assert_eq!(bridge.take_output(), [JOG_CANCEL]);
        bridge.on_line(jogging, 17);
        assert!(bridge.take_output().is_empty());
    }

    #[test]
    fn motion_is_refused_while_latched_and_allowed_after_release() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_safety(&stop(true), 5);
        assert_eq!(bridge.take_output(), [JOG_CANCEL]);
        bridge.take_states();
        bridge.on_command(&command(4, MotionKind::Stroke), 6);
        let states = bridge.take_states();
        assert_eq!(states.len(), 1, "the refusal is published");
        assert_eq!(
            (states[0].phase, states[0].stroke, states[0].stop_cause),
            (ArmPhase::Stopped, 4, StopCause::ForceThreshold)
        );
        bridge.on_line(IDLE, 7);
        bridge.poll(u64::MAX / 2);
        assert!(lines(&bridge.take_output()).is_empty());
        // A repeated latched state changes nothing.
        bridge.on_safety(&stop(true), 8);
        assert!(bridge.take_output().is_empty());
        bridge.take_states();
        bridge.on_safety(&stop(false), 9);
        let states = bridge.take_states();
        assert_eq!(
            (states[0].phase, states[0].stroke, states[0].stop_cause),
            (ArmPhase::Idle, 0, StopCause::None)
        );
        bridge.on_command(&command(5, MotionKind::Park), 10);
        assert_eq!(bridge.phase(), ArmPhase::Approaching);
    }

    #[test]
    fn a_grbl_error_abandons_the_motion_as_a_fault() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_command(&command(9, MotionKind::Stroke), 10);
        bridge.on_line(IDLE, 11);
        bridge.poll(11);
        bridge.take_output();
        bridge.on_line("ok", 12);
        bridge.on_line("error:15", 12);
        assert_eq!(bridge.take_output(), [JOG_CANCEL]);
        let state = *bridge.take_states().last().unwrap();
        assert_eq!((state.phase, state.stroke), (ArmPhase::Fault, 9));
        bridge.poll(u64::MAX / 2);
        assert!(
            lines(&bridge.take_output()).is_empty(),
            "nothing more of the motion is sent"
        );
        // The next command is carried out.
        bridge.on_command(&command(10, MotionKind::Park), 13);
        assert_eq!(bridge.phase(), ArmPhase::Approaching);
    }

    #[test]
    fn an_alarm_abandons_the_motion_as_a_fault() {
        let (mut bridge, _arm) = mid_stroke(StopAction::JogCancel);
        bridge.on_line("ALARM:2", 100);
        assert_eq!(bridge.take_output(), [JOG_CANCEL]);
        assert_eq!(bridge.phase(), ArmPhase::Fault);
        assert_eq!(bridge.take_states().last().unwrap().stroke, 7);
    }

    #[test]
    fn coming_to_rest_short_of_the_target_is_a_fault() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_command(&command(2, MotionKind::Park), 10);
        bridge.on_line(IDLE, 11);
        bridge.poll(11);
        bridge.take_output();
        bridge.on_line("ok", 12);
        bridge.on_line("ok", 12);
        bridge.on_line("<Idle|MPos:0.000,0.000,12.000|Bf:15,128|FS:0,0>", 13);
        assert_eq!(bridge.phase(), ArmPhase::Fault);
    }

    #[test]
    fn a_second_command_during_a_motion_is_ignored() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_command(&command(1, MotionKind::Stroke), 10);
        bridge.take_states();
        bridge.on_command(&command(2, MotionKind::Stroke), 11);
        assert!(bridge.take_states().is_empty());
        assert_eq!(bridge.current().1, 1);
    }

    #[test]
    fn an_impossible_command_is_reported_as_a_fault() {
        let mut bridge = connected(StopAction::JogCancel);
        let mut upside_down = command(6, MotionKind::Stroke);
        upside_down.end_z_mm = 50.0;
        bridge.on_command(&upside_down, 10);
        assert_eq!(bridge.phase(), ArmPhase::Fault);
        assert_eq!(bridge.take_states().last().unwrap().stroke, 6);
    }

    #[test]
    fn losing_the_line_reports_fault_then_connecting_and_writes_nothing() {
        let (mut bridge, _arm) = mid_stroke(StopAction::JogCancel);
        bridge.poll(u64::MAX / 2);
        bridge.link_lost(100);
        assert!(bridge.take_output().is_empty());
        let phases: Vec<_> = bridge
            .take_states()
            .iter()
            .map(|s| (s.phase, s.stroke))
            .collect();
        assert_eq!(phases, [(ArmPhase::Fault, 7), (ArmPhase::Connecting, 7)]);
        bridge.on_safety(&stop(true), 101);
        assert!(bridge.take_output().is_empty(), "no line to write to");
        bridge.on_command(&command(8, MotionKind::Park), 102);
        let refused = bridge.take_states();
        assert_eq!(
            (refused[0].phase, refused[0].stroke),
            (ArmPhase::Connecting, 8)
        );
        // A new line: Stopped as soon as the arm answers, since the STOP is latched.
        bridge.link_opened(200);
        bridge.on_line(IDLE, 201);
        assert_eq!(bridge.phase(), ArmPhase::Stopped);
    }

    #[test]
    fn a_silent_arm_is_noticed() {
        let bridge = connected(StopAction::JogCancel);
        assert!(!bridge.is_silent(ANSWER_TIMEOUT_NS));
        assert!(bridge.is_silent(ANSWER_TIMEOUT_NS + 2));
    }

    #[test]
    fn a_grbl_reset_abandons_the_motion() {
        let (mut bridge, _arm) = mid_stroke(StopAction::JogCancel);
        bridge.on_line("Grbl 1.1h ['$' for help]", 100);
        assert_eq!(bridge.phase(), ArmPhase::Fault);
    }

    #[test]
    fn shutdown_cancels_jogs() {
        let (mut bridge, _arm) = mid_stroke(StopAction::FeedHold);
        bridge.take_output();
        bridge.shutdown();
        assert_eq!(bridge.take_output(), [JOG_CANCEL]);
    }

    #[test]
    fn status_queries_follow_the_configured_rate() {
        let mut bridge = connected(StopAction::JogCancel);
        let period = 1_000_000_000 / 50;
        bridge.poll(period - 1);
        assert!(bridge.take_output().is_empty());
        bridge.poll(period);
        assert_eq!(bridge.take_output(), b"?");
        bridge.poll(period + 1);
        assert!(bridge.take_output().is_empty());
    }
}
