//! The operator's side of the controller: the requests to start and stop
//! a session, whether a start may be granted, and the sessions' state the
//! controller publishes. Nothing moves but on a granted start: the
//! controller waits at rest between sessions.
//!
//! A start is refused, with the reason in the published state, while a
//! session runs, while a process it needs is not ready (naming it), while
//! a STOP is latched (giving its cause; the watchdog's own start-up latch
//! is the one exception: the session's first clear is what ends it), and
//! when the session's hair length or strategy would make the configuration
//! invalid. A stop is taken while a session runs: it ends after the stroke
//! under way, and parks.

use std::time::{Duration, Instant};

use detangle_shared::Config;
use detangle_shared::messages::{
    ArmPhase, Role, SessionAction, SessionOutcome, SessionPhase, SessionRefusal, SessionRequest,
    SessionState, Stamper, StopCause, StrokeReport,
};
use detangle_shared::{clock, ipc};
use iceoryx2::service::port_factory::PortFactory as _;

use crate::Session;

/// How often the state is published when nothing changes.
const REPUBLISH: Duration = Duration::from_secs(1);
/// How recent the last force sample and the watchdog's last state must be
/// for their processes to count as ready (a 10 Hz load cell sends one
/// every 100 ms).
const FRESH: Duration = Duration::from_secs(1);

/// The sessions as the operator sees them, and what is asked of them.
pub(crate) struct Operator {
    state: SessionState,
    stamper: Stamper,
    /// A granted start that the controller has not yet begun.
    start: bool,
    published: Option<Instant>,
}

/// What stands in the way of a start.
enum Blocker {
    /// This process is not ready.
    NotReady(Role),
    /// The watchdog holds a STOP of this cause.
    Latched(StopCause),
}

impl Operator {
    /// No session yet, and none asked for: `config`'s hair length and
    /// strategy stand for the session to come.
    pub(crate) fn new(config: &Config) -> Self {
        Operator {
            state: SessionState {
                stamp: Default::default(),
                session_id: 0,
                phase: SessionPhase::Idle,
                outcome: SessionOutcome::Brushing,
                hair_length_mm: config.session.hair_length_mm,
                strategy: config.controller.strategy,
                strokes: 0,
                request: 0,
                refusal: SessionRefusal::None,
                not_ready: Role::Operator,
                latched_cause: StopCause::None,
            },
            stamper: Stamper::default(),
            start: false,
            published: None,
        }
    }

    /// True once, for a start that was granted: the session is to begin.
    pub(crate) fn take_start(&mut self) -> bool {
        std::mem::take(&mut self.start)
    }

    /// True when the operator asked the running session to stop.
    pub(crate) fn stopping(&self) -> bool {
        self.state.phase == SessionPhase::Stopping
    }

    /// How the running session stands, as its last report said.
    pub(crate) fn outcome(&self) -> SessionOutcome {
        self.state.outcome
    }

    /// Takes the running session's latest stroke.
    pub(crate) fn stroke_done(&mut self, report: &StrokeReport) {
        self.state.strokes = report.stroke;
        self.state.outcome = report.outcome;
    }
}

impl Session<'_> {
    /// Answers every request that arrived, and republishes the state when
    /// it has not gone out for a while.
    pub(crate) fn answer_requests(&mut self) {
        while let Ok(Some(request)) = self.ports.session_requests.receive() {
            let request = *request.payload();
            self.answer(&request);
        }
        if self
            .operator
            .published
            .is_none_or(|at| at.elapsed() >= REPUBLISH)
        {
            self.publish_state();
        }
    }

    fn answer(&mut self, request: &SessionRequest) {
        let phase = self.operator.state.phase;
        let refusal = match (request.action, phase) {
            (SessionAction::Start, SessionPhase::Idle) => self.grant_start(request),
            (SessionAction::Start, _) => SessionRefusal::AlreadyRunning,
            (SessionAction::Stop, SessionPhase::Idle) => SessionRefusal::NotRunning,
            (SessionAction::Stop, _) => {
                self.operator.state.phase = SessionPhase::Stopping;
                SessionRefusal::None
            }
        };
        let state = &mut self.operator.state;
        state.request = request.stamp.sequence;
        state.refusal = refusal;
        tracing::info!(
            request = request.stamp.sequence,
            action = ?request.action,
            answer = refusal.describe(),
            not_ready = (refusal == SessionRefusal::NotReady).then(|| state.not_ready.name()),
            latched = (refusal == SessionRefusal::Latched).then(|| state.latched_cause.describe()),
            "operator's request"
        );
        self.publish_state();
    }

    /// Grants a start if nothing stands in its way: the session's
    /// configuration is made and the state turns to running.
    fn grant_start(&mut self, request: &SessionRequest) -> SessionRefusal {
        match self.blocker() {
            Some(Blocker::NotReady(role)) => {
                self.operator.state.not_ready = role;
                return SessionRefusal::NotReady;
            }
            Some(Blocker::Latched(cause)) => {
                self.operator.state.latched_cause = cause;
                return SessionRefusal::Latched;
            }
            None => {}
        }
        let mut config = self.ctx.config.clone();
        if config.sections.is_empty() {
            config.session.hair_length_mm = request.hair_length_mm;
        }
        config.controller.strategy = request.strategy;
        if let Err(e) = config.validate() {
            tracing::warn!(error = %e, "the session's settings are refused");
            return SessionRefusal::BadHairLength;
        }
        self.config = config;
        let session_id = clock::unix_ms();
        let state = &mut self.operator.state;
        state.session_id = session_id;
        state.phase = SessionPhase::Running;
        state.outcome = SessionOutcome::Brushing;
        state.hair_length_mm = request.hair_length_mm;
        state.strategy = request.strategy;
        state.strokes = 0;
        self.operator.start = true;
        tracing::info!(
            session = session_id,
            hair_length_mm = request.hair_length_mm,
            strategy = request.strategy.name(),
            "session starts"
        );
        SessionRefusal::None
    }

    /// The first process not ready for a session, or else the STOP the
    /// watchdog holds (any but its start-up latch).
    fn blocker(&self) -> Option<Blocker> {
        let view = &self.view;
        let fresh = |at: Option<Instant>| at.is_some_and(|at| at.elapsed() <= FRESH);
        if !fresh(view.last_safety) {
            return Some(Blocker::NotReady(Role::Watchdog));
        }
        if !fresh(view.last_sample) {
            return Some(Blocker::NotReady(Role::Sensor));
        }
        let listening = self
            .command_service
            .dynamic_config()
            .number_of_subscribers()
            > 0;
        // A board locked by an alarm refuses every motion until a person
        // unlocks it: the arm is not ready, whatever its phase.
        let at_rest = view.arm.is_some_and(|a| {
            a.alarm == 0
                && matches!(
                    a.phase,
                    ArmPhase::Idle | ArmPhase::Stopped | ArmPhase::Fault
                )
        });
        if !listening || !at_rest {
            return Some(Blocker::NotReady(Role::Arm));
        }
        if view.curl.is_none() {
            return Some(Blocker::NotReady(Role::Camera));
        }
        view.latched()
            .filter(|&c| c != StopCause::Startup)
            .map(Blocker::Latched)
    }

    /// The session is over: the state says how it ended, and the
    /// controller waits at rest for the next start.
    pub(crate) fn end(&mut self, outcome: SessionOutcome) {
        let state = &mut self.operator.state;
        state.phase = SessionPhase::Idle;
        state.outcome = outcome;
        tracing::info!(
            session = state.session_id,
            strokes = state.strokes,
            outcome = outcome.describe(),
            "session over; at rest until the next start"
        );
        self.publish_state();
    }

    /// Publishes the sessions' state as it stands.
    pub(crate) fn publish_state(&mut self) {
        let state = SessionState {
            stamp: self.operator.stamper.stamp(),
            ..self.operator.state
        };
        ipc::send(&self.ports.sessions, state);
        self.operator.published = Some(Instant::now());
    }
}
