//! The arm bridge's logic without any I/O: what to write to GRBL and which
//! [`ArmState`] to publish, given the stop thread's decision, the
//! controller's leases and commands, and the lines GRBL sends.
//!
//! The caller feeds events in ([`Bridge::on_stop`], [`Bridge::on_line`],
//! [`Bridge::on_lease`], [`Bridge::on_command`], [`Bridge::poll`]), writes
//! [`Bridge::take_output`] to the serial line after each call, streams jog
//! lines with [`Bridge::stream`] through the stop thread's gate, and
//! publishes [`Bridge::take_states`]. Writing the stop byte is the stop
//! thread's job; the bridge does what follows a STOP: it discards the
//! queue, reports Stopped with the cause and refuses motion until release.
//!
//! It is one file of about 900 lines before its tests: one state machine
//! whose every transition (a STOP, a hold, a reset, a lease, a lost line)
//! must be read against the others for the stop contract to hold; the
//! parts that stand alone (flow control, the plan, the board's settings,
//! the lease, GRBL's replies) are modules of their own.

use detangle_shared::config::Config;
use detangle_shared::messages::{
    ArmPhase, ArmState, Lease, MotionKind, Stamper, StopCause, StrokeCommand,
};
use tracing::{debug, error, info, warn};

use crate::board::{Board, Needs};
use crate::grbl::{
    CYCLE_START, MachineState, Position, Response, SOFT_RESET, STATUS_QUERY, Status, parse_line,
};
use crate::homing::{self, Stage};
use crate::lease::{self, Permit};
use crate::plan::{MotionPlan, MotionSettings};
use crate::planner::Planner;
use crate::stop::{StopState, stop_byte};
use crate::streamer::{Streamer, Unanswered};

mod lock;

/// How long the arm may leave `?` unanswered before the line counts as failed, nanoseconds.
pub const ANSWER_TIMEOUT_NS: u64 = 2_000_000_000;
/// How long GRBL may report itself idle with lines unanswered, after the
/// last line was written, before their answers count as lost, nanoseconds.
pub const LOST_ANSWER_NS: u64 = 500_000_000;

/// What the arm bridge knows and decides, independent of how bytes and
/// messages travel.
#[derive(Debug)]
pub struct Bridge {
    settings: MotionSettings,
    /// The byte that stops the arm, also sent after a STOP to cancel a jog
    /// that entered GRBL's planner afterwards.
    stop_byte: u8,
    /// What the configuration asks of the board's settings.
    needs: Needs,
    /// The board's settings, as `$$` reported them on this line.
    board: Board,
    /// The size of the board's planner, as its reports at rest showed it.
    planner: Planner,
    /// Why the bridge cannot work with this board; set once, fatal.
    refusal: Option<String>,
    /// `arm.home`: the board is homed when the line opens.
    home: bool,
    /// `arm.home_timeout_s` (0: derived from the board's settings).
    home_timeout_s: f64,
    /// How far homing has got on this line.
    stage: Stage,
    /// The board's last report (or its lock message) showed it in Alarm.
    in_alarm: bool,
    /// The `ALARM:n` code the board is locked in, 0 for none: set by the
    /// alarm, cleared only when the board is seen out of Alarm (unlocked by hand).
    alarm: u16,
    /// An alarm not yet taken by [`Bridge::take_alarm`].
    alarm_untaken: Option<u16>,
    status_period_ns: u64,
    /// `controller.lease_ms`, nanoseconds: how long a motion may wait for
    /// its first lease, and the longest any lease is held from its receipt.
    lease_ns: u64,
    /// A serial line is open: bytes may be written.
    online: bool,
    /// The arm answered a status query on this line and its settings fit.
    connected: bool,
    last_heard_ns: u64,
    /// When the last line was written.
    last_line_ns: u64,
    next_poll_ns: u64,
    /// Why motion is stopped, as the stop thread decided; `None` while it may move.
    latched: Option<StopCause>,
    /// While stopped, the watchdog allows the withdrawal of a snagged brush.
    withdraw_allowed: bool,
    /// The number of the last STOP taken in from the stop thread.
    stops_seen: u64,
    /// A stop byte or jog cancel was written and the arm has not yet been seen not jogging.
    cancelling: bool,
    /// A soft reset was written and GRBL's banner has not come back yet.
    resetting: bool,
    /// GRBL may hold a planned block no report has shown: one left by an
    /// earlier client, or a jog sent before a STOP and accepted after it
    /// (a feed hold met while GRBL is idle between two jogs, inside the
    /// parse of the next, holds before that jog is planned, and it is
    /// planned all the same). Cleared when GRBL is seen idle with every
    /// line answered, or restarts. (An earlier client's leftovers need no
    /// flag: a holding GRBL leaves the lines that wake it unanswered.)
    /// Set by every STOP that halts a motion with a jog sent: that jog's
    /// `ok` may have been read in the pass before the STOP was taken in.
    planner_may_hold: bool,
    plan: Option<MotionPlan>,
    /// The lease standing for the motion in `plan`.
    permit: Option<Permit>,
    /// The newest lease received, for a command that arrives after its lease.
    last_lease: Option<Lease>,
    /// The motion whose lease was last cut to `controller.lease_ms` (said once per motion).
    lease_cut_for: Option<u32>,
    /// A motion was accepted but waits for a status report showing the arm at rest.
    waiting_for_rest: bool,
    /// The last motion was abandoned: the phase is Fault, with this cause
    /// ([`StopCause::None`] unless the lease ran out), until the next motion.
    fault: Option<StopCause>,
    /// The motion a Connecting, Stopped or Fault phase refers to.
    subject: u32,
    last_completed: u32,
    position: Position,
    streamer: Streamer,
    stamper: Stamper,
    published: Option<(ArmPhase, u32, StopCause, u16)>,
    output: Vec<u8>,
    states: Vec<ArmState>,
}

impl Bridge {
    /// A bridge not yet connected to the arm, and stopped until the stop thread says otherwise.
    pub fn new(config: &Config) -> Bridge {
        let arm = &config.arm;
        Bridge {
            settings: MotionSettings::new(config),
            stop_byte: stop_byte(arm.stop_action),
            needs: Needs::from(config),
            board: Board::default(),
            planner: Planner::default(),
            refusal: None,
            home: arm.home,
            home_timeout_s: arm.home_timeout_s,
            stage: Stage::Settings,
            in_alarm: false,
            alarm: 0,
            alarm_untaken: None,
            status_period_ns: (1e9 / arm.status_hz) as u64,
            lease_ns: (config.controller.lease_ms * 1e6) as u64,
            online: false,
            connected: false,
            last_heard_ns: 0,
            last_line_ns: 0,
            next_poll_ns: 0,
            latched: StopState::INITIAL.cause,
            withdraw_allowed: false,
            stops_seen: StopState::INITIAL.count,
            cancelling: false,
            resetting: false,
            planner_may_hold: false,
            plan: None,
            permit: None,
            last_lease: None,
            lease_cut_for: None,
            waiting_for_rest: false,
            fault: None,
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
        self.stage = Stage::Settings;
        self.board = Board::default();
        self.planner = Planner::default();
        self.streamer.reset();
        self.cancelling = false;
        self.resetting = false;
        self.last_heard_ns = now_ns;
        self.next_poll_ns = now_ns + self.status_period_ns;
        // Ends whatever line an earlier client left unfinished: GRBL answers
        // the `\r` and the `\n` each, as two lines.
        self.output.extend_from_slice(b"\r\n");
        self.streamer.sent(String::new());
        self.streamer.sent(String::new());
        self.last_line_ns = now_ns;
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
            self.fault = Some(StopCause::None);
            self.subject = plan.stroke();
            self.publish(now_ns, false);
        }
        self.fault = None;
        self.online = false;
        self.connected = false;
        self.board = Board::default();
        self.waiting_for_rest = false;
        self.output.clear();
        self.streamer.reset();
        self.publish(now_ns, false);
    }

    /// Why this board cannot be used as configured (its `$$` settings do
    /// not fit the configuration); the bridge must not go on.
    pub fn refusal(&self) -> Option<&str> {
        self.refusal.as_deref()
    }

    /// True when the arm has not answered a status query for [`ANSWER_TIMEOUT_NS`].
    /// GRBL answers no status query during a homing cycle, which
    /// [`Bridge::poll`] bounds instead.
    pub fn is_silent(&self, now_ns: u64) -> bool {
        self.online
            && !matches!(self.stage, Stage::Cycle { .. })
            && now_ns.saturating_sub(self.last_heard_ns) > ANSWER_TIMEOUT_NS
    }

    /// True once the board has answered on this line and its settings fit,
    /// homing or connected: the bridge is alive and ready even while a
    /// homing cycle of tens of seconds runs.
    pub fn board_answered(&self) -> bool {
        self.connected || !matches!(self.stage, Stage::Settings)
    }

    /// An `ALARM:n` the board raised during service, once: what the watchdog
    /// is asked to latch a STOP for.
    pub fn take_alarm(&mut self) -> Option<u16> {
        self.alarm_untaken.take()
    }

    /// The stop thread's decision, taken in before anything else each pass.
    /// A new STOP (the stop thread has written the stop byte) abandons the
    /// motion, discards every jog not yet written and reports Stopped, even
    /// when it was released before this read; a new cause is reported; a
    /// release returns to Idle.
    pub fn on_stop(&mut self, stop: StopState, now_ns: u64) {
        if stop.count != self.stops_seen {
            self.stops_seen = stop.count;
            self.halt(stop.cause.unwrap_or(stop.tripped), stop.written, now_ns);
        }
        if self.withdraw_allowed != stop.withdraw {
            self.withdraw_allowed = stop.withdraw;
            info!(
                allowed = stop.withdraw,
                "the watchdog's leave to withdraw the brush"
            );
        }
        match stop.cause {
            Some(cause) => {
                if self.latched != Some(cause) {
                    debug!(cause = cause.describe(), "still stopped");
                    self.latched = Some(cause);
                    self.publish(now_ns, false);
                }
            }
            None => {
                if self.latched.take().is_some() {
                    debug!("STOP released: motion allowed");
                    self.publish(now_ns, false);
                }
            }
        }
    }

    /// The number of the last STOP taken in: a jog line may be written only
    /// while the stop thread has made no STOP since (see [`StopLink::write_line`]).
    ///
    /// [`StopLink::write_line`]: crate::stop_link::StopLink::write_line
    pub fn stops_seen(&self) -> u64 {
        self.stops_seen
    }

    /// A lease from the controller, for the running motion or the next
    /// one, held no longer than `controller.lease_ms` from `now_ns`, its receipt.
    pub fn on_lease(&mut self, lease: &Lease, now_ns: u64) {
        let (lease, cut) = lease::capped(lease, now_ns, self.lease_ns);
        if cut && self.lease_cut_for != Some(lease.stroke) {
            self.lease_cut_for = Some(lease.stroke);
            warn!(
                stroke = lease.stroke,
                lease_ms = self.lease_ns as f64 / 1e6,
                "a lease reached further than controller.lease_ms from its receipt: held for lease_ms only"
            );
        }
        let lease = &lease;
        self.last_lease = Some(*lease);
        if let Some(permit) = self.permit.as_mut() {
            permit.renew(lease, now_ns);
        }
    }

    /// A motion from the controller: refused while the arm is not connected
    /// or stopped (a latched STOP, or a silent watchdog), ignored while
    /// another motion runs, otherwise planned and started once the arm
    /// reports itself at rest and a lease for it is held.
    pub fn on_command(&mut self, command: &StrokeCommand, now_ns: u64) {
        let stroke = command.stroke;
        if !self.connected {
            warn!(stroke, "the arm is not connected: refusing the motion");
            self.subject = stroke;
            self.publish(now_ns, true);
            return;
        }
        let withdrawal = self.latched.is_some()
            && self.withdraw_allowed
            && command.kind == MotionKind::Retract
            && self.plan.is_none();
        if self.in_alarm {
            error!(
                stroke,
                alarm = self.alarm,
                "the board is in Alarm until someone unlocks it by hand: refusing the motion"
            );
            self.subject = stroke;
            self.publish(now_ns, true);
            return;
        }
        if let Some(cause) = self.latched.filter(|_| !withdrawal) {
            warn!(
                stroke,
                cause = cause.describe(),
                "the arm is stopped: refusing the motion"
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
        let planned = if withdrawal {
            MotionPlan::withdrawal(command, &self.settings, &self.position)
        } else {
            MotionPlan::new(command, &self.settings, &self.position)
        };
        match planned {
            Ok(plan) => {
                let mut permit = Permit::awaiting(stroke, now_ns, self.lease_ns);
                if let Some(lease) = &self.last_lease {
                    permit.renew(lease, now_ns);
                }
                info!(
                    stroke,
                    kind = ?command.kind,
                    start_z_mm = command.start_z_mm,
                    end_z_mm = command.end_z_mm,
                    feed_mm_per_min = command.feed_mm_per_min,
                    jogs = plan.jogs().len(),
                    leased = permit.granted(),
                    withdrawal,
                    "motion accepted"
                );
                self.plan = Some(plan);
                self.permit = Some(permit);
                self.fault = None;
                self.subject = stroke;
                self.waiting_for_rest = true;
                // Ask at once whether the arm is at rest rather than wait a poll period.
                self.next_poll_ns = now_ns;
                self.publish(now_ns, false);
            }
            Err(e) => {
                error!(error = %e, "refusing the motion");
                self.fault = Some(StopCause::None);
                self.subject = stroke;
                self.publish(now_ns, true);
            }
        }
    }

    /// One line from GRBL, read at `now_ns`.
    pub fn on_line(&mut self, line: &str, now_ns: u64) {
        match parse_line(line) {
            Ok(Response::Ok) => match self.streamer.answered() {
                Some(answered) => self.accepted(&answered, now_ns),
                None => warn!("ok with no line outstanding"),
            },
            Ok(Response::Error(code)) => match self.streamer.answered() {
                Some(answered) if answered.line == Board::QUERY => {
                    // `$$` is refused while GRBL holds or runs a cycle: asked again at rest.
                    debug!(code, "GRBL did not report its settings yet");
                    self.board = Board::default();
                }
                Some(answered) if answered.line.is_empty() => {
                    debug!(code, "GRBL refused what an earlier client left unfinished")
                }
                Some(answered)
                    if answered.line == homing::HOME || answered.line == homing::BUILD_INFO =>
                {
                    self.refuse(homing::refused(&answered.line, code));
                }
                Some(answered) if !answered.abandoned => {
                    error!(
                        line = answered.line,
                        code, "GRBL refused a line: motion abandoned"
                    );
                    self.abandon(StopCause::None, now_ns);
                }
                Some(answered) => {
                    debug!(line = answered.line, code, "GRBL refused an abandoned jog")
                }
                None => warn!(code, "GRBL reported an error with no line outstanding"),
            },
            Ok(Response::Alarm(code)) => self.on_alarm(code, now_ns),
            Ok(Response::Status(status)) => self.on_status(&status, now_ns),
            Ok(Response::Welcome(version)) => {
                warn!(version, "GRBL (re)started: its buffers are empty");
                self.streamer.reset();
                self.cancelling = false;
                self.planner_may_hold = false;
                if !self.board.is_read() {
                    self.board = Board::default();
                }
                // The bridge's own reset, which ended a hold: a motion still
                // waiting for rest has sent nothing, and starts once GRBL
                // reports it idle. Any other restart loses what it ran.
                let ours = std::mem::take(&mut self.resetting);
                if !(ours && self.waiting_for_rest) {
                    self.forget(StopCause::None, now_ns);
                }
            }
            Ok(Response::Feedback(message)) => self.on_message(&message),
            Ok(Response::Setting { number, value }) => self.board.record(number, value),
            Err(e) => warn!(error = %e, "ignoring a line from the arm"),
        }
    }

    /// GRBL accepted `answered` (`ok`).
    fn accepted(&mut self, answered: &Unanswered, now_ns: u64) {
        if answered.line == Board::QUERY {
            self.settings_read(now_ns);
        } else if answered.line == homing::BUILD_INFO {
            self.build_read(now_ns);
        } else if answered.line == homing::HOME {
            if let Stage::Cycle { expected, .. } = self.stage {
                info!("homing done; checking the home position");
                self.stage = Stage::Check { expected };
                self.next_poll_ns = now_ns;
            }
        } else if answered.line.is_empty() {
            // The wake-up line.
        } else if answered.abandoned {
            // Sent before the STOP and perhaps still in GRBL's receive
            // buffer when the stop byte came: then it entered the planner
            // after the cancel, and moves unless cancelled, or waits there
            // behind a hold.
            warn!(
                line = answered.line,
                "a jog sent before the stop entered the planner: stopping it"
            );
            self.planner_may_hold = true;
            self.cancel_jogs();
        } else if let Some(plan) = self.plan.as_mut() {
            plan.mark_accepted();
        }
    }

    /// Time passes: ask for a status report when one is due, and cancel the
    /// motion if its lease ran out (or never came).
    pub fn poll(&mut self, now_ns: u64) {
        if !self.online {
            return;
        }
        if now_ns >= self.next_poll_ns {
            self.output.push(STATUS_QUERY);
            self.next_poll_ns = now_ns + self.status_period_ns;
        }
        if let Stage::Cycle {
            since_ns,
            timeout_ns,
            ..
        } = self.stage
            && now_ns.saturating_sub(since_ns) > timeout_ns
        {
            self.refuse(format!(
                "$H was not answered within {} s (arm.home_timeout_s, or twice the longest cycle $24-$27 and $13x allow when 0): the homing cycle hung or the line failed",
                timeout_ns as f64 / 1e9
            ));
        }
        let (Some(plan), Some(permit)) = (&self.plan, &self.permit) else {
            return;
        };
        if !permit.expired(now_ns) {
            return;
        }
        let stroke = plan.stroke();
        if permit.granted() {
            error!(stroke, "the controller's lease ran out: motion cancelled");
        } else {
            error!(
                stroke,
                lease_ms = self.lease_ns as f64 / 1e6,
                "no lease arrived for the motion: motion abandoned"
            );
        }
        self.abandon(StopCause::LeaseExpired, now_ns);
    }

    /// Writes every jog line that flow control and the lease allow now,
    /// each with its line ending, through `write`, which returns false when
    /// the line may not go out (a STOP came first). A line counts as sent
    /// only once `write` has written it.
    pub fn stream<E>(
        &mut self,
        now_ns: u64,
        mut write: impl FnMut(&[u8]) -> Result<bool, E>,
    ) -> Result<(), E> {
        while let Some(line) = self.next_line(now_ns) {
            let mut bytes = line.clone().into_bytes();
            bytes.push(b'\n');
            if !write(&bytes)? {
                break;
            }
            if let Some(plan) = self.plan.as_mut() {
                plan.mark_sent();
            }
            self.streamer.sent(line.clone());
            self.last_line_ns = now_ns;
            debug!(
                line,
                unanswered_bytes = self.streamer.unanswered_bytes(),
                "jog sent"
            );
        }
        Ok(())
    }

    /// The process is ending: cancel any jog so that the arm never keeps moving without its bridge.
    pub fn shutdown(&mut self) {
        self.plan = None;
        self.cancel_jogs();
    }

    /// The next jog line that may be written now, without its line ending.
    fn next_line(&self, now_ns: u64) -> Option<String> {
        let stopped = self.latched.is_some() && !self.withdrawing();
        if !self.connected || stopped || self.waiting_for_rest || self.in_alarm {
            return None;
        }
        let plan = self.plan.as_ref()?;
        if !self.permit.is_some_and(|p| p.allows(now_ns)) {
            return None;
        }
        let line = plan.next_unsent()?.line();
        self.streamer
            .may_send(line.len() + 1, plan.in_flight())
            .then_some(line)
    }

    /// A withdrawal runs while stopped, with the watchdog's leave.
    fn withdrawing(&self) -> bool {
        self.withdraw_allowed && self.plan.as_ref().is_some_and(MotionPlan::is_withdrawal)
    }

    /// A new STOP from the stop thread: the motion ends here.
    fn halt(&mut self, cause: StopCause, written: bool, now_ns: u64) {
        if self.online {
            if !written {
                // The stop thread had no line to write to: the stop byte goes first of anything.
                self.output.insert(0, self.stop_byte);
            }
            self.cancelling = true;
            if matches!(self.stage, Stage::Cycle { .. }) {
                // The homing cycle ignores a feed hold and a jog cancel: only a reset ends it.
                warn!("STOP during the homing cycle: soft reset");
                self.output.push(SOFT_RESET);
            }
        }
        self.latched = Some(cause);
        let cancelled = self.plan.take();
        if cancelled.as_ref().is_some_and(|p| p.last_sent().is_some()) {
            // A jog of this motion may have been planned behind the hold
            // with its `ok` read before this STOP was taken in (in the
            // same pass), so that no abandoned line showed it.
            self.planner_may_hold = true;
        }
        if let Some(plan) = &cancelled {
            self.subject = plan.stroke();
        } else if self.connected && self.fault.is_none() {
            self.subject = self.last_completed;
        }
        self.streamer.abandon();
        self.waiting_for_rest = false;
        self.fault = None;
        warn!(
            cause = cause.describe(),
            stroke = self.subject,
            cancelled_motion = cancelled.is_some(),
            stop_byte_by_bridge = self.online && !written,
            "STOP: motion halted and its queue discarded"
        );
        self.publish(now_ns, false);
    }

    fn on_status(&mut self, status: &Status, now_ns: u64) {
        self.last_heard_ns = now_ns;
        self.position = status.position;
        self.in_alarm = status.state == MachineState::Alarm;
        if !self.in_alarm && self.alarm != 0 && status.state != MachineState::Home {
            warn!(
                alarm = self.alarm,
                "the board is out of Alarm: someone unlocked it by hand"
            );
            self.alarm = 0;
        }
        self.planner.on_report(status);
        self.streamer
            .on_report(status.buffers.and_then(|b| self.planner.queued(b)));
        if status.state != MachineState::Jog {
            self.cancelling = false;
        } else if self.latched.is_some() && !self.withdrawing() && !self.cancelling {
            // Jogging while stopped, with no cancel under way (such as
            // motion left by an earlier bridge): cancel it.
            self.cancel_jogs();
        }
        let may_start = self.latched.is_none() || self.withdrawing();
        self.end_a_hold(status, may_start);
        if status.state == MachineState::Idle && self.streamer.all_answered() {
            // Idle, GRBL runs any block it plans at once: none waits.
            self.planner_may_hold = false;
        }
        if status.state == MachineState::Idle
            && !self.streamer.all_answered()
            && now_ns.saturating_sub(self.last_line_ns) > LOST_ANSWER_NS
        {
            // Idle, GRBL parses a line within milliseconds of receiving
            // it: these answers were garbled or lost on the line. Counted
            // as accepted; where one was not, the arm comes to rest short
            // of its target and the motion is abandoned.
            warn!(
                lines = self.streamer.unanswered_lines(),
                "GRBL is idle with lines unanswered: their answers were lost on the line"
            );
            while let Some(answered) = self.streamer.answered() {
                self.accepted(&answered, now_ns);
            }
        }
        if !self.connected {
            self.ask_for_settings(status, now_ns);
            self.home_when_ready(status, now_ns);
        }
        self.track_motion(status, now_ns);
        self.publish(now_ns, true);
    }

    /// Asks for `$$` once GRBL is at rest, every line answered and no
    /// reset under way (it refuses `$$` while holding).
    fn ask_for_settings(&mut self, status: &Status, now_ns: u64) {
        let at_rest = matches!(status.state, MachineState::Idle | MachineState::Alarm);
        if self.board.is_requested() || !at_rest || !self.streamer.all_answered() || self.resetting
        {
            return;
        }
        info!(
            state = ?status.state,
            x_mm = status.position.x,
            y_mm = status.position.y,
            z_mm = status.position.z,
            "the arm answered; reading its settings"
        );
        self.output.extend_from_slice(Board::QUERY.as_bytes());
        self.output.push(b'\n');
        self.streamer.sent(Board::QUERY.into());
        self.last_line_ns = now_ns;
        self.board.requested();
    }

    /// `$$` was answered: the board's settings are checked against the configuration.
    fn settings_read(&mut self, now_ns: u64) {
        if self.board.incomplete() {
            warn!("GRBL's settings report came incomplete (a line lost on the way): asking again");
            self.board = Board::default();
            return;
        }
        let mask = self.board.setting(10).unwrap_or_default();
        let checked = self
            .board
            .check(&self.needs)
            .and_then(|fit| self.planner.check(mask).map(|()| fit));
        match checked {
            Ok(summary) => {
                self.settings.on_board(summary.accel_mm_per_s2);
                info!(
                    max_rate_mm_per_min = ?summary.max_rate_mm_per_min,
                    accel_mm_per_s2 = ?summary.accel_mm_per_s2,
                    travel_mm = ?summary.travel_mm,
                    braking_at_stroke_feed_mm = summary.braking_mm,
                    planner_blocks_free_when_empty = ?self.planner.free_when_empty(),
                    hair_feed_mm_per_min = self.settings.hair_feed_mm_per_min,
                    "GRBL settings fit the configuration"
                );
                self.settings_fit(now_ns);
            }
            Err(reason) => {
                error!(reason, "GRBL settings do not fit the configuration");
                self.refusal = Some(reason);
            }
        }
    }

    /// GRBL holding at rest (a feed-hold STOP) parses no line, and resuming
    /// it with `~` runs whatever it still holds: a line in its receive
    /// buffer (sent before the STOP, or left by an earlier bridge), or a
    /// block in its planner, which its `Bf:` report shows and which
    /// without `Bf:` (`$10=1`) may be there whenever a jog was accepted
    /// after the STOP or nobody has seen GRBL idle since connecting. Such a
    /// hold is ended by a soft reset, which at rest empties both, keeps the
    /// position and raises no alarm; any other is resumed with `~` when a
    /// motion may start.
    fn end_a_hold(&mut self, status: &Status, may_start: bool) {
        if status.state != (MachineState::Hold { complete: true }) || self.resetting {
            return;
        }
        let lines_waiting = !self.streamer.all_answered();
        let blocks_may_wait = match status.buffers {
            // A size not read yet: assume the worst.
            Some(buffers) => self.planner.queued(buffers).is_none_or(|q| q > 0),
            None => self.planner_may_hold,
        };
        if lines_waiting || blocks_may_wait {
            warn!(
                lines_waiting,
                blocks_may_wait,
                blocks_reported = status.buffers.is_some(),
                "GRBL holds at rest with what it may still run: soft reset to discard it"
            );
            self.output.push(SOFT_RESET);
            self.resetting = true;
        } else if self.waiting_for_rest && may_start {
            // Nothing queued and nothing waiting: resuming moves nothing and
            // lets the motion start.
            self.output.push(CYCLE_START);
        }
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
            self.abandon(StopCause::None, now_ns);
            return;
        }
        let at_rest = self.planner.at_rest(status) && self.streamer.all_answered();
        if self.waiting_for_rest {
            if at_rest {
                // The motion begins where the arm came to rest.
                self.waiting_for_rest = false;
                plan.start_from(&status.position);
            }
            return;
        }
        plan.observe(
            &status.position,
            status.buffers.and_then(|b| self.planner.queued(b)),
            at_rest,
        );
        if !at_rest {
            return;
        }
        // At rest with every line answered, GRBL ran every jog it was sent:
        // the arm stands at the last one's target unless something else
        // (a hold, a cancel, a limit) cut the motion short.
        if let Some(last) = plan.last_sent()
            && !last.ends_at(&status.position)
        {
            let short_of = plan.first_unreached().unwrap_or(last).line();
            error!(
                stroke = plan.stroke(),
                line = short_of,
                x_mm = status.position.x,
                y_mm = status.position.y,
                z_mm = status.position.z,
                "the arm came to rest short of a jog's target: motion abandoned"
            );
            self.abandon(StopCause::None, now_ns);
            return;
        }
        if plan.all_reached() {
            info!(stroke = plan.stroke(), "motion done");
            self.last_completed = plan.stroke();
            self.plan = None;
        }
    }

    /// Gives up the running motion: cancel what GRBL has, forget what was
    /// not sent, report Fault with `cause`.
    fn abandon(&mut self, cause: StopCause, now_ns: u64) {
        if self.plan.is_some() {
            self.cancel_jogs();
        }
        self.forget(cause, now_ns);
    }

    /// Gives up the running motion without a word to GRBL (which has just
    /// restarted, so holds nothing: a stop byte now would only leave it
    /// holding, and be reset again); report Fault with `cause`.
    fn forget(&mut self, cause: StopCause, now_ns: u64) {
        let Some(plan) = self.plan.take() else {
            return;
        };
        self.streamer.abandon();
        self.waiting_for_rest = false;
        self.fault = Some(cause);
        self.subject = plan.stroke();
        self.publish(now_ns, false);
    }

    /// Writes the stop byte (a feed hold or jog cancel cancels a running
    /// jog); no other is sent for a running jog until the arm is seen not
    /// jogging.
    fn cancel_jogs(&mut self) {
        if self.online {
            self.output.push(self.stop_byte);
            self.cancelling = true;
        }
    }

    fn current(&self) -> (ArmPhase, u32, StopCause) {
        if !self.connected {
            (ArmPhase::Connecting, self.subject, StopCause::None)
        } else if let Some(cause) = self.latched {
            match &self.plan {
                Some(plan) if self.withdrawing() => (plan.phase(), plan.stroke(), cause),
                _ => (ArmPhase::Stopped, self.subject, cause),
            }
        } else if let Some(plan) = &self.plan {
            (plan.phase(), plan.stroke(), StopCause::None)
        } else if self.in_alarm {
            (ArmPhase::Fault, self.subject, StopCause::None)
        } else if let Some(cause) = self.fault {
            (ArmPhase::Fault, self.subject, cause)
        } else {
            (ArmPhase::Idle, self.last_completed, StopCause::None)
        }
    }

    /// Queues the current state if it changed, or in any case when `always`.
    fn publish(&mut self, now_ns: u64, always: bool) {
        let current = self.current();
        let (phase, stroke, cause) = current;
        if !always && self.published == Some((phase, stroke, cause, self.alarm)) {
            return;
        }
        let (phase, stroke, stop_cause) = current;
        self.published = Some((phase, stroke, stop_cause, self.alarm));
        self.states.push(ArmState {
            stamp: self.stamper.stamp_at(now_ns),
            stroke,
            phase,
            z_mm: self.position.z,
            x_mm: self.position.x,
            stop_cause,
            alarm: self.alarm,
        });
    }
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;
    use std::convert::Infallible;

    use detangle_shared::config::{ArmConfig, StopAction};

    use super::*;
    use crate::grbl::{FEED_HOLD, JOG_CANCEL};

    const IDLE: &str = "<Idle|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0>";
    /// `controller.lease_ms` by default, in nanoseconds.
    const LEASE_NS: u64 = 100_000_000;
    /// A lease a live controller keeps renewing.
    const FOREVER: u64 = u64::MAX;

    fn config(stop_action: StopAction) -> Config {
        Config {
            arm: ArmConfig {
                stop_action,
                ..ArmConfig::default()
            },
            ..Config::default()
        }
    }

    fn stopped(cause: StopCause, count: u64, written: bool) -> StopState {
        StopState {
            cause: Some(cause),
            count,
            written,
            tripped: cause,
            withdraw: false,
        }
    }

    /// Released after STOP number `count`, which was a force STOP.
    fn released(count: u64) -> StopState {
        StopState {
            cause: None,
            count,
            written: true,
            tripped: StopCause::ForceThreshold,
            withdraw: false,
        }
    }

    /// What `$$` gives on the rig's board: GRBL 1.1h's defaults with feed,
    /// acceleration and travel set up.
    const SETTINGS: [&str; 13] = [
        "$10=1",
        "$20=0",
        "$22=0",
        "$110=20000.000",
        "$111=20000.000",
        "$112=20000.000",
        "$120=2000.000",
        "$121=2000.000",
        "$122=2000.000",
        "$130=200.000",
        "$131=1000.000",
        "$132=1000.000",
        "ok",
    ];

    /// The motion settings the bridge plans with once it has read [`SETTINGS`].
    fn board_settings(config: &Config) -> MotionSettings {
        let mut settings = MotionSettings::new(config);
        settings.on_board([2000.0; 3]);
        settings
    }

    /// A line just opened to an idle arm: the wake-up answered, the
    /// settings asked for; the watchdog heard and not latched.
    fn opened(stop_action: StopAction) -> Bridge {
        let mut bridge = Bridge::new(&config(stop_action));
        bridge.link_opened(0);
        assert_eq!(bridge.take_output(), b"\r\n?");
        bridge.on_line("ok", 1);
        bridge.on_line("ok", 1);
        bridge.on_line(IDLE, 1);
        assert_eq!(bridge.take_output(), b"$$\n");
        bridge.on_stop(released(0), 1);
        assert_eq!(bridge.phase(), ArmPhase::Connecting);
        bridge
    }

    /// Connected to an idle arm, with the watchdog heard and not latched.
    fn connected(stop_action: StopAction) -> Bridge {
        let mut bridge = opened(stop_action);
        for line in SETTINGS {
            bridge.on_line(line, 1);
        }
        assert_eq!(bridge.phase(), ArmPhase::Idle);
        bridge.take_states();
        bridge
    }

    fn command(stroke: u32, kind: MotionKind) -> StrokeCommand {
        StrokeCommand {
            stamp: Stamper::default().stamp_at(1),
            stroke,
            kind,
            y_mm: 0.0,
            start_z_mm: 20.0,
            end_z_mm: 5.0,
            feed_mm_per_min: 6000.0,
        }
    }

    fn lease(stroke: u32, valid_until_ns: u64) -> Lease {
        Lease {
            stamp: Stamper::default().stamp_at(1),
            stroke,
            valid_until_ns,
        }
    }

    /// A command, after its lease as the controller sends them.
    fn start(bridge: &mut Bridge, stroke: u32, kind: MotionKind, now: u64) {
        bridge.on_lease(&lease(stroke, FOREVER), now);
        bridge.on_command(&command(stroke, kind), now);
    }

    /// Every jog line the bridge streams now, through a gate that lets them all through.
    fn stream(bridge: &mut Bridge, now: u64) -> Vec<String> {
        let mut lines = Vec::new();
        bridge
            .stream(now, |bytes| {
                let line = bytes.strip_suffix(b"\n").expect("a line ending");
                lines.push(String::from_utf8(line.to_vec()).unwrap());
                Ok::<_, Infallible>(true)
            })
            .unwrap();
        lines
    }

    /// One main-loop pass without input: poll, then stream.
    fn pump(bridge: &mut Bridge, now: u64) -> Vec<String> {
        bridge.poll(now);
        stream(bridge, now)
    }

    /// A GRBL that accepts every jog at once and finishes one block per status report.
    #[derive(Default)]
    struct FakeArm {
        planner: VecDeque<[Option<f64>; 3]>,
        position: Position,
        deepest: usize,
        received: Vec<String>,
        /// Report the planner (`Bf:`), as `$10=3` asks.
        buffers: bool,
    }

    /// A jog line's targets, X, Y and Z.
    fn targets(line: &str) -> [Option<f64>; 3] {
        let rest = line.strip_prefix("$J=G90 ").expect("an absolute jog");
        let mut target = [None; 3];
        for word in rest.split(' ') {
            let axis = match word.as_bytes()[0] {
                b'X' => 0,
                b'Y' => 1,
                b'Z' => 2,
                _ => continue,
            };
            target[axis] = Some(word[1..].parse().unwrap());
        }
        target
    }

    impl FakeArm {
        /// Takes the bridge's jog lines, answers each with `ok`, then sends a status report.
        fn exchange(&mut self, bridge: &mut Bridge, now: u64) {
            self.deliver(bridge, now);
            self.report(bridge, now);
        }

        /// Takes the jog lines the bridge streams now and answers each with
        /// `ok`; realtime bytes are dropped.
        fn deliver(&mut self, bridge: &mut Bridge, now: u64) {
            bridge.take_output();
            for line in stream(bridge, now) {
                self.planner.push_back(targets(&line));
                self.deepest = self.deepest.max(self.planner.len());
                self.received.push(line);
                bridge.on_line("ok", now);
            }
        }

        /// Finishes the oldest block, sends a status report and lets the bridge poll.
        fn report(&mut self, bridge: &mut Bridge, now: u64) {
            if let Some([x, y, z]) = self.planner.pop_front() {
                let p = &mut self.position;
                (p.x, p.y, p.z) = (x.unwrap_or(p.x), y.unwrap_or(p.y), z.unwrap_or(p.z));
            }
            let state = if self.planner.is_empty() {
                "Idle"
            } else {
                "Jog"
            };
            let buffers = if self.buffers {
                format!("|Bf:{},128", 15 - self.planner.len())
            } else {
                String::new()
            };
            let p = &self.position;
            let report = format!(
                "<{state}|MPos:{:.3},{:.3},{:.3}{buffers}|FS:0,0>",
                p.x, p.y, p.z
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

    fn last_state(bridge: &mut Bridge) -> (ArmPhase, u32, StopCause) {
        let state = *bridge.take_states().last().expect("a state was published");
        (state.phase, state.stroke, state.stop_cause)
    }

    #[test]
    fn connecting_then_stopped_until_the_watchdog_releases_then_idle() {
        let mut bridge = Bridge::new(&config(StopAction::JogCancel));
        assert_eq!(bridge.phase(), ArmPhase::Connecting);
        bridge.link_opened(0);
        assert_eq!(bridge.take_output(), b"\r\n?");
        // GRBL answers the wake-up line with `ok`s no line of ours asked for.
        bridge.on_line("ok", 1);
        bridge.on_line("ok", 1);
        assert!(bridge.take_states().is_empty());
        bridge.on_line("<Idle|MPos:0.000,0.000,42.000|FS:0,0>", 7);
        assert_eq!(bridge.take_output(), b"$$\n", "its settings are read first");
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Connecting, 0, StopCause::None)
        );
        for line in SETTINGS {
            bridge.on_line(line, 7);
        }
        let states = bridge.take_states();
        assert_eq!(states.len(), 1);
        assert_eq!(
            (states[0].phase, states[0].stroke, states[0].stop_cause),
            (ArmPhase::Stopped, 0, StopCause::WatchdogSilent),
            "nothing heard from the watchdog yet"
        );
        assert_eq!((states[0].z_mm, states[0].stamp.timestamp_ns), (42.0, 7));
        // The watchdog starts latched: still stopped, for its reason.
        bridge.on_stop(stopped(StopCause::Startup, 0, false), 8);
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Stopped, 0, StopCause::Startup)
        );
        bridge.on_stop(released(0), 9);
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Idle, 0, StopCause::None)
        );
        assert!(bridge.take_output().is_empty());
    }

    /// A line opened to a board at rest that reports `idle`, its `$$`
    /// with `$10` as `mask` says; the watchdog heard and not latched.
    fn connected_to(idle: &str, mask: &str) -> Bridge {
        let mut bridge = Bridge::new(&config(StopAction::FeedHold));
        bridge.link_opened(0);
        bridge.take_output();
        bridge.on_line("ok", 1);
        bridge.on_line("ok", 1);
        bridge.on_line(idle, 1);
        assert_eq!(bridge.take_output(), b"$$\n");
        bridge.on_stop(released(0), 1);
        for line in SETTINGS {
            bridge.on_line(if line.starts_with("$10=") { mask } else { line }, 1);
        }
        bridge.take_states();
        bridge
    }

    /// Grbl-Mega at rest: a 36-block planner, 35 free.
    const MEGA_IDLE: &str = "<Idle|MPos:0.000,0.000,0.000|Bf:35,128|FS:0,0>";

    #[test]
    fn a_board_with_a_bigger_planner_is_given_no_more_than_two_jogs() {
        let mut bridge = connected_to(MEGA_IDLE, "$10=3");
        assert_eq!((bridge.refusal(), bridge.phase()), (None, ArmPhase::Idle));
        // 20 mm down to 5: three jogs of 5 mm.
        start(&mut bridge, 2, MotionKind::Stroke, 10);
        bridge.on_line(MEGA_IDLE, 11);
        let first = pump(&mut bridge, 11);
        assert_eq!(first.len(), 2, "{first:?}");
        bridge.on_line("ok", 12);
        bridge.on_line("ok", 12);
        // Both in the planner: 33 of 35 free.
        bridge.on_line("<Jog|MPos:0.000,0.000,19.000|Bf:33,128|FS:6000,0>", 13);
        assert!(pump(&mut bridge, 13).is_empty(), "two blocks already");
        bridge.on_line("<Jog|MPos:0.000,0.000,14.000|Bf:34,128|FS:6000,0>", 14);
        assert_eq!(pump(&mut bridge, 14).len(), 1, "one ran out: one more");
    }

    #[test]
    fn a_hold_with_a_block_in_a_bigger_planner_is_reset_not_resumed() {
        let mut bridge = connected_to(MEGA_IDLE, "$10=3");
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 5);
        bridge.on_stop(released(1), 6);
        start(&mut bridge, 2, MotionKind::Park, 7);
        bridge.take_output();
        // One block waits behind the hold: 34 of 35 free.
        bridge.on_line("<Hold:0|MPos:0.000,0.000,0.000|Bf:34,128|FS:0,0>", 8);
        assert_eq!(bridge.take_output(), [SOFT_RESET]);
    }

    #[test]
    fn a_board_asked_for_bf_that_reports_none_is_refused() {
        let bridge = connected_to("<Idle|MPos:0.000,0.000,0.000|FS:0,0>", "$10=3");
        let refusal = bridge.refusal().expect("refused");
        assert!(
            refusal.contains("$10=3") && refusal.contains("Bf:"),
            "{refusal}"
        );
        assert_eq!(bridge.phase(), ArmPhase::Connecting);
        // With $10=1 the bridge counts its own jogs.
        let bridge = connected_to("<Idle|MPos:0.000,0.000,0.000|FS:0,0>", "$10=1");
        assert_eq!((bridge.refusal(), bridge.phase()), (None, ArmPhase::Idle));
    }

    #[test]
    fn a_stroke_goes_through_its_phases_as_the_arm_reports_progress() {
        for buffers in [false, true] {
            let mut bridge = connected(StopAction::JogCancel);
            start(&mut bridge, 7, MotionKind::Stroke, 10);
            let mut arm = FakeArm {
                buffers,
                ..FakeArm::default()
            };
            bridge.poll(10);
            let mut now = 10;
            while bridge.phase() != ArmPhase::Idle {
                now += 1;
                arm.exchange(&mut bridge, now);
                assert!(now < 1000, "stuck in {:?}", bridge.phase());
            }
            let expected: Vec<String> = MotionPlan::new(
                &command(7, MotionKind::Stroke),
                &board_settings(&Config::default()),
                &Position::default(),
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
    }

    #[test]
    fn stroking_begins_only_once_the_engage_has_finished() {
        // No `Bf:` in the reports ($10=1): progress is the position passing targets.
        let mut bridge = connected(StopAction::JogCancel);
        start(&mut bridge, 1, MotionKind::Stroke, 10);
        bridge.poll(10);
        let at = |state: &str, x: f64| format!("<{state}|MPos:{x:.3},0.000,20.000|FS:0,0>");
        bridge.on_line(&at("Idle", 0.0), 11);
        assert_eq!(pump(&mut bridge, 11).len(), 2, "disengage and travel");
        bridge.on_line("ok", 12);
        bridge.on_line("ok", 12);
        bridge.on_line(&at("Idle", 0.0), 13);
        let engage = pump(&mut bridge, 13);
        assert_eq!(
            engage,
            ["$J=G90 X5.000 F6000.000", "$J=G90 X10.000 F6000.000"]
        );
        bridge.on_line("ok", 14);
        bridge.on_line("ok", 14);
        // Blending through X5 without stopping there: the next segment goes out.
        bridge.on_line(&at("Jog", 6.2), 15);
        assert_eq!(pump(&mut bridge, 15), ["$J=G90 X15.000 F6000.000"]);
        for (x, next) in [(12.0, "X20"), (17.5, "X25"), (21.0, "X30"), (26.0, "Z15")] {
            bridge.on_line("ok", 16);
            bridge.on_line(&at("Jog", x), 16);
            assert_eq!(bridge.phase(), ArmPhase::Approaching);
            let sent = pump(&mut bridge, 16);
            assert_eq!(sent.len(), 1, "{sent:?}");
            assert!(sent[0].contains(next), "{sent:?}");
        }
        bridge.on_line("ok", 17);
        bridge.on_line(&at("Jog", 29.9), 17);
        assert_eq!(bridge.phase(), ArmPhase::Approaching);
        bridge.on_line(&at("Jog", 29.96), 18);
        assert_eq!(bridge.phase(), ArmPhase::Stroking);
    }

    #[test]
    fn a_motion_waits_until_the_arm_is_at_rest() {
        let mut bridge = connected(StopAction::JogCancel);
        start(&mut bridge, 1, MotionKind::Park, 10);
        bridge.poll(10);
        assert_eq!(
            bridge.take_output(),
            b"?",
            "the status query is brought forward"
        );
        assert!(stream(&mut bridge, 10).is_empty());
        bridge.on_line("<Jog|MPos:0.000,0.000,3.000|Bf:14,128|FS:100,0>", 11);
        assert!(pump(&mut bridge, 11).is_empty());
        bridge.on_line(IDLE, 12);
        assert_eq!(pump(&mut bridge, 12).len(), 2);
    }

    #[test]
    fn park_ends_idle_with_its_stroke_number() {
        let mut bridge = connected(StopAction::JogCancel);
        start(&mut bridge, 3, MotionKind::Park, 10);
        let mut arm = FakeArm::default();
        bridge.poll(10);
        for now in 11..20 {
            arm.exchange(&mut bridge, now);
        }
        assert_eq!(
            arm.received,
            [
                "$J=G90 X0.000 F6000.000",
                "$J=G90 Y0.000 Z5.000 F15000.000",
                "$J=G90 Y0.000 Z10.000 F15000.000",
                "$J=G90 Y0.000 Z15.000 F15000.000",
                "$J=G90 Y0.000 Z20.000 F15000.000"
            ]
        );
        assert_eq!(bridge.phase(), ArmPhase::Idle);
        assert_eq!(bridge.take_states().last().unwrap().stroke, 3);
    }

    fn mid_stroke(stop_action: StopAction) -> (Bridge, FakeArm) {
        let mut bridge = connected(stop_action);
        start(&mut bridge, 7, MotionKind::Stroke, 10);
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
    fn a_stop_halts_the_motion_and_nothing_more_is_sent() {
        let (mut bridge, mut arm) = mid_stroke(StopAction::JogCancel);
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 100);
        assert!(
            bridge.take_output().is_empty(),
            "the stop thread has written the stop byte"
        );
        assert_eq!(
            last_state(&mut bridge),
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
    fn a_stop_released_before_the_main_loop_saw_it_still_halts_the_motion() {
        let (mut bridge, mut arm) = mid_stroke(StopAction::FeedHold);
        let unsent = bridge.plan.as_ref().unwrap().jogs().len();
        // The stop thread tripped on silence and released on the next fresh
        // state, both between two reads of the main loop.
        let mut stop = released(1);
        stop.tripped = StopCause::WatchdogSilent;
        bridge.on_stop(stop, 100);
        let states = bridge.take_states();
        assert_eq!(
            states
                .iter()
                .map(|s| (s.phase, s.stroke, s.stop_cause))
                .collect::<Vec<_>>(),
            [
                (ArmPhase::Stopped, 7, StopCause::WatchdogSilent),
                (ArmPhase::Idle, 0, StopCause::None)
            ],
            "the halt is published, then the release"
        );
        assert!(bridge.plan.is_none(), "the stopped motion is discarded");
        let sent_before = arm.received.len();
        for now in 101..200 {
            arm.exchange(&mut bridge, now);
            assert!(
                pump(&mut bridge, now).is_empty(),
                "nothing of the motion is streamed"
            );
        }
        assert_eq!(arm.received.len(), sent_before, "{unsent} jogs planned");
        assert_eq!(bridge.stops_seen(), 1);
    }

    #[test]
    fn the_bridge_writes_the_stop_byte_first_when_the_stop_thread_could_not() {
        for (action, byte) in [
            (StopAction::JogCancel, JOG_CANCEL),
            (StopAction::FeedHold, FEED_HOLD),
        ] {
            let (mut bridge, _arm) = mid_stroke(action);
            // Much later, the lease renewed: a status query is due.
            bridge.on_lease(&lease(7, FOREVER), u64::MAX / 2);
            bridge.poll(u64::MAX / 2);
            bridge.on_stop(stopped(StopCause::ForceThreshold, 1, false), 100);
            assert_eq!(bridge.take_output(), [byte, STATUS_QUERY], "{action:?}");
        }
    }

    #[test]
    fn feed_hold_is_not_followed_by_a_jog_cancel() {
        let (mut bridge, _arm) = mid_stroke(StopAction::FeedHold);
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 100);
        // GRBL 1.1 turns the hold into a jog cancel: the arm decelerates and comes to rest.
        bridge.on_line("<Jog|MPos:30.000,0.000,12.000|Bf:14,128|FS:3000,0>", 101);
        bridge.on_line("<Idle|MPos:30.000,0.000,11.800|Bf:15,128|FS:0,0>", 102);
        assert!(bridge.take_output().is_empty());
    }

    #[test]
    fn a_hold_left_at_rest_by_a_feed_hold_is_ended_when_a_motion_waits() {
        let mut bridge = connected(StopAction::FeedHold);
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 5);
        let held = "<Hold:0|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0>";
        bridge.on_line(held, 6);
        assert!(
            bridge.take_output().is_empty(),
            "an empty hold is left while stopped"
        );
        bridge.on_stop(released(1), 7);
        bridge.on_line(held, 8);
        assert!(bridge.take_output().is_empty(), "no motion waits");
        start(&mut bridge, 2, MotionKind::Park, 9);
        bridge.take_output();
        bridge.on_line(held, 11);
        assert_eq!(bridge.take_output(), [CYCLE_START]);
        assert!(stream(&mut bridge, 11).is_empty());
        bridge.on_line(IDLE, 12);
        assert_eq!(stream(&mut bridge, 12).len(), 2);
    }

    #[test]
    fn a_hold_with_a_block_in_the_planner_is_reset_not_resumed() {
        let mut bridge = connected(StopAction::FeedHold);
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 5);
        bridge.on_line("<Hold:0|MPos:0.000,0.000,3.000|Bf:14,128|FS:0,0>", 6);
        assert_eq!(bridge.take_output(), [SOFT_RESET]);
    }

    #[test]
    fn a_jog_accepted_after_the_stop_is_cancelled_again() {
        let mut bridge = connected(StopAction::JogCancel);
        start(&mut bridge, 7, MotionKind::Park, 10);
        bridge.on_line(IDLE, 11);
        assert_eq!(pump(&mut bridge, 11).len(), 2);
        bridge.take_output();
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 12);
        assert!(bridge.take_output().is_empty());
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
    fn a_snagged_brush_is_withdrawn_while_latched_only_with_the_watchdogs_leave() {
        let (mut bridge, mut arm) = mid_stroke(StopAction::FeedHold);
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 100);
        for now in 101..110 {
            arm.exchange(&mut bridge, now);
        }
        bridge.take_states();
        // No leave: a retract is refused like any motion.
        start(&mut bridge, 8, MotionKind::Retract, 110);
        assert_eq!(last_state(&mut bridge).0, ArmPhase::Stopped);
        assert!(pump(&mut bridge, 111).is_empty());
        let leave = StopState {
            withdraw: true,
            ..stopped(StopCause::ForceThreshold, 1, true)
        };
        bridge.on_stop(leave, 112);
        start(&mut bridge, 9, MotionKind::Stroke, 112);
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Stopped, 9, StopCause::ForceThreshold),
            "the leave is for a withdrawal only"
        );
        start(&mut bridge, 10, MotionKind::Retract, 113);
        let before = arm.received.len();
        for ms in 1..2000 {
            let now = 113 + ms * 1_000_000;
            bridge.on_stop(leave, now);
            arm.exchange(&mut bridge, now);
        }
        let lines = &arm.received[before..];
        assert!(lines.len() > 2, "{lines:?}");
        assert!(
            lines.iter().all(|l| l.ends_with("F300.000")),
            "slowly: {lines:?}"
        );
        assert!(lines[0].starts_with("$J=G90 Z"), "up first: {lines:?}");
        assert_eq!(lines.last().unwrap(), "$J=G90 X0.000 F300.000");
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Stopped, 10, StopCause::ForceThreshold),
            "withdrawn, still latched"
        );
        assert!(bridge.plan.is_none());
    }

    #[test]
    fn the_end_of_the_leave_halts_the_withdrawal() {
        let mut bridge = connected(StopAction::FeedHold);
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 5);
        let leave = StopState {
            withdraw: true,
            ..stopped(StopCause::ForceThreshold, 1, true)
        };
        bridge.on_stop(leave, 6);
        bridge.on_line("<Idle|MPos:30.000,0.000,40.000|Bf:15,128|FS:0,0>", 7);
        start(&mut bridge, 3, MotionKind::Retract, 8);
        bridge.on_line("<Idle|MPos:30.000,0.000,40.000|Bf:15,128|FS:0,0>", 9);
        assert_eq!(pump(&mut bridge, 9).len(), 2);
        assert_eq!(bridge.phase(), ArmPhase::Retracting);
        // The pull rose: the stop thread wrote the stop byte for STOP 2.
        bridge.on_stop(stopped(StopCause::ForceThreshold, 2, true), 10);
        assert!(bridge.plan.is_none());
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Stopped, 3, StopCause::ForceThreshold)
        );
        bridge.on_line("ok", 11);
        bridge.on_line("ok", 11);
        assert!(pump(&mut bridge, 12).is_empty());
    }

    #[test]
    fn motion_is_refused_while_latched_and_allowed_after_release() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 5);
        assert!(bridge.take_output().is_empty());
        bridge.take_states();
        start(&mut bridge, 4, MotionKind::Stroke, 6);
        let states = bridge.take_states();
        assert_eq!(states.len(), 1, "the refusal is published");
        assert_eq!(
            (states[0].phase, states[0].stroke, states[0].stop_cause),
            (ArmPhase::Stopped, 4, StopCause::ForceThreshold)
        );
        bridge.on_line(IDLE, 7);
        assert!(pump(&mut bridge, u64::MAX / 2).is_empty());
        bridge.take_output();
        bridge.take_states();
        // The same decision read again changes nothing.
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 8);
        assert!(bridge.take_output().is_empty());
        assert!(bridge.take_states().is_empty());
        bridge.on_stop(released(1), 9);
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Idle, 0, StopCause::None)
        );
        start(&mut bridge, 5, MotionKind::Park, 10);
        assert_eq!(bridge.phase(), ArmPhase::Approaching);
    }

    #[test]
    fn motion_is_refused_while_the_watchdog_is_silent() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_stop(stopped(StopCause::WatchdogSilent, 1, true), 5);
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Stopped, 0, StopCause::WatchdogSilent)
        );
        start(&mut bridge, 6, MotionKind::Stroke, 6);
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Stopped, 6, StopCause::WatchdogSilent)
        );
        bridge.on_line(IDLE, 7);
        assert!(pump(&mut bridge, 8).is_empty());
        // The watchdog is back, latched: still stopped, now for its reason.
        bridge.on_stop(stopped(StopCause::Startup, 1, true), 9);
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Stopped, 6, StopCause::Startup)
        );
        bridge.on_stop(released(1), 10);
        assert_eq!(bridge.phase(), ArmPhase::Idle);
        assert!(!bridge.take_output().contains(&JOG_CANCEL));
    }

    #[test]
    fn no_line_is_streamed_without_a_lease_for_the_motion() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_command(&command(3, MotionKind::Park), 10);
        bridge.on_line(IDLE, 11);
        assert!(pump(&mut bridge, 11).is_empty());
        bridge.on_lease(&lease(2, FOREVER), 12);
        assert!(
            pump(&mut bridge, 12).is_empty(),
            "a lease for another motion"
        );
        bridge.on_lease(&lease(3, 1_000_000), 13);
        assert_eq!(pump(&mut bridge, 13).len(), 2);
        assert_eq!(bridge.phase(), ArmPhase::Approaching);
    }

    #[test]
    fn a_stroke_completes_while_its_lease_is_renewed() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_lease(&lease(7, 20), 10);
        bridge.on_command(&command(7, MotionKind::Stroke), 10);
        bridge.poll(10);
        let mut arm = FakeArm::default();
        let mut now = 10;
        while bridge.phase() != ArmPhase::Idle {
            now += 1;
            bridge.on_lease(&lease(7, now + 10), now);
            arm.exchange(&mut bridge, now);
            assert!(now < 1000, "stuck in {:?}", bridge.phase());
        }
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Idle, 7, StopCause::None)
        );
    }

    #[test]
    fn a_lease_running_out_cancels_the_motion_at_once() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_lease(&lease(7, 1000), 5);
        bridge.on_command(&command(7, MotionKind::Stroke), 10);
        bridge.poll(10);
        let mut arm = FakeArm::default();
        let mut now = 10;
        while bridge.phase() != ArmPhase::Stroking {
            now += 1;
            arm.exchange(&mut bridge, now);
            assert!(now < 100, "stuck in {:?}", bridge.phase());
        }
        let sent = arm.received.len();
        assert!(sent > 2, "the motion ran: {:?}", arm.received);
        bridge.take_output();
        bridge.on_lease(&lease(7, 2000), 500);
        bridge.poll(1999);
        assert_ne!(bridge.phase(), ArmPhase::Fault, "renewed");
        bridge.poll(2000);
        assert_eq!(bridge.take_output().last(), Some(&JOG_CANCEL));
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Fault, 7, StopCause::LeaseExpired)
        );
        for now in 2001..2100 {
            arm.exchange(&mut bridge, now);
        }
        assert_eq!(
            arm.received.len(),
            sent,
            "nothing sent after the lease ran out"
        );
        start(&mut bridge, 8, MotionKind::Park, 2100);
        assert_eq!(bridge.phase(), ArmPhase::Approaching);
    }

    #[test]
    fn a_motion_whose_lease_never_comes_is_abandoned_after_one_lease_period() {
        let mut bridge = connected(StopAction::JogCancel);
        bridge.on_command(&command(3, MotionKind::Park), 10);
        bridge.on_line(IDLE, 11);
        bridge.poll(10 + LEASE_NS - 1);
        assert_eq!(bridge.phase(), ArmPhase::Approaching, "not an error yet");
        bridge.take_output();
        bridge.poll(10 + LEASE_NS);
        assert_eq!(bridge.take_output().last(), Some(&JOG_CANCEL));
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Fault, 3, StopCause::LeaseExpired)
        );
        bridge.on_lease(&lease(3, FOREVER), 10 + LEASE_NS + 1);
        assert!(pump(&mut bridge, 10 + LEASE_NS + 1).is_empty(), "too late");
    }

    #[test]
    fn a_grbl_error_abandons_the_motion_as_a_fault() {
        let mut bridge = connected(StopAction::JogCancel);
        start(&mut bridge, 9, MotionKind::Stroke, 10);
        bridge.on_line(IDLE, 11);
        pump(&mut bridge, 11);
        bridge.take_output();
        bridge.on_line("ok", 12);
        bridge.on_line("error:15", 12);
        assert_eq!(bridge.take_output(), [JOG_CANCEL]);
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Fault, 9, StopCause::None)
        );
        assert!(
            pump(&mut bridge, u64::MAX / 2).is_empty(),
            "nothing more of the motion is sent"
        );
        // The next command is carried out.
        start(&mut bridge, 10, MotionKind::Park, 13);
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
    fn a_limit_alarm_in_service_is_published_reset_to_be_heard_and_refuses_motion() {
        let (mut bridge, _arm) = mid_stroke(StopAction::FeedHold);
        bridge.on_line("ALARM:1", 100);
        assert_eq!(bridge.take_output(), [FEED_HOLD]);
        let state = *bridge.take_states().last().unwrap();
        assert_eq!(
            (state.phase, state.stroke, state.alarm),
            (ArmPhase::Fault, 7, 1)
        );
        assert_eq!(bridge.take_alarm(), Some(1));
        assert_eq!(bridge.take_alarm(), None, "taken once");
        // GRBL answers nothing after a limit until it is reset; the reset
        // leaves it in Alarm, and the bridge never unlocks it.
        bridge.on_line("[MSG:Reset to continue]", 101);
        assert_eq!(bridge.take_output(), [SOFT_RESET]);
        bridge.on_line("Grbl 1.1h ['$' for help]", 102);
        bridge.on_line("[MSG:'$H'|'$X' to unlock]", 102);
        bridge.on_line("<Alarm|MPos:30.000,0.000,18.000|Bf:15,128|FS:0,0>", 103);
        start(&mut bridge, 8, MotionKind::Retract, 104);
        assert!(pump(&mut bridge, 105).is_empty(), "no motion in Alarm");
        let output = bridge.take_output();
        assert!(!output.windows(2).any(|w| w == b"$X"), "never unlocks");
        let state = *bridge.take_states().last().unwrap();
        assert_eq!(
            (state.phase, state.stroke, state.alarm),
            (ArmPhase::Fault, 8, 1)
        );
        // Unlocked by hand (the bridge restarted or the board power-cycled): motion again.
        bridge.on_line("<Idle|MPos:30.000,0.000,18.000|Bf:15,128|FS:0,0>", 106);
        assert_eq!(bridge.take_states().last().unwrap().alarm, 0);
        start(&mut bridge, 9, MotionKind::Retract, 107);
        assert_eq!(bridge.phase(), ArmPhase::Retracting);
    }

    /// A line just opened to a board in Alarm, its settings read.
    fn opened_in_alarm(config: Config, settings: &[&str]) -> Bridge {
        let mut bridge = Bridge::new(&config);
        bridge.link_opened(0);
        bridge.take_output();
        bridge.on_line("ok", 1);
        bridge.on_line("ok", 1);
        bridge.on_line("<Alarm|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0>", 1);
        assert_eq!(bridge.take_output(), b"$$\n");
        bridge.on_stop(stopped(StopCause::Startup, 0, true), 1);
        for line in settings {
            bridge.on_line(line, 2);
        }
        bridge
    }

    #[test]
    fn a_board_in_alarm_at_connect_is_refused_without_homing() {
        let mut bridge = opened_in_alarm(config(StopAction::FeedHold), &SETTINGS);
        let reason = bridge.refusal().expect("refused");
        for named in ["$22", "$H", "$X", "arm.home"] {
            assert!(reason.contains(named), "{named}: {reason}");
        }
        assert_eq!(bridge.phase(), ArmPhase::Connecting);
        assert!(
            bridge.take_output().is_empty(),
            "neither homed nor unlocked"
        );
    }

    /// `$$` of a board set up for homing as detangle needs it.
    fn homing_settings() -> Vec<&'static str> {
        let mut lines: Vec<&str> = SETTINGS.iter().copied().filter(|l| *l != "ok").collect();
        lines.retain(|l| !l.starts_with("$22="));
        lines.extend([
            "$22=1",
            "$23=7",
            "$24=25.000",
            "$25=500.000",
            "$26=250",
            "$27=1.000",
            "ok",
        ]);
        lines
    }

    fn homing_config(timeout_s: f64) -> Config {
        let mut config = config(StopAction::FeedHold);
        config.arm.home = true;
        config.arm.home_timeout_s = timeout_s;
        config
    }

    /// Homing set up, `$I` answered with `options`.
    fn built(options: &str) -> Bridge {
        let mut bridge = opened_in_alarm(homing_config(0.0), &homing_settings());
        assert_eq!(bridge.take_output(), b"$I\n");
        bridge.on_line("[VER:1.1h.20190830:]", 3);
        bridge.on_line(&format!("[{options}]"), 3);
        bridge.on_line("ok", 3);
        bridge
    }

    #[test]
    fn homing_runs_at_connect_and_the_home_position_is_checked() {
        let mut bridge = built("OPT:VZ,15,128");
        assert!(bridge.refusal().is_none(), "{:?}", bridge.refusal());
        assert!(bridge.board_answered() && bridge.phase() == ArmPhase::Connecting);
        bridge.on_line("<Alarm|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0>", 4);
        assert_eq!(bridge.take_output(), b"$H\n");
        // Tens of seconds without a status report during the cycle are no silence.
        bridge.poll(30_000_000_000);
        assert!(!bridge.is_silent(30_000_000_000) && bridge.refusal().is_none());
        bridge.on_line(
            "<Home|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0>",
            30_000_000_001,
        );
        bridge.on_line("ok", 30_000_000_001);
        bridge.on_line(IDLE, 30_000_000_002);
        assert!(bridge.refusal().is_none(), "{:?}", bridge.refusal());
        assert_eq!(
            bridge.phase(),
            ArmPhase::Stopped,
            "connected, the watchdog's latch held"
        );
        bridge.on_stop(released(0), 30_000_000_003);
        assert_eq!(bridge.phase(), ArmPhase::Idle);
    }

    #[test]
    fn homing_waits_for_the_watchdog_and_a_stop_during_the_cycle_resets_it() {
        let mut bridge = built("OPT:VZ,15,128");
        bridge.on_stop(stopped(StopCause::WatchdogSilent, 0, true), 4);
        bridge.on_line("<Alarm|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0>", 4);
        assert!(
            bridge.take_output().is_empty(),
            "no homing without the watchdog"
        );
        bridge.on_stop(released(0), 5);
        bridge.on_line("<Alarm|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0>", 5);
        assert_eq!(bridge.take_output(), b"$H\n");
        // The stop thread wrote the feed hold, which homing ignores.
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 6);
        assert_eq!(bridge.take_output(), [SOFT_RESET]);
        bridge.on_line("ALARM:6", 7);
        let reason = bridge.refusal().expect("refused");
        assert!(
            reason.contains("ALARM:6 (homing fail: the homing cycle was reset)"),
            "{reason}"
        );
    }

    #[test]
    fn homing_that_fails_or_hangs_or_lands_elsewhere_is_refused() {
        let mut failed = built("OPT:VZ,15,128");
        failed.on_line("<Alarm|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0>", 4);
        failed.on_line("ALARM:9", 5);
        assert!(
            failed
                .refusal()
                .unwrap()
                .contains("ALARM:9 (homing fail: no limit switch")
        );

        let mut hung = opened_in_alarm(homing_config(90.0), &homing_settings());
        for line in ["[OPT:VZ,15,128]", "ok", "<Alarm|MPos:0,0,0|Bf:15,128>"] {
            hung.on_line(line, 3);
        }
        hung.poll(90_000_000_003);
        assert!(hung.refusal().is_none());
        hung.poll(90_000_000_004);
        assert!(
            hung.refusal()
                .unwrap()
                .starts_with("$H was not answered within 90 s")
        );

        let mut elsewhere = built("OPT:VZ,15,128");
        for line in [
            "<Alarm|MPos:0,0,0|Bf:15,128>",
            "ok",
            "<Idle|MPos:-1.000,0.000,0.000|Bf:15,128>",
        ] {
            elsewhere.on_line(line, 4);
        }
        assert!(
            elsewhere
                .refusal()
                .unwrap()
                .starts_with("after $H GRBL reports MPos -1.000")
        );

        let stock = built("OPT:V,15,128");
        assert!(stock.refusal().unwrap().contains("HOMING_FORCE_SET_ORIGIN"));

        let mut disabled = opened_in_alarm(homing_config(0.0), &homing_settings());
        disabled.take_output();
        disabled.on_line("[OPT:VZ,15,128]", 3);
        disabled.on_line("ok", 3);
        disabled.on_line("<Alarm|MPos:0,0,0|Bf:15,128>", 4);
        disabled.take_output();
        disabled.on_line("error:5", 5);
        assert!(
            disabled
                .refusal()
                .unwrap()
                .contains("refused $H with error:5")
        );
    }

    #[test]
    fn a_stroke_from_where_the_arm_already_stands_goes_on() {
        // After a park to the stroke's start height, the stroke's first two
        // jogs move nothing: GRBL finishes them at once and reports Idle
        // before flow control lets the engage out.
        let mut bridge = connected(StopAction::JogCancel);
        let at_start = "<Idle|MPos:0.000,0.000,20.000|Bf:15,128|FS:0,0>";
        bridge.on_line(at_start, 2);
        start(&mut bridge, 4, MotionKind::Stroke, 10);
        bridge.poll(10);
        bridge.on_line(at_start, 11);
        assert_eq!(pump(&mut bridge, 11).len(), 2);
        bridge.on_line("ok", 12);
        bridge.on_line("ok", 12);
        bridge.on_line(at_start, 13);
        assert_eq!(bridge.phase(), ArmPhase::Approaching);
        assert_eq!(
            pump(&mut bridge, 13),
            ["$J=G90 X5.000 F6000.000", "$J=G90 X10.000 F6000.000"]
        );
    }

    #[test]
    fn coming_to_rest_short_of_the_target_is_a_fault() {
        let mut bridge = connected(StopAction::JogCancel);
        start(&mut bridge, 2, MotionKind::Park, 10);
        bridge.on_line(IDLE, 11);
        assert_eq!(pump(&mut bridge, 11).len(), 2);
        bridge.on_line("ok", 12);
        bridge.on_line("ok", 12);
        // Something else stopped the arm between the two targets (Z0 and Z5).
        bridge.on_line("<Idle|MPos:0.000,0.000,3.000|Bf:15,128|FS:0,0>", 13);
        assert_eq!(bridge.phase(), ArmPhase::Fault);
    }

    #[test]
    fn a_second_command_during_a_motion_is_ignored() {
        let mut bridge = connected(StopAction::JogCancel);
        start(&mut bridge, 1, MotionKind::Stroke, 10);
        bridge.take_states();
        start(&mut bridge, 2, MotionKind::Stroke, 11);
        assert!(bridge.take_states().is_empty());
        assert_eq!(bridge.current().1, 1);
    }

    #[test]
    fn an_impossible_command_is_reported_as_a_fault() {
        let mut bridge = connected(StopAction::JogCancel);
        let mut upside_down = command(6, MotionKind::Stroke);
        upside_down.end_z_mm = 50.0;
        bridge.on_command(&upside_down, 10);
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Fault, 6, StopCause::None)
        );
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
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, false), 101);
        assert!(bridge.take_output().is_empty(), "no line to write to");
        start(&mut bridge, 8, MotionKind::Park, 102);
        let refused = bridge.take_states();
        assert_eq!(
            (refused[0].phase, refused[0].stroke),
            (ArmPhase::Connecting, 8)
        );
        // A new line: Stopped as soon as the arm answers, since the STOP is latched.
        bridge.link_opened(200);
        bridge.on_line("ok", 201);
        bridge.on_line("ok", 201);
        bridge.on_line(IDLE, 201);
        for line in SETTINGS {
            bridge.on_line(line, 201);
        }
        assert_eq!(bridge.phase(), ArmPhase::Stopped);
    }

    #[test]
    fn a_board_whose_settings_do_not_fit_is_refused_with_the_setting_named() {
        let mut bridge = opened(StopAction::FeedHold);
        for line in SETTINGS {
            let line = if line.starts_with("$112=") {
                "$112=500.000"
            } else {
                line
            };
            bridge.on_line(line, 2);
        }
        let reason = bridge.refusal().expect("refused");
        assert!(
            reason.starts_with("$112=500: the Z axis's fastest rate"),
            "{reason}"
        );
        assert_eq!(bridge.phase(), ArmPhase::Connecting);
        start(&mut bridge, 1, MotionKind::Park, 3);
        assert!(
            pump(&mut bridge, 3).is_empty(),
            "no motion on a board that does not fit"
        );
    }

    #[test]
    fn a_settings_report_with_a_line_lost_is_asked_for_again() {
        let mut bridge = opened(StopAction::FeedHold);
        for line in SETTINGS.iter().filter(|l| !l.starts_with("$121=")) {
            bridge.on_line(line, 2);
        }
        assert_eq!(
            (bridge.refusal(), bridge.phase()),
            (None, ArmPhase::Connecting)
        );
        bridge.on_line(IDLE, 3);
        assert_eq!(bridge.take_output(), b"$$\n");
        for line in SETTINGS {
            bridge.on_line(line, 4);
        }
        assert_eq!(bridge.phase(), ArmPhase::Idle);
    }

    #[test]
    fn a_hold_with_lines_in_grbls_buffer_is_reset_before_anything_resumes_it() {
        // A feed-hold STOP reached an idle GRBL while the motion's first two
        // lines were still in its receive buffer: it holds and parses
        // neither, and `~` would run them.
        let mut bridge = connected(StopAction::FeedHold);
        start(&mut bridge, 2, MotionKind::Park, 10);
        bridge.on_line(IDLE, 11);
        assert_eq!(pump(&mut bridge, 11).len(), 2);
        bridge.take_output();
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 12);
        let held = "<Hold:0|MPos:0.000,0.000,0.000|FS:0,0>";
        bridge.on_line(held, 13);
        assert_eq!(bridge.take_output(), [SOFT_RESET]);
        bridge.on_line(held, 14);
        assert!(bridge.take_output().is_empty(), "one reset");
        bridge.on_line("Grbl 1.1h ['$' for help]", 15);
        bridge.on_stop(released(1), 16);
        bridge.on_line("<Idle|MPos:0.000,0.000,0.000|FS:0,0>", 17);
        assert!(!bridge.take_output().contains(&CYCLE_START));
        start(&mut bridge, 3, MotionKind::Park, 18);
        bridge.on_line("<Idle|MPos:0.000,0.000,0.000|FS:0,0>", 19);
        assert_eq!(pump(&mut bridge, 19).len(), 2, "the next motion runs");
    }

    #[test]
    fn a_jog_accepted_after_the_stop_is_reset_out_of_the_hold_and_the_next_motion_still_runs() {
        // No `Bf:`. The STOP met GRBL idle between two jogs, inside the
        // parse of the first: it held, then planned that jog all the same
        // and answered `ok`; the second it refused. `~` would run the first.
        let mut bridge = connected(StopAction::FeedHold);
        start(&mut bridge, 2, MotionKind::Park, 10);
        bridge.on_line("<Idle|MPos:0.000,0.000,0.000|FS:0,0>", 11);
        assert_eq!(pump(&mut bridge, 11).len(), 2);
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 12);
        bridge.on_line("ok", 13);
        bridge.on_line("error:8", 13);
        bridge.on_stop(released(1), 14);
        start(&mut bridge, 3, MotionKind::Park, 15);
        bridge.take_output();
        let held = "<Hold:0|MPos:0.000,0.000,0.000|FS:0,0>";
        bridge.on_line(held, 16);
        assert_eq!(bridge.take_output(), [SOFT_RESET], "reset, not resumed");
        bridge.on_line("Grbl 1.1h ['$' for help]", 17);
        assert_ne!(
            bridge.phase(),
            ArmPhase::Fault,
            "the waiting motion is kept"
        );
        assert!(
            stream(&mut bridge, 17).is_empty(),
            "nothing until GRBL is idle"
        );
        bridge.on_line("<Idle|MPos:0.000,0.000,0.000|FS:0,0>", 18);
        assert_eq!(stream(&mut bridge, 18).len(), 2, "the next motion runs");
        // Seen idle with every line answered: a later hold is resumed.
        bridge.on_line("ok", 19);
        bridge.on_line("ok", 19);
        bridge.on_line("<Idle|MPos:0.000,0.000,0.000|FS:0,0>", 20);
        bridge.on_stop(stopped(StopCause::ForceThreshold, 2, true), 21);
        bridge.on_stop(released(2), 22);
        start(&mut bridge, 4, MotionKind::Park, 23);
        bridge.take_output();
        bridge.on_line(held, 24);
        assert_eq!(bridge.take_output(), [CYCLE_START]);
    }

    #[test]
    fn a_jog_accepted_in_the_read_that_came_before_the_stop_is_reset_out_of_the_hold() {
        // No `Bf:`. The stop thread wrote `!` just after this pass took in
        // its decision (no STOP yet). GRBL, idle between two jogs inside the
        // parse of the next, held, planned it all the same and answered
        // `ok`, which the same pass read as an ordinary acceptance: the
        // line was answered before the STOP marked it abandoned. `~` would
        // run it once a later motion resumes the hold.
        let mut bridge = connected(StopAction::FeedHold);
        start(&mut bridge, 2, MotionKind::Retract, 10);
        bridge.on_line("<Idle|MPos:0.000,0.000,0.000|FS:0,0>", 11);
        assert_eq!(pump(&mut bridge, 11), ["$J=G90 X0.000 F6000.000"]);
        bridge.on_stop(released(0), 12);
        bridge.on_line("ok", 12);
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 13);
        bridge.on_stop(released(1), 14);
        start(&mut bridge, 3, MotionKind::Park, 15);
        bridge.take_output();
        bridge.on_line("<Hold:0|MPos:0.000,0.000,0.000|FS:0,0>", 16);
        assert_eq!(bridge.take_output(), [SOFT_RESET], "reset, not resumed");
    }

    #[test]
    fn a_lease_reaching_further_than_lease_ms_runs_out_one_lease_after_it_came() {
        let mut bridge = connected(StopAction::FeedHold);
        // valid_until_ns = u64::MAX: a controller's clock or sum gone wrong.
        start(&mut bridge, 2, MotionKind::Park, 10);
        bridge.on_line("<Idle|MPos:0.000,0.000,0.000|FS:0,0>", 11);
        assert_eq!(pump(&mut bridge, 11).len(), 2);
        bridge.poll(10 + LEASE_NS - 1);
        assert_ne!(bridge.phase(), ArmPhase::Fault, "the lease holds");
        bridge.take_states();
        bridge.poll(10 + LEASE_NS);
        let last = bridge.take_states().pop().expect("a state");
        assert_eq!(
            (last.phase, last.stop_cause),
            (ArmPhase::Fault, StopCause::LeaseExpired)
        );
    }

    #[test]
    fn a_feed_hold_left_at_rest_is_resumed_for_the_next_motion_without_buffer_reports() {
        let mut bridge = connected(StopAction::FeedHold);
        bridge.on_stop(stopped(StopCause::ForceThreshold, 1, true), 5);
        bridge.on_stop(released(1), 6);
        start(&mut bridge, 2, MotionKind::Park, 7);
        bridge.take_output();
        bridge.on_line("<Hold:0|MPos:0.000,0.000,0.000|FS:0,0>", 8);
        assert_eq!(bridge.take_output(), [CYCLE_START]);
        assert!(
            stream(&mut bridge, 8).is_empty(),
            "nothing until GRBL is idle"
        );
        bridge.on_line("<Idle|MPos:0.000,0.000,0.000|FS:0,0>", 9);
        assert_eq!(stream(&mut bridge, 9).len(), 2);
    }

    #[test]
    fn answers_lost_on_the_line_are_counted_once_grbl_stays_idle() {
        let mut bridge = connected(StopAction::FeedHold);
        start(&mut bridge, 2, MotionKind::Retract, 10);
        bridge.on_line(IDLE, 11);
        assert_eq!(pump(&mut bridge, 11), ["$J=G90 X0.000 F6000.000"]);
        // Its `ok` arrives garbled.
        bridge.on_line("oP", 12);
        bridge.on_line(IDLE, 13);
        assert_eq!(
            bridge.phase(),
            ArmPhase::Retracting,
            "waiting for the answer"
        );
        bridge.on_line(IDLE, 11 + LOST_ANSWER_NS);
        assert_eq!(bridge.phase(), ArmPhase::Retracting, "not yet");
        bridge.on_line(IDLE, 12 + LOST_ANSWER_NS);
        assert_eq!(
            last_state(&mut bridge),
            (ArmPhase::Idle, 2, StopCause::None),
            "done once GRBL stayed idle"
        );
    }

    #[test]
    fn a_silent_arm_is_noticed() {
        let bridge = connected(StopAction::JogCancel);
        assert!(!bridge.is_silent(ANSWER_TIMEOUT_NS));
        assert!(bridge.is_silent(ANSWER_TIMEOUT_NS + 2));
    }

    #[test]
    fn a_grbl_reset_abandons_the_motion() {
        let (mut bridge, _arm) = mid_stroke(StopAction::FeedHold);
        bridge.take_output();
        bridge.on_line("Grbl 1.1h ['$' for help]", 100);
        assert_eq!(bridge.phase(), ArmPhase::Fault);
        assert!(
            bridge.take_output().is_empty(),
            "a restarted GRBL holds nothing: no stop byte, which would leave it holding"
        );
    }

    #[test]
    fn shutdown_cancels_jogs() {
        for (action, byte) in [
            (StopAction::JogCancel, JOG_CANCEL),
            (StopAction::FeedHold, FEED_HOLD),
        ] {
            let (mut bridge, _arm) = mid_stroke(action);
            bridge.take_output();
            bridge.shutdown();
            assert_eq!(bridge.take_output(), [byte]);
        }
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
