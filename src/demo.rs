//! `detangle demo`: one brushing session on the simulated rig, from
//! starting every process to a clean shutdown, with a row printed per
//! stroke as it happens.

use std::path::{Path, PathBuf};
use std::time::Duration;

use detangle_shared::Config;
use detangle_shared::config::RigArm;
use detangle_shared::messages::{Role, SessionOutcome};
use detangle_shared::process::Shutdown;

use detangle_rig::franky;

use crate::launch::{self, LaunchError, System};
use crate::operate::Start;
use crate::table::{self, Summary};

/// The rig configuration in deploy/ for `demo --arm`, built in so that the
/// demo runs from any folder; for franky-sim, with `rig.python` the
/// Python of a virtual environment holding it (made on first use).
pub fn arm_config(arm: RigArm) -> anyhow::Result<Config> {
    let (text, name) = match arm {
        RigArm::Model => return Ok(Config::default()),
        RigArm::FrankySim => (
            include_str!("../deploy/rig-franky-sim.toml"),
            "deploy/rig-franky-sim.toml",
        ),
        RigArm::Grbl11h => (
            include_str!("../deploy/rig-grbl-1.1h.toml"),
            "deploy/rig-grbl-1.1h.toml",
        ),
    };
    let mut config = Config::parse(text, name)?;
    if arm == RigArm::FrankySim {
        let venv = std::env::temp_dir().join("detangle-franky-sim");
        println!(
            "detangle: franky-sim from PyPI in {} (a minute, the first time)",
            venv.display()
        );
        config.rig.python = franky::install_python(&venv)?.display().to_string();
    }
    Ok(config)
}

/// Runs the session `config` describes in a run directory of its own,
/// kept afterwards with `keep` (or when something was left behind), and
/// says where it was recorded; with `live`, the live view serves it to
/// Foxglove on `live.bind`. True when the session finished and every
/// process shut down cleanly: the demo's exit status.
pub fn run(mut config: Config, keep: bool, live: bool) -> Result<bool, LaunchError> {
    let shutdown = launch::install_shutdown()?;
    let pid = std::process::id();
    let run_dir = std::env::temp_dir().join(format!("detangle-demo-{pid}"));
    launch::isolate(&mut config, &run_dir, &format!("dtdemo{pid}_"));
    // The recording outlives the run directory.
    config.recorder.dir = std::env::temp_dir()
        .join("detangle-sessions")
        .display()
        .to_string();
    let recordings = config.recorder.dir.clone();
    let bin_dir = launch::bin_dir()?;
    let pain_threshold_n = config.session.pain_threshold_n;
    let live_bind = config.live.bind.clone();

    println!("detangle demo: run directory {}", run_dir.display());
    let mut system = System::start(config, &bin_dir, &run_dir)?;
    if live {
        system.spawn(Role::Live, &bin_dir)?;
        println!(
            "live view: ws://{live_bind} (Foxglove: Open connection; layout in deploy/foxglove/)"
        );
    }
    let session = follow(&mut system, &shutdown);
    let leftovers = system.shutdown();

    let mut clean = leftovers.is_clean();
    for role in &leftovers.killed {
        eprintln!(
            "detangle demo: detangle-{} ignored SIGTERM and was killed",
            role.name()
        );
    }
    for (role, status) in &leftovers.failed {
        eprintln!(
            "detangle demo: detangle-{} exited with {status}; see its log in {}",
            role.name(),
            run_dir.display()
        );
    }
    for file in &leftovers.shm_files {
        eprintln!(
            "detangle demo: shared memory left behind: {}",
            file.display()
        );
    }
    if !keep && clean {
        let _ = std::fs::remove_dir_all(&run_dir);
    } else if !keep {
        println!("logs kept in {}", run_dir.display());
    }
    let summary = session?;
    println!("{}", summary.line(pain_threshold_n));
    if let Some(recording) = newest_recording(Path::new(&recordings)) {
        println!(
            "recorded to {0}; `detangle report {0} --out report` plots it",
            recording.display()
        );
    }
    clean &= summary.outcome == SessionOutcome::Finished;
    Ok(clean)
}

/// Waits until every process is ready, then prints the table of strokes
/// until the session ends.
fn follow(system: &mut System, shutdown: &Shutdown) -> Result<Summary, LaunchError> {
    system.wait_ready(Duration::from_secs(30), shutdown)?;
    let started = system.start_session(&Start::default(), Duration::from_secs(30), shutdown)?;
    println!(
        "all seven processes ready; session {} started (as `detangle session start` does); brushing",
        started.session_id
    );
    println!("{}", table::HEADER);
    let reports =
        system.reports_until_the_end(shutdown, |report| println!("{}", table::row(report)))?;
    Ok(Summary::from_reports(&reports).expect("at least one report"))
}

/// The most recent `.mcap` file in `dir`: the session just recorded.
fn newest_recording(dir: &Path) -> Option<PathBuf> {
    std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .max_by_key(|p| std::fs::metadata(p).and_then(|m| m.modified()).ok())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_newest_recording_is_the_last_mcap_file_written() {
        let dir = std::env::temp_dir().join(format!("detangle-demo-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(newest_recording(&dir), None);
        let written_at = |name: &str, seconds: u64| {
            let path = dir.join(name);
            let file = std::fs::File::create(&path).unwrap();
            let at = std::time::SystemTime::UNIX_EPOCH + Duration::from_secs(seconds);
            file.set_modified(at).unwrap();
            path
        };
        written_at("session-2.mcap", 2_000);
        let newest = written_at("session-1.mcap", 3_000);
        written_at("notes.txt", 4_000);
        assert_eq!(newest_recording(&dir), Some(newest));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
