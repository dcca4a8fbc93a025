//! `detangle`: the operator's command line.
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context as _, Result, bail};
use clap::{Parser, Subcommand};
use detangle::launch::{self, System};
use detangle::table::{self, Summary};
use detangle_shared::Config;
use detangle_shared::messages::SessionOutcome;
use detangle_shared::process::Shutdown;

/// Robotic hair brushing that never pulls harder than the pain threshold.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one brushing session on the simulated rig: start every process,
    /// print a table of the strokes, shut everything down.
    Demo {
        /// Configuration file (TOML); the built-in defaults otherwise.
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Keep the run directory (configuration, logs) afterwards.
        #[arg(long)]
        keep: bool,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("detangle: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Demo { config, keep } => demo(config, keep),
    }
}

fn demo(config_path: Option<PathBuf>, keep: bool) -> Result<ExitCode> {
    let mut config = Config::load(config_path.as_deref())?;
    let shutdown = Shutdown::install().context("installing the Ctrl-C handler")?;
    let pid = std::process::id();
    let run_dir = std::env::temp_dir().join(format!("detangle-demo-{pid}"));
    launch::isolate(&mut config, &run_dir, &format!("dtdemo{pid}_"));
    let bin_dir = std::env::current_exe()?
        .parent()
        .context("locating the detangle binaries")?
        .to_path_buf();
    let pain_threshold_n = config.session.pain_threshold_n;

    println!("detangle demo: run directory {}", run_dir.display());
    let mut system = System::start(config, &bin_dir, &run_dir)?;
    let session = follow(&mut system, &shutdown);
    let leftovers = system.shutdown();

    let mut clean = leftovers.is_clean();
    for role in &leftovers.killed {
        eprintln!("detangle-{} ignored SIGTERM and was killed", role.name());
    }
    for (role, status) in &leftovers.failed {
        eprintln!(
            "detangle-{} exited with {status}; see its log in {}",
            role.name(),
            run_dir.display()
        );
    }
    for file in &leftovers.shm_files {
        eprintln!("shared memory left behind: {}", file.display());
    }
    if !keep && clean {
        let _ = std::fs::remove_dir_all(&run_dir);
    } else if !keep {
        println!("logs kept in {}", run_dir.display());
    }
    let summary = match session {
        Ok(summary) => summary,
        Err(e) => bail!("{e}"),
    };
    println!("{}", summary.line(pain_threshold_n));
    clean &= summary.outcome == SessionOutcome::Finished;
    Ok(if clean {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn follow(system: &mut System, shutdown: &Shutdown) -> Result<Summary, launch::LaunchError> {
    system.wait_ready(Duration::from_secs(30), shutdown)?;
    println!("all six processes ready; brushing");
    println!("{}", table::HEADER);
    let silence = Duration::from_secs_f64(system.config().controller.motion_timeout_s * 2.0 + 10.0);
    let mut reports = vec![];
    loop {
        let report = system.next_report(silence, shutdown)?;
        println!("{}", table::row(&report));
        reports.push(report);
        if report.outcome != SessionOutcome::Brushing {
            return Ok(Summary::from_reports(&reports).expect("at least one report"));
        }
    }
}
