//! `detangle`: the operator's command line.
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context as _, Result, bail};
use clap::{Parser, Subcommand};
use detangle::launch::{self, System};
use detangle::table::{self, Summary};
use detangle_shared::Config;
use detangle_shared::config::{IpcConfig, WaitMode};
use detangle_shared::messages::{SessionOutcome, StrokeReport};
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
    /// Run one of the paper's experiments on the simulated wig library in
    /// simulated time; writes NAME.csv and NAME.png.
    Experiment {
        /// Which: repeat (Fig. 6), length (Fig. 7), speed (Fig. 8), fit
        /// (Fig. 9), compare (Fig. 11), or all.
        name: String,
        /// Folder for the CSV and the plot.
        #[arg(long, default_value = "experiments-out")]
        out: PathBuf,
        /// Configuration file (TOML) with the wig library; the built-in defaults otherwise.
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// The wigs to brush, by name, comma-separated, or all.
        #[arg(long, value_delimiter = ',', default_value = "all")]
        wigs: Vec<String>,
        /// Seeds (fresh wigs with their own noise) per wig; each experiment has its default.
        #[arg(long)]
        seeds: Option<u64>,
        /// compare: also write its summary per strategy to this JSON file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// compare: also brush this wig with each strategy through the real
        /// processes, in real time, for comparison.
        #[arg(long)]
        live: Option<String>,
    },
    /// Calibrate the load cell: its zero with nothing on the brush, its
    /// scale from a known mass; writes sensor.zero and sensor.scale into the
    /// configuration file, leaving the rest of it as it was. Stop the sensor
    /// service first: this reads the port itself.
    Calibrate {
        /// The configuration file to read the port from and write the calibration to.
        #[arg(long, short)]
        config: PathBuf,
        /// The known mass to hang from the brush, grams.
        #[arg(long)]
        mass_g: f64,
        /// Readings averaged with and without the mass.
        #[arg(long, default_value_t = 500)]
        samples: usize,
    },
    /// Fit the sigmoid's steepness k below measured (curl ratio, longest
    /// safe stroke) points, from CSV files (such as the fit experiment's
    /// fit.csv) or recorded sessions (.mcap); prints k and draws Fig. 9.
    FitK {
        /// CSV files with columns curl_ratio and longest_safe_fraction, or MCAP recordings.
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
        /// The plot to write.
        #[arg(long, default_value = "fit-k.png")]
        png: PathBuf,
        /// Configuration file (TOML) for the sigmoid's centre c; the built-in defaults otherwise.
        #[arg(long, short)]
        config: Option<PathBuf>,
    },
    /// Plot a recorded session: the force trace of each stroke, the start
    /// height and peak force of each, and a one-page summary.
    Report {
        /// The recorder's MCAP file.
        file: PathBuf,
        /// Folder for the PNG files.
        #[arg(long, default_value = "report")]
        out: PathBuf,
    },
    /// Write synthetic wig images (helices of known curl R/P, in several
    /// hair colours and lightings) and a truth.csv, for looking at or for
    /// replaying through the camera (camera.source = "directory").
    WigImage {
        /// Folder for the PNG files and truth.csv.
        #[arg(long, default_value = "wig-images")]
        out: PathBuf,
        /// How many values of R/P, evenly from 0 to 1.
        #[arg(long, default_value_t = 11)]
        curls: usize,
        /// Frame width, pixels.
        #[arg(long, default_value_t = 640)]
        width: u32,
        /// Frame height, pixels.
        #[arg(long, default_value_t = 480)]
        height: u32,
    },
    /// Check the camera's curl estimate against ground truth: measures a
    /// generated set spanning R/P from 0 to 1 in every hair colour and
    /// lighting, prints the table and Spearman's rank correlation, fits a
    /// monotone calibration from the raw ratio to R/P, and draws the scatter
    /// (as the paper's Fig. 4).
    VisionEval {
        /// Configuration file (TOML) for the crop and the calibration in use; the built-in defaults otherwise.
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Folder for vision-eval.png and calibration.toml.
        #[arg(long, default_value = "vision-eval")]
        out: PathBuf,
        /// Also write every case and the figures to this JSON file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// How many values of R/P, evenly from 0 to 1.
        #[arg(long, default_value_t = 11)]
        curls: usize,
    },
    /// Measure latencies on the real processes.
    Bench {
        #[command(subcommand)]
        bench: Bench,
    },
}

#[derive(Subcommand)]
enum Bench {
    /// The force-to-stop path (sensor → watchdog → arm bridge), beside a raw
    /// iceoryx2 one-hop baseline measured in the same run.
    Stop {
        /// Configuration file (TOML); the built-in defaults otherwise.
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Trips (and baseline samples) per wait mode.
        #[arg(long, default_value_t = 10_000)]
        trips: usize,
        /// Wait modes to measure.
        #[arg(long, value_enum, default_values_t = [Mode::Event, Mode::Spin])]
        mode: Vec<Mode>,
        /// Also measure the firmware's side of the stop on the real GRBL
        /// 1.1h firmware: how long and how far the arm runs after the stop byte.
        #[arg(long, value_enum)]
        arm: Option<ArmKind>,
        /// Stops measured on the firmware, with `--arm grbl-1.1h`.
        #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..))]
        firmware_trips: u32,
        /// Also write the figures to this JSON file.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// The sensor: its parser's throughput on every format, and the delay
    /// from the board writing a sample to the sensor publishing it (number
    /// lines at 1 kHz, binary frames at 2 kHz), beside baselines measured in
    /// the same run.
    Sensor {
        /// Configuration file (TOML); the built-in defaults otherwise.
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Seconds of samples per delay run.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Also write the figures to this JSON file.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// The curl ratio's speed: detangle's one-pass Sobel sums on 640x480,
    /// 1280x720 and 1920x1080 greyscale frames, beside imageproc's Sobel
    /// images then sums (the baseline) in the same run.
    Vision {
        /// Runs per size and path.
        #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..))]
        runs: u32,
        /// Also write the figures to this JSON file.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// The receiving process of the one-hop baseline (started by `bench stop`).
    #[command(hide = true)]
    HopReceiver {
        #[arg(long)]
        prefix: String,
        #[arg(long)]
        root_path: String,
        #[arg(long, value_enum)]
        mode: Mode,
        #[arg(long)]
        samples: usize,
        #[arg(long)]
        out: PathBuf,
    },
}

/// What plays the arm, on the command line.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ArmKind {
    /// The real GRBL 1.1h firmware.
    #[value(name = "grbl-1.1h")]
    Grbl11h,
}

/// A wait mode on the command line.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Mode {
    Event,
    Spin,
}

impl From<Mode> for WaitMode {
    fn from(mode: Mode) -> WaitMode {
        match mode {
            Mode::Event => WaitMode::Event,
            Mode::Spin => WaitMode::Spin,
        }
    }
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
        Command::Experiment {
            name,
            out,
            config,
            wigs,
            seeds,
            json,
            live,
        } => {
            let wigs = if wigs == ["all"] { vec![] } else { wigs };
            let options = detangle_experiments::Options { wigs, seeds };
            experiment(&name, &out, config, &options, json, live)
        }
        Command::Calibrate {
            config,
            mass_g,
            samples,
        } => calibrate(&config, mass_g, samples),
        Command::FitK {
            inputs,
            png,
            config,
        } => {
            let config = Config::load(config.as_deref())?;
            let mut points = vec![];
            for input in &inputs {
                points.extend(detangle::fit_k::points(input)?);
            }
            let k = detangle::fit_k::fit_and_plot(&points, config.controller.c, &png)?;
            println!(
                "k = {k:.3} from {} points (c = {}); the paper's k = 8.5\n{}",
                points.len(),
                config.controller.c,
                png.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Report { file, out } => {
            let session = detangle::report::read(&file)?;
            for path in detangle::report::write(&session, &out)? {
                println!("{}", path.display());
            }
            if let Some(why) = &session.cut_short {
                eprintln!(
                    "{}: read up to its last completed chunk ({why})",
                    file.display()
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench {
            bench:
                Bench::Stop {
                    config,
                    trips,
                    mode,
                    arm,
                    firmware_trips,
                    json,
                },
        } => bench_stop(config, trips, &mode, arm.map(|_| firmware_trips), json),
        Command::Bench {
            bench:
                Bench::Sensor {
                    config,
                    seconds,
                    json,
                },
        } => bench_sensor(config, seconds, json),
        Command::WigImage {
            out,
            curls,
            width,
            height,
        } => {
            let cases = detangle::vision::eval_set(curls, width, height);
            let truth = detangle::vision::write_set(&cases, &out)?;
            println!("{} images\n{}", cases.len(), truth.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::VisionEval {
            config,
            out,
            json,
            curls,
        } => vision_eval(config, &out, json, curls),
        Command::Bench {
            bench: Bench::Vision { runs, json },
        } => {
            let sizes = [(640, 480), (1280, 720), (1920, 1080)];
            let timings = detangle::vision::bench(&sizes, runs as usize);
            print!("{}", detangle::vision::bench_table(&timings));
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&timings)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            if timings.iter().any(|t| !t.same_result) {
                bail!("the fast path's sums differ from imageproc's");
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench {
            bench:
                Bench::HopReceiver {
                    prefix,
                    root_path,
                    mode,
                    samples,
                    out,
                },
        } => {
            let ipc = IpcConfig {
                prefix,
                root_path,
                wait_mode: mode.into(),
            };
            detangle::bench::hop_receiver(&ipc, samples, &out)?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn vision_eval(
    config: Option<PathBuf>,
    out: &Path,
    json: Option<PathBuf>,
    curls: usize,
) -> Result<ExitCode> {
    let config = Config::load(config.as_deref())?;
    let cases = detangle::vision::eval_set(curls, 640, 480);
    let evaluation = detangle::vision::evaluate(&cases, &config.camera)?;
    print!("{}", evaluation.table());
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let png = out.join("vision-eval.png");
    evaluation.plot(&png)?;
    let calibration = out.join("calibration.toml");
    std::fs::write(
        &calibration,
        format!("[camera]\n{}", evaluation.calibration_toml()),
    )
    .with_context(|| format!("writing {}", calibration.display()))?;
    println!(
        "fitted: {}{}\n{}",
        evaluation.calibration_toml(),
        png.display(),
        calibration.display()
    );
    if let Some(path) = json {
        std::fs::write(&path, serde_json::to_string_pretty(&evaluation)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}

fn experiment(
    name: &str,
    out: &Path,
    config_path: Option<PathBuf>,
    options: &detangle_experiments::Options,
    json: Option<PathBuf>,
    live: Option<String>,
) -> Result<ExitCode> {
    use detangle_experiments::Experiment;
    let config = Config::load(config_path.as_deref())?;
    let experiments = if name == "all" {
        Experiment::ALL.to_vec()
    } else {
        vec![Experiment::from_name(name).map_err(|e| anyhow::anyhow!("{e}, or all"))?]
    };
    if (json.is_some() || live.is_some()) && !experiments.contains(&Experiment::Compare) {
        bail!("--json and --live are for the compare experiment only");
    }
    for experiment in experiments {
        let started = std::time::Instant::now();
        let outcome = detangle_experiments::run(experiment, &config, options, out)?;
        if let (Experiment::Compare, Some(path)) = (experiment, &json) {
            let table = detangle_experiments::table::Table::read(&outcome.csv)?;
            let summary = detangle_experiments::compare::Summary::of(&table);
            std::fs::write(path, serde_json::to_string_pretty(&summary)?)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        println!(
            "{} ({:.1} s)\n  {}\n  {}",
            outcome.summary.trim_end(),
            started.elapsed().as_secs_f64(),
            outcome.csv.display(),
            outcome.png.display()
        );
    }
    if let Some(wig) = live {
        live_compare(&config, &wig)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn demo(config_path: Option<PathBuf>, keep: bool) -> Result<ExitCode> {
    let mut config = Config::load(config_path.as_deref())?;
    let shutdown = Shutdown::install().context("installing the Ctrl-C handler")?;
    let pid = std::process::id();
    let run_dir = std::env::temp_dir().join(format!("detangle-demo-{pid}"));
    launch::isolate(&mut config, &run_dir, &format!("dtdemo{pid}_"));
    // The recording outlives the run directory.
    config.recorder.dir = std::env::temp_dir()
        .join("detangle-sessions")
        .display()
        .to_string();
    let recordings = config.recorder.dir.clone();
    let bin_dir = bin_dir()?;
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
    if let Some(recording) = newest_recording(Path::new(&recordings)) {
        println!(
            "recorded to {0}; `detangle report {0} --out report` plots it",
            recording.display()
        );
    }
    clean &= summary.outcome == SessionOutcome::Finished;
    Ok(if clean {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// The most recent `.mcap` file in `dir`.
fn newest_recording(dir: &Path) -> Option<PathBuf> {
    std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .max_by_key(|p| std::fs::metadata(p).and_then(|m| m.modified()).ok())
}

fn bench_stop(
    config_path: Option<PathBuf>,
    trips: usize,
    modes: &[Mode],
    firmware_trips: Option<u32>,
    json: Option<PathBuf>,
) -> Result<ExitCode> {
    if trips == 0 {
        bail!("--trips 0: must be at least 1");
    }
    let config = Config::load(config_path.as_deref())?;
    let shutdown = Shutdown::install().context("installing the Ctrl-C handler")?;
    let modes: Vec<WaitMode> = modes.iter().map(|&m| m.into()).collect();
    let figures = detangle::bench::run(&config, &bin_dir()?, &modes, trips, &shutdown)?;
    print!("{}", detangle::bench::table(&figures, trips));
    let firmware = match firmware_trips {
        Some(n) => {
            let stop = detangle::firmware_bench::run(&config, &bin_dir()?, n as usize, &shutdown)?;
            print!("{}", detangle::firmware_bench::table(&stop));
            Some(stop)
        }
        None => None,
    };
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "wait_modes": figures,
            "firmware": firmware,
        }))?;
        std::fs::write(&path, text + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}

fn bench_sensor(
    config_path: Option<PathBuf>,
    seconds: f64,
    json: Option<PathBuf>,
) -> Result<ExitCode> {
    use detangle_shared::config::SensorFormat;
    if !(1.0..=600.0).contains(&seconds) {
        bail!("--seconds {seconds}: must be between 1 and 600");
    }
    let config = Config::load(config_path.as_deref())?;
    let shutdown = Shutdown::install().context("installing the Ctrl-C handler")?;
    let runs = [
        (SensorFormat::Number, 1000.0),
        (SensorFormat::Binary, 2000.0),
    ];
    let figures = detangle::sensor_bench::run(&config, &bin_dir()?, &runs, seconds, &shutdown)?;
    print!("{}", detangle::sensor_bench::table(&figures));
    if let Some(path) = json {
        std::fs::write(&path, serde_json::to_string_pretty(&figures)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}

fn calibrate(path: &Path, mass_g: f64, samples: usize) -> Result<ExitCode> {
    use detangle::calibrate::{Port, calibration, write_calibration};
    if !(1.0..=100_000.0).contains(&mass_g) {
        bail!("--mass-g {mass_g}: must be between 1 and 100000 grams");
    }
    if !(10..=100_000).contains(&samples) {
        bail!("--samples {samples}: must be between 10 and 100000");
    }
    let config = Config::load(Some(path))?;
    let mut port = Port::open(&config.sensor)?;
    println!(
        "calibrating the load cell at {} ({:?} format)",
        config.sensor.port, config.sensor.format
    );
    prompt("Take everything off the brush, then press Enter.")?;
    let empty = port.measure(samples)?;
    println!("  no load: {empty}");
    prompt(&format!(
        "Hang {mass_g} g from the brush, then press Enter."
    ))?;
    let loaded = port.measure(samples)?;
    println!("  {mass_g} g: {loaded}");
    let (zero, scale) = calibration(empty.mean, loaded.mean, mass_g)?;
    // A swinging mass or a touched brush spreads the readings: refuse to
    // write a calibration taken that way.
    let limit_n = config.sensor.tare_limit_n;
    for (what, measured) in [
        ("with nothing on the brush", &empty),
        ("with the mass", &loaded),
    ] {
        let spread_n = (scale * measured.spread).abs();
        if spread_n > limit_n {
            bail!(
                "the readings {what} spread {spread_n:.2} N, more than sensor.tare_limit_n ({limit_n} N): \
                 let the brush settle and calibrate again; nothing was written"
            );
        }
    }
    write_calibration(path, zero, scale)?;
    println!(
        "wrote sensor.zero = {zero} and sensor.scale = {scale} to {}",
        path.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Shows `text` and waits for Enter; an input that closes first ends the
/// calibration before anything is written.
fn prompt(text: &str) -> Result<()> {
    use std::io::Write as _;
    println!("{text}");
    std::io::stdout().flush()?;
    let mut line = String::new();
    if std::io::stdin().read_line(&mut line)? == 0 {
        bail!("the input closed before Enter was pressed; nothing was written");
    }
    Ok(())
}

/// The folder of the process binaries: beside this one. Under `cargo run`,
/// which builds only `detangle`, the process binaries are built first (a
/// no-op when they are up to date), so `cargo run --release -- demo` works
/// on a fresh checkout.
fn bin_dir() -> Result<PathBuf> {
    let dir = std::env::current_exe()?
        .parent()
        .context("locating the detangle binaries")?
        .to_path_buf();
    if let (Some(cargo), Some(manifest)) = (
        std::env::var_os("CARGO"),
        std::env::var_os("CARGO_MANIFEST_DIR"),
    ) {
        let mut build = std::process::Command::new(cargo);
        build
            .current_dir(manifest)
            .args(["build", "--quiet", "--bins"]);
        if dir.ends_with("release") {
            build.arg("--release");
        }
        let status = build.status().context("building the process binaries")?;
        if !status.success() {
            bail!("building the process binaries failed ({status})");
        }
    }
    Ok(dir)
}

fn follow(system: &mut System, shutdown: &Shutdown) -> Result<Summary, launch::LaunchError> {
    system.wait_ready(Duration::from_secs(30), shutdown)?;
    println!("all seven processes ready; brushing");
    println!("{}", table::HEADER);
    let reports = reports_until_the_end(system, shutdown, |report| {
        println!("{}", table::row(report))
    })?;
    Ok(Summary::from_reports(&reports).expect("at least one report"))
}

/// Every stroke report of the session, each shown to `each` as it comes.
fn reports_until_the_end(
    system: &mut System,
    shutdown: &Shutdown,
    mut each: impl FnMut(&StrokeReport),
) -> Result<Vec<StrokeReport>, launch::LaunchError> {
    let silence = Duration::from_secs_f64(system.config().controller.motion_timeout_s * 2.0 + 10.0);
    let mut reports = vec![];
    loop {
        let report = system.next_report(silence, shutdown)?;
        each(&report);
        reports.push(report);
        if report.outcome != SessionOutcome::Brushing {
            return Ok(reports);
        }
    }
}

/// `experiment compare --live WIG`: one session per strategy on `wig`
/// through the real processes, in real time, as a table beside the
/// simulated one.
fn live_compare(config: &Config, wig: &str) -> Result<()> {
    use detangle_shared::config::Strategy;
    use detangle_shared::messages::StopCause;
    let Some(wig) = config.wigs.get(wig) else {
        bail!(
            "--live {wig}: no such wig; the library has {}",
            config.wigs.names().join(", ")
        );
    };
    let shutdown = Shutdown::install().context("installing the Ctrl-C handler")?;
    let bin_dir = bin_dir()?;
    let pid = std::process::id();
    println!(
        "live: {} (R_C {:.2}, {} mm) through the real processes, one session per strategy",
        wig.name,
        wig.curl_ratio(),
        wig.length_mm
    );
    println!(
        "live:    {:<10}{:>9}{:>10}{:>11}{:>10}  outcome",
        "strategy", "strokes", "time (s)", "peak (N)", ">= F_T"
    );
    for strategy in Strategy::ALL {
        let mut live = config.clone();
        live.rig.wig = wig.name.clone();
        live.session.hair_length_mm = wig.length_mm;
        live.camera.synthetic_curl = wig.curl_ratio();
        live.controller.strategy = strategy;
        // One wig, as the table says: not the head's sections.
        live.sections.clear();
        let run_dir = std::env::temp_dir().join(format!("detangle-live-{}-{pid}", strategy.name()));
        launch::isolate(
            &mut live,
            &run_dir,
            &format!("dtlive{}{pid}_", &strategy.name()[..3]),
        );
        live.validate()?;
        let mut system = System::start(live, &bin_dir, &run_dir)?;
        let reports = system
            .wait_ready(Duration::from_secs(30), &shutdown)
            .and_then(|()| reports_until_the_end(&mut system, &shutdown, |_| {}));
        let leftovers = system.shutdown();
        let reports = reports?;
        if leftovers.is_clean() {
            let _ = std::fs::remove_dir_all(&run_dir);
        }
        let summary = Summary::from_reports(&reports).expect("at least one report");
        let at_threshold = reports
            .iter()
            .filter(|r| r.stopped && r.stop_cause == StopCause::ForceThreshold)
            .count();
        println!(
            "live:    {:<10}{:>9}{:>10.1}{:>11.1}{:>10}  {}",
            strategy.name(),
            summary.strokes,
            summary.session_s,
            summary.peak_force_n,
            at_threshold,
            summary.outcome.describe()
        );
    }
    Ok(())
}
