//! `detangle bench franka`: the force-to-stop path on a Franka FR3, on
//! the real processes over the simulated rig with franky-sim as the arm
//! (deploy/rig-franky-sim.toml). A trip is a stroke under way at the
//! stroke's feed, a load-cell sample above F_T, the watchdog's latch, the
//! bridge's `StopMove`, and the brush at rest by the simulator's own TCP
//! positions. Beside it, in each round, the raw iceoryx2 one-hop baseline
//! of `bench stop`. Rounds each start the system afresh; the figures are
//! the median of the rounds' medians and their range.

use std::path::Path;
use std::thread;
use std::time::{Duration, Instant};

use detangle_shared::Config;
use detangle_shared::config::MIN_RELEASE_DWELL_MS;
use detangle_shared::ipc;
use detangle_shared::messages::{
    ArmPhase, BadInput, LineFault, RigCommand, Role, Stamper, StopCause, StopReport,
};
use detangle_shared::process::Shutdown;
use serde::Serialize;

use super::stop::{Released, raw_one_hop};
use super::{BenchError, Percentiles, Stroker, progress};
use crate::launch::LaunchError;

/// Where each trip's stroke starts, machine Z, millimetres.
const STROKE_FROM_MM: f64 = 200.0;
/// The spike comes once the brush is this far down the stroke, millimetres:
/// at the stroke's full feed, well before its end.
const SPIKE_BELOW_START_MM: f64 = 60.0;
/// Longest wait for one trip's stop report.
const STOP_TIMEOUT: Duration = Duration::from_secs(5);
/// Samples of the one-hop baseline per round.
const BASELINE_SAMPLES: usize = 2000;

/// One round's figures.
#[derive(Debug, Clone, Serialize)]
pub struct Round {
    /// Trips measured (each brought its stop report).
    pub trips: usize,
    /// Raw iceoryx2, one hop, the same payload, in this round.
    pub raw_one_hop: Percentiles,
    /// Sensor read of the sample above F_T → `StopMove` written.
    pub force_to_stop_move: Percentiles,
    /// Sensor read → the brush's last motion, by the simulator's positions.
    pub force_to_rest: Percentiles,
    /// How far the brush went after `StopMove`, millimetres (p50, max).
    pub travel_mm: (f64, f64),
}

/// Runs `rounds` rounds of `trips` trips each with `config` (the FR3 rig's).
pub fn run(
    config: &Config,
    bin_dir: &Path,
    rounds: usize,
    trips: usize,
    shutdown: &Shutdown,
) -> Result<Vec<Round>, BenchError> {
    let mut config = config.clone();
    config.watchdog.release_dwell_ms = MIN_RELEASE_DWELL_MS;
    let mut figures = Vec::new();
    for round in 1..=rounds {
        let (reports, run, run_dir) = super::on_the_stop_path(
            config.clone(),
            "franka",
            bin_dir,
            shutdown,
            |system, config| drive(system, config, round, trips, shutdown),
        )?;
        let record = super::read_record(&run)?;
        let baseline = raw_one_hop(&run, bin_dir, &run_dir, BASELINE_SAMPLES)?;
        let _ = std::fs::remove_dir_all(&run_dir);
        figures.push(round_figures(&reports, &record, &baseline));
        progress("");
        println!("{}", round_line(round, &figures[round - 1]));
    }
    Ok(figures)
}

/// One stroke per trip, each started once the last STOP is cleared, and a
/// spike once the brush is under way at the stroke's feed.
fn drive(
    system: &crate::launch::System,
    config: &Config,
    round: usize,
    trips: usize,
    shutdown: &Shutdown,
) -> Result<Vec<StopReport>, BenchError> {
    let node = system.node();
    let clears = ipc::publisher(node, &ipc::CLEAR_REQUEST)?;
    let safety = ipc::subscriber(node, &ipc::SAFETY)?;
    let arm = ipc::subscriber(node, &ipc::ARM_STATE)?;
    let reports = ipc::subscriber(node, &ipc::STOP_REPORT)?;
    let rig = ipc::publisher(node, &ipc::RIG_COMMAND)?;
    let mut released = Released::new(&clears, &safety, &arm, Role::Controller);
    let mut stroker = Stroker::new(system, config)?;
    let mut stamper = Stamper::default();
    let mut measured = Vec::new();
    let mut stroke = 0;
    while measured.len() < trips {
        if shutdown.requested() {
            return Err(LaunchError::Interrupted.into());
        }
        let trip = measured.len() + 1;
        released
            .wait()
            .map_err(|why| BenchError::NoClear { trip, why })?;
        stroke += 1;
        stroker.start(stroke, STROKE_FROM_MM, config);
        let deadline = Instant::now() + Duration::from_secs(60);
        let mut under_way = None;
        while under_way.is_none() {
            if Instant::now() > deadline || shutdown.requested() {
                return Err(BenchError::NoStroke { trip });
            }
            stroker.renew(stroke);
            ipc::drain(&arm, |a| {
                if a.stroke == stroke {
                    match a.phase {
                        ArmPhase::Stroking if a.z_mm < STROKE_FROM_MM - SPIKE_BELOW_START_MM => {
                            under_way = Some(true)
                        }
                        ArmPhase::Stopped | ArmPhase::Fault | ArmPhase::Idle => {
                            under_way = Some(false)
                        }
                        _ => {}
                    }
                }
            });
            thread::sleep(Duration::from_millis(1));
        }
        if under_way == Some(false) {
            continue;
        }
        ipc::drain(&reports, |_| {});
        let spike = RigCommand {
            stamp: stamper.stamp(),
            fault: LineFault::Spike,
            force_n: 1.5 * config.session.pain_threshold_n,
            duration_ms: 0,
            bad_input: BadInput::Empty,
            wig: 0,
        };
        ipc::send(&rig, spike);
        let deadline = Instant::now() + STOP_TIMEOUT;
        let mut report = None;
        while report.is_none() && Instant::now() < deadline {
            ipc::drain(&reports, |r| {
                if r.cause == StopCause::ForceThreshold {
                    report = report.or(Some(*r));
                }
            });
            stroker.renew(stroke);
            thread::sleep(Duration::from_micros(200));
        }
        match report {
            Some(report) => measured.push(report),
            None => eprintln!(
                "detangle bench franka: a spike brought no StopMove within {STOP_TIMEOUT:?}"
            ),
        }
        // The brush comes to rest before the next trip's clear.
        thread::sleep(Duration::from_millis(300));
        progress(&format!("round {round}: trip {trip}/{trips}"));
    }
    Ok(measured)
}

/// The brush's positions in the rig's record: (t, x, z).
fn positions(record: &str) -> Vec<(u64, f64, f64)> {
    record
        .lines()
        .skip(1)
        .filter_map(|line| {
            let mut fields = line.splitn(5, ',');
            let t = fields.next()?.parse().ok()?;
            (fields.next()? == "pos").then_some(())?;
            Some((
                t,
                fields.next()?.parse().ok()?,
                fields.next()?.parse().ok()?,
            ))
        })
        .collect()
}

/// Each report's time to rest (ns after its trigger) and travel after its
/// `StopMove` (mm), from the brush's positions.
fn to_rest(report: &StopReport, positions: &[(u64, f64, f64)]) -> Option<(u64, f64)> {
    let after: Vec<_> = positions
        .iter()
        .filter(|p| p.0 >= report.written_ns && p.0 <= report.written_ns + 300_000_000)
        .collect();
    let (first, last) = (after.first()?, after.last()?);
    let away = |p: &(u64, f64, f64), q: &(u64, f64, f64)| {
        ((p.1 - q.1).powi(2) + (p.2 - q.2).powi(2)).sqrt()
    };
    // At rest from the first position after the last one away from where
    // the brush ended (positions come every 5 ms while it moves).
    let last_away = after.iter().rposition(|p| away(p, last) > 0.05);
    let rest_ns = last_away.map_or(first.0, |i| after[(i + 1).min(after.len() - 1)].0);
    let travel = after.iter().map(|p| away(p, first)).fold(0.0, f64::max);
    Some((rest_ns.saturating_sub(report.trigger_ns), travel))
}

fn round_figures(reports: &[StopReport], record: &str, baseline: &[u64]) -> Round {
    let positions = positions(record);
    let stop_move: Vec<u64> = reports
        .iter()
        .map(|r| r.written_ns.saturating_sub(r.trigger_ns))
        .collect();
    let rests: Vec<(u64, f64)> = reports
        .iter()
        .filter_map(|r| to_rest(r, &positions))
        .collect();
    let rest_ns: Vec<u64> = rests.iter().map(|r| r.0).collect();
    let mut travel: Vec<f64> = rests.iter().map(|r| r.1).collect();
    travel.sort_by(f64::total_cmp);
    let travel_mm = match travel.as_slice() {
        [] => (0.0, 0.0),
        t => (t[t.len() / 2], t[t.len() - 1]),
    };
    Round {
        trips: reports.len(),
        raw_one_hop: Percentiles::of(baseline),
        force_to_stop_move: Percentiles::of(&stop_move),
        force_to_rest: Percentiles::of(&rest_ns),
        travel_mm,
    }
}

fn round_line(round: usize, r: &Round) -> String {
    format!(
        "round {round}: {} trips; raw one hop p50 {:.1} µs; force→StopMove p50 {:.1} µs (max {:.1}); force→rest p50 {:.1} ms (max {:.1}); travel after StopMove p50 {:.2} mm (max {:.2})",
        r.trips,
        r.raw_one_hop.p50_us,
        r.force_to_stop_move.p50_us,
        r.force_to_stop_move.max_us,
        r.force_to_rest.p50_us / 1e3,
        r.force_to_rest.max_us / 1e3,
        r.travel_mm.0,
        r.travel_mm.1,
    )
}

/// The summary: the median of the rounds' medians, and their range.
pub fn table(rounds: &[Round]) -> String {
    let summary = |name: &str, unit: &str, value: &dyn Fn(&Round) -> f64| {
        let mut values: Vec<f64> = rounds.iter().map(value).collect();
        values.sort_by(f64::total_cmp);
        let median = values[values.len() / 2];
        format!(
            "{name:<28} {median:>10.2} {unit}  ({:.2}–{:.2})\n",
            values[0],
            values[values.len() - 1]
        )
    };
    let mut out = format!(
        "Franka FR3 on franky-sim, median of {} rounds (range):\n",
        rounds.len()
    );
    out += &summary("raw iceoryx2 one hop p50", "µs", &|r| r.raw_one_hop.p50_us);
    out += &summary("force → StopMove p50", "µs", &|r| {
        r.force_to_stop_move.p50_us
    });
    out += &summary("force → StopMove / one hop", "×", &|r| {
        r.force_to_stop_move.p50_us / r.raw_one_hop.p50_us.max(1e-3)
    });
    out += &summary("force → brush at rest p50", "ms", &|r| {
        r.force_to_rest.p50_us / 1e3
    });
    out += &summary("travel after StopMove p50", "mm", &|r| r.travel_mm.0);
    out += &summary("travel after StopMove max", "mm", &|r| r.travel_mm.1);
    out
}

#[cfg(test)]
mod tests {
    use detangle_shared::messages::Stamp;

    use super::*;

    #[test]
    fn the_rest_is_the_last_motion_after_stop_move_and_the_travel_its_furthest() {
        let record = "t_ns,event,x_mm,z_mm,detail\n\
                      100,pos,30.0,150.0,Run\n\
                      200,pos,30.0,149.0,Run\n\
                      300,pos,30.0,148.5,Run\n\
                      400,spike,30.0,148.5,\n\
                      500,pos,30.0,148.49,Idle\n";
        let report = StopReport {
            stamp: Stamp::default(),
            cause: StopCause::ForceThreshold,
            trigger_ns: 150,
            latched_ns: 160,
            received_ns: 170,
            written_ns: 180,
            stop_byte: 0,
        };
        let (rest, travel) = to_rest(&report, &positions(record)).unwrap();
        assert_eq!(rest, 300 - 150);
        assert!((travel - 0.51).abs() < 1e-9);
    }
}
