//! The operator's commands that act on a running robot: `detangle session
//! start` and `session stop` (asked of the controller), `detangle stop`
//! (the emergency stop) and `detangle clear` (asked of the watchdog).
//!
//! Each sends one request and waits for its answer, which names the
//! request: the controller's [`SessionState`] and the watchdog's
//! [`SafetyState`] carry the sequence number of the last request they
//! answered. A command's request is numbered with the monotonic clock, so
//! that the answer to one command is never taken for the answer to
//! another, or to the controller's own clear requests.

use std::path::Path;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use detangle_shared::Config;
use detangle_shared::clock;
use detangle_shared::config::{ConfigError, Strategy};
use detangle_shared::ipc::{self, Service};
use detangle_shared::messages::{
    BadInput, ClearRefusal, ClearRequest, LineFault, RigCommand, Role, SafetyState, SessionAction,
    SessionOutcome, SessionPhase, SessionRefusal, SessionRequest, SessionState, Stamp, StopCause,
    StopReport, StopRequest, StrokeReport,
};
use iceoryx2::port::subscriber::Subscriber;
use serde::Serialize;

use crate::bus::{self, BusError, ConfigSource, INSTALLED_CONFIG};
use crate::table;

/// Exit code: the request was refused because a STOP is latched (a
/// start), or the watchdog refused to clear (a clear).
pub const EXIT_LATCHED: u8 = 6;
/// Exit code: a start while a session runs, or a stop with none running.
pub const EXIT_SESSION: u8 = 7;
/// Exit code (`session start --wait`): the session ended unfinished.
pub const EXIT_UNFINISHED: u8 = 8;

/// How long a command waits for its answer.
const ANSWER_WITHIN: Duration = Duration::from_secs(3);
/// How often a command looks for its answer.
const POLL: Duration = Duration::from_millis(1);

/// What `detangle session start` asks for.
#[derive(Debug, Clone, Default)]
pub struct Start {
    /// The hair's length, millimetres; `session.hair_length_mm` otherwise.
    pub hair_length_mm: Option<f64>,
    /// The strategy; `controller.strategy` otherwise.
    pub strategy: Option<Strategy>,
    /// Hang this wig of the library in the simulated rig first.
    pub wig: Option<String>,
    /// Follow the session to its end, a row per stroke.
    pub wait: bool,
}

/// The instance an operator's command talks to: its configuration and
/// this command's node on it.
pub struct Bus {
    /// The configuration that named the instance.
    pub config: Config,
    node: bus::BusNode,
}

impl Bus {
    /// Opens the instance of the configuration `given` (or the installed
    /// one), as `command` (the node's name).
    ///
    /// Under sudo (as group `detangle` runs them, as the services' user)
    /// only the installed configuration is taken: the services' user reads
    /// no file a member of the group names.
    pub fn open(given: Option<&Path>, command: &str) -> Result<Bus, BusError> {
        let installed = Path::new(INSTALLED_CONFIG);
        let by_sudo =
            std::env::var_os("SUDO_UID").is_some() && !nix::unistd::Uid::current().is_root();
        if let Some(path) = given.filter(|p| by_sudo && *p != installed) {
            return Err(BusError::PermissionDenied {
                what: format!(
                    "--config {} under sudo (only {INSTALLED_CONFIG} is taken there)",
                    path.display()
                ),
            });
        }
        let source = ConfigSource::choose(given, installed);
        let config = source.load()?;
        Bus::on(config, &source.describe(), command)
    }

    /// Opens the instance `config` names (`config_name` says which file
    /// that was), as `command`.
    pub fn on(config: Config, config_name: &str, command: &str) -> Result<Bus, BusError> {
        let name = format!("detangle-{command}");
        let node = bus::node(&config.ipc, &name, config_name, &ipc::OPERATOR_SEAT)?;
        Ok(Bus { config, node })
    }

    /// True when the simulated rig runs on this instance (its fault
    /// channel exists): a robot has none.
    fn rig_runs(&self) -> Result<bool, BusError> {
        let rig = bus::subscribe(&self.node, &ipc::RIG_COMMAND, &self.config.ipc.prefix)?;
        Ok(rig.is_some())
    }

    fn subscribe<T>(
        &self,
        topic: &ipc::Topic<T>,
        owner: Role,
    ) -> Result<Subscriber<Service, T, ()>, BusError>
    where
        T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static,
    {
        bus::subscribe(&self.node, topic, &self.config.ipc.prefix)?.ok_or(BusError::NotRunning {
            role: owner,
            topic: topic.name.into(),
        })
    }

    /// Sends the request `make` builds on `topic` to `owner`, then waits
    /// until `answer` finds the answer in what `answers` brings; returns it
    /// with the request's stamp. The stamp is taken once the ports are
    /// open, right before the request goes out, so that it times the
    /// request and not the opening.
    fn ask<T, A>(
        &self,
        topic: &ipc::Topic<T>,
        owner: Role,
        make: impl FnOnce(Stamp) -> T,
        answers: &Subscriber<Service, A, ()>,
        mut answer: impl FnMut(&A, &Stamp) -> bool,
    ) -> Result<(A, Stamp), BusError>
    where
        T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static,
        A: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static,
    {
        let publisher = bus::publisher(&self.node, topic, &self.config.ipc.prefix, owner)?;
        let rung = match owner {
            Role::Watchdog => Some(bus::notifier(&self.node, &ipc::REQUEST_EVENT, owner)?),
            _ => None,
        };
        let stamp = request_stamp();
        ipc::send(&publisher, make(stamp));
        if let Some(rung) = &rung {
            ipc::notify(rung);
        }
        let deadline = Instant::now() + ANSWER_WITHIN;
        while Instant::now() < deadline {
            let mut found = None;
            ipc::drain(answers, |a| {
                if found.is_none() && answer(a, &stamp) {
                    found = Some(*a);
                }
            });
            if let Some(found) = found {
                return Ok((found, stamp));
            }
            std::thread::sleep(POLL);
        }
        Err(BusError::NotRunning {
            role: owner,
            topic: format!(
                "{} (no answer within {} s)",
                topic.name,
                ANSWER_WITHIN.as_secs()
            ),
        })
    }
}

/// A request's stamp: numbered with the monotonic clock (see the module's
/// documentation).
fn request_stamp() -> Stamp {
    let now = clock::now_ns();
    Stamp {
        timestamp_ns: now,
        sequence: now,
    }
}

/// The operator's answer to print: what was asked, whether it was taken,
/// and why not.
#[derive(Debug, Serialize)]
struct Answer<'a, S: Serialize> {
    accepted: bool,
    message: &'a str,
    state: S,
}

/// Prints `message` (and with `json`, the state beside it), and returns
/// the exit code.
fn say<S: Serialize>(json: bool, accepted: bool, message: &str, state: S, code: u8) -> ExitCode {
    if json {
        let answer = Answer {
            accepted,
            message,
            state,
        };
        println!(
            "{}",
            serde_json::to_string(&answer).expect("the answer is plain data")
        );
    } else if accepted {
        println!("{message}");
    } else {
        eprintln!("{message}");
    }
    ExitCode::from(code)
}

/// Why the controller refused, as a sentence that names the process or
/// the STOP's cause.
pub fn refusal_message(state: &SessionState) -> String {
    match state.refusal {
        SessionRefusal::NotReady => {
            format!("refused: detangle-{} is not ready", state.not_ready.name())
        }
        SessionRefusal::Latched => format!(
            "refused: a STOP is latched ({}); `detangle clear` clears it once the force is calm",
            state.latched_cause.describe()
        ),
        SessionRefusal::AlreadyRunning => {
            format!("refused: session {} is already running", state.session_id)
        }
        other => format!("refused: {}", other.describe()),
    }
}

/// The exit code of a refusal.
fn refusal_code(refusal: SessionRefusal) -> u8 {
    match refusal {
        SessionRefusal::None => 0,
        SessionRefusal::NotReady => bus::EXIT_MISSING,
        SessionRefusal::Latched => EXIT_LATCHED,
        SessionRefusal::AlreadyRunning | SessionRefusal::NotRunning => EXIT_SESSION,
        SessionRefusal::BadHairLength => 1,
    }
}

/// Asks the controller for the session `start` describes; returns its
/// answer, a refusal included.
pub fn request_start(bus: &Bus, start: &Start) -> Result<SessionState, BusError> {
    let config = &bus.config;
    if start.hair_length_mm.is_some() && !config.sections.is_empty() {
        return Err(BusError::Config(ConfigError::Invalid {
            key: "--hair-length".into(),
            value: format!("{}", start.hair_length_mm.unwrap_or_default()),
            allowed: format!(
                "not with [[sections]]: the configuration gives each of its {} sections its own \
                 length",
                config.sections.len()
            ),
            file: None,
        }));
    }
    let mut session = config.clone();
    session.session.hair_length_mm = start
        .hair_length_mm
        .unwrap_or(config.session.hair_length_mm);
    session.controller.strategy = start.strategy.unwrap_or(config.controller.strategy);
    if let Some(wig) = &start.wig {
        hang_wig(bus, &mut session, wig)?;
    }
    session.validate()?;
    if bus.rig_runs()? {
        // The rig's hair is its wig's length: another is asked with --wig.
        session.check_rig()?;
    }
    ask_controller(
        bus,
        SessionAction::Start,
        session.session.hair_length_mm,
        session.controller.strategy,
    )
}

/// Asks the controller to `action` a session (with this hair length and
/// strategy, for a start); returns its answer, a refusal included.
fn ask_controller(
    bus: &Bus,
    action: SessionAction,
    hair_length_mm: f64,
    strategy: Strategy,
) -> Result<SessionState, BusError> {
    let states = bus.subscribe(&ipc::SESSION, Role::Controller)?;
    let request = |stamp| SessionRequest {
        stamp,
        action,
        hair_length_mm,
        strategy,
    };
    let answers = |state: &SessionState, stamp: &Stamp| state.request == stamp.sequence;
    let (state, _) = bus.ask(
        &ipc::SESSION_REQUEST,
        Role::Controller,
        request,
        &states,
        answers,
    )?;
    Ok(state)
}

/// `detangle session start`: asks the controller for a session, and with
/// `wait` follows it to its end.
pub fn session_start(bus: &Bus, start: &Start, json: bool) -> Result<ExitCode, BusError> {
    // Subscribed before the start, so that no stroke of the session is missed.
    let states = bus.subscribe(&ipc::SESSION, Role::Controller)?;
    let reports = bus.subscribe(&ipc::STROKE_REPORT, Role::Controller)?;
    let state = request_start(bus, start)?;
    if state.refusal != SessionRefusal::None {
        let code = refusal_code(state.refusal);
        return Ok(say(json, false, &refusal_message(&state), state, code));
    }
    let started = format!(
        "session {} started: hair {} mm, strategy {}",
        state.session_id,
        state.hair_length_mm,
        state.strategy.name()
    );
    if !start.wait {
        return Ok(say(json, true, &started, state, 0));
    }
    if !json {
        println!("{started}");
        println!("{}", table::HEADER);
    }
    let end = follow(&states, &reports, &state, json);
    let message = format!(
        "session {} over: {}",
        end.session_id,
        end.outcome.describe()
    );
    let finished = end.outcome == SessionOutcome::Finished;
    let code = if finished { 0 } else { EXIT_UNFINISHED };
    Ok(say(json, finished, &message, end, code))
}

/// Prints each stroke of the session `started` as it ends, until the
/// controller says the session is over; returns that last state. The
/// reports' topic keeps its last report for a late reader: one from
/// before the start is the last session's, and is not printed.
fn follow(
    states: &Subscriber<Service, SessionState, ()>,
    reports: &Subscriber<Service, StrokeReport, ()>,
    started: &SessionState,
    json: bool,
) -> SessionState {
    let (id, since_ns) = (started.session_id, started.stamp.timestamp_ns);
    let print = |report: &StrokeReport| {
        if report.stamp.timestamp_ns < since_ns {
            return;
        }
        if json {
            println!(
                "{}",
                serde_json::to_string(report).expect("a report is plain data")
            );
        } else {
            println!("{}", table::row(report));
        }
    };
    loop {
        ipc::drain(reports, print);
        let mut over = None;
        ipc::drain(states, |s| {
            if s.session_id == id && s.phase == SessionPhase::Idle {
                over = Some(*s);
            }
        });
        if let Some(state) = over {
            // The last report went out before the state that ends the session.
            ipc::drain(reports, print);
            return state;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Hangs the library's wig `name` in the running rig, and takes its
/// length as the session's hair length.
fn hang_wig(bus: &Bus, session: &mut Config, name: &str) -> Result<(), BusError> {
    session.hang_wig(name).map_err(|e| BusError::Open {
        what: "--wig".into(),
        error: e.to_string(),
    })?;
    let index = session
        .wigs
        .names()
        .iter()
        .position(|w| *w == name)
        .expect("hang_wig found it");
    let publisher = bus::publisher(
        &bus.node,
        &ipc::RIG_COMMAND,
        &bus.config.ipc.prefix,
        Role::Rig,
    )?;
    let command = RigCommand {
        stamp: request_stamp(),
        fault: LineFault::HangWig,
        force_n: 0.0,
        duration_ms: 0,
        bad_input: BadInput::Empty,
        wig: index as u32,
    };
    ipc::send(&publisher, command);
    Ok(())
}

/// `detangle session stop`: asks the controller to end the running
/// session after its current stroke.
pub fn session_stop(bus: &Bus, json: bool) -> Result<ExitCode, BusError> {
    let strategy = bus.config.controller.strategy;
    let state = ask_controller(bus, SessionAction::Stop, 0.0, strategy)?;
    if state.refusal != SessionRefusal::None {
        let code = refusal_code(state.refusal);
        return Ok(say(json, false, &refusal_message(&state), state, code));
    }
    let message = format!(
        "session {} ends after its current stroke, and parks",
        state.session_id
    );
    Ok(say(json, true, &message, state, 0))
}

/// What `detangle stop` saw.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Stopped {
    /// The watchdog's state with the STOP latched.
    pub safety: SafetyState,
    /// The arm bridge's account of its stop, if it came within the wait.
    pub arm: Option<StopReport>,
    /// From the request to the watchdog's latch, milliseconds.
    pub latched_after_ms: f64,
}

/// `detangle stop`: the operator's emergency stop. The watchdog latches
/// it (cleared only by `detangle clear`) and the arm bridge sends its stop
/// byte; prints how long each took.
pub fn emergency_stop(bus: &Bus, json: bool) -> Result<ExitCode, BusError> {
    let safety = bus.subscribe(&ipc::SAFETY, Role::Watchdog)?;
    let stops = bus::subscribe(&bus.node, &ipc::STOP_REPORT, &bus.config.ipc.prefix)?;
    let request = |stamp| StopRequest {
        stamp,
        requester: Role::Operator,
        cause: StopCause::OperatorStop,
    };
    let (state, stamp) = bus.ask(
        &ipc::STOP_REQUEST,
        Role::Watchdog,
        request,
        &safety,
        |s, stamp| {
            s.latched && s.cause.operator_clears() && s.stamp.timestamp_ns >= stamp.timestamp_ns
        },
    )?;
    let mut arm = None;
    let deadline = Instant::now() + Duration::from_millis(500);
    while let Some(stops) = stops
        .as_ref()
        .filter(|_| arm.is_none() && Instant::now() < deadline)
    {
        ipc::drain(stops, |r| {
            if r.latched_ns >= stamp.timestamp_ns {
                arm = Some(*r);
            }
        });
        std::thread::sleep(POLL);
    }
    let ms = |ns: u64| ns.saturating_sub(stamp.timestamp_ns) as f64 / 1e6;
    let stopped = Stopped {
        safety: state,
        arm,
        latched_after_ms: ms(state.stamp.timestamp_ns),
    };
    let arm_line = match arm {
        Some(r) => format!(
            "; the arm's stop byte went out {:.2} ms after the request",
            ms(r.written_ns)
        ),
        None => "; the arm bridge reported no stop (is it running?)".into(),
    };
    let message = format!(
        "STOP latched ({}) {:.2} ms after the request{arm_line}; only `detangle clear` clears it",
        state.cause.describe(),
        stopped.latched_after_ms,
    );
    Ok(say(json, true, &message, stopped, 0))
}

/// `detangle clear`: asks the watchdog to clear its STOP, of any cause,
/// by its usual rules (the force below the release level for the dwell,
/// samples flowing). A clear refused only for the dwell is asked again
/// until the dwell could have passed.
pub fn clear(bus: &Bus, json: bool) -> Result<ExitCode, BusError> {
    let safety = bus.subscribe(&ipc::SAFETY, Role::Watchdog)?;
    let dwell = Duration::from_secs_f64(bus.config.watchdog.release_dwell_ms / 1e3);
    let give_up = Instant::now() + dwell + Duration::from_secs(1);
    loop {
        let request = |stamp| ClearRequest {
            stamp,
            requester: Role::Operator,
            withdraw: false,
        };
        let (state, _) = bus.ask(
            &ipc::CLEAR_REQUEST,
            Role::Watchdog,
            request,
            &safety,
            |s, stamp| s.clear_request == stamp.sequence,
        )?;
        let message = match state.clear_refusal {
            ClearRefusal::None => "cleared: the watchdog is armed".to_string(),
            ClearRefusal::NotLatched => "no STOP is latched: nothing to clear".to_string(),
            ClearRefusal::DwellNotMet if Instant::now() < give_up => {
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
            refusal => {
                let message = format!(
                    "refused: {} (the STOP: {})",
                    refusal.describe(),
                    state.cause.describe()
                );
                return Ok(say(json, false, &message, state, EXIT_LATCHED));
            }
        };
        return Ok(say(json, true, &message, state, 0));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refused(refusal: SessionRefusal) -> SessionState {
        SessionState {
            stamp: Stamp::default(),
            session_id: 42,
            phase: SessionPhase::Running,
            outcome: SessionOutcome::Brushing,
            hair_length_mm: 230.0,
            strategy: Strategy::Adaptive,
            strokes: 3,
            request: 9,
            refusal,
            not_ready: Role::Arm,
            latched_cause: StopCause::OperatorStop,
        }
    }

    #[test]
    fn a_refusal_names_the_process_or_the_stops_cause_with_its_exit_code() {
        let cases = [
            (
                SessionRefusal::NotReady,
                "refused: detangle-arm is not ready",
                bus::EXIT_MISSING,
            ),
            (
                SessionRefusal::Latched,
                "refused: a STOP is latched (the operator's emergency stop)",
                EXIT_LATCHED,
            ),
            (
                SessionRefusal::AlreadyRunning,
                "refused: session 42 is already running",
                EXIT_SESSION,
            ),
            (
                SessionRefusal::NotRunning,
                "refused: no session is running",
                EXIT_SESSION,
            ),
        ];
        for (refusal, message, code) in cases {
            let state = refused(refusal);
            assert!(
                refusal_message(&state).starts_with(message),
                "{}",
                refusal_message(&state)
            );
            assert_eq!(refusal_code(refusal), code);
        }
        assert_eq!(refusal_code(SessionRefusal::None), 0);
    }

    #[test]
    fn a_commands_request_is_numbered_by_the_clock() {
        let (a, b) = (request_stamp(), request_stamp());
        assert_eq!(a.sequence, a.timestamp_ns);
        assert!(b.sequence >= a.sequence);
    }
}
