//! System tests on a Franka FR3: franky-sim's MuJoCo simulator serving
//! libfranka's protocol to the real arm bridge (`arm.family = "franka"`),
//! the hair's pull applied at its brush (`rig.arm = "franky-sim"`,
//! docs/franka.md). Where the arm stopped is judged from the simulator's
//! own TCP positions, as the rig records them.

use std::cell::RefCell;
use std::time::Duration;

use detangle_shared::Config;
use detangle_shared::ipc;
use detangle_shared::messages::{
    BadInput, ForceSample, LineFault, RigCommand, Role, SessionOutcome, Stamper, StopCause,
};
use nix::sys::signal::Signal;

use crate::util::{self, Harness, Row, now_ns, read_record};

/// The stated margin on every stop bound, milliseconds: what a shared
/// two-core machine without real-time scheduling may add to a process's
/// wake-up, the simulator's among them.
const MARGIN_MS: f64 = 150.0;
/// How far the FR3 in franky-sim runs on once its motion has ended,
/// millimetres: it holds the joints where they were commanded, and its
/// joint controller settles within this (measured: docs/franka.md).
const SETTLE_MM: f64 = 3.0;
/// How long the simulator goes on with a motion whose commands stopped
/// before its communication reflex (franky_sim.py), milliseconds.
const COMMAND_TIMEOUT_MS: f64 = 20.0;

/// The FR3 rig's configuration, or `None` (said) where franky-sim cannot be installed.
fn franka(name: &str) -> Option<(Config, std::path::PathBuf)> {
    let dir = util::run_dir(name);
    let mut config = util::franka_config(name, &dir)?;
    // These tests judge the stops the FR3 makes, not the host's noise.
    config.watchdog.stale_after_ms = 250.0;
    Some((config, dir))
}

/// The brush's positions from `from_ns`, as the simulator reported them.
fn positions(rows: &[Row], from_ns: u64) -> Vec<&Row> {
    rows.iter()
        .filter(|r| r.event == "pos" && r.t_ns >= from_ns)
        .collect()
}

/// When the brush was at rest after `from_ns` (the first position after
/// the last one more than 0.05 mm from where it ended), and how far it
/// went from its position at `from_ns`.
fn came_to_rest(rows: &[Row], from_ns: u64) -> (u64, f64) {
    let after = positions(rows, from_ns);
    let (first, last) = (after[0], after[after.len() - 1]);
    let away =
        |r: &Row, from: &Row| ((r.x_mm - from.x_mm).powi(2) + (r.z_mm - from.z_mm).powi(2)).sqrt();
    let last_away = after.iter().rposition(|r| away(r, last) > 0.05);
    let rest_ns = last_away.map_or(first.t_ns, |i| after[(i + 1).min(after.len() - 1)].t_ns);
    let travel = after.iter().map(|r| away(r, first)).fold(0.0, f64::max);
    (rest_ns, travel)
}

/// How far the brush may go after a fault noticed within `notice_ms`, at
/// the stroke's feed, and its settling, millimetres.
fn bound_mm(config: &Config, notice_ms: f64) -> f64 {
    let speed = config.controller.feed_mm_per_min / 60.0;
    speed * (notice_ms + MARGIN_MS) / 1000.0 + SETTLE_MM
}

fn rig_command(stamper: &mut Stamper, fault: LineFault, force_n: f64) -> RigCommand {
    RigCommand {
        stamp: stamper.stamp(),
        fault,
        force_n,
        duration_ms: 0,
        bad_input: BadInput::Empty,
        wig: 0,
    }
}

/// Waits for a stroke well under way (the brush 60 mm above the stroke's
/// end, so that it outlasts the stop).
fn mid_stroke(h: &mut Harness, config: &Config) {
    let free_end = config.session.free_end_z_mm;
    assert!(
        h.pump_until(Duration::from_secs(120), |s| s.stroking()
            && s.arm.is_some_and(|a| a.z_mm > free_end + 60.0)),
        "no stroke; logs in {}",
        h.dir.display()
    );
    h.pump_for(Duration::from_millis(200));
}

#[test]
fn a_session_on_the_fr3_finishes_below_the_pain_threshold_with_both_force_sources_agreeing() {
    let _turn = util::one_at_a_time();
    let Some((config, dir)) = franka("fr3-session") else {
        return;
    };
    let (pain_n, margin_n) = (
        config.session.pain_threshold_n,
        config.franka.disagreement_n,
    );
    let mut h = Harness::start(config, &dir);
    let arm_forces = ipc::subscriber(h.system.node(), &ipc::ARM_FORCE).unwrap();
    let estimates = RefCell::new(Vec::<ForceSample>::new());
    let over = h.pump_until(Duration::from_secs(240), |s| {
        ipc::drain(&arm_forces, |f| estimates.borrow_mut().push(*f));
        s.session_over()
    });
    assert!(over, "the session did not end; logs in {}", dir.display());
    drop(arm_forces);
    let (seen, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
    let last = seen.reports.last().unwrap();
    assert_eq!(last.outcome, SessionOutcome::Finished, "{:?}", seen.reports);
    for report in &seen.reports {
        assert!(
            !report.stopped,
            "stroke {} was stopped: {report:?}",
            report.stroke
        );
        assert!(
            report.peak_force_n < pain_n,
            "stroke {} peaked at {} N",
            report.stroke,
            report.peak_force_n
        );
    }
    // Each of Franka's estimates beside the load cell's sample nearest in
    // time, while the hair pulls (the load cell above 0.3 N).
    let cells = &seen.forces;
    let mut differences: Vec<f64> = estimates
        .borrow()
        .iter()
        .filter_map(|e| {
            let at = e.stamp.timestamp_ns;
            let i = cells.partition_point(|c| c.stamp.timestamp_ns < at);
            let cell = cells.get(i)?;
            (cell.stamp.timestamp_ns.abs_diff(at) <= 2_000_000 && cell.force_n > 0.3)
                .then(|| (e.force_n - cell.force_n).abs())
        })
        .collect();
    assert!(
        differences.len() > 500,
        "only {} pairs under load",
        differences.len()
    );
    differences.sort_by(f64::total_cmp);
    let at = |q: f64| differences[((differences.len() - 1) as f64 * q) as usize];
    eprintln!(
        "Franka's estimate against the load cell under load: {} pairs, |difference| p50 {:.3} N, p99 {:.3} N, max {:.3} N (margin {margin_n} N)",
        differences.len(),
        at(0.5),
        at(0.99),
        at(1.0)
    );
    assert!(
        at(1.0) < margin_n,
        "the sources differ by up to {} N",
        at(1.0)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_ft_spike_stops_the_fr3_within_its_bound() {
    let _turn = util::one_at_a_time();
    let Some((config, dir)) = franka("fr3-spike") else {
        return;
    };
    let mut h = Harness::start(config.clone(), &dir);
    let rig = ipc::publisher(h.system.node(), &ipc::RIG_COMMAND).unwrap();
    let mut stamper = Stamper::default();
    mid_stroke(&mut h, &config);
    let stops = h.seen.stops.len();
    let sent_ns = now_ns();
    ipc::send(
        &rig,
        rig_command(
            &mut stamper,
            LineFault::Spike,
            1.5 * config.session.pain_threshold_n,
        ),
    );
    assert!(
        h.pump_until(Duration::from_secs(5), |s| s.stops.len() > stops),
        "the spike brought no StopMove; logs in {}",
        dir.display()
    );
    let stop = h.seen.stops[stops];
    assert_eq!(stop.cause, StopCause::ForceThreshold);
    h.pump_for(Duration::from_secs(1));
    drop(rig);
    let (_, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
    let rows = read_record(&dir.join("rig-record.csv"));
    let (rest_ns, travel) = came_to_rest(&rows, stop.written_ns);
    let to_stop_move_ms = (stop.written_ns - stop.trigger_ns) as f64 / 1e6;
    let to_rest_ms = rest_ns.saturating_sub(stop.written_ns) as f64 / 1e6;
    eprintln!(
        "FR3 spike: sample to StopMove {to_stop_move_ms:.2} ms (sent {:.1} ms after the command), StopMove to rest {to_rest_ms:.1} ms, travel after StopMove {travel:.2} mm",
        (stop.trigger_ns.saturating_sub(sent_ns)) as f64 / 1e6
    );
    assert!(
        to_stop_move_ms < MARGIN_MS,
        "StopMove {to_stop_move_ms} ms after the sample"
    );
    assert!(
        travel <= bound_mm(&config, 0.0),
        "the brush went {travel} mm after StopMove"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Starts a session, brings `fault` on mid-stroke, and checks from the
/// simulator's positions that the brush came to rest within the bound for
/// a fault noticed within `notice_ms`.
fn fault_leaves_the_fr3_at_rest(name: &str, fault: impl FnOnce(&mut Harness), notice_ms: f64) {
    let _turn = util::one_at_a_time();
    let Some((config, dir)) = franka(name) else {
        return;
    };
    let mut h = Harness::start(config.clone(), &dir);
    mid_stroke(&mut h, &config);
    let at_ns = now_ns();
    fault(&mut h);
    h.pump_for(Duration::from_millis(1500));
    let (_, _) = h.shutdown();
    let rows = read_record(&dir.join("rig-record.csv"));
    let (rest_ns, travel) = came_to_rest(&rows, at_ns);
    let to_rest_ms = rest_ns.saturating_sub(at_ns) as f64 / 1e6;
    let bound = bound_mm(&config, notice_ms);
    eprintln!(
        "FR3 {name}: at rest {to_rest_ms:.1} ms after the fault, {travel:.2} mm on (bound {bound:.1} mm)"
    );
    assert!(
        travel <= bound,
        "{name}: the brush went {travel} mm (bound {bound} mm); logs in {}",
        dir.display()
    );
    assert!(
        to_rest_ms <= notice_ms + MARGIN_MS + 500.0,
        "{name}: moving until {to_rest_ms} ms after the fault"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_frozen_watchdog_leaves_the_fr3_at_rest() {
    let timeout_ms = detangle_shared::config::ArmConfig::default().watchdog_timeout_ms;
    fault_leaves_the_fr3_at_rest(
        "fr3-watchdog",
        |h| h.system.signal(Role::Watchdog, Signal::SIGSTOP),
        timeout_ms,
    );
}

#[test]
fn a_killed_bridge_leaves_the_fr3_at_rest() {
    fault_leaves_the_fr3_at_rest(
        "fr3-bridge",
        |h| h.system.crash(Role::Arm),
        COMMAND_TIMEOUT_MS,
    );
}

#[test]
fn an_expired_lease_leaves_the_fr3_at_rest() {
    let lease_ms = detangle_shared::config::ControllerConfig::default().lease_ms;
    fault_leaves_the_fr3_at_rest(
        "fr3-lease",
        |h| h.system.signal(Role::Controller, Signal::SIGSTOP),
        lease_ms,
    );
}

#[test]
fn a_franka_reflex_ends_the_session_with_its_cause() {
    let _turn = util::one_at_a_time();
    let Some((config, dir)) = franka("fr3-reflex") else {
        return;
    };
    let mut h = Harness::start(config.clone(), &dir);
    let rig = ipc::publisher(h.system.node(), &ipc::RIG_COMMAND).unwrap();
    let mut stamper = Stamper::default();
    // A lock hooked at the engage pulls harder the further the brush goes
    // in X: past Franka's collision threshold (9 N) before the engage's 30
    // mm are done, and never to F_T (10 N) on the watchdog's side.
    let per_mm = (config.franka.collision_force_n + 0.4) / config.arm.engage_x_mm;
    ipc::send(&rig, rig_command(&mut stamper, LineFault::Hook, per_mm));
    let end = h.wait_for_end(Duration::from_secs(120));
    drop(rig);
    let (seen, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
    let last = end.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(last.stop_cause, StopCause::ArmReflex, "{:?}", seen.reports);
    assert!(
        seen.safety
            .iter()
            .any(|s| s.latched && s.cause == StopCause::ArmReflex),
        "the watchdog never latched the reflex"
    );
    assert!(
        seen.over_threshold.is_empty(),
        "the load cell reached F_T: {:?}",
        seen.over_threshold
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_load_cell_that_lies_is_a_stop_of_its_own() {
    let _turn = util::one_at_a_time();
    let Some((config, dir)) = franka("fr3-disagree") else {
        return;
    };
    let mut h = Harness::start(config.clone(), &dir);
    let rig = ipc::publisher(h.system.node(), &ipc::RIG_COMMAND).unwrap();
    let mut stamper = Stamper::default();
    mid_stroke(&mut h, &config);
    // A load on the load cell alone: the brush does not feel it.
    let lie_n = config.franka.disagreement_n + 2.0;
    ipc::send(&rig, rig_command(&mut stamper, LineFault::Load, lie_n));
    assert!(
        h.pump_until(Duration::from_secs(5), |s| s
            .safety
            .iter()
            .any(|s| s.latched && s.cause == StopCause::SensorsDisagree)),
        "no STOP for the disagreement; logs in {}",
        dir.display()
    );
    drop(rig);
    let (_, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
