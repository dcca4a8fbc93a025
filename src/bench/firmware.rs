//! `detangle bench stop --arm grbl-1.1h`: the firmware's side of the stop.
//! The rig runs the real GRBL 1.1h firmware; the bench plays the
//! controller (a stroke under a renewed lease), and once the brush moves
//! down at the stroke's feed it sends a load-cell spike above F_T. The
//! watchdog and the arm bridge stop the arm as they would in a session;
//! the rig's record, whose positions are the firmware's own step trace,
//! then gives how long and how far the arm ran from the stop byte reaching
//! the firmware to its last motion.

use std::path::Path;
use std::thread;
use std::time::{Duration, Instant};

use detangle_shared::Config;
use detangle_shared::config::{MIN_RELEASE_DWELL_MS, RigArm};
use detangle_shared::ipc;
use detangle_shared::messages::{ArmPhase, BadInput, LineFault, RigCommand, Role, Stamper};
use detangle_shared::process::Shutdown;
use serde::Serialize;

use super::stop::Released;
use super::{BenchError, Stroker, progress};
use crate::launch::{LaunchError, System};

/// The firmware's configuration beside the checkout's defaults.
const FIRMWARE_CONFIG: &str = include_str!("../../deploy/rig-grbl-1.1h.toml");
/// The stroke each trip makes, machine Z millimetres: long enough to reach
/// the stroke's feed before the spike at [`SPIKE_BELOW_MM`].
const STROKE_FROM_MM: f64 = 130.0;
/// The spike is sent once the brush is below this height.
const SPIKE_BELOW_MM: f64 = 118.0;
/// After its last recorded motion, the arm must stay still this long to count as at rest.
const AT_REST: Duration = Duration::from_millis(600);

/// Middle, tail and worst of a set of measurements.
#[derive(Debug, Clone, Serialize)]
pub struct Spread {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// Largest.
    pub max: f64,
}

impl Spread {
    fn of(mut values: Vec<f64>) -> Spread {
        values.sort_by(f64::total_cmp);
        let at = |q: f64| {
            values
                .get(((values.len() as f64 - 1.0) * q).round() as usize)
                .copied()
                .unwrap_or(f64::NAN)
        };
        Spread {
            p50: at(0.5),
            p90: at(0.9),
            max: values.last().copied().unwrap_or(f64::NAN),
        }
    }
}

/// What the firmware did after the stop byte, over every trip.
#[derive(Debug, Clone, Serialize)]
pub struct FirmwareStop {
    /// Trips measured.
    pub trips: usize,
    /// The stroke's feed when the stop came, millimetres per second.
    pub speed_mm_per_s: f64,
    /// Stop byte at the firmware → its last motion, milliseconds of wall time.
    pub time_ms: Spread,
    /// How far it ran meanwhile, millimetres along its path.
    pub distance_mm: Spread,
    /// Braking alone from that feed at `$122`, `v² / 2a`, millimetres.
    pub braking_only_mm: f64,
}

/// Runs `trips` stops on the firmware with `base` plus `deploy/rig-grbl-1.1h.toml`.
pub fn run(
    base: &Config,
    bin_dir: &Path,
    trips: usize,
    shutdown: &Shutdown,
) -> Result<FirmwareStop, BenchError> {
    let firmware = Config::parse(FIRMWARE_CONFIG, "deploy/rig-grbl-1.1h.toml")
        .expect("the shipped firmware configuration is valid");
    let mut config = base.clone();
    config.rig.arm = RigArm::Grbl11h;
    config.watchdog.stale_after_ms = firmware.watchdog.stale_after_ms;
    // The shortest dwell allowed: trips follow each other quickly.
    config.watchdog.release_dwell_ms = MIN_RELEASE_DWELL_MS;
    let ((), config, run_dir) =
        super::on_the_stop_path(config, "grbl", bin_dir, shutdown, |system, config| {
            drive(system, config, trips, shutdown)
        })?;
    progress("");
    let record = super::read_record(&config)?;
    let (time_ms, distance_mm) = stops_in(&record);
    let speed = config.controller.feed_mm_per_min / 60.0;
    let _ = std::fs::remove_dir_all(&run_dir);
    Ok(FirmwareStop {
        trips: time_ms.len(),
        speed_mm_per_s: speed,
        time_ms: Spread::of(time_ms),
        distance_mm: Spread::of(distance_mm),
        braking_only_mm: speed * speed / (2.0 * config.rig.accel_mm_per_s2),
    })
}

/// One stroke and one spike per trip, each started once the last STOP is cleared.
fn drive(
    system: &System,
    config: &Config,
    trips: usize,
    shutdown: &Shutdown,
) -> Result<(), BenchError> {
    let node = system.node();
    let rig = ipc::publisher(node, &ipc::RIG_COMMAND)?;
    let clears = ipc::publisher(node, &ipc::CLEAR_REQUEST)?;
    let safety = ipc::subscriber(node, &ipc::SAFETY)?;
    let arm = ipc::subscriber(node, &ipc::ARM_STATE)?;
    let mut released = Released::new(&clears, &safety, &arm, Role::Controller);
    let mut stroker = Stroker::new(system, config)?;
    let mut rig_stamper = Stamper::default();
    let mut trip = 1;
    let mut retries = 0;
    while trip <= trips {
        if shutdown.requested() {
            return Err(LaunchError::Interrupted.into());
        }
        if let Err(why) = released.wait() {
            return Err(BenchError::NoClear { trip, why });
        }
        let stroke = (trip + retries) as u32;
        stroker.start(stroke, STROKE_FROM_MM, config);
        // Renew the lease until the brush is low enough, then spike. A
        // stroke stopped before that (host noise tripping the staleness
        // bound, say) is tried again.
        let deadline = Instant::now() + Duration::from_secs(120);
        let mut moment = None;
        while moment.is_none() {
            if Instant::now() > deadline || shutdown.requested() {
                return Err(BenchError::NoStroke { trip });
            }
            stroker.renew(stroke);
            ipc::drain(&arm, |a| {
                if a.stroke != stroke {
                    return;
                }
                match a.phase {
                    ArmPhase::Stroking if a.z_mm < SPIKE_BELOW_MM => moment = Some(true),
                    ArmPhase::Stopped | ArmPhase::Fault | ArmPhase::Idle => moment = Some(false),
                    _ => {}
                }
            });
            thread::sleep(Duration::from_millis(20));
        }
        if moment == Some(false) {
            retries += 1;
            if retries > 3 * trips + 10 {
                return Err(BenchError::NoStroke { trip });
            }
            continue;
        }
        ipc::send(
            &rig,
            RigCommand {
                stamp: rig_stamper.stamp(),
                fault: LineFault::Spike,
                force_n: 2.0 * config.session.pain_threshold_n,
                duration_ms: 0,
                bad_input: BadInput::Empty,
                wig: 0,
            },
        );
        // The arm brakes: wait until the record can show its last motion.
        thread::sleep(AT_REST * 2);
        progress(&format!("grbl-1.1h: stop, trip {trip}/{trips}"));
        trip += 1;
    }
    Ok(())
}

/// For each stop byte after a spike in the record (`rt` row with `!` or
/// `0x85`): the time to the arm's last motion after it, milliseconds, and
/// the distance run meanwhile, millimetres.
fn stops_in(record: &str) -> (Vec<f64>, Vec<f64>) {
    let rows: Vec<(u64, &str, f64, f64, &str)> = record
        .lines()
        .skip(1)
        .filter_map(|line| {
            let mut f = line.splitn(5, ',');
            Some((
                f.next()?.parse().ok()?,
                f.next()?,
                f.next()?.parse().ok()?,
                f.next()?.parse().ok()?,
                f.next().unwrap_or_default(),
            ))
        })
        .collect();
    let (mut times, mut distances) = (vec![], vec![]);
    let mut spiked = false;
    for (i, &(t, event, _, _, detail)) in rows.iter().enumerate() {
        match event {
            "spike" => spiked = true,
            "rt" if spiked && (detail == "!" || detail == "0x85") => {
                spiked = false;
                let mut last = (t, rows[i].2, rows[i].3);
                let mut distance = 0.0;
                for &(t2, event2, x, z, _) in &rows[i + 1..] {
                    if t2 > last.0 + AT_REST.as_nanos() as u64 {
                        break;
                    }
                    if event2 == "pos" && ((x - last.1).abs() > 1e-3 || (z - last.2).abs() > 1e-3) {
                        distance += ((x - last.1).powi(2) + (z - last.2).powi(2)).sqrt();
                        last = (t2, x, z);
                    }
                }
                times.push((last.0 - t) as f64 / 1e6);
                distances.push(distance);
            }
            _ => {}
        }
    }
    (times, distances)
}

/// The firmware's side of the stop, as a table.
pub fn table(stop: &FirmwareStop) -> String {
    let row = |name: &str, s: &Spread| {
        format!("{name:<44} {:>8.2} {:>8.2} {:>8.2}\n", s.p50, s.p90, s.max)
    };
    format!(
        "grbl-1.1h: stop byte at the firmware -> its last motion, {} trips from {:.0} mm/s\n\
         {:<44} {:>8} {:>8} {:>8}\n{}{}\
         braking alone from {:.0} mm/s at $122 (v^2/2a): {:.2} mm\n",
        stop.trips,
        stop.speed_mm_per_s,
        "",
        "p50",
        "p90",
        "max",
        row("time, ms (the firmware's clock runs slow)", &stop.time_ms),
        row("distance, mm", &stop.distance_mm),
        stop.speed_mm_per_s,
        stop.braking_only_mm
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stop_runs_from_its_byte_to_the_last_motion() {
        let record = "t_ns,event,x_mm,z_mm,detail\n\
                      100000000,pos,30,120,Jog\n\
                      101000000,spike,30,119.9,15\n\
                      102000000,rt,30,119.8,!\n\
                      105000000,pos,30,119.5,Jog\n\
                      110000000,pos,30,119.0,Jog\n\
                      900000000,pos,30,119.0,Idle\n\
                      950000000,rt,30,119.0,!\n";
        let (times, distances) = stops_in(record);
        assert_eq!(times, [8.0]);
        assert!((distances[0] - 0.8).abs() < 1e-9, "{distances:?}");
        let spread = Spread::of(vec![3.0, 1.0, 2.0]);
        assert_eq!((spread.p50, spread.max), (2.0, 3.0));
    }
}
