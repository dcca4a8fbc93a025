//! All of the Franka bridge's decisions, without sockets or IPC: which
//! motion runs, the velocity command answering each robot state, the TCP
//! requests (`Move`, `StopMove`, error recovery), and the arm's state for
//! the controller. [`crate::run`] moves the bytes.
//!
//! The contract is the GRBL bridge's: a motion starts only with its lease
//! held, the arm at rest and no STOP latched (a withdrawal excepted, with
//! the watchdog's leave); a STOP, a lease that runs out, or a robot that
//! stops following ends it with `StopMove`, the robot's own braking; a
//! Franka reflex ends it too, and is asked of the watchdog as a STOP
//! ([`StopCause::ArmReflex`]) that only the operator clears.

use detangle_arm::grbl::Position;
use detangle_arm::lease::{self, Permit};
use detangle_arm::plan::{MotionPlan, MotionSettings};
use detangle_arm::stop::StopState;
use detangle_shared::Config;
use detangle_shared::messages::{
    ArmPhase, ArmState, Lease, MotionKind, Stamper, StopCause, StrokeCommand,
};
use tracing::{error, info, warn};

use crate::follower::{Follower, Frame, distance};
use crate::protocol::{self, Answer, Command, MoveStatus, RobotMode, RobotState};

/// The command loop's period: the robot sends its state every millisecond.
pub const PERIOD_S: f64 = 0.001;
/// The arm is at rest when no joint turns faster than this, radians per second.
pub const REST_RAD_PER_S: f64 = 0.005;
/// How close the arm must come to rest at a motion's end, metres.
pub const REACHED_M: f64 = 0.001;
/// How far the measured TCP may fall behind the commanded path before the
/// bridge takes the robot for blocked and stops it, metres.
pub const MAX_LAG_M: f64 = 0.02;
/// Gain of the correction that holds the TCP on the commanded path, per second.
const CORRECTION_PER_S: f64 = 20.0;
/// The correction's largest speed, metres per second: it trims the
/// robot's drift, it never drives the motion.
const MAX_CORRECTION_M_PER_S: f64 = 0.02;
/// How often the arm's state is published while it moves, nanoseconds.
const PUBLISH_EVERY_NS: u64 = 20_000_000;

/// A TCP request the bridge wants sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// Start the Cartesian velocity generator.
    Move,
    /// End the running motion with the robot's braking.
    StopMove,
    /// Clear a reflex.
    Recover,
}

impl Request {
    /// The request's bytes, with command id `id`.
    pub fn encode(self, id: u32) -> Vec<u8> {
        match self {
            Request::Move => protocol::move_cartesian_velocity(id),
            Request::StopMove => protocol::stop_move(id),
            Request::Recover => protocol::automatic_error_recovery(id),
        }
    }
}

/// The motion under way.
#[derive(Debug)]
struct Active {
    plan: MotionPlan,
    permit: Permit,
    /// The `Move` request's id, once sent.
    move_id: Option<u32>,
    /// The velocity generator, once the robot said the motion started.
    follower: Option<Follower>,
    /// The robot answered `Move` with success: the generator has ended.
    ended: bool,
}

/// The Franka bridge's state.
#[derive(Debug)]
pub struct Bridge {
    frame: Frame,
    accel: f64,
    settings: MotionSettings,
    lease_ns: u64,
    connected: bool,
    robot: Option<RobotState>,
    latched: Option<StopCause>,
    withdraw_allowed: bool,
    stops_seen: u64,
    last_lease: Option<Lease>,
    motion: Option<Active>,
    /// A reflex the robot holds until error recovery.
    reflex: bool,
    /// The reflex's flags were named in the log (the robot may abort the
    /// motion on TCP a state before it sends them).
    reflex_named: bool,
    recovering: bool,
    fault: Option<StopCause>,
    subject: u32,
    last_completed: u32,
    requests: Vec<Request>,
    reflexes: Vec<String>,
    states: Vec<ArmState>,
    stamper: Stamper,
    published: Option<(ArmPhase, u32, StopCause)>,
    last_publish_ns: u64,
}

impl Bridge {
    /// A bridge for `config`, not yet connected.
    pub fn new(config: &Config) -> Bridge {
        let mut settings = MotionSettings::new(config);
        // The FR3 brakes in X as in Z: every move in the hair runs at the stroke's feed.
        settings.hair_feed_mm_per_min = config.controller.feed_mm_per_min;
        Bridge {
            frame: Frame {
                origin_m: config.franka.origin_m,
            },
            accel: config.franka.accel_m_per_s2,
            settings,
            lease_ns: (config.controller.lease_ms * 1e6) as u64,
            connected: false,
            robot: None,
            latched: Some(StopCause::WatchdogSilent),
            withdraw_allowed: false,
            stops_seen: 0,
            last_lease: None,
            motion: None,
            reflex: false,
            reflex_named: false,
            recovering: false,
            fault: None,
            subject: 0,
            last_completed: 0,
            requests: Vec::new(),
            reflexes: Vec::new(),
            states: Vec::new(),
            stamper: Stamper::default(),
            published: None,
            last_publish_ns: 0,
        }
    }

    /// The requests to send, oldest first.
    pub fn take_requests(&mut self) -> Vec<Request> {
        std::mem::take(&mut self.requests)
    }

    /// The arm states to publish.
    pub fn take_states(&mut self) -> Vec<ArmState> {
        std::mem::take(&mut self.states)
    }

    /// Reflexes the robot reported since the last call, named: each is to
    /// be asked of the watchdog as a STOP.
    pub fn take_reflexes(&mut self) -> Vec<String> {
        std::mem::take(&mut self.reflexes)
    }

    /// The machine position the robot reports, millimetres.
    pub fn position_mm(&self) -> Option<[f64; 3]> {
        self.robot.map(|r| self.frame.to_machine(r.position_m))
    }

    /// The session with the robot is open.
    pub fn connected(&mut self, now_ns: u64) {
        self.connected = true;
        self.publish(now_ns, true);
    }

    /// The session was lost: whatever ran is abandoned as a fault (the
    /// robot ends a motion whose commands stop).
    pub fn disconnected(&mut self, now_ns: u64) {
        self.connected = false;
        self.robot = None;
        if let Some(active) = self.motion.take() {
            self.fault = Some(StopCause::None);
            self.subject = active.plan.stroke();
        }
        self.publish(now_ns, true);
    }

    /// The stop decision (the GRBL bridge's [`StopState`]): a new STOP
    /// ends the motion at once.
    pub fn on_stop(&mut self, stop: StopState, now_ns: u64) -> bool {
        let mut stopped = false;
        if stop.count != self.stops_seen {
            self.stops_seen = stop.count;
            stopped = self.end_motion(stop.cause.unwrap_or(stop.tripped), None);
        }
        self.withdraw_allowed = stop.withdraw;
        if self.latched != stop.cause {
            self.latched = stop.cause;
            self.publish(now_ns, false);
        }
        stopped
    }

    /// A lease from the controller.
    pub fn on_lease(&mut self, lease: &Lease, now_ns: u64) {
        let (lease, _) = lease::capped(lease, now_ns, self.lease_ns);
        self.last_lease = Some(lease);
        if let Some(active) = self.motion.as_mut() {
            active.permit.renew(&lease, now_ns);
        }
    }

    /// A motion from the controller: refused while not connected or
    /// stopped (a withdrawal excepted), ignored while another runs.
    pub fn on_command(&mut self, command: &StrokeCommand, now_ns: u64) {
        let stroke = command.stroke;
        let withdrawal = self.latched.is_some()
            && self.withdraw_allowed
            && command.kind == MotionKind::Retract
            && self.motion.is_none();
        let refusal = if !self.connected {
            Some("the robot is not connected")
        } else if self.latched.is_some() && !withdrawal {
            Some("the arm is stopped")
        } else if self.motion.is_some() {
            warn!(stroke, "a motion is running: ignoring the command");
            return;
        } else {
            None
        };
        if let Some(why) = refusal {
            warn!(stroke, why, "refusing the motion");
            self.subject = stroke;
            self.publish(now_ns, true);
            return;
        }
        let Some(at) = self.position_mm() else {
            warn!(stroke, "no robot state yet: refusing the motion");
            self.subject = stroke;
            self.publish(now_ns, true);
            return;
        };
        let from = Position {
            x: at[0],
            y: at[1],
            z: at[2],
        };
        let planned = if withdrawal {
            MotionPlan::withdrawal(command, &self.settings, &from)
        } else {
            MotionPlan::new(command, &self.settings, &from)
        };
        match planned {
            Ok(plan) => {
                let mut permit = Permit::awaiting(stroke, now_ns, self.lease_ns);
                if let Some(lease) = &self.last_lease {
                    permit.renew(lease, now_ns);
                }
                info!(stroke, kind = ?command.kind, withdrawal, "motion accepted");
                self.motion = Some(Active {
                    plan,
                    permit,
                    move_id: None,
                    follower: None,
                    ended: false,
                });
                self.fault = None;
                self.subject = stroke;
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

    /// The `Move` request just sent carried `id`.
    pub fn move_sent(&mut self, id: u32) {
        if let Some(active) = self.motion.as_mut() {
            active.move_id = Some(id);
        }
    }

    /// An answer on the TCP stream.
    pub fn on_answer(&mut self, answer: &Answer, now_ns: u64) {
        match answer.command {
            Command::Move => self.on_move_answer(answer, now_ns),
            Command::AutomaticErrorRecovery => {
                self.recovering = false;
                if answer.status == 0 {
                    info!("the robot recovered from its reflex");
                    self.reflex = false;
                    self.reflex_named = false;
                } else {
                    error!(status = answer.status, "the robot refused error recovery");
                }
            }
            Command::StopMove if answer.status != 0 => {
                error!(status = answer.status, "the robot refused StopMove");
            }
            _ => {}
        }
    }

    fn on_move_answer(&mut self, answer: &Answer, now_ns: u64) {
        let status = MoveStatus::from_u8(answer.status);
        let Some(active) = self
            .motion
            .as_mut()
            .filter(|a| a.move_id == Some(answer.command_id))
        else {
            return;
        };
        match status {
            MoveStatus::MotionStarted => {
                let start = self.robot.map_or([0.0; 3], |r| r.position_m);
                active.follower = Some(Follower::new(
                    active.plan.jogs(),
                    &self.frame,
                    start,
                    self.accel,
                ));
            }
            MoveStatus::Success => active.ended = true,
            MoveStatus::Preempted => {
                warn!(
                    stroke = active.plan.stroke(),
                    "the robot preempted the motion"
                );
                self.abandon(now_ns);
            }
            MoveStatus::Aborted(8) => {
                self.reflex_seen(now_ns);
            }
            MoveStatus::Aborted(_) => {
                error!(
                    stroke = active.plan.stroke(),
                    why = status.describe(),
                    "the robot ended the motion"
                );
                self.abandon(now_ns);
            }
        }
    }

    /// The robot's state, every millisecond: returns the velocity command
    /// answering it, while a motion generator runs.
    pub fn on_state(&mut self, state: RobotState, now_ns: u64) -> Option<Vec<u8>> {
        self.robot = Some(state);
        if state.mode == RobotMode::Reflex && !self.reflex {
            self.reflex_seen(now_ns);
        } else if self.reflex && !self.reflex_named && state.reflex.contains(&true) {
            self.reflex_named = true;
            error!(reflex = reflex_names(&state), "the robot names its reflex");
        }
        let command = self.advance(&state, now_ns);
        let moving = self.motion.is_some();
        self.publish(
            now_ns,
            moving && now_ns - self.last_publish_ns >= PUBLISH_EVERY_NS,
        );
        command
    }

    fn advance(&mut self, state: &RobotState, now_ns: u64) -> Option<Vec<u8>> {
        let at_rest = state.fastest_joint() <= REST_RAD_PER_S;
        let active = self.motion.as_mut()?;
        if !active.permit.allows(now_ns)
            && (active.move_id.is_some() || active.permit.expired(now_ns))
        {
            warn!(
                stroke = active.plan.stroke(),
                "the lease ran out: stopping the motion"
            );
            self.end_motion(StopCause::LeaseExpired, Some(StopCause::LeaseExpired));
            self.publish(now_ns, false);
            return None;
        }
        if active.move_id.is_none() {
            if self.reflex {
                if self.latched.is_none() && !self.recovering {
                    self.recovering = true;
                    self.requests.push(Request::Recover);
                }
            } else if at_rest
                && active.permit.allows(now_ns)
                && !self.requests.contains(&Request::Move)
            {
                self.requests.push(Request::Move);
            }
            return None;
        }
        let follower = active.follower.as_mut()?;
        if active.ended {
            let end = follower.end();
            if at_rest {
                let miss = distance(state.position_m, end);
                let stroke = active.plan.stroke();
                self.motion = None;
                if miss <= REACHED_M {
                    self.last_completed = stroke;
                } else {
                    error!(
                        stroke,
                        miss_mm = miss * 1000.0,
                        "the arm came to rest short of its target"
                    );
                    self.fault = Some(StopCause::None);
                    self.subject = stroke;
                }
                self.publish(now_ns, false);
            }
            return None;
        }
        let lag = distance(state.position_m, follower.commanded());
        if lag > MAX_LAG_M {
            error!(
                stroke = active.plan.stroke(),
                lag_mm = lag * 1000.0,
                "the arm does not follow its command: stopping it"
            );
            self.end_motion(StopCause::None, Some(StopCause::None));
            self.publish(now_ns, false);
            return None;
        }
        let step = follower.step(PERIOD_S);
        // The robot's own tracking drifts: the command pulls the TCP back
        // onto the commanded path, and at the end onto its last point,
        // before the generator says it has finished.
        let target = if step.finished {
            follower.end()
        } else {
            follower.commanded()
        };
        let miss = distance(state.position_m, target);
        let finished = step.finished && miss <= REACHED_M / 2.0;
        let velocity = if finished {
            [0.0; 3]
        } else {
            let pull = (CORRECTION_PER_S * miss).min(MAX_CORRECTION_M_PER_S) / miss.max(1e-12);
            std::array::from_fn(|i| step.velocity[i] + (target[i] - state.position_m[i]) * pull)
        };
        let [vx, vy, vz] = velocity;
        Some(protocol::velocity_command(
            state.message_id,
            [vx, vy, vz, 0.0, 0.0, 0.0],
            finished,
        ))
    }

    /// Ends the running motion (with `StopMove` if the robot runs it) for
    /// `cause`; with `fault` the motion ends as a fault with that cause,
    /// otherwise as a STOP. True if `StopMove` was asked.
    fn end_motion(&mut self, cause: StopCause, fault: Option<StopCause>) -> bool {
        let Some(active) = self.motion.take() else {
            return false;
        };
        let running = active.move_id.is_some() && !active.ended;
        if running {
            self.requests.push(Request::StopMove);
        }
        self.requests.retain(|r| *r != Request::Move || running);
        self.subject = active.plan.stroke();
        self.fault = fault;
        warn!(
            stroke = self.subject,
            cause = cause.describe(),
            "motion ended"
        );
        running
    }

    fn abandon(&mut self, now_ns: u64) {
        if let Some(active) = self.motion.take() {
            self.fault = Some(StopCause::None);
            self.subject = active.plan.stroke();
        }
        self.publish(now_ns, false);
    }

    fn reflex_seen(&mut self, now_ns: u64) {
        if self.reflex {
            return;
        }
        self.reflex = true;
        let named = self.robot.map(|r| reflex_names(&r)).unwrap_or_default();
        self.reflex_named = !named.is_empty();
        let named = if named.is_empty() {
            "reflex".to_string()
        } else {
            named
        };
        error!(reflex = named, "the robot's reflex stopped the arm");
        if let Some(active) = self.motion.take() {
            self.subject = active.plan.stroke();
        }
        self.fault = Some(StopCause::ArmReflex);
        self.reflexes.push(named);
        self.publish(now_ns, false);
    }

    fn current(&self) -> (ArmPhase, u32, StopCause) {
        if !self.connected {
            (ArmPhase::Connecting, self.subject, StopCause::None)
        } else if let Some(active) = self.motion.as_ref() {
            (
                active
                    .follower
                    .as_ref()
                    .map_or(active.plan.phase(), Follower::phase),
                active.plan.stroke(),
                self.latched.unwrap_or(StopCause::None),
            )
        } else if let Some(cause) = self.latched {
            (ArmPhase::Stopped, self.subject, cause)
        } else if let Some(cause) = self.fault {
            (ArmPhase::Fault, self.subject, cause)
        } else {
            (ArmPhase::Idle, self.last_completed, StopCause::None)
        }
    }

    fn publish(&mut self, now_ns: u64, always: bool) {
        let current = self.current();
        if !always && self.published == Some(current) {
            return;
        }
        self.published = Some(current);
        self.last_publish_ns = now_ns;
        let (phase, stroke, stop_cause) = current;
        let at = self.position_mm().unwrap_or([0.0; 3]);
        self.states.push(ArmState {
            stamp: self.stamper.stamp_at(now_ns),
            stroke,
            phase,
            z_mm: at[2],
            x_mm: at[0],
            stop_cause,
            alarm: 0,
        });
    }
}

/// The reflex flags `state` has set, by name, comma-separated.
fn reflex_names(state: &RobotState) -> String {
    let names: Vec<String> = (0..protocol::ERROR_FLAGS)
        .filter(|i| state.reflex[*i])
        .map(protocol::reflex_name)
        .collect();
    names.join(", ")
}

#[cfg(test)]
mod tests {
    use detangle_shared::messages::Stamp;

    use super::*;

    const MS: u64 = 1_000_000;

    /// A robot at `machine_mm` (in the default frame), in `mode`.
    fn robot(message_id: u64, machine_mm: [f64; 3], mode: RobotMode) -> RobotState {
        let frame = Frame {
            origin_m: Config::default().franka.origin_m,
        };
        RobotState {
            message_id,
            position_m: frame.to_base(machine_mm),
            dq: [0.0; 7],
            wrench: [0.0; 6],
            mode,
            reflex: [false; protocol::ERROR_FLAGS],
        }
    }

    fn command(stroke: u32) -> StrokeCommand {
        StrokeCommand {
            stamp: Stamp::default(),
            stroke,
            kind: MotionKind::Stroke,
            y_mm: 0.0,
            start_z_mm: 150.0,
            end_z_mm: 100.0,
            feed_mm_per_min: 6000.0,
        }
    }

    fn lease(stroke: u32, valid_until_ns: u64) -> Lease {
        Lease {
            stamp: Stamp::default(),
            stroke,
            valid_until_ns,
        }
    }

    fn released(count: u64) -> StopState {
        StopState {
            cause: None,
            count,
            written: true,
            tripped: StopCause::Startup,
            withdraw: false,
        }
    }

    fn answer(command: Command, command_id: u32, status: u8) -> Answer {
        Answer {
            command,
            command_id,
            status,
            rest: Vec::new(),
        }
    }

    /// A connected bridge, released by the watchdog, with stroke 1 running
    /// (Move answered), at `now` ms.
    fn moving() -> (Bridge, u64) {
        let mut bridge = Bridge::new(&Config::default());
        bridge.connected(0);
        assert!(!bridge.on_stop(released(1), 0), "nothing ran to stop");
        assert_eq!(
            bridge.on_state(robot(1, [0.0, 0.0, 200.0], RobotMode::Idle), MS),
            None
        );
        bridge.on_lease(&lease(1, u64::MAX), MS);
        bridge.on_command(&command(1), MS);
        assert_eq!(
            bridge.on_state(robot(2, [0.0, 0.0, 200.0], RobotMode::Idle), 2 * MS),
            None
        );
        assert_eq!(bridge.take_requests(), [Request::Move]);
        bridge.move_sent(7);
        bridge.on_answer(&answer(Command::Move, 7, 1), 3 * MS);
        let sent = bridge.on_state(robot(3, [0.0, 0.0, 200.0], RobotMode::Move), 3 * MS);
        assert!(sent.is_some(), "a velocity command answers each state");
        (bridge, 3)
    }

    #[test]
    fn a_motion_starts_only_with_its_lease_held_and_the_watchdog_released() {
        let mut bridge = Bridge::new(&Config::default());
        bridge.connected(0);
        bridge.on_state(robot(1, [0.0; 3], RobotMode::Idle), MS);
        bridge.on_command(&command(1), MS);
        bridge.on_state(robot(2, [0.0; 3], RobotMode::Idle), 2 * MS);
        assert!(
            bridge.take_requests().is_empty(),
            "latched from the start: refused"
        );
        bridge.on_stop(released(1), 3 * MS);
        bridge.on_command(&command(2), 3 * MS);
        bridge.on_state(robot(3, [0.0; 3], RobotMode::Idle), 4 * MS);
        assert!(bridge.take_requests().is_empty(), "no lease yet");
        bridge.on_lease(&lease(2, u64::MAX), 5 * MS);
        bridge.on_state(robot(4, [0.0; 3], RobotMode::Idle), 5 * MS);
        assert_eq!(bridge.take_requests(), [Request::Move]);
    }

    #[test]
    fn a_stop_sends_stop_move_and_no_command_follows() {
        let (mut bridge, id) = moving();
        let stop = StopState {
            cause: Some(StopCause::ForceThreshold),
            count: 2,
            written: false,
            tripped: StopCause::ForceThreshold,
            withdraw: false,
        };
        assert!(bridge.on_stop(stop, 4 * MS));
        assert_eq!(bridge.take_requests(), [Request::StopMove]);
        for n in 1..10 {
            let state = robot(id + n, [0.0, 0.0, 199.0], RobotMode::Move);
            assert_eq!(bridge.on_state(state, (4 + n) * MS), None);
        }
        let state = bridge.take_states().pop().unwrap();
        assert_eq!(
            (state.phase, state.stop_cause),
            (ArmPhase::Stopped, StopCause::ForceThreshold)
        );
    }

    #[test]
    fn a_lease_that_runs_out_stops_the_motion_as_a_fault() {
        let mut bridge = Bridge::new(&Config::default());
        bridge.connected(0);
        bridge.on_stop(released(1), 0);
        bridge.on_state(robot(1, [0.0; 3], RobotMode::Idle), MS);
        bridge.on_lease(&lease(1, 50 * MS), MS);
        bridge.on_command(&command(1), MS);
        bridge.on_state(robot(2, [0.0; 3], RobotMode::Idle), 2 * MS);
        assert_eq!(bridge.take_requests(), [Request::Move]);
        bridge.move_sent(3);
        bridge.on_answer(&answer(Command::Move, 3, 1), 3 * MS);
        assert!(
            bridge
                .on_state(robot(3, [0.0; 3], RobotMode::Move), 49 * MS)
                .is_some()
        );
        assert_eq!(
            bridge.on_state(robot(4, [0.0; 3], RobotMode::Move), 51 * MS),
            None
        );
        assert_eq!(bridge.take_requests(), [Request::StopMove]);
        let state = bridge.take_states().pop().unwrap();
        assert_eq!(
            (state.phase, state.stop_cause),
            (ArmPhase::Fault, StopCause::LeaseExpired)
        );
    }

    #[test]
    fn a_reflex_is_asked_of_the_watchdog_and_recovered_from_before_the_next_motion() {
        let (mut bridge, id) = moving();
        bridge.on_answer(&answer(Command::Move, 7, 8), 4 * MS);
        let mut reflex = robot(id + 1, [0.0, 0.0, 199.0], RobotMode::Reflex);
        reflex.reflex[7] = true;
        assert_eq!(bridge.on_state(reflex, 5 * MS), None);
        assert_eq!(bridge.take_reflexes().len(), 1, "one STOP asked");
        let state = bridge.take_states().pop().unwrap();
        assert_eq!(
            (state.phase, state.stop_cause),
            (ArmPhase::Fault, StopCause::ArmReflex)
        );
        // The operator cleared the STOP: the next motion recovers first.
        bridge.on_lease(&lease(2, u64::MAX), 6 * MS);
        bridge.on_command(&command(2), 6 * MS);
        bridge.on_state(robot(id + 2, [0.0, 0.0, 199.0], RobotMode::Reflex), 7 * MS);
        assert_eq!(bridge.take_requests(), [Request::Recover]);
        bridge.on_answer(&answer(Command::AutomaticErrorRecovery, 9, 0), 8 * MS);
        bridge.on_state(robot(id + 3, [0.0, 0.0, 199.0], RobotMode::Idle), 9 * MS);
        assert_eq!(bridge.take_requests(), [Request::Move]);
    }

    #[test]
    fn a_robot_that_does_not_follow_is_stopped() {
        let (mut bridge, id) = moving();
        // The robot stays where it was while the path runs on.
        let mut stopped = false;
        for n in 1..2000 {
            bridge.on_state(
                robot(id + n, [0.0, 0.0, 200.0], RobotMode::Move),
                (3 + n) * MS,
            );
            if bridge.take_requests().contains(&Request::StopMove) {
                stopped = true;
                break;
            }
        }
        assert!(stopped, "never stopped");
        assert_eq!(bridge.take_states().pop().unwrap().phase, ArmPhase::Fault);
    }
}
