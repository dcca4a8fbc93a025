//! The `detangle` command line as plain records, one per command: each
//! flag, its default and its allowed range, so that a value out of range is
//! refused by clap, naming the flag, before anything runs. The few methods
//! turn a record into what the library's functions take.
//!
//! It is one file of about 600 lines, on purpose: every command's flags
//! and help text side by side, so that a flag's name, range and wording
//! stay alike across commands; most of its length is the help's text.

use std::ops::RangeInclusive;
use std::path::PathBuf;

use clap::builder::RangedU64ValueParser;
use clap::{Args, Parser, Subcommand, ValueEnum};
use detangle_shared::config::{IpcConfig, Strategy, WaitMode};

/// Robotic hair brushing that never pulls harder than the pain threshold.
#[derive(Parser)]
#[command(version, about)]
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
    /// simulated time; writes NAME.csv and NAME.png.
    Experiment(ExperimentArgs),
    /// Calibrate the load cell: its zero with nothing on the brush, its
    /// scale from a known mass; writes sensor.zero and sensor.scale into the
    /// configuration file, leaving the rest of it as it was. Stop the sensor
    /// service first: this reads the port itself.
    Calibrate(CalibrateArgs),
    /// Fit the sigmoid's steepness k below measured (curl ratio, longest
    /// safe stroke) points, from CSV files (such as the fit experiment's
    /// fit.csv) or recorded sessions (.mcap); prints k and draws Fig. 9.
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
    /// Print one JSON object (fields in docs/check.md) instead of the lines.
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
    #[arg(long, value_parser = hair_length)]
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
    /// Print the answer (and with --wait each stroke) as JSON lines.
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

/// A hair length in millimetres, as `session.hair_length_mm` allows it.
fn hair_length(text: &str) -> Result<f64, String> {
    let mm: f64 = text
        .parse()
        .map_err(|_| format!("{text:?} is not a number of millimetres"))?;
    if (20.0..=1500.0).contains(&mm) {
        Ok(mm)
    } else {
        Err(format!("{mm} mm: must be between 20 and 1500"))
    }
}

/// `detangle stop`, `detangle clear`, `detangle session stop`.
#[derive(Args)]
pub struct OperatorArgs {
    /// Configuration file (TOML); /etc/detangle/detangle.toml if it
    /// exists, else the built-in defaults.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Print the answer as one JSON object.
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
    /// Print one JSON object (fields in docs/robot-pc.md) instead of the screen.
    #[arg(long)]
    pub json: bool,
    /// How long to listen for heartbeats and force samples, milliseconds.
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(120..=10_000))]
    pub window_ms: u64,
}

/// `detangle demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Configuration file (TOML); the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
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

/// `detangle experiment`.
#[derive(Args)]
pub struct ExperimentArgs {
    /// Which: repeat (Fig. 6), length (Fig. 7), speed (Fig. 8), fit
    /// (Fig. 9), compare (Fig. 11), or all.
    pub name: String,
    /// Folder for the CSV and the plot.
    #[arg(long, default_value = "experiments-out")]
    pub out: PathBuf,
    /// Configuration file (TOML) with the wig library; the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// The wigs to brush, by name, comma-separated, or all.
    #[arg(long, value_delimiter = ',', default_value = "all")]
    pub wigs: Vec<String>,
    /// Seeds (fresh wigs with their own noise) per wig; each experiment has its default.
    #[arg(long)]
    pub seeds: Option<u64>,
    /// compare: also write its summary per strategy to this JSON file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// compare: also brush this wig with each strategy through the real
    /// processes, in real time, for comparison.
    #[arg(long)]
    pub live: Option<String>,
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
    /// The known mass to hang from the brush, grams.
    #[arg(long, value_parser = f64_in(1.0..=100_000.0))]
    pub mass_g: f64,
    /// Readings averaged with and without the mass.
    #[arg(long, default_value_t = 500, value_parser = RangedU64ValueParser::<usize>::new().range(10..=100_000))]
    pub samples: usize,
}

/// `detangle fit-k`.
#[derive(Args)]
pub struct FitKArgs {
    /// CSV files with columns curl_ratio and longest_safe_fraction, or MCAP recordings.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The plot to write.
    #[arg(long, default_value = "fit-k.png")]
    pub png: PathBuf,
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
    #[arg(long, default_value = "report")]
    pub out: PathBuf,
}

/// `detangle wig-image`.
#[derive(Args)]
pub struct WigImageArgs {
    /// Folder for the PNG files and truth.csv.
    #[arg(long, default_value = "wig-images")]
    pub out: PathBuf,
    /// How many values of R/P, evenly from 0 to 1.
    #[arg(long, default_value_t = 11)]
    pub curls: usize,
    /// Frame width, pixels.
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    /// Frame height, pixels.
    #[arg(long, default_value_t = 480)]
    pub height: u32,
}

/// `detangle vision-eval`.
#[derive(Args)]
pub struct VisionEvalArgs {
    /// Configuration file (TOML) for the crop and the calibration in use; the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Folder for vision-eval.png and calibration.toml.
    #[arg(long, default_value = "vision-eval")]
    pub out: PathBuf,
    /// Also write every case and the figures to this JSON file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// How many values of R/P, evenly from 0 to 1.
    #[arg(long, default_value_t = 11)]
    pub curls: usize,
}

/// The benchmarks of `detangle bench`.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// The force-to-stop path (sensor → watchdog → arm bridge), beside a raw
    /// iceoryx2 one-hop baseline measured in the same run.
    Stop(BenchStopArgs),
    /// The sensor: its parser's throughput on every format, and the delay
    /// from the board writing a sample to the sensor publishing it (number
    /// lines at 1 kHz, binary frames at 2 kHz), beside baselines measured in
    /// the same run.
    Sensor(BenchSensorArgs),
    /// The operator's emergency stop: `detangle stop` launched → the arm
    /// bridge's stop byte, beside an empty command's launch and a STOP at
    /// F_T measured in the same run.
    Estop(BenchEstopArgs),
    /// The frozen watchdog's bound: SIGSTOP the watchdog mid-stroke, and
    /// time the arm bridge's stop byte from the watchdog's last state, in
    /// its parts (the timeout, the stop thread's wake-up, the byte on the
    /// wire).
    Freeze(BenchFreezeArgs),
    /// The curl ratio's speed: detangle's one-pass Sobel sums on 640x480,
    /// 1280x720 and 1920x1080 greyscale frames, beside imageproc's Sobel
    /// images then sums (the baseline) in the same run.
    Vision(BenchVisionArgs),
    /// The receiving process of the one-hop baseline (started by `bench stop`).
    #[command(hide = true)]
    HopReceiver(HopReceiverArgs),
}

/// `detangle bench estop`.
#[derive(Args)]
pub struct BenchEstopArgs {
    /// Configuration file (TOML); the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Emergency stops (and F_T stops, and empty launches).
    #[arg(long, default_value_t = 20, value_parser = RangedU64ValueParser::<usize>::new().range(1..=10_000))]
    pub runs: usize,
    /// Also write the figures as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// `detangle bench freeze`.
#[derive(Args)]
pub struct BenchFreezeArgs {
    /// Configuration file (TOML); the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Freezes of the watchdog, one per stroke.
    #[arg(long, default_value_t = 20, value_parser = RangedU64ValueParser::<usize>::new().range(1..=10_000))]
    pub freezes: usize,
    /// Also write the figures as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// `detangle bench stop`.
#[derive(Args)]
pub struct BenchStopArgs {
    /// Configuration file (TOML); the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Trips (and baseline samples) per wait mode.
    #[arg(long, default_value_t = 10_000, value_parser = RangedU64ValueParser::<usize>::new().range(1..))]
    pub trips: usize,
    /// Wait modes to measure.
    #[arg(long, value_enum, default_values_t = [Mode::Event, Mode::Spin])]
    pub mode: Vec<Mode>,
    /// Also measure the firmware's side of the stop on the real GRBL
    /// 1.1h firmware: how long and how far the arm runs after the stop byte.
    #[arg(long, value_enum)]
    pub arm: Option<ArmKind>,
    /// Stops measured on the firmware, with `--arm grbl-1.1h`.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..))]
    pub firmware_trips: u32,
    /// Run the live view beside the stop path, with one Foxglove client
    /// subscribed to everything it serves: what watching costs the stop.
    #[arg(long)]
    pub live: bool,
    /// Also write the figures to this JSON file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

impl BenchStopArgs {
    /// The wait modes to measure, in the order given.
    pub fn wait_modes(&self) -> Vec<WaitMode> {
        self.mode.iter().map(|&m| m.into()).collect()
    }

    /// Stops to measure on the firmware: none without `--arm`.
    pub fn firmware_trips(&self) -> Option<usize> {
        self.arm.map(|_| self.firmware_trips as usize)
    }
}

/// `detangle bench sensor`.
#[derive(Args)]
pub struct BenchSensorArgs {
    /// Configuration file (TOML); the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Seconds of samples per delay run.
    #[arg(long, default_value_t = 10.0, value_parser = f64_in(1.0..=600.0))]
    pub seconds: f64,
    /// Also write the figures to this JSON file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// `detangle bench vision`.
#[derive(Args)]
pub struct BenchVisionArgs {
    /// Runs per size and path.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..))]
    pub runs: u32,
    /// Also write the figures to this JSON file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// `detangle bench hop-receiver`: the other process of `bench stop`'s
/// one-hop baseline, told by it where to listen.
#[derive(Args)]
pub struct HopReceiverArgs {
    #[arg(long)]
    pub prefix: String,
    #[arg(long)]
    pub root_path: String,
    #[arg(long, value_enum)]
    pub mode: Mode,
    #[arg(long)]
    pub samples: usize,
    #[arg(long)]
    pub out: PathBuf,
}

impl HopReceiverArgs {
    /// The baseline's private iceoryx2 instance, as `bench stop` made it.
    pub fn ipc(&self) -> IpcConfig {
        IpcConfig {
            prefix: self.prefix.clone(),
            root_path: self.root_path.clone(),
            wait_mode: self.mode.into(),
        }
    }
}

/// What plays the arm, on the command line.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ArmKind {
    /// The real GRBL 1.1h firmware.
    #[value(name = "grbl-1.1h")]
    Grbl11h,
}

/// A wait mode on the command line.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Mode {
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
    use clap::error::ErrorKind;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("detangle").chain(args.iter().copied()))
    }

    /// The message clap gives for `args`, which must be refused as out of range.
    fn refused(args: &[&str]) -> String {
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
    fn bench_stop_needs_a_trip_and_keeps_its_defaults() {
        let Command::Bench(BenchCommand::Stop(args)) = parse(&["bench", "stop"]).unwrap().command
        else {
            panic!("not bench stop");
        };
        assert_eq!(args.trips, 10_000);
        assert_eq!(args.wait_modes(), [WaitMode::Event, WaitMode::Spin]);
        assert_eq!(args.firmware_trips(), None);
        let message = refused(&["bench", "stop", "--trips", "0"]);
        assert!(message.contains("'--trips <TRIPS>'"), "{message}");
        assert!(message.contains("0 is not in 1.."), "{message}");
        let message = refused(&["bench", "stop", "--firmware-trips", "0"]);
        assert!(
            message.contains("'--firmware-trips <FIRMWARE_TRIPS>'"),
            "{message}"
        );
        let Command::Bench(BenchCommand::Stop(args)) =
            parse(&["bench", "stop", "--trips", "1", "--arm", "grbl-1.1h"])
                .unwrap()
                .command
        else {
            panic!("not bench stop");
        };
        assert_eq!((args.trips, args.firmware_trips()), (1, Some(200)));
    }

    #[test]
    fn bench_sensor_runs_between_one_second_and_ten_minutes() {
        for seconds in ["1", "600", "2.5"] {
            assert!(
                parse(&["bench", "sensor", "--seconds", seconds]).is_ok(),
                "{seconds}"
            );
        }
        let message = refused(&["bench", "sensor", "--seconds", "0.5"]);
        assert!(message.contains("'--seconds <SECONDS>'"), "{message}");
        assert!(message.contains("0.5 is not in 1..=600"), "{message}");
        assert!(
            refused(&["bench", "sensor", "--seconds", "601"]).contains("601 is not in 1..=600")
        );
        assert!(refused(&["bench", "sensor", "--seconds", "inf"]).contains("inf is not in"));
        let message = refused(&["bench", "vision", "--runs", "0"]);
        assert!(message.contains("'--runs <RUNS>'"), "{message}");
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

    #[test]
    fn the_hop_receiver_listens_where_bench_stop_says() {
        let Command::Bench(BenchCommand::HopReceiver(args)) = parse(&[
            "bench",
            "hop-receiver",
            "--prefix",
            "dtbevent1_hop_",
            "--root-path",
            "/tmp/x",
            "--mode",
            "spin",
            "--samples",
            "5",
            "--out",
            "o.txt",
        ])
        .unwrap()
        .command
        else {
            panic!("not hop-receiver");
        };
        let ipc = args.ipc();
        assert_eq!(
            (ipc.prefix.as_str(), ipc.root_path.as_str(), ipc.wait_mode),
            ("dtbevent1_hop_", "/tmp/x", WaitMode::Spin)
        );
        assert_eq!(args.samples, 5);
    }
}
