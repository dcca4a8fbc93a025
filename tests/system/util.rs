//! The system tests' harness: a session's processes on their own iceoryx2
//! instance and pseudo-terminals, an observer that records every message
//! the tests judge, and a reader for the rig's record of the arm.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::Duration;

use detangle::launch::{self, LaunchError, Leftovers, System};
use detangle::operate::Start;
use detangle_shared::Config;
use detangle_shared::braking;
use detangle_shared::clock;
use detangle_shared::config::Strategy;
use detangle_shared::ipc::{self, Service};
use detangle_shared::messages::{
    ArmPhase, ArmState, ForceSample, Heartbeat, Role, SafetyState, SensorHealth, SessionOutcome,
    SessionPhase, SessionRefusal, SessionState, Stamp, StopCause, StopReport, StrokeReport,
};
use detangle_shared::process::Shutdown;
use detangle_testkit::{unique_prefix, wait_until};
use iceoryx2::port::subscriber::Subscriber;

/// Holds the machine for one test: the system tests take turns. A session
/// beside another on a two-core machine would measure the machine, not
/// detangle (the firmware keeps a core busy, and two sessions beside it
/// starved the sensor for 280 ms), and the load-cell line's rates need the
/// machine's attention. A test that failed still passes the turn on.
pub fn one_at_a_time() -> MutexGuard<'static, ()> {
    static TURN: Mutex<()> = Mutex::new(());
    TURN.lock().unwrap_or_else(|e| e.into_inner())
}

/// The directory of the process binaries cargo built for these tests.
pub fn bin_dir() -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_detangle-rig"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// A fresh run directory for one test.
pub fn run_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// The default configuration, isolated in `dir` with its own prefix and
/// with the rig recording the arm.
pub fn config(name: &str, dir: &Path) -> Config {
    isolated(Config::default(), name, dir)
}

/// `config` on its own iceoryx2 instance and paths in `dir`, with the rig recording the arm.
fn isolated(mut config: Config, name: &str, dir: &Path) -> Config {
    launch::isolate(&mut config, dir, &unique_prefix(name));
    config.rig.record = dir.join("rig-record.csv").display().to_string();
    config
}

/// The configuration of the rig on the real GRBL 1.1h firmware
/// (`deploy/rig-grbl-1.1h.toml`), isolated in `dir` like [`config`]; `None`
/// when the firmware's source is not beside the checkout, said plainly, and
/// a failure in CI (`CI=true`), where it must be.
pub fn firmware_config(name: &str, dir: &Path) -> Option<Config> {
    match detangle_rig::firmware::build() {
        Ok(_) => {}
        Err(e @ detangle_rig::error::FirmwareError::NoSource(_)) => {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "CI must test on the real firmware: {e}"
            );
            eprintln!("SKIPPED: no test on the real GRBL firmware here: {e}");
            return None;
        }
        Err(e) => panic!("{e}"),
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/rig-grbl-1.1h.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let config = Config::parse(&text, &path.display().to_string()).unwrap();
    Some(isolated(config, name, dir))
}

/// The configuration of the rig with a Franka FR3 in franky-sim
/// (`deploy/rig-franky-sim.toml`), isolated in `dir` like [`config`], its
/// Python a virtual environment under the test peers' folder holding
/// franky-sim (installed from PyPI on first use); `None` when it cannot be
/// installed here, said plainly, and a failure in CI (`CI=true`).
pub fn franka_config(name: &str, dir: &Path) -> Option<Config> {
    static PYTHON: std::sync::OnceLock<Result<PathBuf, String>> = std::sync::OnceLock::new();
    let python = PYTHON.get_or_init(|| {
        let venv = crate::peers::root().join("franky-sim-venv");
        detangle_rig::franky::install_python(&venv).map_err(|e| e.to_string())
    });
    let python = match python {
        Ok(python) => python,
        Err(e) => {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "CI must test on franky-sim: {e}"
            );
            eprintln!("SKIPPED: no test on franky-sim here: {e}");
            return None;
        }
    };
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/rig-franky-sim.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut config = Config::parse(&text, &path.display().to_string()).unwrap();
    config.rig.python = python.display().to_string();
    Some(isolated(config, name, dir))
}

/// A running system and what the test has seen of it.
pub struct Harness {
    /// The processes.
    pub system: System,
    /// Every message seen so far.
    pub seen: Observer,
    /// The run directory.
    pub dir: PathBuf,
}

impl Harness {
    /// Starts every process with `config` in `dir`, waits until all are
    /// ready, and starts a session as an operator would.
    pub fn start(config: Config, dir: &Path) -> Harness {
        let mut h = Harness::start_idle(config, dir);
        h.start_session(&Start::default());
        h
    }

    /// Starts every process with `config` in `dir` and waits until all are
    /// ready, starting no session: everything stays at rest.
    pub fn start_idle(config: Config, dir: &Path) -> Harness {
        let mut system = System::start(config, &bin_dir(), dir).unwrap();
        let seen = Observer::new(&system);
        system
            .wait_ready(Duration::from_secs(60), &shutdown())
            .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
        Harness {
            system,
            seen,
            dir: dir.to_path_buf(),
        }
    }

    /// Starts the session `start` describes, as `detangle session start`
    /// does, once every process is ready for it; returns its state. A
    /// refusal because a STOP is latched (a stale sample on a busy machine
    /// latches one at rest too) is met as an operator meets it: with
    /// `detangle clear`, then the start again.
    pub fn start_session(&mut self, start: &Start) -> SessionState {
        let mut clears = 0;
        loop {
            match self
                .system
                .start_session(start, Duration::from_secs(60), &shutdown())
            {
                Ok(state) => return state,
                Err(LaunchError::Refused { why })
                    if why.contains("STOP is latched") && clears < 5 =>
                {
                    clears += 1;
                    let cleared = std::process::Command::new(env!("CARGO_BIN_EXE_detangle"))
                        .args(["clear", "--config"])
                        .arg(self.dir.join("detangle.toml"))
                        .stdin(std::process::Stdio::null())
                        .output()
                        .unwrap();
                    eprintln!(
                        "start refused ({why}); detangle clear: {}",
                        String::from_utf8_lossy(&cleared.stdout).trim()
                    );
                }
                Err(e) => panic!("{e}; logs in {}", self.dir.display()),
            }
        }
    }

    /// Collects messages for `duration`.
    pub fn pump_for(&mut self, duration: Duration) {
        self.pump_until(duration, |_| false);
    }

    /// Collects messages until `done` holds; false if `timeout` passed first.
    pub fn pump_until(&mut self, timeout: Duration, done: impl Fn(&Observer) -> bool) -> bool {
        wait_until(timeout, || {
            self.seen.pump();
            done(&self.seen)
        })
    }

    /// Waits until the session's last report ends it.
    pub fn wait_for_end(&mut self, timeout: Duration) -> Result<StrokeReport, String> {
        if self.pump_until(timeout, |seen| seen.session_over()) {
            Ok(*self.seen.reports.last().unwrap())
        } else {
            Err(format!(
                "the session did not end within {timeout:?}; {} reports; logs in {}",
                self.seen.reports.len(),
                self.dir.display()
            ))
        }
    }

    /// Waits for the session to end, stops everything, and checks that it
    /// finished; returns what was seen and what was left behind.
    pub fn finish_session(mut self, timeout: Duration) -> (Observer, Leftovers) {
        let last = self.wait_for_end(timeout);
        let (seen, leftovers) = self.shutdown();
        let last = last.unwrap();
        assert_eq!(
            last.outcome,
            SessionOutcome::Finished,
            "{:#?}",
            seen.reports
        );
        (seen, leftovers)
    }

    /// Stops everything and returns what was seen and what was left behind.
    pub fn shutdown(self) -> (Observer, Leftovers) {
        let Harness {
            system, mut seen, ..
        } = self;
        seen.ports = None;
        let leftovers = system.shutdown();
        (seen, leftovers)
    }
}

/// The test binary's Ctrl-C handler: one per process, which its tests share.
pub fn shutdown() -> Shutdown {
    static SHUTDOWN: OnceLock<Shutdown> = OnceLock::new();
    SHUTDOWN
        .get_or_init(|| Shutdown::install().expect("the Ctrl-C handler"))
        .clone()
}

/// Everything the tests judge, each with the time the test received it.
pub struct Observer {
    ports: Option<Ports>,
    /// Every safety state.
    pub safety: Vec<SafetyState>,
    /// Every STOP the arm bridge carried out.
    pub stops: Vec<StopReport>,
    /// Every force sample at or above the threshold.
    pub over_threshold: Vec<ForceSample>,
    /// Every force sample.
    pub forces: Vec<ForceSample>,
    /// The latest arm state.
    pub arm: Option<ArmState>,
    /// Every stroke report.
    pub reports: Vec<StrokeReport>,
    /// Every heartbeat.
    pub heartbeats: Vec<Heartbeat>,
    /// Every health report of the sensor.
    pub sensor: Vec<SensorHealth>,
    /// Every state of the sessions the controller published.
    pub sessions: Vec<SessionState>,
    pain_threshold_n: f64,
}

/// The observer's subscribers, dropped before the system shuts down.
struct Ports {
    safety: Subscriber<Service, SafetyState, ()>,
    stops: Subscriber<Service, StopReport, ()>,
    forces: Subscriber<Service, ForceSample, ()>,
    arm: Subscriber<Service, ArmState, ()>,
    reports: Subscriber<Service, StrokeReport, ()>,
    heartbeats: Subscriber<Service, Heartbeat, ()>,
    sensor: Subscriber<Service, SensorHealth, ()>,
    sessions: Subscriber<Service, SessionState, ()>,
}

impl Observer {
    fn new(system: &System) -> Observer {
        let node = system.node();
        Observer {
            ports: Some(Ports {
                safety: ipc::subscriber(node, &ipc::SAFETY).unwrap(),
                stops: ipc::subscriber(node, &ipc::STOP_REPORT).unwrap(),
                forces: ipc::subscriber(node, &ipc::FORCE).unwrap(),
                arm: ipc::subscriber(node, &ipc::ARM_STATE).unwrap(),
                reports: ipc::subscriber(node, &ipc::STROKE_REPORT).unwrap(),
                heartbeats: ipc::subscriber(node, &ipc::HEARTBEAT).unwrap(),
                sensor: ipc::subscriber(node, &ipc::SENSOR_HEALTH).unwrap(),
                sessions: ipc::subscriber(node, &ipc::SESSION).unwrap(),
            }),
            safety: vec![],
            stops: vec![],
            over_threshold: vec![],
            forces: vec![],
            arm: None,
            reports: vec![],
            heartbeats: vec![],
            sensor: vec![],
            sessions: vec![],
            pain_threshold_n: system.config().session.pain_threshold_n,
        }
    }

    /// Takes in everything waiting.
    pub fn pump(&mut self) {
        let Some(ports) = &self.ports else {
            return;
        };
        ipc::drain(&ports.safety, |s| self.safety.push(*s));
        ipc::drain(&ports.stops, |s| self.stops.push(*s));
        let threshold = self.pain_threshold_n;
        ipc::drain(&ports.forces, |f| {
            if f.force_n.abs() >= threshold {
                self.over_threshold.push(*f);
            }
            self.forces.push(*f);
        });
        ipc::drain(&ports.arm, |a| self.arm = Some(*a));
        ipc::drain(&ports.reports, |r| self.reports.push(*r));
        ipc::drain(&ports.heartbeats, |h| self.heartbeats.push(*h));
        ipc::drain(&ports.sensor, |h| self.sensor.push(*h));
        ipc::drain(&ports.sessions, |s| self.sessions.push(*s));
    }

    /// True while the arm reports that it is brushing down through the hair.
    pub fn stroking(&self) -> bool {
        self.arm.is_some_and(|a| a.phase == ArmPhase::Stroking)
    }

    /// True once the controller said a session it ran is over (its
    /// latest state is at rest, naming that session).
    pub fn session_over(&self) -> bool {
        self.sessions
            .last()
            .is_some_and(|s| s.phase == SessionPhase::Idle && s.session_id != 0)
    }

    /// True while the controller says it is at rest: a session is over,
    /// or a restarted controller has run none yet.
    pub fn at_rest(&self) -> bool {
        self.sessions
            .last()
            .is_some_and(|s| s.phase == SessionPhase::Idle)
    }

    /// True once `role` has sent a heartbeat from the process `pid`.
    pub fn heard_from(&self, role: Role, pid: u32) -> bool {
        self.heartbeats
            .iter()
            .any(|h| h.role == role && h.pid == pid)
    }

    /// The intervals in which the watchdog held the arm still: (latched
    /// at, cleared at), monotonic nanoseconds, `u64::MAX` while still
    /// latched. A leave to withdraw the brush ends one (the arm may move
    /// under it) and the end of the leave, the STOP still latched, starts
    /// the next.
    pub fn latches(&self) -> Vec<(u64, u64)> {
        let mut intervals = vec![];
        let mut open: Option<u64> = None;
        for state in &self.safety {
            let held = state.latched && !state.withdraw_allowed;
            match (held, open) {
                (true, None) => open = Some(state.stamp.timestamp_ns),
                (false, Some(start)) => {
                    intervals.push((start, state.stamp.timestamp_ns));
                    open = None;
                }
                _ => {}
            }
        }
        if let Some(start) = open {
            intervals.push((start, u64::MAX));
        }
        intervals
    }
}

/// One row of the rig's record.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Monotonic nanoseconds.
    pub t_ns: u64,
    /// `pos`, `rt`, `line`, `force`, `fault`, `spike`, `bad`.
    pub event: String,
    /// Machine X, millimetres.
    pub x_mm: f64,
    /// Machine Z, millimetres.
    pub z_mm: f64,
    /// The rest of the row.
    pub detail: String,
}

/// Reads the rig's record of the arm.
pub fn read_record(path: &Path) -> Vec<Row> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .skip(1)
        .filter_map(|line| {
            let mut fields = line.splitn(5, ',');
            Some(Row {
                t_ns: fields.next()?.parse().ok()?,
                event: fields.next()?.to_string(),
                x_mm: fields.next()?.parse().ok()?,
                z_mm: fields.next()?.parse().ok()?,
                detail: fields.next().unwrap_or_default().to_string(),
            })
        })
        .collect()
}

/// The last time in `[from, to)` at which the recorded arm position changed,
/// or `from` if it never did: when the arm stopped moving.
pub fn last_motion(rows: &[Row], from: u64, to: u64) -> u64 {
    motions(rows, from, to).last().copied().unwrap_or(from)
}

/// Every time in `[from, to)` at which the recorded arm position changed
/// (a `pos` row at another place than the one before), in order.
pub fn motions(rows: &[Row], from: u64, to: u64) -> Vec<u64> {
    let positions: Vec<&Row> = rows.iter().filter(|r| r.event == "pos").collect();
    positions
        .windows(2)
        .filter(|p| (p[0].x_mm - p[1].x_mm).abs() > 1e-3 || (p[0].z_mm - p[1].z_mm).abs() > 1e-3)
        .map(|p| p[1].t_ns)
        .filter(|t| (from..to).contains(t))
        .collect()
}

/// How far the arm travelled in `[from, to)`, millimetres.
pub fn travel(rows: &[Row], from: u64, to: u64) -> f64 {
    let positions: Vec<&Row> = rows
        .iter()
        .filter(|r| r.event == "pos" && r.t_ns >= from && r.t_ns < to)
        .collect();
    positions
        .windows(2)
        .map(|p| ((p[0].x_mm - p[1].x_mm).powi(2) + (p[0].z_mm - p[1].z_mm).powi(2)).sqrt())
        .sum()
}

/// How long GRBL 1.1h runs on at full speed after a stop byte before it
/// decelerates (its step segment buffer: 40–50 ms, measured on the
/// firmware, and the rig's model does the same), seconds: the longest.
pub const GRBL_HOLD_DELAY_S: f64 = braking::RUN_ON_S.1;
/// What the firmware's record may add to a distance (its 1 ms trace rows), millimetres.
pub const FIRMWARE_MARGIN_MM: f64 = 1.0;

/// How far GRBL (the firmware, and the rig's model of it) runs after a
/// stop byte from `speed` mm/s: at full speed through its segment buffer,
/// then braking at `$120`…
pub fn braking_mm(speed: f64, config: &Config) -> f64 {
    braking::stop_distance_mm(speed, config.rig.accel_mm_per_s2, GRBL_HOLD_DELAY_S)
}

/// Session `id` in `phase`, as the controller publishes it.
pub fn session_state(id: u64, phase: SessionPhase, sequence: u64) -> SessionState {
    SessionState {
        stamp: Stamp {
            timestamp_ns: now_ns(),
            sequence,
        },
        session_id: id,
        phase,
        outcome: SessionOutcome::Brushing,
        hair_length_mm: 200.0,
        strategy: Strategy::Adaptive,
        strokes: 0,
        request: 0,
        refusal: SessionRefusal::None,
        not_ready: Role::Operator,
        latched_cause: StopCause::None,
    }
}

/// A small seeded generator, so that fault moments are reproducible.
pub struct Rng(u64);

impl Rng {
    /// A generator from `seed`.
    pub fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    /// A number in `[low, high)`.
    pub fn range(&mut self, low: u64, high: u64) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        low + self.0 % (high - low)
    }
}

/// Nanoseconds now on the machine-wide monotonic clock.
pub fn now_ns() -> u64 {
    clock::now_ns()
}

/// Decodes `data` as the Foxglove well-known type `schema` names, failing
/// the test if it does not decode or the schema is not one detangle sends.
pub fn decode_well_known(schema: &str, data: &[u8]) {
    use foxglove::Decode;
    use foxglove::messages::{CompressedImage, FrameTransform, Log};
    let decoded = match schema {
        "foxglove.CompressedImage" => CompressedImage::decode(data).map(|_| ()),
        "foxglove.FrameTransform" => FrameTransform::decode(data).map(|_| ()),
        "foxglove.Log" => Log::decode(data).map(|_| ()),
        other => panic!("detangle sends no {other}"),
    };
    decoded.unwrap_or_else(|e| panic!("a {schema} does not decode: {e}"));
}

/// The topics a Foxglove layout shows: every string in it naming a
/// detangle topic, or a message path on one (`topic.field…`).
pub fn layout_topics(layout: &str) -> std::collections::BTreeSet<String> {
    fn walk(value: &serde_json::Value, topics: &mut std::collections::BTreeSet<String>) {
        match value {
            serde_json::Value::String(s) if s.starts_with("detangle/") => {
                topics.insert(s.split('.').next().unwrap().to_string());
            }
            serde_json::Value::Array(items) => items.iter().for_each(|v| walk(v, topics)),
            serde_json::Value::Object(fields) => fields.iter().for_each(|(key, v)| {
                walk(&serde_json::Value::String(key.clone()), topics);
                walk(v, topics);
            }),
            _ => {}
        }
    }
    let mut topics = std::collections::BTreeSet::new();
    walk(
        &serde_json::from_str(layout).expect("the layout is JSON"),
        &mut topics,
    );
    topics
}

/// A loopback port nobody listens on now, for a live view.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A watchdog run as `user` (an id with no account), on an instance whose
/// root path that user owns, group-only, as systemd's `RuntimeDirectory=`
/// makes it: the services' channels as a robot PC has them, for the tests
/// of who may open them. Killed when dropped.
pub struct WatchdogAs {
    /// The instance, on its own root path.
    pub config: Config,
    /// Where that configuration is written.
    pub config_path: PathBuf,
    /// The run directory.
    pub dir: PathBuf,
    /// The watchdog.
    pub child: std::process::Child,
}

impl WatchdogAs {
    /// Starts it and waits until its channels (three segments of `user`'s)
    /// are up.
    pub fn start(name: &str, user: u32) -> WatchdogAs {
        use std::os::unix::process::CommandExt;
        let dir = run_dir(name);
        std::fs::create_dir_all(&dir).unwrap();
        let mut config = self::config(name, &dir);
        // Not under /tmp/detangle/, which the tests' other instances made root's own.
        config.ipc.root_path = format!("/tmp/dt{}{}/", name.replace('-', ""), std::process::id());
        let config_path = dir.join("detangle.toml");
        std::fs::write(&config_path, config.to_toml()).unwrap();
        let root = Path::new(&config.ipc.root_path);
        std::fs::create_dir_all(root).unwrap();
        nix::unistd::chown(root, Some(user.into()), Some(user.into())).unwrap();
        std::fs::set_permissions(root, std::os::unix::fs::PermissionsExt::from_mode(0o750))
            .unwrap();
        let log = std::fs::File::create(dir.join("watchdog.log")).unwrap();
        let child = std::process::Command::new(bin_dir().join("detangle-watchdog"))
            .arg("--config")
            .arg(&config_path)
            .uid(user)
            .gid(user)
            .stdin(std::process::Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap();
        let watchdog = WatchdogAs {
            config,
            config_path,
            dir,
            child,
        };
        let owned_segments = || {
            ipc::shm_files(&watchdog.config.ipc)
                .iter()
                .filter(|file| {
                    std::fs::metadata(file)
                        .is_ok_and(|m| std::os::unix::fs::MetadataExt::uid(&m) == user)
                })
                .count()
        };
        assert!(
            wait_until(Duration::from_secs(30), || owned_segments() >= 3),
            "the watchdog did not start; {}",
            watchdog.dir.display()
        );
        watchdog
    }

    /// Stops it with SIGTERM and checks it exited cleanly.
    pub fn stop(&mut self) {
        let pid = nix::unistd::Pid::from_raw(self.child.id() as i32);
        nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM).unwrap();
        assert!(self.child.wait().unwrap().success());
    }
}

impl Drop for WatchdogAs {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A command's exit and output, for an assertion's message.
pub fn said(output: &std::process::Output) -> String {
    format!(
        "exit {:?}\nstdout: {}\nstderr: {}",
        output.status.code(),
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}
