//! `detangle status`: one screen of a running instance, read once from its
//! channels, for an operator at the robot PC.
//!
//! The state topics keep their latest message for a late subscriber
//! (safety, sensor health, arm state, stroke report); heartbeats and force
//! samples keep none, so the command listens for a window (a few heartbeat
//! periods) and then prints what it heard. It only subscribes: it creates
//! no topic, publishes nothing and cleans up nobody's files.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::bus::{self, BusError, ConfigSource, INSTALLED_CONFIG, subscribe, take};
use detangle_shared::Config;
use detangle_shared::clock;
use detangle_shared::config::IpcConfig;
use detangle_shared::ipc;
use detangle_shared::messages::{
    ArmPhase, ArmState, BadInput, CurlEstimate, ForceSample, Heartbeat, Role, SafetyState,
    SensorHealth, SensorLink, SessionOutcome, SessionPhase, SessionState, StopCause, StrokeReport,
    TareOutcome,
};
use serde::Serialize;

mod screen;
pub use screen::{format_age, format_utc, render};

/// The processes of every session: each is reported, alive or missing.
/// Any other role (the simulated rig, a live view) is reported when its
/// heartbeat is heard.
pub const EXPECTED: [Role; 6] = [
    Role::Sensor,
    Role::Camera,
    Role::Controller,
    Role::Arm,
    Role::Watchdog,
    Role::Recorder,
];

/// Exit code: every expected process is alive.
pub const EXIT_ALL_ALIVE: u8 = 0;
pub use crate::bus::{EXIT_MISSING, EXIT_NO_INSTANCE, EXIT_PERMISSION};

/// The latest of everything heard in the window.
#[derive(Debug, Default, Clone)]
pub struct Heard {
    /// The latest heartbeat of each role heard.
    pub heartbeats: Vec<Heartbeat>,
    /// The latest safety state.
    pub safety: Option<SafetyState>,
    /// The latest force sample.
    pub force: Option<ForceSample>,
    /// Force samples heard in the window.
    pub force_samples: u64,
    /// Every force sample heard in the window, oldest first, for `detangle
    /// check`'s rate and noise; `status` shows only the latest.
    pub forces: Vec<ForceSample>,
    /// The camera's latest curl estimate.
    pub curl: Option<CurlEstimate>,
    /// The sensor's latest health.
    pub health: Option<SensorHealth>,
    /// The arm's latest state.
    pub arm: Option<ArmState>,
    /// The controller's latest stroke report.
    pub report: Option<StrokeReport>,
    /// The controller's latest state of the sessions.
    pub sessions: Option<SessionState>,
}

impl Heard {
    /// Keeps `beat` if it is its role's newest.
    pub fn heartbeat(&mut self, beat: Heartbeat) {
        match self.heartbeats.iter_mut().find(|h| h.role == beat.role) {
            Some(h) if h.stamp.timestamp_ns <= beat.stamp.timestamp_ns => *h = beat,
            Some(_) => {}
            None => self.heartbeats.push(beat),
        }
    }
}

/// Listens to the instance `ipc` names for `window`, without creating
/// anything there but this process's own node.
pub fn listen(ipc: &IpcConfig, config_name: &str, window: Duration) -> Result<Heard, BusError> {
    let no_instance = |why: String| BusError::NoInstance {
        prefix: ipc.prefix.clone(),
        root_path: ipc.root_path.clone(),
        config: config_name.into(),
        why,
    };
    let node = bus::node(ipc, "detangle-status", config_name, &ipc::VIEWER_SEAT)?;
    let prefix = &ipc.prefix;
    let Some(heartbeats) = subscribe(&node, &ipc::HEARTBEAT, prefix)? else {
        return Err(no_instance(format!(
            "its heartbeat channel {} does not exist",
            ipc::HEARTBEAT.name
        )));
    };
    let heartbeats = Some(heartbeats);
    let safety = subscribe(&node, &ipc::SAFETY, prefix)?;
    let forces = subscribe(&node, &ipc::FORCE, prefix)?;
    let health = subscribe(&node, &ipc::SENSOR_HEALTH, prefix)?;
    let arm = subscribe(&node, &ipc::ARM_STATE, prefix)?;
    let reports = subscribe(&node, &ipc::STROKE_REPORT, prefix)?;
    let sessions = subscribe(&node, &ipc::SESSION, prefix)?;
    let curl = subscribe(&node, &ipc::CURL, prefix)?;

    let mut heard = Heard::default();
    let end = Instant::now() + window;
    loop {
        take(&heartbeats, |h| heard.heartbeat(*h));
        take(&safety, |s| heard.safety = Some(*s));
        take(&forces, |f| {
            heard.force = Some(*f);
            heard.force_samples += 1;
            heard.forces.push(*f);
        });
        take(&curl, |c| heard.curl = Some(*c));
        take(&health, |h| heard.health = Some(*h));
        take(&arm, |a| heard.arm = Some(*a));
        take(&reports, |r| heard.report = Some(*r));
        take(&sessions, |s| heard.sessions = Some(*s));
        if Instant::now() >= end {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    if heard.heartbeats.is_empty() {
        return Err(no_instance(format!(
            "no heartbeat within {} ms",
            window.as_millis()
        )));
    }
    Ok(heard)
}

/// One process: alive (its heartbeat heard in the window) or missing.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProcessStatus {
    /// Its name (`sensor`, `camera`, …).
    pub name: &'static str,
    /// True when its heartbeat was heard in the window.
    pub alive: bool,
    /// True for the processes of every session ([`EXPECTED`]).
    pub expected: bool,
    /// Its process id, when alive.
    pub pid: Option<u32>,
    /// Milliseconds since its latest heartbeat, when alive.
    pub heartbeat_age_ms: Option<f64>,
}

/// The watchdog's safety state.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SafetyStatus {
    /// True while a STOP is latched.
    pub latched: bool,
    /// Why, when latched (`ForceThreshold`, `StaleSamples`, …; `None` when clear).
    pub cause: StopCause,
    /// The cause in words.
    pub cause_text: &'static str,
    /// The force of the sample that tripped it, newtons (0 otherwise).
    pub force_n: f64,
    /// Seconds since the sample that tripped it, when latched with one.
    pub latched_age_s: Option<f64>,
    /// The same moment as Unix milliseconds (wall clock), when latched with one.
    pub latched_unix_ms: Option<u64>,
    /// True while the arm may withdraw a snagged brush.
    pub withdraw_allowed: bool,
    /// Milliseconds since the watchdog published this state.
    pub age_ms: f64,
}

/// The latest force sample.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ForceStatus {
    /// Newtons, pulling positive.
    pub force_n: f64,
    /// Its sequence number from the sensor.
    pub sequence: u64,
    /// Milliseconds since it was read.
    pub age_ms: f64,
    /// Samples heard in the window.
    pub samples_in_window: u64,
}

/// The sensor's health counters.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SensorStatus {
    /// `Opening`, `Open` or `Vanished`.
    pub link: SensorLink,
    /// How many times the device was opened.
    pub opened: u32,
    /// Samples published since the sensor started.
    pub samples: u64,
    /// Samples the board counted that never arrived.
    pub lost: u64,
    /// Rejected inputs by kind (`empty`, `banner`, `not-utf8`, …), every kind.
    pub rejected: std::collections::BTreeMap<&'static str, u64>,
    /// The zero in use, in the format's reading unit.
    pub zero: f64,
    /// How the last tare went.
    pub tare: TareOutcome,
    /// Milliseconds since the sensor published it.
    pub age_ms: f64,
}

/// The arm bridge's state.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ArmStatus {
    /// `Idle`, `Approaching`, `Stroking`, `Retracting`, `Stopped`, `Fault`, `Connecting`.
    pub phase: ArmPhase,
    /// The motion the phase refers to.
    pub motion: u32,
    /// Machine Z of the brush, millimetres.
    pub z_mm: f64,
    /// Machine X of the brush (0 = clear of the hair), millimetres.
    pub x_mm: f64,
    /// Why it is stopped, when it is.
    pub stop_cause: StopCause,
    /// Milliseconds since the arm's status was read.
    pub age_ms: f64,
}

/// Where the session stands.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SessionStatus {
    /// The section being brushed, from 0; none before the first report.
    pub section: Option<u32>,
    /// Its name in the configuration.
    pub section_name: Option<String>,
    /// The stroke under way (the one after the last report) while the
    /// session brushes; none once it is over or before its first report.
    pub stroke: Option<u32>,
    /// Whether the session goes on (`Brushing`) or how it ended.
    pub outcome: Option<SessionOutcome>,
    /// The controller's latest report of a completed stroke.
    pub last_report: Option<ReportStatus>,
}

/// The latest stroke report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReportStatus {
    /// Its stroke number, from 1.
    pub stroke: u32,
    /// Its section, from 0.
    pub section: u32,
    /// True when it finished its section.
    pub section_done: bool,
    /// Its peak force, newtons.
    pub peak_force_n: f64,
    /// True when a STOP cut it short.
    pub stopped: bool,
    /// Seconds since it ended.
    pub age_s: f64,
}

/// Everything `detangle status` shows, and its `--json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Status {
    /// The configuration file read; null for the built-in defaults.
    pub config: Option<PathBuf>,
    /// `ipc.prefix` of the instance.
    pub prefix: String,
    /// `ipc.root_path` of the instance.
    pub root_path: String,
    /// How long it listened, milliseconds.
    pub window_ms: u64,
    /// Every expected process, then any other heard.
    pub processes: Vec<ProcessStatus>,
    /// True when every expected process is alive.
    pub all_alive: bool,
    /// The safety state; null if none was heard.
    pub safety: Option<SafetyStatus>,
    /// The latest force sample; null if none was heard.
    pub force: Option<ForceStatus>,
    /// The sensor's health; null if none was heard.
    pub sensor_health: Option<SensorStatus>,
    /// The arm's state; null if none was heard.
    pub arm: Option<ArmStatus>,
    /// Where the session stands.
    pub session: SessionStatus,
    /// The controller's state of the sessions: the running one, or the
    /// last and how it ended; none before the controller said anything.
    pub sessions: Option<SessionState>,
}

/// Milliseconds from `then_ns` to `now_ns` on the monotonic clock (0 if ahead).
fn age_ms(now_ns: u64, then_ns: u64) -> f64 {
    now_ns.saturating_sub(then_ns) as f64 / 1e6
}

impl Status {
    /// What `heard` says, `now_ns` (monotonic) and `now_unix_ms` (wall
    /// clock) being the same moment.
    pub fn new(
        heard: &Heard,
        config: &Config,
        source: &ConfigSource,
        window: Duration,
        now_ns: u64,
        now_unix_ms: u64,
    ) -> Status {
        let process = |role: Role| {
            let beat = heard.heartbeats.iter().find(|h| h.role == role);
            ProcessStatus {
                name: role.name(),
                alive: beat.is_some(),
                expected: EXPECTED.contains(&role),
                pid: beat.map(|h| h.pid),
                heartbeat_age_ms: beat.map(|h| age_ms(now_ns, h.stamp.timestamp_ns)),
            }
        };
        let mut processes: Vec<ProcessStatus> = EXPECTED.iter().map(|&r| process(r)).collect();
        processes.extend(
            Role::ALL
                .iter()
                .filter(|r| !EXPECTED.contains(r))
                .map(|&r| process(r))
                .filter(|p| p.alive),
        );
        let all_alive = processes.iter().filter(|p| p.expected).all(|p| p.alive);

        let safety = heard.safety.map(|s| {
            let tripped = s.latched && s.sample_timestamp_ns > 0;
            let age_ns = now_ns.saturating_sub(s.sample_timestamp_ns);
            SafetyStatus {
                latched: s.latched,
                cause: s.cause,
                cause_text: s.cause.describe(),
                force_n: s.force_n,
                latched_age_s: tripped.then(|| age_ns as f64 / 1e9),
                latched_unix_ms: tripped.then(|| now_unix_ms.saturating_sub(age_ns / 1_000_000)),
                withdraw_allowed: s.withdraw_allowed,
                age_ms: age_ms(now_ns, s.stamp.timestamp_ns),
            }
        });
        let force = heard.force.map(|f| ForceStatus {
            force_n: f.force_n,
            sequence: f.stamp.sequence,
            age_ms: age_ms(now_ns, f.stamp.timestamp_ns),
            samples_in_window: heard.force_samples,
        });
        let sensor_health = heard.health.map(|h| SensorStatus {
            link: h.link,
            opened: h.opened,
            samples: h.samples,
            lost: h.lost,
            rejected: BadInput::ALL
                .iter()
                .map(|&k| (k.name(), h.rejected(k)))
                .collect(),
            zero: h.zero,
            tare: h.tare,
            age_ms: age_ms(now_ns, h.stamp.timestamp_ns),
        });
        let arm = heard.arm.map(|a| ArmStatus {
            phase: a.phase,
            motion: a.stroke,
            z_mm: a.z_mm,
            x_mm: a.x_mm,
            stop_cause: a.stop_cause,
            age_ms: age_ms(now_ns, a.stamp.timestamp_ns),
        });
        Status {
            config: source.path().map(Path::to_path_buf),
            prefix: config.ipc.prefix.clone(),
            root_path: config.ipc.root_path.clone(),
            window_ms: window.as_millis() as u64,
            processes,
            all_alive,
            safety,
            force,
            sensor_health,
            arm,
            session: session_status(heard.report.as_ref(), config, now_ns),
            sessions: heard.sessions,
        }
    }

    /// The exit code: every expected process alive, or not.
    pub fn exit_code(&self) -> u8 {
        if self.all_alive {
            EXIT_ALL_ALIVE
        } else {
            EXIT_MISSING
        }
    }
}

/// The session's section and stroke from its latest report: a report that
/// finished its section while the session goes on means the next section.
pub fn session_status(
    report: Option<&StrokeReport>,
    config: &Config,
    now_ns: u64,
) -> SessionStatus {
    let Some(r) = report else {
        return SessionStatus {
            section: None,
            section_name: None,
            stroke: None,
            outcome: None,
            last_report: None,
        };
    };
    let brushing = r.outcome == SessionOutcome::Brushing;
    let section = if brushing && r.section_done {
        r.section + 1
    } else {
        r.section
    };
    SessionStatus {
        section: Some(section),
        section_name: config
            .sections()
            .get(section as usize)
            .map(|s| s.name.clone()),
        stroke: brushing.then_some(r.stroke + 1),
        outcome: Some(r.outcome),
        last_report: Some(ReportStatus {
            stroke: r.stroke,
            section: r.section,
            section_done: r.section_done,
            peak_force_n: r.peak_force_n,
            stopped: r.stopped,
            age_s: age_ms(now_ns, r.stamp.timestamp_ns) / 1e3,
        }),
    }
}

/// Reads the status once and prints it (as JSON with `json`); the exit
/// code says whether every expected process is alive.
pub fn run(given: Option<&Path>, json: bool, window: Duration) -> Result<ExitCode, BusError> {
    let source = ConfigSource::choose(given, Path::new(INSTALLED_CONFIG));
    let config = source.load()?;
    let heard = listen(&config.ipc, &source.describe(), window)?;
    let now_unix_ms = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or_default();
    let status = Status::new(
        &heard,
        &config,
        &source,
        window,
        clock::now_ns(),
        now_unix_ms,
    );
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&status).expect("the status is plain data")
        );
    } else {
        print!("{}", render(&status, &source));
    }
    Ok(ExitCode::from(status.exit_code()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::messages::Stamp;

    const NOW: u64 = 1_000_000_000_000;

    fn stamp(ns_ago: u64) -> Stamp {
        Stamp {
            timestamp_ns: NOW - ns_ago,
            sequence: 7,
        }
    }

    fn beat(role: Role, ms_ago: u64, pid: u32) -> Heartbeat {
        Heartbeat {
            stamp: stamp(ms_ago * 1_000_000),
            role,
            pid,
        }
    }

    fn report(section: u32, section_done: bool, outcome: SessionOutcome) -> StrokeReport {
        StrokeReport {
            stamp: stamp(2_000_000_000),
            stroke: 5,
            section,
            section_done,
            start_fraction: 0.5,
            peak_force_n: 3.25,
            stopped: false,
            next_fraction: 0.6,
            session_elapsed_ns: 0,
            outcome,
            stop_cause: StopCause::None,
        }
    }

    fn status(heard: &Heard) -> Status {
        Status::new(
            heard,
            &Config::default(),
            &ConfigSource::Defaults,
            Duration::from_millis(300),
            NOW,
            1_700_000_000_000,
        )
    }

    #[test]
    fn ages_read_in_the_unit_that_fits() {
        assert_eq!(format_age(0.4), "0 ms");
        assert_eq!(format_age(23.4), "23 ms");
        assert_eq!(format_age(1_500.0), "1.5 s");
        assert_eq!(format_age(125_000.0), "2 min 5 s");
        assert_eq!(format_age(7_380_000.0), "2 h 3 min");
        assert_eq!(format_utc(1_700_000_000_000), "22:13:20 UTC");
    }

    #[test]
    fn a_process_not_heard_is_missing_and_the_newest_beat_counts() {
        let mut heard = Heard::default();
        for role in EXPECTED {
            if role != Role::Camera {
                heard.heartbeat(beat(role, 50, 10));
            }
        }
        heard.heartbeat(beat(Role::Sensor, 20, 11));
        heard.heartbeat(beat(Role::Sensor, 80, 9));
        let status = status(&heard);
        let sensor = &status.processes[0];
        assert_eq!(
            (sensor.name, sensor.pid, sensor.heartbeat_age_ms),
            ("sensor", Some(11), Some(20.0))
        );
        let camera = &status.processes[1];
        assert_eq!(
            (camera.name, camera.alive, camera.pid),
            ("camera", false, None)
        );
        assert!(!status.all_alive);
        assert_eq!(status.exit_code(), EXIT_MISSING);
        // The rig is not expected, so it is listed only when heard.
        assert!(status.processes.iter().all(|p| p.name != "rig"));
        let screen = render(&status, &ConfigSource::Defaults);
        assert!(
            screen.contains("  camera      MISSING  no heartbeat in 300 ms"),
            "{screen}"
        );
        assert!(
            screen.contains("  sensor      alive    heartbeat 20 ms ago, pid 11"),
            "{screen}"
        );

        heard.heartbeat(beat(Role::Camera, 1, 12));
        heard.heartbeat(beat(Role::Rig, 1, 13));
        let status = self::status(&heard);
        assert!(status.all_alive);
        assert_eq!(status.exit_code(), EXIT_ALL_ALIVE);
        let rig = status.processes.last().unwrap();
        assert_eq!((rig.name, rig.alive, rig.expected), ("rig", true, false));
    }

    #[test]
    fn a_latched_stop_shows_its_cause_force_and_time() {
        let heard = Heard {
            safety: Some(SafetyState {
                stamp: stamp(5_000_000),
                latched: true,
                cause: StopCause::ForceThreshold,
                force_n: 10.42,
                sample_timestamp_ns: NOW - 12_300_000_000,
                clear_request: 0,
                clear_refusal: detangle_shared::messages::ClearRefusal::None,
                withdraw_allowed: false,
            }),
            ..Heard::default()
        };
        let status = status(&heard);
        let safety = status.safety.as_ref().unwrap();
        assert_eq!(safety.latched_age_s, Some(12.3));
        assert_eq!(safety.latched_unix_ms, Some(1_700_000_000_000 - 12_300));
        let screen = render(&status, &ConfigSource::Defaults);
        assert!(
            screen.contains(
                "safety      STOP LATCHED: force reached the pain threshold, 10.42 N, at 22:13:07 UTC (12.3 s ago)"
            ),
            "{screen}"
        );
    }

    #[test]
    fn a_finished_section_moves_the_session_to_the_next() {
        let mut config = Config::default();
        config.sections = vec![
            detangle_shared::config::Section {
                name: "left".into(),
                y_mm: 0.0,
                length_mm: 200.0,
                curl_ratio: None,
                wig: None,
            },
            detangle_shared::config::Section {
                name: "right".into(),
                y_mm: 80.0,
                length_mm: 200.0,
                curl_ratio: None,
                wig: None,
            },
        ];
        let going_on = session_status(
            Some(&report(0, true, SessionOutcome::Brushing)),
            &config,
            NOW,
        );
        assert_eq!(
            (
                going_on.section,
                going_on.section_name.as_deref(),
                going_on.stroke
            ),
            (Some(1), Some("right"), Some(6))
        );
        assert_eq!(going_on.last_report.unwrap().age_s, 2.0);
        let over = session_status(
            Some(&report(1, true, SessionOutcome::Finished)),
            &config,
            NOW,
        );
        assert_eq!((over.section, over.stroke), (Some(1), None));
        let none = session_status(None, &config, NOW);
        assert_eq!((none.section, none.last_report), (None, None));
    }

    #[test]
    fn the_installed_configuration_is_used_only_when_it_exists() {
        let missing = Path::new("/nonexistent/detangle.toml");
        assert_eq!(ConfigSource::choose(None, missing), ConfigSource::Defaults);
        let here = Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/detangle.toml");
        assert_eq!(
            ConfigSource::choose(None, &here),
            ConfigSource::Installed(here.clone())
        );
        let given = Path::new("/x.toml");
        assert_eq!(
            ConfigSource::choose(Some(given), &here),
            ConfigSource::Given(given.into())
        );
        assert!(ConfigSource::Defaults.describe().contains(INSTALLED_CONFIG));
    }

    #[test]
    fn the_json_names_every_field() {
        let mut heard = Heard::default();
        heard.heartbeat(beat(Role::Watchdog, 3, 1));
        let value = serde_json::to_value(status(&heard)).unwrap();
        for key in [
            "config",
            "prefix",
            "root_path",
            "window_ms",
            "processes",
            "all_alive",
            "safety",
            "force",
            "sensor_health",
            "arm",
            "session",
            "sessions",
        ] {
            assert!(value.get(key).is_some(), "{key} missing: {value}");
        }
        assert_eq!(value["processes"][4]["name"], "watchdog");
        assert_eq!(value["processes"][4]["heartbeat_age_ms"], 3.0);
    }

    #[test]
    fn the_controller_line_says_whether_a_session_runs_and_how_the_last_ended() {
        use super::screen::sessions_line;
        use detangle_shared::config::Strategy;
        use detangle_shared::messages::SessionRefusal;
        assert_eq!(sessions_line(None), "controller  no state heard\n");
        let mut state = SessionState {
            stamp: stamp(0),
            session_id: 0,
            phase: SessionPhase::Idle,
            outcome: SessionOutcome::Brushing,
            hair_length_mm: 230.0,
            strategy: Strategy::Paper,
            strokes: 0,
            request: 0,
            refusal: SessionRefusal::None,
            not_ready: Role::Operator,
            latched_cause: StopCause::None,
        };
        assert!(sessions_line(Some(&state)).contains("no session yet"));
        state.session_id = 7;
        state.phase = SessionPhase::Running;
        state.strokes = 3;
        assert_eq!(
            sessions_line(Some(&state)),
            "controller  session 7 (230 mm, paper, 3 strokes) running\n"
        );
        state.phase = SessionPhase::Idle;
        state.outcome = SessionOutcome::OperatorStopped;
        assert_eq!(
            sessions_line(Some(&state)),
            "controller  at rest; last session 7 (230 mm, paper, 3 strokes): not finished: stopped by the operator\n"
        );
    }
}
