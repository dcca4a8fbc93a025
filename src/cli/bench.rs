//! The flags of `detangle bench`: one record per benchmark, each count
//! bounded by what a run can hold (its samples are kept in memory) and
//! finish in, and `--out FILE` for the figures as JSON.

use std::path::PathBuf;

use clap::builder::RangedU64ValueParser;
use clap::{Args, Subcommand, ValueEnum};
use detangle_shared::config::{IpcConfig, WaitMode};

use super::f64_in;

/// The most trips of `bench stop` per wait mode, and samples of its
/// baseline: each latency is kept (8 bytes), 8 MB at most, and at the
/// default 10,000 a mode takes about a minute.
const MAX_TRIPS: u64 = 1_000_000;

/// The most stops on the firmware: each is a real stroke on the GRBL
/// simulator, about a second.
const MAX_FIRMWARE_TRIPS: u32 = 10_000;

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
    /// The force-to-stop path on a Franka FR3 in franky-sim: sensor read →
    /// StopMove, and the brush at rest by the simulator's positions, and
    /// the travel after StopMove, in rounds, beside a raw iceoryx2 one-hop
    /// baseline measured in each (installs franky-sim on first use).
    Franka(BenchFrankaArgs),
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
    /// Emergency stops (and F_T stops, and empty launches), 1-10000.
    #[arg(long, default_value_t = 20, value_parser = RangedU64ValueParser::<usize>::new().range(1..=10_000))]
    pub runs: usize,
    /// Also write the figures as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// `detangle bench franka`.
#[derive(Args)]
pub struct BenchFrankaArgs {
    /// Rounds, each on a freshly started system, 1-100.
    #[arg(long, default_value_t = 5, value_parser = RangedU64ValueParser::<usize>::new().range(1..=100))]
    pub rounds: usize,
    /// F_T stops per round, one per stroke, 1-1000.
    #[arg(long, default_value_t = 10, value_parser = RangedU64ValueParser::<usize>::new().range(1..=1000))]
    pub trips: usize,
    /// Also write the figures as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// `detangle bench freeze`.
#[derive(Args)]
pub struct BenchFreezeArgs {
    /// Configuration file (TOML); the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Freezes of the watchdog, one per stroke, 1-10000.
    #[arg(long, default_value_t = 20, value_parser = RangedU64ValueParser::<usize>::new().range(1..=10_000))]
    pub freezes: usize,
    /// Also write the figures as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// `detangle bench stop`.
#[derive(Args)]
pub struct BenchStopArgs {
    /// Configuration file (TOML); the built-in defaults otherwise.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Trips (and baseline samples) per wait mode, 1-1000000.
    #[arg(long, default_value_t = 10_000, value_parser = RangedU64ValueParser::<usize>::new().range(1..=MAX_TRIPS))]
    pub trips: usize,
    /// Wait modes to measure.
    #[arg(long, value_enum, default_values_t = [Mode::Event, Mode::Spin])]
    pub mode: Vec<Mode>,
    /// Also measure the firmware's side of the stop on the real GRBL
    /// 1.1h firmware: how long and how far the arm runs after the stop byte.
    #[arg(long, value_enum)]
    pub arm: Option<ArmKind>,
    /// Stops measured on the firmware, with `--arm grbl-1.1h`, 1-10000.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..=i64::from(MAX_FIRMWARE_TRIPS)))]
    pub firmware_trips: u32,
    /// Run the live view beside the stop path, with one Foxglove client
    /// subscribed to everything it serves: what watching costs the stop.
    #[arg(long)]
    pub live: bool,
    /// Also write the figures as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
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
    /// Seconds of samples per delay run, 1-600.
    #[arg(long, default_value_t = 10.0, value_parser = f64_in(1.0..=600.0))]
    pub seconds: f64,
    /// Also write the figures as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// `detangle bench vision`.
#[derive(Args)]
pub struct BenchVisionArgs {
    /// Runs per size and round of detangle and OpenCV, 1-100000
    /// (imageproc runs a tenth as many, at least 3).
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub runs: u32,
    /// Rounds over every size, 1-100: their median and spread are printed.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub rounds: u32,
    /// Times OpenCV beside detangle, in this Python (`python3` when none
    /// is given), which needs opencv-python-headless and numpy; skipped,
    /// saying why, when it has no cv2.
    #[arg(long, value_name = "PYTHON", num_args = 0..=1, default_missing_value = "python3")]
    pub opencv: Option<PathBuf>,
    /// Also write the figures as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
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
    #[arg(long, value_parser = RangedU64ValueParser::<usize>::new().range(1..=MAX_TRIPS))]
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

#[cfg(test)]
mod tests {
    use super::super::Command;
    use super::super::tests::{parse, refused};
    use super::*;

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
    fn bench_vision_runs_opencv_in_python3_unless_told_another_python() {
        let vision = |args: &[&str]| {
            let Command::Bench(BenchCommand::Vision(args)) =
                parse(&[&["bench", "vision"], args].concat())
                    .unwrap()
                    .command
            else {
                panic!("{args:?} is not bench vision");
            };
            (args.opencv, args.rounds)
        };
        assert_eq!(vision(&[]), (None, 1));
        assert_eq!(vision(&["--opencv"]), (Some("python3".into()), 1));
        assert_eq!(
            vision(&["--opencv", "/venv/bin/python", "--rounds", "5"]),
            (Some("/venv/bin/python".into()), 5)
        );
        assert_eq!(
            vision(&["--opencv", "--rounds", "5"]),
            (Some("python3".into()), 5)
        );
        let message = refused(&["bench", "vision", "--rounds", "0"]);
        assert!(message.contains("0 is not in 1..=100"), "{message}");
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
