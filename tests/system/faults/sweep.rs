//! Motions that sweep the brush through the hair in X:
//! after a STOP mid-stroke the brush stands in the hair, and whatever
//! takes it out must not drag it there faster than a STOP can stop it.
//!
//! The rig's hook (`LineFault::Hook`, docs/rig.md) is a lock of hair caught
//! on the tines by the first X move in the hair: each millimetre of X travel
//! from there pulls harder. A retract at travel feed trips at F_T and then
//! runs on by the firmware's stop distance from that feed, each millimetre
//! of it pulling harder still; the guarded withdrawal moves at its slow feed
//! and ends at the first rise of the pull.

use super::*;

/// The hook's stiffness, newtons per millimetre of X travel: a retract
/// from the engaged X reaches F_T 10 mm out, at full speed.
const HOOK_N_PER_MM: f64 = 1.0;

/// A STOP at F_T mid-stroke on the firmware, then a lock of hair hooks on
/// the brush as it is taken out of the hair. The largest pull after the
/// STOP stays within F_T plus what the stroke's own braking adds through
/// the hook (`HOOK_N_PER_MM` for each millimetre of the firmware's stop
/// distance from the stroke's feed), and the brush, held by the lock, is
/// left in the hair with the STOP latched for a person to free.
#[test]
fn on_the_real_firmware_a_brush_hooked_after_a_stop_pulls_no_more_than_f_t_and_the_strokes_braking()
{
    let _turn = util::one_at_a_time();
    let dir = run_dir("hook-grbl");
    let Some(mut config) = util::firmware_config("hook", &dir) else {
        return;
    };
    // With 5 mm segments the two-segment queue holds travel to 200 mm/s,
    // and the 30 mm retract to about 10 mm of stop; with 10 mm segments
    // (the configuration allows up to 50) it reaches 245 mm/s, where the
    // firmware runs 25-27 mm after a stop byte. The rule must hold for both.
    config.arm.segment_mm = 10.0;
    let threshold = config.session.pain_threshold_n;
    let stroke_speed = config.controller.feed_mm_per_min / 60.0;
    let bound_n =
        threshold + HOOK_N_PER_MM * (braking_mm(stroke_speed, &config) + FIRMWARE_MARGIN_MM);
    let mut h = Harness::start(config.clone(), &dir);
    let rig = ipc::publisher(h.system.node(), &ipc::RIG_COMMAND).unwrap();
    let mut stamper = Stamper::default();
    let stops = h.seen.stops.len();
    let stop = stop_mid_stroke(&mut h, &rig, &mut stamper, &config);
    assert_eq!(stop.cause, StopCause::ForceThreshold);
    // Armed after the STOP: the next X move in the hair is the way out.
    ipc::send(
        &rig,
        rig_command(&mut stamper, LineFault::Hook, HOOK_N_PER_MM, 0),
    );
    let over = h.pump_until(Duration::from_secs(300), |s| s.session_over());
    drop(rig);
    let (seen, leftovers) = h.shutdown();
    assert!(over, "the session did not end; logs in {}", dir.display());
    assert!(leftovers.is_clean(), "{leftovers:?}");
    // Every sample after the stop byte (the spike, one sample, came before it).
    let after: Vec<f64> = seen
        .forces
        .iter()
        .filter(|f| f.stamp.timestamp_ns > stop.written_ns)
        .map(|f| f.force_n.abs())
        .collect();
    let peak_n = after.iter().copied().fold(0.0, f64::max);
    let rows = read_record(&dir.join("rig-record.csv"));
    let x_travel: f64 = rows
        .iter()
        .filter(|r| r.event == "pos" && r.t_ns > stop.written_ns)
        .collect::<Vec<_>>()
        .windows(2)
        .map(|p| (p[0].x_mm - p[1].x_mm).abs())
        .sum();
    let causes: Vec<StopCause> = seen.stops[stops..].iter().map(|s| s.cause).collect();
    eprintln!(
        "hook: largest pull after the STOP {peak_n:.2} N (bound {bound_n:.2}), X travel \
         {x_travel:.2} mm, STOPs {causes:?}, last report {:?}",
        seen.reports.last().map(|r| r.outcome)
    );
    assert!(
        x_travel > 0.0,
        "the brush never moved in X after the STOP, so the hook never caught"
    );
    assert!(
        peak_n <= bound_n,
        "after the STOP the hooked lock pulled {peak_n:.2} N, more than F_T plus the \
         stroke's braking ({bound_n:.2} N); logs in {}",
        dir.display()
    );
    // The lock holds the brush: it stays in the hair, latched, for a person.
    assert_eq!(
        seen.reports.last().map(|r| r.outcome),
        Some(SessionOutcome::Stopped),
        "{:#?}",
        seen.reports
    );
    assert!(seen.safety.last().is_some_and(|s| s.latched));
    let _ = std::fs::remove_dir_all(&dir);
}
