//! The measurements of `detangle bench sensor`: how fast the sensor's one
//! parser takes each format, and how long a sample takes from the board
//! writing it to the sensor publishing it, beside baselines measured in
//! the same run.
//!
//! Throughput runs the parser alone on a stream the rig's firmware printed,
//! fed in reads of 512 bytes as the serial port hands them over; its
//! baseline only splits the same bytes into lines. The delay runs the real
//! sensor process against the rig's firmware and terminal code, driven from
//! this process so that every line's write time is known; its baseline is a
//! bare write and read through a terminal at the same rate.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use detangle_rig::error::RigError;
use detangle_rig::loadcell::Firmware;
use detangle_rig::pty::{Link, Pty};
use detangle_sensor::decode::{Decoded, Decoder};
use detangle_sensor::lines::LineSplitter;
use detangle_shared::Config;
use detangle_shared::clock::now_ns;
use detangle_shared::config::{ConfigError, SensorFormat};
use detangle_shared::ipc;
use detangle_shared::messages::{ForceSample, Role};
use detangle_shared::process::Shutdown;
use serde::Serialize;

use super::Percentiles;
use crate::launch::{self, LaunchError, Leftovers, System};
use crate::output::OutputError;

/// Why the sensor bench could not run.
#[derive(Debug, thiserror::Error)]
pub enum SensorBenchError {
    /// The bench's configuration of the sensor is not valid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The run directory could not be made.
    #[error("{}", .path.display())]
    RunDir {
        /// The folder.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The board's pseudo-terminal or its link could not be made.
    #[error(transparent)]
    Pty(#[from] RigError),
    /// The baseline's reading end of the terminal could not be opened.
    #[error("opening the terminal")]
    OpenTerminal(#[source] serialport::Error),
    /// The baseline could not read the terminal.
    #[error("reading the terminal")]
    ReadTerminal(#[source] std::io::Error),
    /// The board's end of the terminal failed.
    #[error("{what} the terminal")]
    Terminal {
        /// What was being done.
        what: &'static str,
        /// What the OS said.
        source: nix::Error,
    },
    /// The sensor process did not take the port in time.
    #[error("the sensor never opened {port}")]
    NeverOpened {
        /// `sensor.port`.
        port: String,
    },
    /// The sensor process could not be run.
    #[error(transparent)]
    Launch(#[from] LaunchError),
    /// The bench's own iceoryx2 ports could not be opened.
    #[error(transparent)]
    Ipc(#[from] ipc::IpcError),
    /// The sensor left a process or a file behind.
    #[error("the sensor left {0:?}")]
    Leftovers(Leftovers),
    /// The `--out` file could not be written.
    #[error(transparent)]
    Output(#[from] OutputError),
}

/// The error for a failure of the board's end of the terminal, for `map_err`.
fn terminal(what: &'static str) -> impl FnOnce(nix::Error) -> SensorBenchError {
    move |source| SensorBenchError::Terminal { what, source }
}

/// Every format, in the order the tables list them.
pub const FORMATS: [SensorFormat; 5] = [
    SensorFormat::Number,
    SensorFormat::Counts,
    SensorFormat::Labelled,
    SensorFormat::Csv,
    SensorFormat::Binary,
];
/// Samples in each throughput stream.
const THROUGHPUT_SAMPLES: usize = 200_000;
/// Throughput runs per format; the median is reported.
const THROUGHPUT_RUNS: usize = 5;

/// The parser's speed on one format.
#[derive(Debug, Clone, Serialize)]
pub struct Throughput {
    /// The format, or `split only` for the baseline.
    pub format: String,
    /// Samples (lines or frames) parsed per second, median of the runs.
    pub samples_per_s: f64,
    /// Bytes per sample in this format as the rig prints it.
    pub bytes_per_sample: f64,
}

/// The delay from the board writing a sample to it being taken in.
#[derive(Debug, Clone, Serialize)]
pub struct Delay {
    /// The format, or `raw pty` for the baseline.
    pub format: String,
    /// Samples per second written.
    pub rate_hz: f64,
    /// Samples written.
    pub written: usize,
    /// Samples that never arrived.
    pub lost: usize,
    /// Write → a subscriber woken by the sensor's event holds the sample
    /// (for the baseline: write → read from the terminal).
    pub write_to_received: Percentiles,
    /// Write → the sensor's read (the sample's host stamp).
    pub write_to_read: Percentiles,
    /// The sensor's read → the subscriber holding the sample.
    pub read_to_received: Percentiles,
}

/// Everything one run of the bench measured.
#[derive(Debug, Clone, Serialize)]
pub struct Figures {
    /// Parser throughput, the baseline first.
    pub throughput: Vec<Throughput>,
    /// Delay, the baseline first.
    pub delay: Vec<Delay>,
}

/// A stream of `samples` samples as the rig's firmware prints them in
/// `format` (counters where the format has them), readings around 1 N.
fn stream(config: &Config, format: SensorFormat, samples: usize) -> Vec<u8> {
    let mut config = config.clone();
    config.sensor.format = format;
    config.sensor.csv_field = 2;
    config.sensor.csv_counter_field = 1;
    let mut board = Firmware::new(&config, 0);
    let mut bytes = Vec::with_capacity(samples * 16);
    for i in 0..samples {
        let t_ns = i as u64 * 1_000_000;
        let line = board
            .sample(t_ns, 1.0 + (i % 100) as f64 * 0.01)
            .expect("no fault");
        bytes.extend_from_slice(line.bytes);
    }
    bytes
}

/// Median seconds of `runs` runs of `work`.
fn median_seconds(runs: usize, mut work: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..runs)
        .map(|_| {
            let started = Instant::now();
            work();
            started.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[runs / 2]
}

/// The parser's throughput on every format, after the split-only baseline.
pub fn throughput(config: &Config) -> Vec<Throughput> {
    let mut rows = vec![];
    let text = stream(config, SensorFormat::Number, THROUGHPUT_SAMPLES);
    let seconds = median_seconds(THROUGHPUT_RUNS, || {
        let mut splitter = LineSplitter::default();
        let mut lines = 0usize;
        for chunk in text.chunks(512) {
            splitter.feed(chunk, |_| lines += 1);
        }
        assert_eq!(lines, THROUGHPUT_SAMPLES);
    });
    rows.push(Throughput {
        format: "split only (baseline)".into(),
        samples_per_s: THROUGHPUT_SAMPLES as f64 / seconds,
        bytes_per_sample: text.len() as f64 / THROUGHPUT_SAMPLES as f64,
    });
    for format in FORMATS {
        let bytes = stream(config, format, THROUGHPUT_SAMPLES);
        let mut sensor = config.sensor.clone();
        sensor.format = format;
        sensor.csv_field = 2;
        sensor.csv_counter_field = 1;
        let seconds = median_seconds(THROUGHPUT_RUNS, || {
            let mut decoder = Decoder::new(&sensor);
            let mut readings = 0usize;
            for chunk in bytes.chunks(512) {
                decoder.feed(chunk, |d| {
                    readings += usize::from(matches!(d, Decoded::Reading(_)))
                });
            }
            assert_eq!(readings, THROUGHPUT_SAMPLES, "{format:?}");
        });
        rows.push(Throughput {
            format: format_name(format).into(),
            samples_per_s: THROUGHPUT_SAMPLES as f64 / seconds,
            bytes_per_sample: bytes.len() as f64 / THROUGHPUT_SAMPLES as f64,
        });
    }
    rows
}

/// The format's name in the configuration.
pub fn format_name(format: SensorFormat) -> &'static str {
    match format {
        SensorFormat::Number => "number",
        SensorFormat::Counts => "counts",
        SensorFormat::Labelled => "labelled",
        SensorFormat::Csv => "csv",
        SensorFormat::Binary => "binary",
    }
}

/// Writes `count` samples of `board` to `pty` at `rate_hz`, each stamped
/// just before its write, and sends the stamps to `written`.
fn write_paced(
    pty: &Pty,
    board: &mut Firmware,
    rate_hz: f64,
    count: usize,
    written: &mpsc::Sender<u64>,
) -> Result<(), SensorBenchError> {
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let start = Instant::now();
    for i in 0..count {
        let due = start + period * i as u32;
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            thread::sleep(wait);
        }
        let t = now_ns();
        let line = board.sample(t, 1.0).expect("no fault");
        let _ = written.send(t);
        pty.send(line.bytes).map_err(terminal("writing to"))?;
    }
    Ok(())
}

/// The baseline: a bare write and read through a terminal at `rate_hz`.
fn raw_pty(config: &Config, rate_hz: f64, count: usize) -> Result<Delay, SensorBenchError> {
    let pty = Pty::open("sensor.port")?;
    let mut reader = serialport::new(pty.path().to_string_lossy(), 115_200)
        .timeout(Duration::from_millis(20))
        .open_native()
        .map_err(SensorBenchError::OpenTerminal)?;
    let (sender, stamps) = mpsc::channel();
    // Lines, whatever the configured format: the baseline splits at line ends.
    let mut lines = config.clone();
    lines.sensor.format = SensorFormat::Number;
    let mut board = Firmware::new(&lines, 0);
    let mut delays = Vec::with_capacity(count);
    thread::scope(|scope| -> Result<(), SensorBenchError> {
        let writer = scope.spawn(|| write_paced(&pty, &mut board, rate_hz, count, &sender));
        let mut buffer = [0u8; 512];
        let mut splitter = LineSplitter::default();
        let deadline = Instant::now() + Duration::from_secs_f64(count as f64 / rate_hz + 5.0);
        while delays.len() < count && Instant::now() < deadline {
            match reader.read(&mut buffer) {
                Ok(n) => {
                    let read = now_ns();
                    splitter.feed(&buffer[..n], |_| {
                        if let Ok(written) = stamps.recv_timeout(Duration::from_secs(1)) {
                            delays.push(read.saturating_sub(written));
                        }
                    });
                }
                Err(e) if e.kind() == ErrorKind::TimedOut => {}
                Err(e) => return Err(SensorBenchError::ReadTerminal(e)),
            }
        }
        writer.join().expect("the writer does not panic")
    })?;
    let lost = count - delays.len();
    Ok(Delay {
        format: "raw pty (baseline)".into(),
        rate_hz,
        written: count,
        lost,
        write_to_received: Percentiles::of(&delays),
        write_to_read: Percentiles::of(&delays),
        read_to_received: Percentiles::of(&[]),
    })
}

/// Runs the real sensor process on `format` at `rate_hz` for `seconds`,
/// fed by the rig's firmware from this process.
fn sensor_delay(
    config: &Config,
    bin_dir: &Path,
    format: SensorFormat,
    rate_hz: f64,
    seconds: f64,
    shutdown: &Shutdown,
) -> Result<Delay, SensorBenchError> {
    let pid = std::process::id();
    let name = format_name(format);
    let run_dir = std::env::temp_dir().join(format!("detangle-bench-sensor-{name}-{pid}"));
    let mut config = config.clone();
    launch::isolate(&mut config, &run_dir, &format!("dtbs{name}{pid}_"));
    config.sensor.format = format;
    config.sensor.rate_hz = rate_hz;
    config.sensor.baud = 921_600;
    config.sensor.csv_field = 2;
    config.sensor.csv_counter_field = 1;
    if format.is_counts() {
        config.sensor.zero = config.rig.adc_zero_counts;
        config.sensor.scale = 1.0 / config.rig.adc_counts_per_newton;
    }
    config.validate()?;
    // This process plays the rig's load-cell board.
    config.check_rig()?;
    std::fs::create_dir_all(&run_dir).map_err(|source| SensorBenchError::RunDir {
        path: run_dir.clone(),
        source,
    })?;
    let pty = Pty::open("sensor.port")?;
    let _link = Link::create("sensor.port", &config.sensor.port, pty.path())?;
    let mut system = System::start_some(config.clone(), bin_dir, &run_dir, &[Role::Sensor])?;
    let forces = ipc::subscriber(system.node(), &ipc::FORCE)?;
    let woken = ipc::listener(system.node(), &ipc::FORCE_EVENT)?;
    system.wait_ready(Duration::from_secs(30), shutdown)?;
    let opened = Instant::now() + Duration::from_secs(10);
    while !pty.exclusive().map_err(terminal("checking who holds"))? {
        if Instant::now() > opened {
            return Err(SensorBenchError::NeverOpened {
                port: config.sensor.port.clone(),
            });
        }
        thread::sleep(Duration::from_millis(1));
    }
    // The sensor drops everything up to the first line end after it opens.
    pty.send(b"\n").map_err(terminal("writing to"))?;
    thread::sleep(Duration::from_millis(20));

    let count = (rate_hz * seconds) as usize;
    let (sender, stamps) = mpsc::channel();
    let mut board = Firmware::new(&config, 0);
    let mut pending: VecDeque<u64> = VecDeque::new();
    let (mut to_received, mut to_read, mut read_to) = (vec![], vec![], vec![]);
    let mut received = 0usize;
    thread::scope(|scope| -> Result<(), SensorBenchError> {
        let writer = scope.spawn(|| write_paced(&pty, &mut board, rate_hz, count, &sender));
        let deadline = Instant::now() + Duration::from_secs_f64(seconds + 5.0);
        while received < count && Instant::now() < deadline && !shutdown.requested() {
            let _ = woken.timed_wait(|_| {}, Duration::from_millis(10));
            let now = now_ns();
            pending.extend(stamps.try_iter());
            ipc::drain(&forces, |sample: &ForceSample| {
                received += 1;
                if let Some(written) = pending.pop_front() {
                    to_received.push(now.saturating_sub(written));
                    to_read.push(sample.stamp.timestamp_ns.saturating_sub(written));
                    read_to.push(now.saturating_sub(sample.stamp.timestamp_ns));
                }
            });
        }
        writer.join().expect("the writer does not panic")
    })?;
    drop((forces, woken));
    let leftovers = system.shutdown();
    if !leftovers.is_clean() {
        return Err(SensorBenchError::Leftovers(leftovers));
    }
    let _ = std::fs::remove_dir_all(&run_dir);
    Ok(Delay {
        format: name.into(),
        rate_hz,
        written: count,
        lost: count.saturating_sub(received),
        write_to_received: Percentiles::of(&to_received),
        write_to_read: Percentiles::of(&to_read),
        read_to_received: Percentiles::of(&read_to),
    })
}

/// The whole bench: throughput of every format, then the delay of the raw
/// terminal and of the sensor for each `(format, rate)`.
pub fn run(
    config: &Config,
    bin_dir: &Path,
    runs: &[(SensorFormat, f64)],
    seconds: f64,
    shutdown: &Shutdown,
) -> Result<Figures, SensorBenchError> {
    let throughput = throughput(config);
    let mut delay = vec![];
    for &(format, rate_hz) in runs {
        let count = (rate_hz * seconds) as usize;
        delay.push(raw_pty(config, rate_hz, count)?);
        delay.push(sensor_delay(
            config, bin_dir, format, rate_hz, seconds, shutdown,
        )?);
    }
    Ok(Figures { throughput, delay })
}

/// The figures as the tables the bench prints.
pub fn table(figures: &Figures) -> String {
    let mut out = format!(
        "sensor parser throughput, {THROUGHPUT_SAMPLES} samples per format in 512-byte reads, median of {THROUGHPUT_RUNS}\n{:<24}{:>14}{:>12}{:>14}\n",
        "format", "samples/s", "bytes each", "vs baseline"
    );
    let baseline = figures.throughput[0].samples_per_s;
    for row in &figures.throughput {
        out += &format!(
            "{:<24}{:>14.0}{:>12.1}{:>13.2}x\n",
            row.format,
            row.samples_per_s,
            row.bytes_per_sample,
            row.samples_per_s / baseline
        );
    }
    out += &format!(
        "\nsample delay, board write -> sensor publish (a subscriber woken by its event), microseconds\n{:<24}{:>8}{:>9}{:>6}{:>9}{:>9}{:>10}{:>14}\n",
        "format", "rate", "samples", "lost", "p50", "p99", "max", "p50 / pty p50"
    );
    let mut baseline_p50 = f64::NAN;
    for row in &figures.delay {
        let p = &row.write_to_received;
        let ratio = if row.read_to_received.count == 0 {
            baseline_p50 = p.p50_us;
            String::new()
        } else {
            format!("{:.2}x", p.p50_us / baseline_p50)
        };
        let line = format!(
            "{:<24}{:>6.0}Hz{:>9}{:>6}{:>9.1}{:>9.1}{:>10.1}{:>14}",
            row.format, row.rate_hz, row.written, row.lost, p.p50_us, p.p99_us, p.max_us, ratio
        );
        out += line.trim_end();
        out.push('\n');
        if row.read_to_received.count > 0 {
            for (part, p) in [
                ("  write -> sensor read", &row.write_to_read),
                ("  read -> published", &row.read_to_received),
            ] {
                out += &format!(
                    "{:<24}{:>8}{:>9}{:>6}{:>9.1}{:>9.1}{:>10.1}\n",
                    part, "", "", "", p.p50_us, p.p99_us, p.max_us
                );
            }
        }
    }
    out
}
