//! Starts every detangle process as a child, waits until each says it is
//! ready, follows the session's stroke reports, and shuts the children down
//! so that no process and no shared-memory file of the instance is left.

use std::collections::HashSet;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use detangle_shared::Config;
use detangle_shared::config::{ConfigError, IpcConfig, RigArm};
use detangle_shared::ipc::{self, Service};
use detangle_shared::messages::{
    Heartbeat, Role, SessionOutcome, SessionRefusal, SessionState, StrokeReport,
};
use detangle_shared::process::Shutdown;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::Node;
use nix::sys::signal::{Signal, kill};

use crate::bus::BusError;
use crate::operate::{self, Bus};
use nix::unistd::Pid;

/// How long a child gets to exit after SIGTERM before it is killed.
const TERM_GRACE: Duration = Duration::from_secs(5);

/// Why a session could not be run.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// A file of the run directory could not be written or read.
    #[error("{}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A process binary could not be started.
    #[error("cannot start {} (build it with cargo build --release)", .binary.display())]
    Spawn {
        /// The binary.
        binary: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A child exited while the session needed it.
    #[error("detangle-{} exited ({status}); its log ends:\n{log_tail}", .role.name())]
    ChildExited {
        /// Which process.
        role: Role,
        /// How it ended.
        status: String,
        /// The end of its log.
        log_tail: String,
    },
    /// Not every process said it was ready in time.
    #[error("not ready in time: {}", binary_names(.missing))]
    NotReady {
        /// The processes still silent.
        missing: Vec<Role>,
    },
    /// Nothing was heard from the controller for too long.
    #[error("no stroke report for {seconds} s")]
    Silent {
        /// How long, seconds.
        seconds: u64,
    },
    /// The operator asked to stop.
    #[error("interrupted")]
    Interrupted,
    /// The controller refused the session.
    #[error("the session was refused: {why}")]
    Refused {
        /// The controller's reason, as the operator's command says it.
        why: String,
    },
    /// The launcher could not ask the controller for a session.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The session's own iceoryx2 ports could not be opened.
    #[error(transparent)]
    Ipc(#[from] ipc::IpcError),
    /// The configuration breaks a rule of the simulated rig it starts
    /// ([`Config::check_rig`]).
    #[error(transparent)]
    Rig(#[from] ConfigError),
    /// Ctrl-C could not be caught, so a session could not be shut down
    /// cleanly on it.
    #[error("installing the Ctrl-C handler")]
    Interrupts(#[source] ctrlc::Error),
    /// This executable's folder, where the process binaries are, is unknown.
    #[error("locating the detangle binaries")]
    BinDir(#[source] std::io::Error),
    /// Under `cargo run`, cargo could not be started to build the process binaries.
    #[error("building the process binaries")]
    BuildSpawn(#[source] std::io::Error),
    /// Under `cargo run`, building the process binaries failed.
    #[error("building the process binaries failed ({0})")]
    BuildFailed(ExitStatus),
}

fn binary_names(roles: &[Role]) -> String {
    let names: Vec<_> = roles
        .iter()
        .map(|r| format!("detangle-{}", r.name()))
        .collect();
    names.join(", ")
}

/// Installs the Ctrl-C (and SIGTERM) handler a command that runs processes
/// needs, so that an interrupt shuts them down instead of leaving them.
pub fn install_shutdown() -> Result<Shutdown, LaunchError> {
    Shutdown::install().map_err(LaunchError::Interrupts)
}

/// The folder of the process binaries: beside the running executable.
/// Under `cargo run`, which builds only `detangle`, the process binaries
/// are built first (a no-op when they are up to date), so `cargo run
/// --release -- demo` works on a fresh checkout.
pub fn bin_dir() -> Result<PathBuf, LaunchError> {
    let exe = std::env::current_exe().map_err(LaunchError::BinDir)?;
    let dir = exe
        .parent()
        .ok_or_else(|| {
            LaunchError::BinDir(std::io::Error::other(format!(
                "{} names no folder",
                exe.display()
            )))
        })?
        .to_path_buf();
    if let (Some(cargo), Some(manifest)) = (
        std::env::var_os("CARGO"),
        std::env::var_os("CARGO_MANIFEST_DIR"),
    ) {
        let mut build = Command::new(cargo);
        build
            .current_dir(manifest)
            .args(["build", "--quiet", "--bins"]);
        if dir.ends_with("release") {
            build.arg("--release");
        }
        let status = build.status().map_err(LaunchError::BuildSpawn)?;
        if !status.success() {
            return Err(LaunchError::BuildFailed(status));
        }
    }
    Ok(dir)
}

/// Points a configuration at a run directory: its own iceoryx2 instance
/// (a private prefix and root path, see [`IpcConfig::private`]) and its own
/// pseudo-terminal links, so that runs never collide.
pub fn isolate(config: &mut Config, run_dir: &Path, prefix: &str) {
    config.ipc = IpcConfig {
        wait_mode: config.ipc.wait_mode,
        ..IpcConfig::private(prefix)
    };
    config.sensor.port = run_dir.join("loadcell").display().to_string();
    config.arm.port = run_dir.join("arm").display().to_string();
    config.recorder.dir = run_dir.join("sessions").display().to_string();
    if config.rig.arm == RigArm::FrankySim && config.franka.hostname.starts_with("127.") {
        // The simulator's robot port is libfranka's fixed 1337: each run
        // binds it on a loopback address of its own.
        let id = std::process::id();
        config.franka.hostname = format!(
            "127.{}.{}.{}",
            (id >> 16) & 0xff,
            (id >> 8) & 0xff,
            (id & 0xff).max(2)
        );
    }
}

/// The running processes of one session.
pub struct System {
    config: Config,
    run_dir: PathBuf,
    children: Vec<(Role, Child)>,
    ports: Option<Ports>,
}

/// The launcher's own node and ports, dropped before it checks for leftovers.
struct Ports {
    node: Node<Service>,
    heartbeats: Subscriber<Service, Heartbeat, ()>,
    reports: Subscriber<Service, StrokeReport, ()>,
}

/// What was left behind after shutdown; empty when everything was clean.
#[derive(Debug, Default)]
pub struct Leftovers {
    /// Children that had to be killed after ignoring SIGTERM.
    pub killed: Vec<Role>,
    /// Children that exited with an error.
    pub failed: Vec<(Role, String)>,
    /// Shared-memory files of the instance still in `/dev/shm`.
    pub shm_files: Vec<PathBuf>,
}

impl Leftovers {
    /// True when every child exited cleanly on its own and no file remained.
    pub fn is_clean(&self) -> bool {
        self.killed.is_empty() && self.failed.is_empty() && self.shm_files.is_empty()
    }
}

impl System {
    /// Writes `config` into `run_dir` and starts every process from
    /// `bin_dir`, in [`Role::ALL`] order, each logging to `run_dir/<name>.log`.
    pub fn start(config: Config, bin_dir: &Path, run_dir: &Path) -> Result<System, LaunchError> {
        System::start_some(config, bin_dir, run_dir, &Role::ALL)
    }

    /// Like [`System::start`], but only the processes in `roles`, in that
    /// order; with the rig among them, the configuration must pass
    /// [`Config::check_rig`] first.
    pub fn start_some(
        config: Config,
        bin_dir: &Path,
        run_dir: &Path,
        roles: &[Role],
    ) -> Result<System, LaunchError> {
        if roles.contains(&Role::Rig) {
            config.check_rig()?;
        }
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| LaunchError::Io { path, source }
        };
        std::fs::create_dir_all(run_dir).map_err(io(run_dir))?;
        let config_path = run_dir.join("detangle.toml");
        std::fs::write(&config_path, config.to_toml()).map_err(io(&config_path))?;

        let node = ipc::node(&config.ipc, "detangle-launcher")?;
        let heartbeats = ipc::subscriber(&node, &ipc::HEARTBEAT)?;
        let reports = ipc::subscriber(&node, &ipc::STROKE_REPORT)?;
        let mut system = System {
            config,
            run_dir: run_dir.to_path_buf(),
            children: vec![],
            ports: Some(Ports {
                node,
                heartbeats,
                reports,
            }),
        };
        for &role in roles {
            system.spawn(role, bin_dir)?;
        }
        Ok(system)
    }

    /// Starts (or restarts) one process from `bin_dir`; its log is appended
    /// to `run_dir/<name>.log`.
    pub fn spawn(&mut self, role: Role, bin_dir: &Path) -> Result<(), LaunchError> {
        let log_path = self.log_path(role);
        let log_err = File::options()
            .create(true)
            .append(true)
            .open(&log_path)
            .map_err(|source| LaunchError::Io {
                path: log_path.clone(),
                source,
            })?;
        self.spawn_logging_to(role, bin_dir, log_err.into())
    }

    /// Like [`System::spawn`], but the process's stderr, where it logs, is
    /// `stderr` (a pipe a test fills, say); its stdout still goes to its log.
    pub fn spawn_logging_to(
        &mut self,
        role: Role,
        bin_dir: &Path,
        stderr: Stdio,
    ) -> Result<(), LaunchError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| LaunchError::Io { path, source }
        };
        let binary = bin_dir.join(format!("detangle-{}", role.name()));
        let log_path = self.log_path(role);
        let log = File::options()
            .create(true)
            .append(true)
            .open(&log_path)
            .map_err(io(&log_path))?;
        let child = Command::new(&binary)
            .arg("--config")
            .arg(self.run_dir.join("detangle.toml"))
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(stderr)
            .spawn()
            .map_err(|source| LaunchError::Spawn { binary, source })?;
        self.children.retain(|(r, _)| *r != role);
        self.children.push((role, child));
        Ok(())
    }

    /// Sends `signal` to one child: SIGKILL or SIGSTOP for fault injection,
    /// SIGCONT to thaw a frozen one.
    pub fn signal(&mut self, role: Role, signal: Signal) {
        if let Some(pid) = self.pid(role) {
            let _ = kill(Pid::from_raw(pid as i32), signal);
        }
    }

    /// Kills one child with SIGKILL and reaps it, as a crash would end it.
    pub fn crash(&mut self, role: Role) {
        if let Some((_, child)) = self.children.iter_mut().find(|(r, _)| *r == role) {
            let _ = child.kill();
            let _ = child.wait();
        }
        self.children.retain(|(r, _)| *r != role);
    }

    /// The node this launcher uses, for tests that open ports of their own.
    pub fn node(&self) -> &Node<Service> {
        &self.ports().node
    }

    fn ports(&self) -> &Ports {
        self.ports.as_ref().expect("ports live until shutdown")
    }

    /// The configuration the children run with.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The log file of one process.
    pub fn log_path(&self, role: Role) -> PathBuf {
        self.run_dir.join(format!("{}.log", role.name()))
    }

    /// The process id of one child.
    pub fn pid(&self, role: Role) -> Option<u32> {
        self.children
            .iter()
            .find(|(r, _)| *r == role)
            .map(|(_, c)| c.id())
    }

    /// Waits until every started process has sent a heartbeat.
    pub fn wait_ready(
        &mut self,
        timeout: Duration,
        shutdown: &Shutdown,
    ) -> Result<(), LaunchError> {
        let deadline = Instant::now() + timeout;
        let expected: Vec<Role> = self.children.iter().map(|(role, _)| *role).collect();
        let mut ready = HashSet::new();
        while !expected.iter().all(|r| ready.contains(r)) {
            self.check_children(shutdown)?;
            ipc::drain(&self.ports().heartbeats, |beat| {
                ready.insert(beat.role);
            });
            if Instant::now() > deadline {
                let missing = expected
                    .into_iter()
                    .filter(|r| !ready.contains(r))
                    .collect();
                return Err(LaunchError::NotReady { missing });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    }

    /// Asks the controller for the session `start` describes, as an
    /// operator's `detangle session start` does, asking again while a
    /// process is still getting ready (the arm bridge connecting to its
    /// board, say), for up to `timeout`.
    pub fn start_session(
        &mut self,
        start: &operate::Start,
        timeout: Duration,
        shutdown: &Shutdown,
    ) -> Result<SessionState, LaunchError> {
        let deadline = Instant::now() + timeout;
        let bus = Bus::on(
            self.config.clone(),
            "the launcher's configuration",
            "launcher",
        )?;
        loop {
            self.check_children(shutdown)?;
            let waiting = Instant::now() < deadline;
            match operate::request_start(&bus, start) {
                Ok(state) if state.refusal == SessionRefusal::None => return Ok(state),
                Ok(state) if state.refusal == SessionRefusal::NotReady && waiting => {}
                Ok(state) => {
                    return Err(LaunchError::Refused {
                        why: operate::refusal_message(&state),
                    });
                }
                Err(BusError::NotRunning { .. }) if waiting => {}
                Err(e) => return Err(e.into()),
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Waits for the controller's next stroke report; `silence` bounds the
    /// wait, so a stuck session ends with a message instead of hanging.
    pub fn next_report(
        &mut self,
        silence: Duration,
        shutdown: &Shutdown,
    ) -> Result<StrokeReport, LaunchError> {
        let deadline = Instant::now() + silence;
        loop {
            self.check_children(shutdown)?;
            if let Ok(Some(report)) = self.ports().reports.receive() {
                return Ok(*report.payload());
            }
            ipc::drain(&self.ports().heartbeats, |_| {});
            if Instant::now() > deadline {
                return Err(LaunchError::Silent {
                    seconds: silence.as_secs(),
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Every stroke report of the session, up to the one that ends it, each
    /// shown to `each` as it comes; a controller silent for twice its
    /// motion timeout (and ten seconds more) ends the wait with an error.
    pub fn reports_until_the_end(
        &mut self,
        shutdown: &Shutdown,
        mut each: impl FnMut(&StrokeReport),
    ) -> Result<Vec<StrokeReport>, LaunchError> {
        let silence = Duration::from_secs_f64(self.config.controller.motion_timeout_s * 2.0 + 10.0);
        let mut reports = vec![];
        loop {
            let report = self.next_report(silence, shutdown)?;
            each(&report);
            reports.push(report);
            if report.outcome != SessionOutcome::Brushing {
                return Ok(reports);
            }
        }
    }

    fn check_children(&mut self, shutdown: &Shutdown) -> Result<(), LaunchError> {
        if shutdown.requested() {
            return Err(LaunchError::Interrupted);
        }
        for (role, child) in &mut self.children {
            if let Ok(Some(status)) = child.try_wait() {
                let log_tail = tail(&self.run_dir.join(format!("{}.log", role.name())), 10);
                return Err(LaunchError::ChildExited {
                    role: *role,
                    status: status.to_string(),
                    log_tail,
                });
            }
        }
        Ok(())
    }

    /// Stops every child (SIGTERM, in reverse start order; SIGKILL after a
    /// grace period), cleans up after children that were killed during the
    /// run, then reports what, if anything, was left behind. Ports the
    /// caller opened on [`System::node`] must be dropped first.
    pub fn shutdown(mut self) -> Leftovers {
        self.ports = None;
        let mut leftovers = Leftovers::default();
        for (role, mut child) in std::mem::take(&mut self.children).into_iter().rev() {
            let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGTERM);
            let deadline = Instant::now() + TERM_GRACE;
            let status = loop {
                match child.try_wait() {
                    Ok(Some(status)) => break Some(status),
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(10))
                    }
                    _ => break None,
                }
            };
            match status {
                Some(status) if status.success() => {}
                Some(status) => leftovers.failed.push((role, status.to_string())),
                None => {
                    let _ = child.kill();
                    let _ = child.wait();
                    leftovers.killed.push(role);
                }
            }
        }
        let ipc = &self.config.ipc;
        // A process killed during the run (a fault test, a crash) left its
        // ports' files; iceoryx2's dead-node cleanup removes them.
        if let Ok(node) = ipc::node(ipc, "detangle-launcher-cleanup") {
            node.try_cleanup_dead_nodes();
        }
        // SAFETY: every child has exited and been reaped, and this process's
        // own nodes are dropped: nothing uses the private instance any more.
        // Should the removal fail, the file shows up in `shm_files` below.
        let _ = unsafe { ipc::remove_instance(ipc) };
        leftovers.shm_files = ipc::shm_files(ipc);
        leftovers
    }
}

impl Drop for System {
    /// A system dropped without [`System::shutdown`] (a failed test, a
    /// panic) still leaves no process running.
    fn drop(&mut self) {
        for (_, child) in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}
