//! The benchmarks of `detangle bench`, measured on the real processes:
//! the force-to-stop path over the simulated rig ([`stop`]) and on the
//! real GRBL firmware ([`firmware`]), the operator's emergency stop
//! ([`estop`]), a watchdog frozen mid-stroke ([`freeze`]), and the sensor's parser and delay ([`sensor`]). The curl ratio's bench lives with the estimator's other
//! checks, in [`mod@crate::vision::bench`].

pub mod estop;
pub mod firmware;
pub mod franka;
pub mod freeze;
pub mod live_client;
pub mod sensor;
pub mod stop;

use std::io::IsTerminal as _;
use std::path::{Path, PathBuf};

use detangle_shared::Config;
use detangle_shared::config::{SensorFormat, WaitMode};
use detangle_shared::ipc;
use hdrhistogram::Histogram;
use serde::Serialize;

use std::time::Duration;

use detangle_shared::messages::{Lease, MotionKind, Stamper, StrokeCommand};
use detangle_shared::process::Shutdown;
use iceoryx2::port::publisher::Publisher;

use crate::launch::{self, LaunchError, System};
use crate::output::{self, OutputError};

/// Why the stop bench could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// Starting or running the processes failed.
    #[error(transparent)]
    Launch(#[from] LaunchError),
    /// An iceoryx2 port could not be opened.
    #[error(transparent)]
    Ipc(#[from] ipc::IpcError),
    /// The arm was not released between trips, [`stop::MAX_UNRELEASED`] times in a row.
    #[error(
        "trip {trip}: the arm was not released {} times in a row: {why}",
        stop::MAX_UNRELEASED
    )]
    NoClear {
        /// Which trip.
        trip: usize,
        /// Why, as the last safety state and arm state told.
        why: String,
    },
    /// The live view or its client failed (`--live`).
    #[error("the live view: {0}")]
    Live(String),
    /// The rig's record could not be read.
    #[error("reading the rig's record {}", .path.display())]
    Record {
        /// `rig.record`.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A file of the one-hop baseline (its folder, its receiver, its
    /// latencies) could not be made, started or read.
    #[error("{}", .path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// On the firmware, no stroke reached the height for its stop.
    #[error(
        "trip {trip}: the firmware's stroke never reached the height for its stop (logs in the run directory)"
    )]
    NoStroke {
        /// Which trip.
        trip: usize,
    },
    /// The `--out` file could not be written.
    #[error(transparent)]
    Output(#[from] OutputError),
}

impl BenchError {
    /// The error for an I/O failure on `path`, for `map_err`.
    fn file(path: &Path) -> impl FnOnce(std::io::Error) -> BenchError {
        let path = path.to_path_buf();
        move |source| BenchError::File { path, source }
    }
}

/// The rig's record of a bench run: what it wrote and read, when.
fn read_record(config: &Config) -> Result<String, BenchError> {
    std::fs::read_to_string(&config.rig.record).map_err(|source| BenchError::Record {
        path: PathBuf::from(&config.rig.record),
        source,
    })
}

/// Runs `drive` on the stop path's processes ([`stop::STOP_PATH`]) with
/// `config`, isolated under `name` in the temporary directory, the rig
/// recording the arm; returns what `drive` gave and the configuration run
/// (its record still there), once every process is shut down.
fn on_the_stop_path<T>(
    mut config: Config,
    name: &str,
    bin_dir: &Path,
    shutdown: &Shutdown,
    drive: impl FnOnce(&System, &Config) -> Result<T, BenchError>,
) -> Result<(T, Config, PathBuf), BenchError> {
    let pid = std::process::id();
    let run_dir = std::env::temp_dir().join(format!("detangle-bench-{name}-{pid}"));
    launch::isolate(&mut config, &run_dir, &format!("dtb{name}{pid}_"));
    config.rig.record = run_dir.join("rig-record.csv").display().to_string();
    let mut system = System::start_some(config.clone(), bin_dir, &run_dir, &stop::STOP_PATH)?;
    let result = system
        .wait_ready(Duration::from_secs(60), shutdown)
        .map_err(BenchError::from)
        .and_then(|()| drive(&system, &config));
    let leftovers = system.shutdown();
    if !leftovers.is_clean() {
        eprintln!("detangle bench {name}: processes left something behind: {leftovers:?}");
    }
    Ok((result?, config, run_dir))
}

/// The bench playing the controller: a stroke and the lease it renews.
struct Stroker {
    leases: Publisher<ipc::Service, Lease, ()>,
    commands: Publisher<ipc::Service, StrokeCommand, ()>,
    lease_stamper: Stamper,
    command_stamper: Stamper,
    lease_ns: u64,
}

impl Stroker {
    /// Publishers on `system`'s node, for leases of `controller.lease_ms`.
    fn new(system: &System, config: &Config) -> Result<Stroker, BenchError> {
        let node = system.node();
        Ok(Stroker {
            leases: ipc::publisher(node, &ipc::LEASE)?,
            commands: ipc::publisher(node, &ipc::STROKE_COMMAND)?,
            lease_stamper: Stamper::default(),
            command_stamper: Stamper::default(),
            lease_ns: (config.controller.lease_ms * 1e6) as u64,
        })
    }

    /// Renews the lease of `stroke` for `controller.lease_ms`.
    fn renew(&mut self, stroke: u32) {
        let stamp = self.lease_stamper.stamp();
        let lease = Lease {
            stamp,
            stroke,
            valid_until_ns: stamp.timestamp_ns + self.lease_ns,
        };
        ipc::send(&self.leases, lease);
    }

    /// Leases and commands `stroke`: from `from_z_mm` down to the free end
    /// at the stroke's feed.
    fn start(&mut self, stroke: u32, from_z_mm: f64, config: &Config) {
        self.renew(stroke);
        let command = StrokeCommand {
            stamp: self.command_stamper.stamp(),
            stroke,
            kind: MotionKind::Stroke,
            y_mm: 0.0,
            start_z_mm: from_z_mm,
            end_z_mm: config.session.free_end_z_mm,
            feed_mm_per_min: config.controller.feed_mm_per_min,
        };
        ipc::send(&self.commands, command);
    }
}

/// Latency percentiles of one path, microseconds.
#[derive(Debug, Clone, Serialize)]
pub struct Percentiles {
    /// How many measurements.
    pub count: u64,
    /// Median.
    pub p50_us: f64,
    /// 90th percentile.
    pub p90_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest.
    pub max_us: f64,
}

impl Percentiles {
    /// The percentiles of `nanoseconds` (all zero when there are none).
    pub fn of(nanoseconds: &[u64]) -> Percentiles {
        // 1 ns to 100 s at three significant digits.
        let mut histogram = Histogram::<u64>::new_with_bounds(1, 100_000_000_000, 3)
            .expect("these bounds are valid");
        for &ns in nanoseconds {
            histogram.saturating_record(ns.max(1));
        }
        let us = |q: f64| histogram.value_at_quantile(q) as f64 / 1000.0;
        Percentiles {
            count: histogram.len(),
            p50_us: us(0.5),
            p90_us: us(0.9),
            p99_us: us(0.99),
            p999_us: us(0.999),
            max_us: histogram.max() as f64 / 1000.0,
        }
    }
}

/// A progress line on a terminal, rewritten in place; nothing in a log.
/// An empty line clears it.
pub(crate) fn progress(line: &str) {
    if std::io::stderr().is_terminal() {
        eprint!("\r\x1b[K{line}");
    }
}

/// `detangle bench stop`: `trips` trips of the stop path in each of
/// `modes` (beside the live view and a client of it, with `live`), then,
/// given `firmware_trips`, that many stops on the real GRBL firmware; prints the tables and writes the figures as JSON to `out`.
pub fn run_stop(
    config: &Config,
    trips: usize,
    modes: &[WaitMode],
    firmware_trips: Option<usize>,
    live: bool,
    out: Option<&Path>,
) -> Result<(), BenchError> {
    let shutdown = launch::install_shutdown()?;
    let figures = stop::run(config, &launch::bin_dir()?, modes, trips, live, &shutdown)?;
    print!("{}", stop::table(&figures, trips));
    let firmware = match firmware_trips {
        Some(n) => {
            let stop = firmware::run(config, &launch::bin_dir()?, n, &shutdown)?;
            print!("{}", firmware::table(&stop));
            Some(stop)
        }
        None => None,
    };
    if let Some(path) = out {
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "wait_modes": figures,
            "firmware": firmware,
        }))
        .map_err(OutputError::from)?;
        output::write_text(path, &(text + "\n"))?;
    }
    Ok(())
}

/// `detangle bench estop`: `runs` emergency stops by `detangle stop`,
/// beside its baselines; prints the table and writes the figures as JSON to `out`.
pub fn run_estop(config: &Config, runs: usize, out: Option<&Path>) -> Result<(), BenchError> {
    let shutdown = launch::install_shutdown()?;
    let figures = estop::run(config, &launch::bin_dir()?, runs, &shutdown)?;
    print!("{}", estop::table(&figures));
    if let Some(path) = out {
        output::write_json(path, &figures)?;
    }
    Ok(())
}

/// `detangle bench freeze`: `freezes` SIGSTOPs of the watchdog mid-stroke,
/// each stop's bound in its parts; prints the table and writes the figures as JSON to `out`.
pub fn run_freeze(config: &Config, freezes: usize, out: Option<&Path>) -> Result<(), BenchError> {
    let shutdown = launch::install_shutdown()?;
    let figures = freeze::run(config, &launch::bin_dir()?, freezes, &shutdown)?;
    print!("{}", freeze::table(&figures));
    if let Some(path) = out {
        output::write_json(path, &figures)?;
    }
    Ok(())
}

/// `detangle bench franka`: `rounds` rounds of `trips` F_T stops of a
/// Franka FR3 on franky-sim mid-stroke, beside the raw one-hop baseline;
/// prints each round and the summary, and writes the figures as JSON to `out`.
pub fn run_franka(
    config: &Config,
    rounds: usize,
    trips: usize,
    out: Option<&Path>,
) -> Result<(), BenchError> {
    let shutdown = launch::install_shutdown()?;
    let figures = franka::run(config, &launch::bin_dir()?, rounds, trips, &shutdown)?;
    print!("{}", franka::table(&figures));
    if let Some(path) = out {
        output::write_json(path, &figures)?;
    }
    Ok(())
}

/// `detangle bench sensor`: the parser's throughput on every format, then
/// `seconds` of number lines at 1 kHz and of binary frames at 2 kHz
/// through the real sensor; prints the tables and writes the figures as JSON to `out`.
pub fn run_sensor(
    config: &Config,
    seconds: f64,
    out: Option<&Path>,
) -> Result<(), sensor::SensorBenchError> {
    let shutdown = launch::install_shutdown()?;
    let runs = [
        (SensorFormat::Number, 1000.0),
        (SensorFormat::Binary, 2000.0),
    ];
    let figures = sensor::run(config, &launch::bin_dir()?, &runs, seconds, &shutdown)?;
    print!("{}", sensor::table(&figures));
    if let Some(path) = out {
        output::write_json(path, &figures)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_in_microseconds() {
        let ns: Vec<u64> = (1..=1000).map(|i| i * 1000).collect();
        let p = Percentiles::of(&ns);
        assert_eq!(p.count, 1000);
        assert!((p.p50_us - 500.0).abs() < 1.0, "{p:?}");
        assert!((p.max_us - 1000.0).abs() < 1.0, "{p:?}");
    }
}
