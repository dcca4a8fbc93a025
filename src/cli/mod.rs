//! The `detangle` command line as plain records, one per command: each
//! flag, its default and its allowed range, so that a value out of range is
//! refused by clap, naming the flag and the range, before anything runs
//! (exit 2). The few methods turn a record into what the library's
//! functions take.
//!
//! The conventions every command follows (docs/cli.md): `--json` is a
//! switch that prints JSON on stdout in place of the text; `--out` is
//! where files are written (a folder, or the one file); `--config`, `-c`
//! the configuration. The benchmarks' flags are in [`bench`].

mod bench;

use std::ops::RangeInclusive;
use std::path::PathBuf;

use clap::builder::{PossibleValue, RangedU64ValueParser};
use clap::{Args, Parser, Subcommand, ValueEnum};
use detangle::vision::{MAX_CURLS, MAX_FRAME_SIDE, MIN_CURLS, MIN_FRAME_SIDE};
use detangle_experiments::Experiment;
use detangle_shared::config::{RigArm, Strategy};

pub use bench::BenchCommand;

/// The operator's command line of detangle, the robot that brushes hair
/// without pulling harder than the pain threshold.
///
/// The demo on the simulated rig; the running robot's status, checks,
/// sessions and stops; the camera's judgement of photos; the paper's
/// experiments, reports and benchmarks.
///
/// Exit codes: 0 done, 1 an error (named), 2 bad arguments; the operator's
/// commands have more (each one's --help; all in docs/cli.md).
#[derive(Parser)]
#[command(version)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// Every command, with the help line `detangle --help` lists it by.
#[derive(Subcommand)]
pub enum Command {
    /// Run one brushing session on the simulated rig: start every process,
    /// print a table of the strokes, shut everything down.
    Demo(DemoArgs),
    /// Run one of the paper's experiments on the simulated wig library in
    /// simulated time; writes NAME.csv and NAME.png (and compare.json).
    Experiment(ExperimentArgs),
    /// Calibrate the load cell: its zero with nothing on the brush, its
    /// scale from a known mass; writes sensor.zero and sensor.scale into the
    /// configuration file, leaving the rest of it as it was. Stop the sensor
    /// service first: this reads the port itself.
    Calibrate(CalibrateArgs),
    /// Fit the sigmoid's steepness k below measured (curl ratio, longest
    /// safe stroke) points, from CSV files (such as the fit experiment's
    /// fit.csv) or recorded sessions (.mcap); prints k and draws Fig. 9
    /// (--out).
    FitK(FitKArgs),
    /// Plot a recorded session: the force trace of each stroke, the start
    /// height and peak force of each, and a one-page summary.
    Report(ReportArgs),
    /// Write synthetic wig images (helices of known curl R/P, in several
    /// hair colours and lightings) and a truth.csv, for looking at or for
    /// replaying through the camera (camera.source = "directory").
    WigImage(WigImageArgs),
    /// Check the camera's curl estimate against ground truth: measures a
    /// generated set spanning R/P from 0 to 1 in every hair colour and
    /// lighting, prints the table and Spearman's rank correlation, fits a
    /// monotone calibration from the raw ratio to R/P, and draws the scatter
    /// (as the paper's Fig. 4).
    VisionEval(VisionEvalArgs),
    /// Measure latencies on the real processes.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Judge photos of a wig as the camera would, without running any
    /// process: per image the crop found, both Sobel sums, the raw ratio,
    /// the calibrated R/P and the first stroke's start height by eq. (3).
    /// A bad image is named with what is wrong, the rest still judged, and
    /// the exit is non-zero.
    Curl(CurlArgs),
    /// Show the running instance once, read from its channels: each
    /// process alive (heartbeat age) or missing, the safety state, the last
    /// force sample and the sensor's counters, the arm, the session's
    /// section and stroke.
    #[command(after_help = STATUS_HELP)]
    Status(StatusArgs),
    /// Preflight: judge the load cell, the GRBL board, the camera and the
    /// watchdog's bounds against the configuration, one line per item, and
    /// name the setting to change for each failure. With the services
    /// stopped it opens the devices itself; with them running it reads the
    /// bus for every device whose service runs.
    #[command(after_help = CHECK_HELP)]
    Check(CheckArgs),
    /// Start or end a brushing session on the running robot: nothing moves
    /// until an operator starts one.
    #[command(subcommand)]
    Session(SessionCommand),
    /// The operator's emergency stop: the watchdog latches a STOP and the
    /// arm bridge sends its stop byte at once; the running session ends.
    /// Only `detangle clear` clears it.
    #[command(after_help = OPERATOR_HELP)]
    Stop(OperatorArgs),
    /// Ask the watchdog to clear its latched STOP, of any cause: it does
    /// once the force has stayed below the release level for the dwell,
    /// with samples flowing; a refusal says why.
    #[command(after_help = OPERATOR_HELP)]
    Clear(OperatorArgs),
}

/// `detangle check --help`, after the flags.
const CHECK_HELP: &str = "\
Items (docs/check.md): the load cell's format, rate against sensor.rate_hz,
resolution, noise and zero at rest, repeats and counter; GRBL's banner, $10,
$20, $22 with the Alarm state, $110-$112 against the feeds, $120-$122 as
braking distances, $130-$132 against the reach, the planner from an idle
Bf:; the camera's frame, hair and curl; the watchdog's staleness and stuck
bounds against the measured line. Run it with nothing touching the brush.

Configuration: --config, else /etc/detangle/detangle.toml if it exists,
else the built-in defaults; the first line says which.

Exit codes:
  0  every item passed
  1  another error (the configuration, iceoryx2)
  2  bad arguments
  3  an item failed (its line names the setting to change)
  5  permission denied on the configuration or the channels: run
     `sudo -u detangle detangle check`";

/// `detangle check`.
#[derive(Args)]
pub struct CheckArgs {
    /// Configuration file (TOML); /etc/detangle/detangle.toml if it
    /// exists, else the built-in defaults.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Print one JSON object (fields in docs/check.md) instead of the
    /// lines; on an error, {command, error, exit_code}.
    #[arg(long)]
    pub json: bool,
}

/// `detangle session`.
#[derive(Subcommand)]
pub enum SessionCommand {
    /// Start a session: refused (saying why) while a process is not ready,
    /// while a STOP is latched, or while a session runs.
    #[command(after_help = OPERATOR_HELP)]
    Start(SessionStartArgs),
    /// End the running session after its current stroke, and park.
    #[command(after_help = OPERATOR_HELP)]
    Stop(OperatorArgs),
}

/// `detangle session start`.
#[derive(Args)]
pub struct SessionStartArgs {
    /// Configuration file (TOML); /etc/detangle/detangle.toml if it
    /// exists, else the built-in defaults.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// The hair's length for this session, millimetres (20-1500);
    /// `session.hair_length_mm` otherwise.
    #[arg(long, value_parser = f64_in(20.0..=1500.0))]
    pub hair_length: Option<f64>,
    /// Hang this wig of the library in the simulated rig first (the rig
    /// only), with its length as the hair's.
    #[arg(long)]
    pub wig: Option<String>,
    /// The strategy for this session; `controller.strategy` otherwise.
    #[arg(long, value_enum)]
    pub strategy: Option<StrategyArg>,
    /// Follow the session to its end, a row per stroke; the exit code then
    /// says whether it finished.
    #[arg(long)]
    pub wait: bool,
    /// Print the answer (and with --wait each stroke) as JSON lines; on
    /// an error, {command, error, exit_code}.
    #[arg(long)]
    pub json: bool,
}

/// A strategy's name, as `controller.strategy` spells it.
#[derive(Clone, Copy, ValueEnum)]
pub enum StrategyArg {
    /// Algorithm 1 as the paper states it.
    Paper,
    /// The paper's baseline: a third, two thirds, then full length.
    Naive,
    /// detangle's own: the longest stroke predicted to stay under F_T.
    Adaptive,
}

impl StrategyArg {
    /// The configuration's strategy of this name.
    pub fn strategy(self) -> Strategy {
        match self {
            StrategyArg::Paper => Strategy::Paper,
            StrategyArg::Naive => Strategy::Naive,
            StrategyArg::Adaptive => Strategy::Adaptive,
        }
    }
}

/// `detangle stop`, `detangle clear`, `detangle session stop`.
#[derive(Args)]
pub struct OperatorArgs {
    /// Configuration file (TOML); /etc/detangle/detangle.toml if it
    /// exists, else the built-in defaults.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Print the answer as one JSON object; on an error, {command, error,
    /// exit_code}.
    #[arg(long)]
    pub json: bool,
}

/// The operator's commands' `--help`, after the flags.
const OPERATOR_HELP: &str = "\
Run them as the services' user: `sudo -u detangle detangle …` (group
detangle may, without a password). Configuration: --config, else
/etc/detangle/detangle.toml if it exists, else the built-in defaults.

Exit codes:
  0  done: the session started (or with --wait, finished), the session ends
     after its stroke, the STOP latched, the STOP cleared (or none was)
  1  another error (the configuration, a bad value, iceoryx2)
  2  bad arguments
  3  a process is missing or not ready (named), or did not answer
  4  no instance runs under ipc.prefix / ipc.root_path
  5  permission denied on the configuration or the channels
  6  refused: a STOP is latched (its cause is given), or the watchdog
     would not clear it (the reason is given)
  7  refused: a session is already running, or none is running
  8  (session start --wait) the session ended unfinished";

/// `detangle curl`.
#[derive(Args)]
pub struct CurlArgs {
    /// The photos (PNG or JPEG, told by their contents).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    /// Configuration file (TOML) for the crop, the calibration, the
    /// sigmoid and the hair length; the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// One JSON object per line, per image in the order given, instead of
    /// the table; a failed image's object holds `image` and `error`.
    #[arg(long)]
    pub json: bool,
}

/// `detangle status --help`, after the flags.
const STATUS_HELP: &str = "\
Heartbeats (every 100 ms) and force samples are not kept for a late reader,
so status listens for --window-ms (300 ms by default: three heartbeat
periods) and then prints; the safety state, sensor health, arm state and
last stroke report are the latest published.

Configuration: --config, else /etc/detangle/detangle.toml if it exists (the
file the systemd units read), else the built-in defaults; the first line
says which.

Exit codes:
  0  every process of a session (sensor, camera, controller, arm, watchdog,
     recorder) is alive
  1  another error (the configuration, iceoryx2)
  2  bad arguments
  3  the instance answered, but a process is missing (the screen says which)
  4  no instance runs: no heartbeat within the window, or no channels under
     ipc.prefix / ipc.root_path (both named)
  5  permission denied on the configuration or the channels: the services'
     channels belong to user detangle; members of group detangle run
     `sudo -u detangle detangle status`";

/// `detangle status`.
#[derive(Args)]
pub struct StatusArgs {
    /// Configuration file (TOML); /etc/detangle/detangle.toml if it
    /// exists, else the built-in defaults.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Print one JSON object (fields in docs/robot-pc.md) instead of the
    /// screen; on an error (no instance, say), {command, error, exit_code}.
    #[arg(long)]
    pub json: bool,
    /// How long to listen for heartbeats and force samples, milliseconds,
    /// 120-10000.
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(120..=10_000))]
    pub window_ms: u64,
}

/// `detangle demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Configuration file (TOML); the built-in defaults otherwise.
    #[arg(long, short, conflicts_with = "arm")]
    pub config: Option<PathBuf>,
    /// The arm the rig plays, with the rig configuration in deploy/ that
    /// names it: franky-sim (a Franka FR3 in MuJoCo; franky-sim is
    /// installed from PyPI into a virtual environment under the temp dir
    /// on first use) or grbl-1.1h (the real firmware).
    #[arg(long, value_enum)]
    pub arm: Option<DemoArm>,
    /// Keep the run directory (configuration, logs) afterwards.
    #[arg(long)]
    pub keep: bool,
    /// Hang this wig of the library in the rig: sets `rig.wig` and
    /// `session.hair_length_mm` to its length.
    #[arg(long)]
    pub wig: Option<String>,
    /// Serve the session to Foxglove while it runs (`detangle-live` on
    /// `live.bind`, 127.0.0.1:8765 by default).
    #[arg(long)]
    pub live: bool,
}

/// The arms `detangle demo --arm` runs on.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DemoArm {
    /// A Franka FR3 in franky-sim's MuJoCo simulator (deploy/rig-franky-sim.toml).
    FrankySim,
    /// The real GRBL 1.1h firmware (deploy/rig-grbl-1.1h.toml).
    #[value(name = "grbl-1.1h")]
    Grbl11h,
}

impl DemoArm {
    /// The rig's arm it names.
    pub fn rig_arm(self) -> RigArm {
        match self {
            DemoArm::FrankySim => RigArm::FrankySim,
            DemoArm::Grbl11h => RigArm::Grbl11h,
        }
    }
}

/// `detangle experiment`.
#[derive(Args)]
pub struct ExperimentArgs {
    /// Which experiment.
    pub name: ExperimentName,
    /// Folder for the CSV and the plot (and compare's summary per
    /// strategy, compare.json).
    #[arg(long, value_name = "DIR", default_value = "experiments-out")]
    pub out: PathBuf,
    /// Configuration file (TOML) with the wig library; the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// The wigs to brush, by name, comma-separated, or all.
    #[arg(long, value_delimiter = ',', default_value = "all")]
    pub wigs: Vec<String>,
    /// Seeds (fresh wigs with their own noise) per wig, 1-1000; each
    /// experiment has its default.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1000))]
    pub seeds: Option<u64>,
    /// compare: also brush this wig with each strategy through the real
    /// processes, in real time, for comparison.
    #[arg(long)]
    pub live: Option<String>,
    /// compare: its summary per strategy as JSON on stdout, the text going
    /// to stderr; with FILE, written to FILE as well, the text staying on
    /// stdout (compare.json in `--out` is written either way).
    #[arg(long, value_name = "FILE", num_args = 0..=1)]
    pub json: Option<Option<PathBuf>>,
}

/// An experiment's name on the command line: each of the library's
/// ([`Experiment::ALL`]), or all of them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExperimentName {
    /// One experiment.
    One(Experiment),
    /// Every experiment, in the paper's order.
    All,
}

/// Every name `experiment` takes, in the order `--help` lists them.
const EXPERIMENT_NAMES: [ExperimentName; Experiment::ALL.len() + 1] = {
    let mut names = [ExperimentName::All; Experiment::ALL.len() + 1];
    let mut i = 0;
    while i < Experiment::ALL.len() {
        names[i] = ExperimentName::One(Experiment::ALL[i]);
        i += 1;
    }
    names
};

impl ValueEnum for ExperimentName {
    fn value_variants<'a>() -> &'a [Self] {
        &EXPERIMENT_NAMES
    }

    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(match self {
            ExperimentName::One(e) => PossibleValue::new(e.name()).help(e.describe()),
            ExperimentName::All => PossibleValue::new("all").help("every one, in this order"),
        })
    }
}

impl ExperimentName {
    /// The experiments to run, in order.
    pub fn experiments(self) -> Vec<Experiment> {
        match self {
            ExperimentName::One(e) => vec![e],
            ExperimentName::All => Experiment::ALL.to_vec(),
        }
    }
}

impl ExperimentArgs {
    /// The wigs and seeds as the experiments take them: `all` is no
    /// restriction.
    pub fn options(&self) -> detangle_experiments::Options {
        let wigs = if self.wigs == ["all"] {
            vec![]
        } else {
            self.wigs.clone()
        };
        detangle_experiments::Options {
            wigs,
            seeds: self.seeds,
        }
    }
}

/// `detangle calibrate`.
#[derive(Args)]
pub struct CalibrateArgs {
    /// The configuration file to read the port from and write the calibration to.
    #[arg(long, short)]
    pub config: PathBuf,
    /// The known mass to hang from the brush, grams, 1-100000.
    #[arg(long, value_parser = f64_in(1.0..=100_000.0))]
    pub mass_g: f64,
    /// Readings averaged with and without the mass, 10-100000.
    #[arg(long, default_value_t = 500, value_parser = RangedU64ValueParser::<usize>::new().range(10..=100_000))]
    pub samples: usize,
}

/// `detangle fit-k`.
#[derive(Args)]
pub struct FitKArgs {
    /// CSV files with columns curl_ratio and longest_safe_fraction, or MCAP recordings.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The plot to write (PNG).
    #[arg(long, value_name = "FILE", default_value = "fit-k.png")]
    pub out: PathBuf,
    /// Configuration file (TOML) for the sigmoid's centre c; the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
}

/// `detangle report`.
#[derive(Args)]
pub struct ReportArgs {
    /// The recorder's MCAP file.
    pub file: PathBuf,
    /// Folder for the PNG files.
    #[arg(long, value_name = "DIR", default_value = "report")]
    pub out: PathBuf,
}

/// `detangle wig-image`.
#[derive(Args)]
pub struct WigImageArgs {
    /// Folder for the PNG files and truth.csv.
    #[arg(long, value_name = "DIR", default_value = "wig-images")]
    pub out: PathBuf,
    /// How many values of R/P, evenly from 0 to 1, 2-101 (each in 15
    /// images).
    #[arg(long, default_value_t = 11, value_parser = curls())]
    pub curls: usize,
    /// Frame width, pixels, 64-4096.
    #[arg(long, default_value_t = 640, value_parser = frame_side())]
    pub width: u32,
    /// Frame height, pixels, 64-4096.
    #[arg(long, default_value_t = 480, value_parser = frame_side())]
    pub height: u32,
}

/// `detangle vision-eval`.
#[derive(Args)]
pub struct VisionEvalArgs {
    /// Configuration file (TOML) for the crop and the calibration in use; the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Folder for vision-eval.png, calibration.toml and vision-eval.json
    /// (every case and the figures).
    #[arg(long, value_name = "DIR", default_value = "vision-eval")]
    pub out: PathBuf,
    /// How many values of R/P, evenly from 0 to 1, 2-101 (each in 15
    /// images).
    #[arg(long, default_value_t = 11, value_parser = curls())]
    pub curls: usize,
}

/// The parser of a count of values of R/P: both ends at least, and a set
/// that fits in memory and in minutes.
fn curls() -> RangedU64ValueParser<usize> {
    RangedU64ValueParser::new().range(MIN_CURLS as u64..=MAX_CURLS as u64)
}

/// The parser of a frame's side: an image the camera finds hair in, and a
/// frame that fits in memory.
fn frame_side() -> RangedU64ValueParser<u32> {
    RangedU64ValueParser::new().range(u64::from(MIN_FRAME_SIDE)..=u64::from(MAX_FRAME_SIDE))
}

/// A parser for a decimal flag that must lie in `range`, giving clap's own
/// message for integers out of range (`0 is not in 1..=600`); clap has no
/// ranged parser for floats.
fn f64_in(
    range: RangeInclusive<f64>,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |text: &str| {
        let value: f64 = text.parse().map_err(|e| format!("{e}"))?;
        if range.contains(&value) {
            Ok(value)
        } else {
            Err(format!(
                "{value} is not in {}..={}",
                range.start(),
                range.end()
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory as _;
    use clap::error::ErrorKind;

    pub(super) fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("detangle").chain(args.iter().copied()))
    }

    /// The message clap gives for `args`, which must be refused as out of range.
    pub(super) fn refused(args: &[&str]) -> String {
        match parse(args) {
            Ok(_) => panic!("{args:?} was accepted"),
            Err(e) => {
                assert_eq!(e.kind(), ErrorKind::ValueValidation, "{args:?}: {e}");
                e.to_string()
            }
        }
    }

    fn calibrate(mass_g: &str, samples: &str) -> Result<Cli, clap::Error> {
        parse(&[
            "calibrate",
            "-c",
            "d.toml",
            "--mass-g",
            mass_g,
            "--samples",
            samples,
        ])
    }

    #[test]
    fn calibrate_takes_a_mass_and_a_sample_count_within_their_ranges() {
        for (mass_g, samples) in [("1", "10"), ("100000", "100000"), ("500", "500")] {
            let Command::Calibrate(args) = calibrate(mass_g, samples).unwrap().command else {
                panic!("not calibrate");
            };
            assert_eq!(args.mass_g, mass_g.parse::<f64>().unwrap());
            assert_eq!(args.samples, samples.parse::<usize>().unwrap());
        }
        let message = refused(&["calibrate", "-c", "d.toml", "--mass-g", "0.5"]);
        assert!(message.contains("'--mass-g <MASS_G>'"), "{message}");
        assert!(message.contains("0.5 is not in 1..=100000"), "{message}");
        let message = refused(&["calibrate", "-c", "d.toml", "--mass-g", "NaN"]);
        assert!(message.contains("NaN is not in 1..=100000"), "{message}");
        let message = refused(&[
            "calibrate",
            "-c",
            "d.toml",
            "--mass-g",
            "5",
            "--samples",
            "9",
        ]);
        assert!(message.contains("'--samples <SAMPLES>'"), "{message}");
        assert!(message.contains("9 is not in 10..=100000"), "{message}");
        assert!(calibrate("5", "100001").is_err());
        assert!(calibrate("100000.5", "500").is_err());
    }

    #[test]
    fn experiment_options_read_all_as_every_wig() {
        let options = |args: &[&str]| match parse(args).unwrap().command {
            Command::Experiment(args) => args.options(),
            _ => panic!("not experiment"),
        };
        let every = options(&["experiment", "compare"]);
        assert!(every.wigs.is_empty() && every.seeds.is_none(), "{every:?}");
        let some = options(&["experiment", "fit", "--wigs", "a,b", "--seeds", "3"]);
        assert_eq!(
            (some.wigs, some.seeds),
            (vec!["a".into(), "b".into()], Some(3))
        );
    }

    /// Every subcommand, by its path: `["bench", "stop"]`.
    fn every_command() -> Vec<(Vec<String>, clap::Command)> {
        fn walk(
            path: Vec<String>,
            command: &clap::Command,
            all: &mut Vec<(Vec<String>, clap::Command)>,
        ) {
            for sub in command.get_subcommands() {
                let mut path = path.clone();
                path.push(sub.get_name().to_string());
                walk(path.clone(), sub, all);
                all.push((path, sub.clone()));
            }
        }
        let mut all = vec![];
        walk(vec![], &Cli::command(), &mut all);
        all
    }

    #[test]
    fn every_numeric_flag_refuses_zero_and_a_huge_value_naming_its_range() {
        use std::any::TypeId;
        let numeric = [
            TypeId::of::<u32>(),
            TypeId::of::<u64>(),
            TypeId::of::<usize>(),
            TypeId::of::<f64>(),
        ];
        let mut checked = vec![];
        for (path, command) in every_command() {
            for arg in command.get_arguments() {
                let Some(long) = arg.get_long() else { continue };
                if !numeric
                    .iter()
                    .any(|t| arg.get_value_parser().type_id() == *t)
                {
                    continue;
                }
                for value in ["0", "4294967295"] {
                    let mut args: Vec<&str> = path.iter().map(String::as_str).collect();
                    // The required flags of the commands that have them, but this one.
                    let required: &[[&str; 2]] = match args.as_slice() {
                        ["calibrate"] => &[["-c", "d.toml"], ["--mass-g", "5"]],
                        ["bench", "hop-receiver"] => &[
                            ["--prefix", "p_"],
                            ["--root-path", "/tmp/x"],
                            ["--mode", "spin"],
                            ["--samples", "5"],
                            ["--out", "o"],
                        ],
                        _ => &[],
                    };
                    let flag = format!("--{long}");
                    for pair in required.iter().filter(|pair| pair[0] != flag) {
                        args.extend(pair);
                    }
                    args.extend([flag.as_str(), value]);
                    let message = refused(&args);
                    assert!(
                        message.contains(&format!("'{flag} <")),
                        "{args:?}: {message}"
                    );
                    assert!(message.contains(" is not in "), "{args:?}: {message}");
                }
                checked.push(format!("{} --{long}", path.join(" ")));
            }
        }
        // The count guards the introspection itself: every numeric flag was seen.
        assert_eq!(checked.len(), 19, "{checked:?}");
    }

    #[test]
    fn wig_image_takes_frames_the_camera_can_judge_and_memory_can_hold() {
        let Command::WigImage(args) = parse(&["wig-image"]).unwrap().command else {
            panic!("not wig-image");
        };
        assert_eq!((args.curls, args.width, args.height), (11, 640, 480));
        let message = refused(&["wig-image", "--width", "0"]);
        assert!(message.contains("'--width <WIDTH>'"), "{message}");
        assert!(message.contains("0 is not in 64..=4096"), "{message}");
        assert!(refused(&["wig-image", "--width", "2"]).contains("2 is not in 64..=4096"));
        let message = refused(&["wig-image", "--height", "100000"]);
        assert!(message.contains("'--height <HEIGHT>'"), "{message}");
        let message = refused(&["wig-image", "--curls", "0"]);
        assert!(message.contains("0 is not in 2..=101"), "{message}");
        assert!(refused(&["vision-eval", "--curls", "1"]).contains("1 is not in 2..=101"));
        assert!(
            parse(&[
                "wig-image",
                "--width",
                "64",
                "--height",
                "4096",
                "--curls",
                "101"
            ])
            .is_ok()
        );
    }

    #[test]
    fn json_is_a_switch_everywhere_but_compare_s_file_and_files_are_written_to_out() {
        for (path, command) in every_command() {
            for arg in command.get_arguments() {
                if arg.get_long() == Some("json") && path != ["experiment"] {
                    assert!(
                        !arg.get_action().takes_values(),
                        "{path:?}: --json takes a value"
                    );
                }
            }
        }
        // experiment's --json stands alone, or takes the file compare
        // writes its summary to as well (its --out is a folder).
        for (args, json) in [
            (&["experiment", "compare"][..], None),
            (&["experiment", "compare", "--json"], Some(None)),
            (
                &["experiment", "compare", "--json", "s.json"],
                Some(Some(PathBuf::from("s.json"))),
            ),
        ] {
            let Command::Experiment(parsed) = parse(args).unwrap().command else {
                panic!("not experiment");
            };
            assert_eq!(parsed.json, json, "{args:?}");
        }
        let Command::FitK(args) = parse(&["fit-k", "a.csv", "--out", "k.png"])
            .unwrap()
            .command
        else {
            panic!("not fit-k");
        };
        assert_eq!(args.out, PathBuf::from("k.png"));
        for old in [
            &["fit-k", "a.csv", "--png", "k.png"][..],
            &["vision-eval", "--json", "e.json"],
            &["bench", "vision", "--json", "v.json"],
        ] {
            assert!(parse(old).is_err(), "{old:?} was accepted");
        }
    }

    #[test]
    fn experiment_names_every_experiment_and_refuses_others_listing_them() {
        for experiment in Experiment::ALL {
            let Command::Experiment(args) =
                parse(&["experiment", experiment.name()]).unwrap().command
            else {
                panic!("not experiment");
            };
            assert_eq!(args.name.experiments(), [experiment]);
        }
        let Command::Experiment(args) = parse(&["experiment", "all"]).unwrap().command else {
            panic!("not experiment");
        };
        assert_eq!(args.name.experiments(), Experiment::ALL);
        let err = parse(&["experiment", "nope"]).err().expect("refused");
        assert_eq!(err.kind(), ErrorKind::InvalidValue);
        assert_eq!(err.exit_code(), 2);
        let message = err.to_string();
        assert!(
            message.contains("headroom") && message.contains("all"),
            "{message}"
        );
        let mut experiment = Cli::command();
        let help = experiment
            .find_subcommand_mut("experiment")
            .unwrap()
            .render_long_help()
            .to_string();
        for e in Experiment::ALL {
            assert!(
                help.contains(e.name()) && help.contains(e.describe()),
                "{help}"
            );
        }
    }

    #[test]
    fn the_top_level_help_is_the_clis_own() {
        let help = Cli::command().render_help().to_string();
        assert!(
            help.contains("The operator's command line of detangle"),
            "{help}"
        );
        assert!(!help.contains("system tests"), "{help}");
    }
}
