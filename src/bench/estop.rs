//! `detangle bench estop`: the operator's emergency stop, timed from the
//! launch of `detangle stop` (the real command, as an operator runs it) to
//! the arm bridge writing its stop byte, on the real processes over the
//! simulated rig. In the same run, as baselines: the launch of a command
//! that does nothing (`detangle --version`, to its exit), and a STOP at
//! F_T, from the sensor's read to the stop byte.
//!
//! A run is: the bench clears the STOP left by the last (as the operator,
//! the only one who may clear the operator's stop), launches `detangle
//! stop`, and takes the arm bridge's report of the stop; the report names
//! when the request was sent and when the byte went out. The F_T trips
//! alternate with the runs, so both see the same machine.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use detangle_shared::Config;
use detangle_shared::clock;
use detangle_shared::config::MIN_RELEASE_DWELL_MS;
use detangle_shared::ipc;
use detangle_shared::messages::{
    BadInput, LineFault, RigCommand, Role, Stamper, StopCause, StopReport,
};
use detangle_shared::process::Shutdown;
use iceoryx2::port::subscriber::Subscriber;
use serde::Serialize;

use super::stop::{Released, STOP_PATH};
use super::{BenchError, Percentiles, progress};
use crate::launch::{self, LaunchError, System};

/// Longest wait for one stop's report before the run counts as missed.
const STOP_TIMEOUT: Duration = Duration::from_secs(5);

/// What the bench measured.
#[derive(Debug, Clone, Serialize)]
pub struct EstopFigures {
    /// Runs asked for.
    pub runs: usize,
    /// `detangle stop` launched → the stop byte written.
    pub launch_to_stop: Percentiles,
    /// Its first part: launched → the command's request sent (starting
    /// the process, reading the configuration, opening the node).
    pub launch_to_request: Percentiles,
    /// Its second: the request sent → the stop byte (the stop path).
    pub request_to_stop: Percentiles,
    /// Baseline: `detangle --version` launched → exited.
    pub empty_command: Percentiles,
    /// Baseline: a STOP at F_T, the sensor's read → the stop byte.
    pub force_to_stop: Percentiles,
    /// Runs whose stop report never came.
    pub missed: usize,
}

/// Runs `runs` emergency stops and as many F_T stops, alternated, with
/// `runs` empty launches before them.
pub fn run(
    base: &Config,
    bin_dir: &Path,
    runs: usize,
    shutdown: &Shutdown,
) -> Result<EstopFigures, BenchError> {
    let pid = std::process::id();
    let run_dir = std::env::temp_dir().join(format!("detangle-bench-estop-{pid}"));
    let mut config = base.clone();
    launch::isolate(&mut config, &run_dir, &format!("dtbestop{pid}_"));
    // The shortest dwell allowed: runs follow each other quickly.
    config.watchdog.release_dwell_ms = MIN_RELEASE_DWELL_MS;
    let detangle = bin_dir.join("detangle");
    progress(&format!("empty launches: {runs}"));
    let mut empty = Vec::with_capacity(runs);
    for _ in 0..runs {
        let start = Instant::now();
        let status = Command::new(&detangle)
            .arg("--version")
            .stdout(Stdio::null())
            .status()
            .map_err(BenchError::file(&detangle))?;
        if status.success() {
            empty.push(start.elapsed().as_nanos() as u64);
        }
    }
    let mut system = System::start_some(config.clone(), bin_dir, &run_dir, &STOP_PATH)?;
    let measured = system
        .wait_ready(Duration::from_secs(30), shutdown)
        .map_err(BenchError::from)
        .and_then(|()| stops(&system, &config, &detangle, &run_dir, runs, shutdown));
    let leftovers = system.shutdown();
    if !leftovers.is_clean() {
        eprintln!("detangle bench estop: processes left something behind: {leftovers:?}");
    }
    let Measured {
        operator,
        launched,
        force,
    } = measured?;
    progress("");
    let _ = std::fs::remove_dir_all(&run_dir);
    let span = |reports: &[(u64, StopReport)], from: fn(u64, &StopReport) -> u64| {
        let ns: Vec<u64> = reports
            .iter()
            .map(|(t, r)| r.written_ns.saturating_sub(from(*t, r)))
            .collect();
        Percentiles::of(&ns)
    };
    let with_launch: Vec<(u64, StopReport)> = launched.iter().copied().zip(operator).collect();
    let to_request: Vec<u64> = with_launch
        .iter()
        .map(|(t, r)| r.trigger_ns.saturating_sub(*t))
        .collect();
    let force: Vec<(u64, StopReport)> = force.into_iter().map(|r| (0, r)).collect();
    Ok(EstopFigures {
        runs,
        launch_to_stop: span(&with_launch, |t, _| t),
        launch_to_request: Percentiles::of(&to_request),
        request_to_stop: span(&with_launch, |_, r| r.trigger_ns),
        empty_command: Percentiles::of(&empty),
        force_to_stop: span(&force, |_, r| r.trigger_ns),
        missed: runs - with_launch.len(),
    })
}

/// The stops of one run of the bench.
struct Measured {
    /// The arm bridge's reports of the operator's stops…
    operator: Vec<StopReport>,
    /// …and when each `detangle stop` was launched.
    launched: Vec<u64>,
    /// Its reports of the F_T stops.
    force: Vec<StopReport>,
}

fn stops(
    system: &System,
    config: &Config,
    detangle: &Path,
    run_dir: &Path,
    runs: usize,
    shutdown: &Shutdown,
) -> Result<Measured, BenchError> {
    let node = system.node();
    let rig = ipc::publisher(node, &ipc::RIG_COMMAND)?;
    let clears = ipc::publisher(node, &ipc::CLEAR_REQUEST)?;
    let safety = ipc::subscriber(node, &ipc::SAFETY)?;
    let reports = ipc::subscriber(node, &ipc::STOP_REPORT)?;
    let arm = ipc::subscriber(node, &ipc::ARM_STATE)?;
    let mut released = Released::new(&clears, &safety, &arm, Role::Operator);
    let config_path = run_dir.join("detangle.toml");
    let mut rig_stamper = Stamper::default();
    let mut measured = Measured {
        operator: vec![],
        launched: vec![],
        force: vec![],
    };
    for n in 1..=runs {
        if shutdown.requested() {
            return Err(LaunchError::Interrupted.into());
        }
        progress(&format!("emergency stop {n}/{runs}, and a STOP at F_T"));
        released
            .wait()
            .map_err(|why| BenchError::NoClear { trip: n, why })?;
        ipc::drain(&reports, |_| {});
        let launched = clock::now_ns();
        let status = Command::new(detangle)
            .args(["stop", "--config"])
            .arg(&config_path)
            .stdout(Stdio::null())
            .status()
            .map_err(BenchError::file(detangle))?;
        if !status.success() {
            eprintln!("detangle bench estop: `detangle stop` {n} exited {status}");
        }
        if let Some(report) = next_stop(&reports, StopCause::OperatorStop, launched) {
            measured.operator.push(report);
            measured.launched.push(launched);
        }

        released
            .wait()
            .map_err(|why| BenchError::NoClear { trip: n, why })?;
        ipc::drain(&reports, |_| {});
        let spiked = clock::now_ns();
        let spike = RigCommand {
            stamp: rig_stamper.stamp(),
            fault: LineFault::Spike,
            force_n: 2.0 * config.session.pain_threshold_n,
            duration_ms: 0,
            bad_input: BadInput::Empty,
            wig: 0,
        };
        ipc::send(&rig, spike);
        if let Some(report) = next_stop(&reports, StopCause::ForceThreshold, spiked) {
            measured.force.push(report);
        }
    }
    Ok(measured)
}

/// The arm bridge's next report of a stop of `cause` latched after
/// `after_ns`, if one comes within [`STOP_TIMEOUT`].
fn next_stop(
    reports: &Subscriber<ipc::Service, StopReport, ()>,
    cause: StopCause,
    after_ns: u64,
) -> Option<StopReport> {
    let deadline = Instant::now() + STOP_TIMEOUT;
    while Instant::now() < deadline {
        let mut found = None;
        ipc::drain(reports, |r| {
            if r.cause == cause && r.latched_ns >= after_ns {
                found = found.or(Some(*r));
            }
        });
        if found.is_some() {
            return found;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    eprintln!(
        "detangle bench estop: no stop report ({}) within {STOP_TIMEOUT:?}",
        cause.describe()
    );
    None
}

/// The figures as a table, in milliseconds.
pub fn table(f: &EstopFigures) -> String {
    let row = |name: &str, p: &Percentiles| {
        format!(
            "{name:<48} {:>9.2} {:>9.2} {:>9.2}  ({} runs)\n",
            p.p50_us / 1e3,
            p.p90_us / 1e3,
            p.max_us / 1e3,
            p.count
        )
    };
    let mut out = format!(
        "{:<48} {:>9} {:>9} {:>9}\n",
        "emergency stop, milliseconds", "p50", "p90", "max"
    );
    out += &row("detangle stop launched -> stop byte", &f.launch_to_stop);
    out += &row("  launched -> request sent", &f.launch_to_request);
    out += &row("  request sent -> stop byte", &f.request_to_stop);
    out += &row(
        "baseline: detangle --version, launch -> exit",
        &f.empty_command,
    );
    out += &row(
        "baseline: STOP at F_T, sensor read -> stop byte",
        &f.force_to_stop,
    );
    if f.missed > 0 {
        out += &format!(
            "{} of {} emergency stops brought no stop report\n",
            f.missed, f.runs
        );
    }
    out
}
