//! `detangle bench freeze`: the frozen watchdog's bound. The bench plays
//! the controller (a stroke under a renewed lease) and, once the brush
//! moves down at the stroke's feed, freezes the watchdog with SIGSTOP, as
//! the fault suite does. The arm bridge's stop thread counts the silence
//! from the stamp of the watchdog's last state and writes the stop byte
//! when `arm.watchdog_timeout_ms` has passed; the bench then thaws the
//! watchdog, clears its STOP and goes again.
//!
//! Each freeze gives the parts of the bound: the timeout (from the last
//! state's stamp to the moment the silence begins), the stop thread's
//! wake-up after that moment, to the write of the byte (the bridge's own
//! report), and the byte on the wire (the write to the rig reading it, from
//! the rig's record); and, for the reader, the SIGSTOP to the byte, which
//! is the timeout less the age of the last state when the watchdog froze.

use std::path::Path;
use std::thread;
use std::time::{Duration, Instant};

use detangle_shared::Config;
use detangle_shared::clock;
use detangle_shared::config::MIN_RELEASE_DWELL_MS;
use detangle_shared::ipc;
use detangle_shared::messages::{ArmPhase, Role, StopCause, StopReport};
use detangle_shared::process::Shutdown;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde::Serialize;

use super::stop::Released;
use super::{BenchError, Percentiles, Stroker, progress};
use crate::launch::{LaunchError, System};

/// The stroke each freeze interrupts, machine Z millimetres, from up here
/// down to the free end.
const STROKE_FROM_MM: f64 = 130.0;
/// Longest wait for the bridge's report of a freeze's stop.
const STOP_TIMEOUT: Duration = Duration::from_secs(5);

/// What the bench measured over every freeze, each part of the bound.
#[derive(Debug, Clone, Serialize)]
pub struct FreezeFigures {
    /// Freezes measured (each brought its stop report).
    pub freezes: usize,
    /// `arm.watchdog_timeout_ms`, milliseconds.
    pub timeout_ms: f64,
    /// SIGSTOP → the stop byte written.
    pub sigstop_to_stop: Percentiles,
    /// The last state's stamp → the stop byte written: the timeout and the wake-up.
    pub last_state_to_stop: Percentiles,
    /// The silence's start (last stamp + timeout) → the stop byte written:
    /// the stop thread's wake-up and its write.
    pub wake_up: Percentiles,
    /// The stop byte written → the rig reading it: the byte on the wire.
    pub wire: Percentiles,
    /// The bound that held, milliseconds: the timeout, plus the largest
    /// wake-up and the largest wire time measured.
    pub bound_ms: f64,
    /// Freezes whose stop report never came.
    pub missed: usize,
}

/// One freeze: when the watchdog was stopped, and the bridge's report.
struct Freeze {
    sigstop_ns: u64,
    report: StopReport,
}

/// Runs `freezes` freezes of the watchdog mid-stroke with `base`.
pub fn run(
    base: &Config,
    bin_dir: &Path,
    freezes: usize,
    shutdown: &Shutdown,
) -> Result<FreezeFigures, BenchError> {
    let mut config = base.clone();
    // The shortest dwell allowed: freezes follow each other quickly.
    config.watchdog.release_dwell_ms = MIN_RELEASE_DWELL_MS;
    let ((measured, missed), config, run_dir) =
        super::on_the_stop_path(config, "freeze", bin_dir, shutdown, |system, config| {
            drive(system, config, freezes, shutdown)
        })?;
    progress("");
    let record = super::read_record(&config)?;
    let _ = std::fs::remove_dir_all(&run_dir);
    Ok(figures(&config, &measured, missed, &record))
}

/// The figures of `measured`, with the rig's `record` for the wire.
fn figures(config: &Config, measured: &[Freeze], missed: usize, record: &str) -> FreezeFigures {
    let timeout_ns = (config.arm.watchdog_timeout_ms * 1e6) as u64;
    let span = |from: &dyn Fn(&Freeze) -> u64| {
        let ns: Vec<u64> = measured
            .iter()
            .map(|f| f.report.written_ns.saturating_sub(from(f)))
            .collect();
        Percentiles::of(&ns)
    };
    // The report's trigger is the last stamp plus the timeout.
    let wake_up = span(&|f| f.report.trigger_ns);
    let arrivals = stop_bytes_in(record);
    let wire_ns: Vec<u64> = measured
        .iter()
        .filter_map(|f| {
            arrivals
                .iter()
                .find(|&&t| t >= f.report.written_ns)
                .map(|t| t - f.report.written_ns)
        })
        .collect();
    let wire = Percentiles::of(&wire_ns);
    FreezeFigures {
        freezes: measured.len(),
        timeout_ms: config.arm.watchdog_timeout_ms,
        sigstop_to_stop: span(&|f| f.sigstop_ns),
        last_state_to_stop: span(&|f| f.report.trigger_ns.saturating_sub(timeout_ns)),
        bound_ms: config.arm.watchdog_timeout_ms + (wake_up.max_us + wire.max_us) / 1e3,
        wake_up,
        wire,
        missed,
    }
}

/// One stroke per freeze, each started once the last STOP is cleared; the
/// watchdog frozen as soon as the arm reports the stroke under way.
fn drive(
    system: &System,
    config: &Config,
    freezes: usize,
    shutdown: &Shutdown,
) -> Result<(Vec<Freeze>, usize), BenchError> {
    let node = system.node();
    let watchdog = Pid::from_raw(system.pid(Role::Watchdog).expect("the watchdog runs") as i32);
    let clears = ipc::publisher(node, &ipc::CLEAR_REQUEST)?;
    let safety = ipc::subscriber(node, &ipc::SAFETY)?;
    let arm = ipc::subscriber(node, &ipc::ARM_STATE)?;
    let reports = ipc::subscriber(node, &ipc::STOP_REPORT)?;
    let mut released = Released::new(&clears, &safety, &arm, Role::Controller);
    let mut stroker = Stroker::new(system, config)?;
    let mut measured = vec![];
    let mut missed = 0;
    let mut stroke = 0;
    while measured.len() + missed < freezes {
        if shutdown.requested() {
            return Err(LaunchError::Interrupted.into());
        }
        let trip = measured.len() + missed + 1;
        released
            .wait()
            .map_err(|why| BenchError::NoClear { trip, why })?;
        stroke += 1;
        stroker.start(stroke, STROKE_FROM_MM, config);
        // Renew the lease until the stroke is under way; a stroke stopped
        // before (host noise tripping a bound) is tried again.
        let deadline = Instant::now() + Duration::from_secs(120);
        let mut under_way = None;
        while under_way.is_none() {
            if Instant::now() > deadline || shutdown.requested() {
                return Err(BenchError::NoStroke { trip });
            }
            stroker.renew(stroke);
            ipc::drain(&arm, |a| {
                if a.stroke == stroke {
                    match a.phase {
                        ArmPhase::Stroking => under_way = Some(true),
                        ArmPhase::Stopped | ArmPhase::Fault | ArmPhase::Idle => {
                            under_way = Some(false)
                        }
                        _ => {}
                    }
                }
            });
            thread::sleep(Duration::from_millis(5));
        }
        if under_way == Some(false) {
            continue;
        }
        ipc::drain(&reports, |_| {});
        let sigstop_ns = clock::now_ns();
        let _ = kill(watchdog, Signal::SIGSTOP);
        let report = silent_stop(&reports, sigstop_ns, &mut || stroker.renew(stroke));
        let _ = kill(watchdog, Signal::SIGCONT);
        match report {
            Some(report) => measured.push(Freeze { sigstop_ns, report }),
            None => missed += 1,
        }
        progress(&format!("freeze {trip}/{freezes}"));
    }
    Ok((measured, missed))
}

/// The bridge's report of the silence's stop after `after_ns`, within
/// [`STOP_TIMEOUT`]; the lease is renewed meanwhile, as a live controller
/// would, so that only the silence stops the arm.
fn silent_stop(
    reports: &iceoryx2::port::subscriber::Subscriber<ipc::Service, StopReport, ()>,
    after_ns: u64,
    renew: &mut dyn FnMut(),
) -> Option<StopReport> {
    let deadline = Instant::now() + STOP_TIMEOUT;
    while Instant::now() < deadline {
        let mut found = None;
        ipc::drain(reports, |r| {
            if r.cause == StopCause::WatchdogSilent && r.written_ns >= after_ns {
                found = found.or(Some(*r));
            }
        });
        if found.is_some() {
            return found;
        }
        renew();
        thread::sleep(Duration::from_micros(200));
    }
    eprintln!(
        "detangle bench freeze: no stop report for a frozen watchdog within {STOP_TIMEOUT:?}"
    );
    None
}

/// The times the rig read a stop byte (`rt` rows with `!` or `0x85`).
fn stop_bytes_in(record: &str) -> Vec<u64> {
    record
        .lines()
        .skip(1)
        .filter_map(|line| {
            let mut fields = line.splitn(5, ',');
            let t = fields.next()?.parse().ok()?;
            let event = fields.next()?;
            let detail = fields.nth(2)?;
            (event == "rt" && (detail == "!" || detail == "0x85")).then_some(t)
        })
        .collect()
}

/// The figures as a table, in milliseconds.
pub fn table(f: &FreezeFigures) -> String {
    let row = |name: &str, p: &Percentiles| {
        format!(
            "{name:<52} {:>8.3} {:>8.3} {:>8.3}\n",
            p.p50_us / 1e3,
            p.p90_us / 1e3,
            p.max_us / 1e3
        )
    };
    let mut out = format!(
        "frozen watchdog, {} freezes mid-stroke, milliseconds   {:>8} {:>8} {:>8}\n",
        f.freezes, "p50", "p90", "max"
    );
    out += &row("SIGSTOP -> stop byte", &f.sigstop_to_stop);
    out += &row("last state's stamp -> stop byte", &f.last_state_to_stop);
    out += &row(
        "  silence begins (stamp + timeout) -> stop byte",
        &f.wake_up,
    );
    out += &row("stop byte written -> read by the rig", &f.wire);
    out += &format!(
        "bound: timeout {:.1} ms + wake-up {:.3} ms + wire {:.3} ms = {:.3} ms from the last state's stamp\n",
        f.timeout_ms,
        f.wake_up.max_us / 1e3,
        f.wire.max_us / 1e3,
        f.bound_ms
    );
    if f.missed > 0 {
        out += &format!("{} freezes brought no stop report\n", f.missed);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rigs_stop_bytes_are_read_from_its_record() {
        let record = "t_ns,event,x_mm,z_mm,detail\n\
                      100,pos,30,120,Jog\n\
                      200,rt,30,119.8,!\n\
                      300,line,30,119.8,$J=G90 Z1 F6000\n\
                      400,rt,30,119.8,~\n\
                      500,rt,30,119.8,0x85\n";
        assert_eq!(stop_bytes_in(record), [200, 500]);
    }
}
