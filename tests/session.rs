//! System test: a whole brushing session on the simulated rig, with the six
//! real processes, real shared memory and real pseudo-terminals, exactly as
//! `detangle demo` runs it.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use detangle::launch::{self, System};
use detangle_shared::Config;
use detangle_shared::messages::{Role, SessionOutcome, StrokeReport};
use detangle_shared::process::Shutdown;
use nix::sys::signal::kill;
use nix::unistd::Pid;

/// Longest a whole session may take before the test gives up.
const SESSION_DEADLINE: Duration = Duration::from_secs(180);

fn bin_dir() -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_detangle-rig"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn run_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn a_session_finishes_below_the_pain_threshold_and_leaves_nothing_behind() {
    let dir = run_dir("session");
    let prefix = format!("dtsys{}_", std::process::id());
    let mut config = Config::default();
    launch::isolate(&mut config, &dir, &prefix);
    // This test judges the brushing, not the staleness bound: on a shared CI
    // machine a process can be held off the CPU for longer than the default
    // bound, and a STOP for that would say nothing about the session.
    config.watchdog.stale_after_ms = 250.0;
    let pain_threshold_n = config.session.pain_threshold_n;

    let shutdown = Shutdown::install().unwrap();
    let mut system = System::start(config, &bin_dir(), &dir).unwrap();
    let pids: Vec<u32> = Role::ALL.iter().map(|r| system.pid(*r).unwrap()).collect();
    let session = follow(&mut system, &shutdown);
    let logs = Role::ALL.map(|r| system.log_path(r));
    let leftovers = system.shutdown();
    let reports = session.unwrap_or_else(|e| panic!("{e}\nlogs in {}", dir.display()));

    let last = reports.last().unwrap();
    assert_eq!(last.outcome, SessionOutcome::Finished, "{reports:#?}");
    for report in &reports {
        assert!(
            !report.stopped,
            "stroke {} was stopped: {report:?}",
            report.stroke
        );
        assert!(
            report.peak_force_n < pain_threshold_n,
            "stroke {} peaked at {} N",
            report.stroke,
            report.peak_force_n
        );
    }
    let strokes: Vec<u32> = reports.iter().map(|r| r.stroke).collect();
    assert_eq!(strokes, (1..=reports.len() as u32).collect::<Vec<_>>());
    assert_eq!(
        reports[reports.len() - 2].start_fraction,
        1.0,
        "finished on a full stroke"
    );

    assert!(leftovers.is_clean(), "{leftovers:?}; logs: {logs:?}");
    for pid in pids {
        assert!(
            kill(Pid::from_raw(pid as i32), None).is_err(),
            "process {pid} still runs"
        );
    }
    assert!(launch::shm_files(&prefix).is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

fn follow(
    system: &mut System,
    shutdown: &Shutdown,
) -> Result<Vec<StrokeReport>, launch::LaunchError> {
    system.wait_ready(Duration::from_secs(60), shutdown)?;
    let started = Instant::now();
    let mut reports = vec![];
    while started.elapsed() < SESSION_DEADLINE {
        let report = system.next_report(Duration::from_secs(60), shutdown)?;
        reports.push(report);
        if report.outcome != SessionOutcome::Brushing {
            break;
        }
    }
    Ok(reports)
}
