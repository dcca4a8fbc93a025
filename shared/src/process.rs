//! What every detangle process does the same way: read `--config`, start
//! logging, turn SIGINT/SIGTERM into a clean shutdown, lock its memory when
//! asked, create its node and send its heartbeat; under systemd, say when
//! it is ready and ping systemd's watchdog from the same main-loop call.
//! Logs go to stderr through a queue that never blocks ([`crate::log`]).
//!
//! A service's `main` is one call to [`main`] with its role and its `run`.

use std::error::Error;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::Node;

use crate::config::Config;
use crate::ipc::{self, Service};
use crate::log;
use crate::messages::{Heartbeat, Role, Stamper};

/// How often a process says it is alive.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(100);

/// Set once SIGINT or SIGTERM arrives; every main loop checks it.
#[derive(Debug, Clone)]
pub struct Shutdown(Arc<AtomicBool>);

impl Shutdown {
    /// Installs the SIGINT/SIGTERM handler. iceoryx2's own handling is
    /// disabled on every node (see [`ipc::node`]), so this one is not replaced.
    pub fn install() -> Result<Shutdown, ctrlc::Error> {
        let shutdown = Shutdown::unhandled();
        let handler_flag = shutdown.0.clone();
        ctrlc::set_handler(move || handler_flag.store(true, Ordering::SeqCst))?;
        Ok(shutdown)
    }

    /// A flag that only [`Shutdown::request`] sets, no signal: for a
    /// service run on a thread of another process (a test), which must be
    /// stopped on its own, and where a process has one signal handler at most.
    pub fn unhandled() -> Shutdown {
        Shutdown(Arc::new(AtomicBool::new(false)))
    }

    /// True once a shutdown was asked for.
    pub fn requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }

    /// Asks for a shutdown from inside the process.
    pub fn request(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
}

/// Sends this process's heartbeat whenever [`HEARTBEAT_PERIOD`] has passed,
/// and keeps systemd told.
pub struct HeartbeatSender {
    publisher: Publisher<Service, Heartbeat, ()>,
    stamper: Stamper,
    role: Role,
    last: Option<Instant>,
    systemd: Systemd,
}

/// What systemd is told when it started the process (`NOTIFY_SOCKET` set;
/// nothing is sent otherwise): `READY=1` at the first heartbeat, which every
/// service sends only once its channels are open, and `WATCHDOG=1` at half
/// of `WATCHDOG_USEC` from then on, so that a main loop that hangs stops the
/// pings and systemd restarts the process (`WatchdogSec=`).
#[derive(Debug)]
struct Systemd {
    ready: bool,
    ping_every: Option<Duration>,
    last_ping: Instant,
}

impl Systemd {
    fn from_env() -> Systemd {
        Systemd {
            ready: false,
            ping_every: sd_notify::watchdog_enabled().map(|timeout| timeout / 2),
            last_ping: Instant::now(),
        }
    }

    fn tick(&mut self) {
        if !self.ready {
            self.ready = true;
            self.last_ping = Instant::now();
            notify(&[sd_notify::NotifyState::Ready]);
        } else if self
            .ping_every
            .is_some_and(|every| self.last_ping.elapsed() >= every)
        {
            self.last_ping = Instant::now();
            notify(&[sd_notify::NotifyState::Watchdog]);
        }
    }
}

/// Tells systemd `states`, logging instead of failing: a lost notification
/// shows as a start timeout or a watchdog restart, which systemd logs.
fn notify(states: &[sd_notify::NotifyState]) {
    if let Err(e) = sd_notify::notify(states) {
        tracing::warn!(error = %e, "telling systemd failed");
    }
}

impl HeartbeatSender {
    /// Opens the heartbeat topic for `role`.
    pub fn new(node: &Node<Service>, role: Role) -> Result<HeartbeatSender, ipc::IpcError> {
        Ok(HeartbeatSender {
            publisher: ipc::publisher(node, &ipc::HEARTBEAT)?,
            stamper: Stamper::default(),
            role,
            last: None,
            systemd: Systemd::from_env(),
        })
    }

    /// Sends a heartbeat if one is due; call it from the main loop.
    pub fn tick(&mut self) {
        if self.last.is_some_and(|t| t.elapsed() < HEARTBEAT_PERIOD) {
            return;
        }
        self.last = Some(Instant::now());
        self.systemd.tick();
        let beat = Heartbeat {
            stamp: self.stamper.stamp(),
            role: self.role,
            pid: std::process::id(),
        };
        ipc::send(&self.publisher, beat);
    }
}

/// What a running service is handed: its configuration, its node, the
/// shutdown flag and its heartbeat.
pub struct Context {
    /// The checked configuration.
    pub config: Config,
    /// This process's iceoryx2 node.
    pub node: Node<Service>,
    /// Set on SIGINT/SIGTERM.
    pub shutdown: Shutdown,
    /// Call `tick()` from the main loop once the channels are open.
    pub heartbeat: HeartbeatSender,
}

impl Context {
    /// Opens `role`'s node on `config`'s instance and its heartbeat: how
    /// every service starts, in its own process ([`main`]) or on a test's
    /// thread, so that both run on the same node name and ports.
    pub fn open(config: Config, role: Role, shutdown: Shutdown) -> Result<Context, ipc::IpcError> {
        let node = ipc::node(&config.ipc, &format!("detangle-{}", role.name()))?;
        let heartbeat = HeartbeatSender::new(&node, role)?;
        Ok(Context {
            config,
            node,
            shutdown,
            heartbeat,
        })
    }
}

/// Exit code of a service that stopped when asked.
pub const EXIT_STOPPED: u8 = 0;
/// Exit code of a service that failed: its configuration, a device,
/// iceoryx2 (the message names which).
pub const EXIT_FAILED: u8 = 1;
/// Exit code of a service given arguments other than `--config FILE`.
pub const EXIT_BAD_ARGUMENTS: u8 = 2;

/// Runs a service: reads `--config FILE`, starts logging, installs the
/// signal handler, creates the node and hands all of it to `run`. An
/// error is printed after the log, as `detangle-<role>: <message>` (the
/// operator CLI's form), with exit code [`EXIT_FAILED`], or
/// [`EXIT_BAD_ARGUMENTS`] for bad arguments.
pub fn main(role: Role, run: fn(&mut Context) -> Result<(), Box<dyn Error>>) -> ExitCode {
    let path = match config_path_from_args(role) {
        Ok(path) => path,
        Err(usage) => {
            eprintln!("{}", failure_line(role, &usage));
            return ExitCode::from(EXIT_BAD_ARGUMENTS);
        }
    };
    init_logging();
    let outcome = start(role, path).and_then(|mut context| run(&mut context));
    notify(&[sd_notify::NotifyState::Stopping]);
    match outcome {
        Ok(()) => {
            tracing::info!(process = role.name(), "stopped");
            log::flush(FINAL_FLUSH);
            ExitCode::from(EXIT_STOPPED)
        }
        Err(e) => {
            log::flush(FINAL_FLUSH);
            eprintln!("{}", failure_line(role, &e));
            ExitCode::from(EXIT_FAILED)
        }
    }
}

/// The line a service that fails ends with: `detangle-arm: <message>`.
fn failure_line(role: Role, message: &dyn std::fmt::Display) -> String {
    format!("detangle-{}: {message}", role.name())
}

/// Longest a process that ends waits for its last log lines to be written.
const FINAL_FLUSH: Duration = Duration::from_secs(2);

/// Set (to anything but `0`) in the environment, the process locks all its
/// memory, now and future, before it opens anything: the units of the
/// watchdog, the arm bridge and the sensor set it, so that a page fault
/// never delays a STOP.
pub const LOCK_MEMORY_ENV: &str = "DETANGLE_LOCK_MEMORY";

fn start(role: Role, path: Option<PathBuf>) -> Result<Context, Box<dyn Error>> {
    let config = Config::load(path.as_deref())?;
    if std::env::var(LOCK_MEMORY_ENV).is_ok_and(|v| v != "0") {
        use nix::sys::mman::{MlockAllFlags, mlockall};
        mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE).map_err(|e| {
            format!(
                "{LOCK_MEMORY_ENV} is set but the memory cannot be locked ({e}): raise LimitMEMLOCK"
            )
        })?;
        tracing::info!("memory locked");
    }
    Ok(Context::open(config, role, Shutdown::install()?)?)
}

/// Starts `tracing` on stderr, one line per event, through a bounded queue
/// that never blocks the thread that logs ([`crate::log`]; synchronously
/// only if its writer thread cannot start); `DETANGLE_LOG` (or `RUST_LOG`)
/// sets the filter, `info` by default.
pub fn init_logging() {
    let filter = std::env::var("DETANGLE_LOG")
        .or_else(|_| std::env::var("RUST_LOG"))
        .unwrap_or_else(|_| "info".into());
    let builder = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(filter))
        .with_target(false)
        .with_ansi(std::io::stderr().is_terminal());
    let _ = match log::stderr_queue() {
        Some(queue) => builder.with_writer(queue.clone()).try_init(),
        None => builder.with_writer(std::io::stderr).try_init(),
    };
}

fn config_path_from_args(role: Role) -> Result<Option<PathBuf>, String> {
    parse_args(role, std::env::args().skip(1))
}

fn parse_args(
    role: Role,
    mut args: impl Iterator<Item = String>,
) -> Result<Option<PathBuf>, String> {
    let usage = format!("usage: detangle-{} [--config FILE]", role.name());
    let mut path = None;
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--config" | "-c" => match args.next() {
                Some(p) => path = Some(PathBuf::from(p)),
                None => return Err(format!("--config needs a file; {usage}")),
            },
            "--help" | "-h" => {
                println!("{usage}");
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument {other:?}; {usage}")),
        }
    }
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(list: &[&str]) -> impl Iterator<Item = String> {
        list.iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
            .into_iter()
    }

    #[test]
    fn config_flag_is_read() {
        let path = parse_args(Role::Sensor, args(&["--config", "/etc/d.toml"])).unwrap();
        assert_eq!(path, Some(PathBuf::from("/etc/d.toml")));
        assert_eq!(parse_args(Role::Sensor, args(&[])).unwrap(), None);
    }

    #[test]
    fn bad_arguments_are_named() {
        let err = parse_args(Role::Arm, args(&["--confg"])).unwrap_err();
        assert!(
            err.contains("\"--confg\"") && err.contains("detangle-arm"),
            "{err}"
        );
        assert!(parse_args(Role::Arm, args(&["--config"])).is_err());
    }
}
