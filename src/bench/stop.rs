//! `detangle bench stop` in each wait mode: the latency of the
//! force-to-stop path, measured on the real processes over the simulated
//! rig, beside a raw iceoryx2 one-hop baseline taken in the same run with
//! the same payload and wait mode.
//!
//! A trip is: the rig writes a load-cell line above F_T; the sensor reads it
//! (the trip's start, stamped on the host); the watchdog latches and rings
//! the arm bridge; the bridge's stop thread writes the stop byte (the end);
//! the rig reads it. The bench then asks the watchdog to clear (the release
//! dwell is set to zero for the bench, so trips follow each other quickly)
//! and starts the next trip.

use std::path::Path;
use std::thread;
use std::time::{Duration, Instant};

use detangle_shared::Config;
use detangle_shared::clock;
use detangle_shared::config::{IpcConfig, MIN_RELEASE_DWELL_MS, WaitMode};
use detangle_shared::ipc;
use detangle_shared::messages::{
    ArmPhase, ArmState, BadInput, ClearRequest, ForceSample, LineFault, RigCommand, Role,
    SafetyState, Stamper, StopReport,
};
use detangle_shared::process::Shutdown;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::service::port_factory::PortFactory as _;
use serde::Serialize;

use super::live_client::{LiveClient, Received};
use super::{BenchError, Percentiles, progress};
use crate::launch::{self, LaunchError, System};

/// Processes the stop path needs; the controller and camera are left out.
pub(crate) const STOP_PATH: [Role; 4] = [Role::Rig, Role::Watchdog, Role::Sensor, Role::Arm];
/// Longest wait for one trip's stop report before the bench gives up.
const TRIP_TIMEOUT: Duration = Duration::from_secs(2);

/// The figures of one wait mode.
#[derive(Debug, Clone, Serialize)]
pub struct ModeFigures {
    /// `event` or `spin`.
    pub wait_mode: String,
    /// Raw iceoryx2: one publish (and, in event mode, one notify) to one
    /// subscriber in another process, `ForceSample` payload, paced at the
    /// load cell's sample period, on an otherwise quiet machine.
    pub raw_one_hop: Percentiles,
    /// The same, measured while the stop path's processes run (the rig
    /// streaming 1 kHz samples through sensor and watchdog), so that it
    /// wakes on a machine as busy as the trips do.
    pub raw_one_hop_loaded: Percentiles,
    /// Sensor read of the sample at or above F_T → arm bridge writing the stop byte.
    pub force_to_stop: Percentiles,
    /// The first hop of that path: sensor read → watchdog publishing the STOP.
    pub sensor_to_latch: Percentiles,
    /// The second: watchdog publishing the STOP → arm bridge writing the byte.
    pub latch_to_write: Percentiles,
    /// Its delivery: watchdog publishing → the arm bridge's stop thread receiving.
    pub latch_to_receive: Percentiles,
    /// Its rest: the stop thread receiving → writing the byte.
    pub receive_to_write: Percentiles,
    /// Rig writing that line → rig reading the stop byte.
    pub rig_to_rig: Percentiles,
    /// `force_to_stop.p50 / raw_one_hop.p50`; the target is at most 3.
    pub p50_ratio: f64,
    /// `force_to_stop.p50 / raw_one_hop_loaded.p50`.
    pub p50_ratio_loaded: f64,
    /// Trips whose spike brought no stop report within two seconds.
    pub missed_trips: usize,
    /// Trips skipped because the arm was not released before them (each
    /// is printed with the reason as it happens).
    pub skipped_trips: usize,
    /// With `--live`: what the Foxglove client subscribed to everything
    /// took in from the live view while the trips ran.
    pub live_client: Option<Received>,
}

/// Trips in a row whose release may fail (each is reported and skipped)
/// before the bench gives up.
pub const MAX_UNRELEASED: usize = 10;

/// Runs the whole bench for each of `modes`: the baseline, then the trips;
/// with `live`, the live view runs beside the stop path with one client
/// subscribed to everything it serves.
pub fn run(
    base: &Config,
    bin_dir: &Path,
    modes: &[WaitMode],
    trips: usize,
    live: bool,
    shutdown: &Shutdown,
) -> Result<Vec<ModeFigures>, BenchError> {
    let mut figures = vec![];
    for &mode in modes {
        let name = mode_name(mode);
        let pid = std::process::id();
        let run_dir = std::env::temp_dir().join(format!("detangle-bench-{name}-{pid}"));
        let mut config = base.clone();
        launch::isolate(&mut config, &run_dir, &format!("dtb{name}{pid}_"));
        config.ipc.wait_mode = mode;
        // The shortest dwell allowed: trips follow each other quickly.
        config.watchdog.release_dwell_ms = MIN_RELEASE_DWELL_MS;
        config.rig.record = run_dir.join("rig-record.csv").display().to_string();
        let live_port = live.then(free_port).transpose()?;
        if let Some(port) = live_port {
            config.live.bind = format!("127.0.0.1:{port}");
        }

        progress(&format!("{name}: raw iceoryx2 one hop, {trips} samples"));
        let raw = raw_one_hop(&config, bin_dir, &run_dir, trips)?;
        let Trips {
            reports,
            skipped,
            rig_to_rig,
            raw_loaded,
            live_client,
        } = stop_trips(&config, bin_dir, &run_dir, trips, live_port, shutdown)?;
        let missed_trips = trips - skipped - reports.len();
        let span = |from: fn(&StopReport) -> u64, to: fn(&StopReport) -> u64| {
            let ns: Vec<u64> = reports
                .iter()
                .map(|r| to(r).saturating_sub(from(r)))
                .collect();
            Percentiles::of(&ns)
        };
        let raw = Percentiles::of(&raw);
        let loaded = Percentiles::of(&raw_loaded);
        let force_to_stop = span(|r| r.trigger_ns, |r| r.written_ns);
        let sensor_to_latch = span(|r| r.trigger_ns, |r| r.latched_ns);
        let latch_to_write = span(|r| r.latched_ns, |r| r.written_ns);
        let latch_to_receive = span(|r| r.latched_ns, |r| r.received_ns);
        let receive_to_write = span(|r| r.received_ns, |r| r.written_ns);
        let p50_ratio = force_to_stop.p50_us / raw.p50_us;
        let p50_ratio_loaded = force_to_stop.p50_us / loaded.p50_us;
        figures.push(ModeFigures {
            wait_mode: name.to_string(),
            raw_one_hop: raw,
            raw_one_hop_loaded: loaded,
            force_to_stop,
            sensor_to_latch,
            latch_to_write,
            latch_to_receive,
            receive_to_write,
            rig_to_rig: Percentiles::of(&rig_to_rig),
            p50_ratio,
            p50_ratio_loaded,
            missed_trips,
            skipped_trips: skipped,
            live_client,
        });
        let _ = std::fs::remove_dir_all(&run_dir);
        progress("");
    }
    Ok(figures)
}

fn mode_name(mode: WaitMode) -> &'static str {
    match mode {
        WaitMode::Event => "event",
        WaitMode::Spin => "spin",
    }
}

/// The baseline: `samples` force samples from this process to a receiver
/// process (this binary again, as `bench hop-receiver`), which waits as the
/// watchdog waits in `mode`. Samples are paced at the load cell's period, so
/// the receiver wakes from the same idle the watchdog wakes from.
pub(crate) fn raw_one_hop(
    config: &Config,
    bin_dir: &Path,
    run_dir: &Path,
    samples: usize,
) -> Result<Vec<u64>, BenchError> {
    let ipc_config = IpcConfig {
        wait_mode: config.ipc.wait_mode,
        ..IpcConfig::private(&format!("{}hop_", config.ipc.prefix))
    };
    let node = ipc::node(&ipc_config, "detangle-bench-hop")?;
    let service = ipc::open(&node, &ipc::FORCE)?;
    let publisher = ipc::publisher(&node, &ipc::FORCE)?;
    let notifier = ipc::notifier(&node, &ipc::FORCE_EVENT)?;
    std::fs::create_dir_all(run_dir).map_err(BenchError::file(run_dir))?;
    let out = run_dir.join("one-hop.txt");
    let receiver_binary = bin_dir.join("detangle");
    let mut receiver = std::process::Command::new(&receiver_binary)
        .args([
            "bench",
            "hop-receiver",
            "--prefix",
            &ipc_config.prefix,
            "--root-path",
        ])
        .arg(&ipc_config.root_path)
        .args([
            "--mode",
            mode_name(ipc_config.wait_mode),
            "--samples",
            &samples.to_string(),
            "--out",
        ])
        .arg(&out)
        .spawn()
        .map_err(BenchError::file(&receiver_binary))?;
    let pacing = Duration::from_secs_f64(1.0 / config.sensor.rate_hz);
    let connect_deadline = Instant::now() + Duration::from_secs(10);
    while service.dynamic_config().number_of_subscribers() == 0 && Instant::now() < connect_deadline
    {
        thread::sleep(Duration::from_millis(1));
    }
    thread::sleep(Duration::from_millis(50));
    let mut stamper = Stamper::default();
    for _ in 0..samples {
        let sample = ForceSample::new(stamper.stamp(), 12.0);
        ipc::send(&publisher, sample);
        if ipc_config.wait_mode == WaitMode::Event {
            ipc::notify(&notifier);
        }
        thread::sleep(pacing);
    }
    let _ = receiver.wait();
    drop((publisher, notifier, service, node));
    // SAFETY: both processes of this private instance are gone.
    let _ = unsafe { ipc::remove_instance(&ipc_config) };
    let text = std::fs::read_to_string(&out).map_err(BenchError::file(&out))?;
    Ok(text.lines().filter_map(|l| l.parse().ok()).collect())
}

/// The receiving end of the baseline, run as its own process: takes
/// `samples` force samples, waiting as the watchdog waits in `mode`, and
/// writes each one's latency (nanoseconds, one per line) to `out`.
pub fn hop_receiver(ipc_config: &IpcConfig, samples: usize, out: &Path) -> Result<(), BenchError> {
    let node = ipc::node(ipc_config, "detangle-bench-hop-receiver")?;
    let subscriber = ipc::subscriber(&node, &ipc::FORCE)?;
    let listener = ipc::listener(&node, &ipc::FORCE_EVENT)?;
    let mut latencies = Vec::with_capacity(samples);
    let mut last_heard = Instant::now();
    while latencies.len() < samples && last_heard.elapsed() < Duration::from_secs(5) {
        if ipc_config.wait_mode == WaitMode::Event {
            let _ = listener.timed_wait(|_| {}, Duration::from_millis(100));
        }
        while let Ok(Some(sample)) = subscriber.receive() {
            latencies.push(clock::since_ns(sample.payload().stamp.timestamp_ns));
            last_heard = Instant::now();
        }
        if ipc_config.wait_mode == WaitMode::Spin {
            std::hint::spin_loop();
            thread::yield_now();
        }
    }
    let text: String = latencies.iter().map(|ns| format!("{ns}\n")).collect();
    std::fs::write(out, text).map_err(BenchError::file(out))
}

/// What one run of the real stop path measured.
struct Trips {
    /// The arm bridge's stop report of each trip.
    reports: Vec<StopReport>,
    /// Trips skipped, the arm not released before them.
    skipped: usize,
    /// Rig line written → stop byte read, from the rig's record, nanoseconds.
    rig_to_rig: Vec<u64>,
    /// The one-hop baseline measured while the processes ran, nanoseconds.
    raw_loaded: Vec<u64>,
    /// What the live view's client took in, when it ran.
    live_client: Option<Received>,
}

/// A loopback port nobody listens on now, for the live view.
fn free_port() -> Result<u16, BenchError> {
    let io = |e| BenchError::Live(format!("no free port on loopback: {e}"));
    let listener = std::net::TcpListener::bind("127.0.0.1:0").map_err(io)?;
    Ok(listener.local_addr().map_err(io)?.port())
}

/// The real stop path, `trips` times, and the one-hop baseline measured
/// beside its running processes before the first trip; with `live_port`,
/// the live view beside them, serving one client everything.
fn stop_trips(
    config: &Config,
    bin_dir: &Path,
    run_dir: &Path,
    trips: usize,
    live_port: Option<u16>,
    shutdown: &Shutdown,
) -> Result<Trips, BenchError> {
    let mut roles = STOP_PATH.to_vec();
    if live_port.is_some() {
        roles.push(Role::Live);
    }
    let mut system = System::start_some(config.clone(), bin_dir, run_dir, &roles)?;
    let loaded = system
        .wait_ready(Duration::from_secs(30), shutdown)
        .map_err(BenchError::from)
        .and_then(|()| {
            progress(&format!(
                "raw iceoryx2 one hop beside the running processes, {trips} samples"
            ));
            raw_one_hop(config, bin_dir, run_dir, trips)
        });
    let client = loaded.and_then(|loaded| {
        let client = live_port
            .map(|port| LiveClient::subscribe_all(port, Duration::from_secs(30)))
            .transpose()
            .map_err(BenchError::Live)?;
        Ok((loaded, client))
    });
    let result = client.and_then(|(loaded, client)| {
        let trips = drive_trips(&mut system, config, run_dir, trips, shutdown)?;
        let received = client
            .map(LiveClient::finish)
            .transpose()
            .map_err(BenchError::Live)?;
        Ok((trips, loaded, received))
    });
    let leftovers = system.shutdown();
    if !leftovers.is_clean() {
        eprintln!("detangle bench stop: processes left something behind: {leftovers:?}");
    }
    let ((reports, skipped), raw_loaded, live_client) = result?;
    let record = super::read_record(config)?;
    Ok(Trips {
        reports,
        skipped,
        rig_to_rig: rig_to_rig(&record),
        raw_loaded,
        live_client,
    })
}

fn drive_trips(
    system: &mut System,
    config: &Config,
    run_dir: &Path,
    trips: usize,
    shutdown: &Shutdown,
) -> Result<(Vec<StopReport>, usize), BenchError> {
    let node = system.node();
    let rig = ipc::publisher(node, &ipc::RIG_COMMAND)?;
    let clears = ipc::publisher(node, &ipc::CLEAR_REQUEST)?;
    let safety = ipc::subscriber(node, &ipc::SAFETY)?;
    let stops = ipc::subscriber(node, &ipc::STOP_REPORT)?;
    let arm = ipc::subscriber(node, &ipc::ARM_STATE)?;
    let mut released = Released::new(&clears, &safety, &arm, Role::Controller);
    let mut rig_stamper = Stamper::default();
    let mut reports = Vec::with_capacity(trips);
    let spike_n = 2.0 * config.session.pain_threshold_n;
    let mode = mode_name(config.ipc.wait_mode);
    let (mut skipped, mut in_a_row) = (0, 0);
    for trip in 1..=trips {
        if shutdown.requested() {
            return Err(LaunchError::Interrupted.into());
        }
        // Clear the STOP left by the previous trip (or the watchdog's start),
        // and wait until the arm bridge has released too: a bridge still
        // stopped (say, for a watchdog it did not hear in time) has nothing
        // to stop, and the trip would measure nothing. Such a trip is
        // reported and skipped.
        if let Err(why) = released.wait() {
            skipped += 1;
            in_a_row += 1;
            eprintln!(
                "detangle bench stop: trip {trip} ({mode}) skipped: {why}; logs in {}",
                run_dir.display()
            );
            if in_a_row >= MAX_UNRELEASED {
                return Err(BenchError::NoClear { trip, why });
            }
            continue;
        }
        in_a_row = 0;
        ipc::drain(&stops, |_| {});
        let command = RigCommand {
            stamp: rig_stamper.stamp(),
            fault: LineFault::Spike,
            force_n: spike_n,
            duration_ms: 0,
            bad_input: BadInput::Empty,
            wig: 0,
        };
        ipc::send(&rig, command);
        let deadline = Instant::now() + TRIP_TIMEOUT;
        loop {
            if let Ok(Some(report)) = stops.receive() {
                reports.push(*report.payload());
                break;
            }
            if Instant::now() > deadline {
                eprintln!(
                    "detangle bench stop: trip {trip} ({mode}): no stop report within {TRIP_TIMEOUT:?}; logs in {}",
                    run_dir.display()
                );
                break;
            }
            thread::sleep(Duration::from_micros(100));
        }
        if trip % 500 == 0 {
            progress(&format!("{mode}: stop path, trip {trip}/{trips}"));
        }
    }
    Ok((reports, skipped))
}

/// Asks the watchdog to clear until it has, and waits until the arm bridge
/// reports the arm at rest.
pub(crate) struct Released<'a> {
    clears: &'a Publisher<ipc::Service, ClearRequest, ()>,
    safety: &'a Subscriber<ipc::Service, SafetyState, ()>,
    arm: &'a Subscriber<ipc::Service, ArmState, ()>,
    requester: Role,
    stamper: Stamper,
    latest: Option<SafetyState>,
    phase: Option<ArmPhase>,
}

impl<'a> Released<'a> {
    /// Clears through `clears` as `requester` (the operator's stop is
    /// cleared for the operator only), judged from `safety` and `arm`.
    pub fn new(
        clears: &'a Publisher<ipc::Service, ClearRequest, ()>,
        safety: &'a Subscriber<ipc::Service, SafetyState, ()>,
        arm: &'a Subscriber<ipc::Service, ArmState, ()>,
        requester: Role,
    ) -> Self {
        Released {
            clears,
            safety,
            arm,
            requester,
            stamper: Stamper::default(),
            latest: None,
            phase: None,
        }
    }

    /// Returns once released and at rest; after 10 s, why not: the
    /// watchdog's last refusal, or the arm bridge's phase.
    pub fn wait(&mut self) -> Result<(), String> {
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut asked = Instant::now() - Duration::from_secs(1);
        loop {
            ipc::drain(self.safety, |s| self.latest = Some(*s));
            ipc::drain(self.arm, |a| self.phase = Some(a.phase));
            let released = self.latest.is_some_and(|s| !s.latched);
            // Idle, or a motion that ended in a fault (the firmware refused
            // a line garbled on its way): either way the arm is at rest.
            if released && matches!(self.phase, Some(ArmPhase::Idle | ArmPhase::Fault)) {
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(match self.latest {
                    None => "no safety state from the watchdog".to_string(),
                    Some(s) if s.latched => format!(
                        "the watchdog kept its STOP ({}): {}",
                        s.cause.describe(),
                        s.clear_refusal.describe()
                    ),
                    Some(_) => format!(
                        "the watchdog cleared, but the arm bridge stayed {:?}",
                        self.phase
                    ),
                });
            }
            if !released && asked.elapsed() > Duration::from_millis(20) {
                let request = ClearRequest {
                    stamp: self.stamper.stamp(),
                    requester: self.requester,
                    withdraw: false,
                };
                ipc::send(self.clears, request);
                asked = Instant::now();
            }
            thread::sleep(Duration::from_micros(200));
        }
    }
}

/// Pairs each `spike` row of the rig's record with the next stop byte the
/// rig received (`rt` row), nanoseconds apart.
fn rig_to_rig(record: &str) -> Vec<u64> {
    let mut latencies = vec![];
    let mut spike_at: Option<u64> = None;
    for line in record.lines().skip(1) {
        let mut fields = line.splitn(5, ',');
        let (Some(t), Some(event)) = (fields.next(), fields.next()) else {
            continue;
        };
        let Ok(t) = t.parse::<u64>() else { continue };
        let detail = fields.nth(2).unwrap_or_default();
        match event {
            "spike" => spike_at = Some(t),
            "rt" if detail == "0x85" || detail == "!" => {
                if let Some(spike) = spike_at.take() {
                    latencies.push(t.saturating_sub(spike));
                }
            }
            _ => {}
        }
    }
    latencies
}

/// The figures as the table the bench prints.
pub fn table(figures: &[ModeFigures], trips: usize) -> String {
    let mut out = format!(
        "force-to-stop latency, {trips} trips per wait mode, microseconds\n\
         {:<6} {:<42} {:>8} {:>8} {:>8} {:>8} {:>9}\n",
        "mode", "path", "p50", "p90", "p99", "p99.9", "max"
    );
    for f in figures {
        for (path, p) in [
            ("raw iceoryx2 one hop, quiet (baseline)", &f.raw_one_hop),
            (
                "raw iceoryx2 one hop, processes running",
                &f.raw_one_hop_loaded,
            ),
            ("force-to-stop: sensor read -> stop byte", &f.force_to_stop),
            ("  hop 1: sensor read -> watchdog STOP", &f.sensor_to_latch),
            ("  hop 2: watchdog STOP -> stop byte", &f.latch_to_write),
            ("    delivery: STOP -> stop thread", &f.latch_to_receive),
            ("    stop thread -> byte written", &f.receive_to_write),
            ("rig-to-rig: line written -> byte read", &f.rig_to_rig),
        ] {
            out += &format!(
                "{:<6} {:<42} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>9.1}\n",
                f.wait_mode, path, p.p50_us, p.p90_us, p.p99_us, p.p999_us, p.max_us
            );
        }
        let verdict = |ratio: f64| if ratio <= 3.0 { "met" } else { "NOT met" };
        out += &format!(
            "{:<6} force-to-stop p50 / one-hop p50: {:.2} quiet ({}), {:.2} processes running ({}); target <= 3; trips without a stop report: {}; skipped, the arm not released: {}\n",
            f.wait_mode,
            f.p50_ratio,
            verdict(f.p50_ratio),
            f.p50_ratio_loaded,
            verdict(f.p50_ratio_loaded),
            f.missed_trips,
            f.skipped_trips
        );
        if let Some(live) = &f.live_client {
            out += &format!(
                "{:<6} live view running: its client subscribed to {} channels and read {} messages ({:.1} MB) during the trips\n",
                f.wait_mode,
                live.channels,
                live.messages,
                live.bytes as f64 / 1e6
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spikes_pair_with_the_next_stop_byte() {
        let record = "t_ns,event,x_mm,z_mm,detail\n\
                      100,spike,0,0,\n\
                      150,pos,0,0,Idle\n\
                      180,rt,0,0,0x85\n\
                      190,rt,0,0,0x85\n\
                      300,spike,0,0,\n\
                      420,rt,0,0,!\n";
        assert_eq!(rig_to_rig(record), vec![80, 120]);
    }
}
