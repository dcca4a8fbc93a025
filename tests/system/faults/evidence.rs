//! What the watchdog must have seen before it lets the arm move, on the
//! real firmware: a restarted watchdog on a load
//! cell frozen before it started, a board that counts on while its reading
//! is frozen, and a withdrawal stopped by a rising pull, which no restart
//! may try again.

use std::time::Duration;

use detangle::launch::LaunchError;
use detangle::operate::{self, Bus, Start};
use detangle_shared::config::SensorFormat;
use detangle_shared::ipc;
use detangle_shared::messages::{
    ClearRefusal, LineFault, Role, SessionOutcome, Stamper, StopCause,
};

use super::{FIRMWARE_CLEARANCE_MM, rig_command};
use crate::util::{
    self, FIRMWARE_MARGIN_MM, Harness, Row, bin_dir, braking_mm, last_motion, now_ns, read_record,
    run_dir, travel,
};

/// How long a restarted watchdog is watched on a frozen line: the issue's
/// 25 s, in which the arm made 112 jogs.
const WATCHED: Duration = Duration::from_secs(25);
/// Waits for a stroke well clear of its end, so that the arm is at the
/// stroke's feed when the fault comes.
fn wait_for_a_stroke(h: &mut Harness) {
    let free_end = h.system.config().session.free_end_z_mm;
    assert!(
        h.pump_until(Duration::from_secs(120), |s| s.stroking()
            && s.arm
                .is_some_and(|a| a.z_mm > free_end + FIRMWARE_CLEARANCE_MM)),
        "no stroke; logs in {}",
        h.dir.display()
    );
}

/// Kills `role` and starts it again, as systemd's `Restart=always` does,
/// and waits until the new process is heard from.
fn restart(h: &mut Harness, role: Role) {
    h.system.crash(role);
    h.system.spawn(role, &bin_dir()).unwrap();
    let pid = h.system.pid(role).unwrap();
    assert!(
        h.pump_until(Duration::from_secs(15), |s| s.heard_from(role, pid)),
        "the restarted {} did not rejoin; logs in {}",
        role.name(),
        h.dir.display()
    );
}

/// The jog lines the arm bridge wrote in `[from, to)`.
fn lines_written(rows: &[Row], from: u64, to: u64) -> usize {
    rows.iter()
        .filter(|r| r.event == "line" && (from..to).contains(&r.t_ns))
        .count()
}

/// The run on the firmware: the default noisy line (four decimals
/// over 30 mN, bare numbers) freezes mid-stroke, one line repeated, and the
/// stuck test trips. The watchdog is then killed and restarted on the same
/// frozen line: a fresh stuck test has no evidence, and the frozen reading
/// looks calm. The restarted watchdog grants no clear, naming the cause,
/// and the arm makes no move for 25 s.
#[test]
fn on_the_real_firmware_a_restarted_watchdog_grants_nothing_on_a_frozen_load_cell() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("restart-frozen");
    let Some(config) = util::firmware_config("frozen", &dir) else {
        return;
    };
    let mut h = Harness::start(config.clone(), &dir);
    let rig = ipc::publisher(h.system.node(), &ipc::RIG_COMMAND).unwrap();
    let mut stamper = Stamper::default();
    wait_for_a_stroke(&mut h);
    let before = h.seen.safety.len();
    let frozen = rig_command(&mut stamper, LineFault::Stuck, 0.0, 120_000);
    ipc::send(&rig, frozen);
    assert!(
        h.pump_until(Duration::from_secs(5), |s| s.safety[before..]
            .iter()
            .any(|s| s.latched)),
        "the frozen line tripped no STOP; logs in {}",
        dir.display()
    );
    let latch = *h.seen.safety[before..].iter().find(|s| s.latched).unwrap();
    assert_eq!(latch.cause, StopCause::StuckSensor);

    restart(&mut h, Role::Watchdog);
    let restarted_ns = now_ns();
    let from_state = h.seen.safety.len();
    h.pump_for(WATCHED);
    let watched_ns = now_ns();
    let states = &h.seen.safety[from_state..];
    assert!(
        states.iter().all(|s| s.latched),
        "the restarted watchdog cleared its STOP on a frozen load cell; logs in {}",
        dir.display()
    );
    let refusals: Vec<ClearRefusal> = states.iter().map(|s| s.clear_refusal).collect();
    assert!(
        refusals.contains(&ClearRefusal::LoadCellUnproven),
        "no clear refused for the unproven load cell: {refusals:?}"
    );
    ipc::send(&rig, rig_command(&mut stamper, LineFault::Stuck, 0.0, 0));
    drop(rig);
    let (seen, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
    // From the stuck STOP to the end of the watch, the arm only brakes
    // from the stroke's feed (the firmware's slow clock stretches that
    // past the restart), and the bridge writes no jog line.
    let rows = read_record(&dir.join("rig-record.csv"));
    let stopped_ns = latch.stamp.timestamp_ns;
    let jogs = lines_written(&rows, stopped_ns, watched_ns);
    let ran = travel(&rows, stopped_ns, watched_ns);
    let speed = config.controller.feed_mm_per_min / 60.0;
    let limit = braking_mm(speed, &config) + FIRMWARE_MARGIN_MM;
    let at_rest_s = (last_motion(&rows, stopped_ns, watched_ns) - stopped_ns) as f64 / 1e9;
    eprintln!(
        "restarted on a frozen line: {jogs} jog lines in {:.1} s after the restart; the arm ran \
         {ran:.2} mm from the STOP (braking {limit:.2}), at rest {at_rest_s:.1} s after it",
        (watched_ns - restarted_ns) as f64 / 1e9
    );
    assert_eq!(jogs, 0, "jog lines went out on a frozen load cell");
    assert!(
        ran <= limit,
        "the arm ran {ran:.2} mm after the STOP on a frozen load cell (braking {limit:.2})"
    );
    assert!(
        seen.reports
            .last()
            .is_none_or(|r| r.outcome != SessionOutcome::Finished),
        "a session finished on a frozen load cell"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A board that counts every sample but reprints its cached reading when
/// its ADC stops converting (a non-blocking HX711 loop) keeps its counter
/// advancing. On a line noisy at its last digit the reading is still judged:
/// frozen mid-stroke, it is stopped as a stuck sensor, and the clear waits
/// for the reading to change again.
#[test]
fn on_the_real_firmware_a_counted_line_whose_reading_freezes_is_stopped() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("frozen-reading");
    let Some(mut config) = util::firmware_config("frozen-reading", &dir) else {
        return;
    };
    config.sensor.format = SensorFormat::Csv;
    config.sensor.csv_field = 2;
    config.sensor.csv_counter_field = 1;
    let mut h = Harness::start(config.clone(), &dir);
    let rig = ipc::publisher(h.system.node(), &ipc::RIG_COMMAND).unwrap();
    let mut stamper = Stamper::default();
    wait_for_a_stroke(&mut h);
    let before = h.seen.safety.len();
    let freeze_ms = 1000;
    let sent_ns = now_ns();
    ipc::send(
        &rig,
        rig_command(&mut stamper, LineFault::FrozenReading, 0.0, freeze_ms),
    );
    assert!(
        h.pump_until(Duration::from_secs(5), |s| s.safety[before..]
            .iter()
            .any(|s| s.latched)),
        "a reading frozen behind a counting counter tripped no STOP; logs in {}",
        dir.display()
    );
    let latch = *h.seen.safety[before..].iter().find(|s| s.latched).unwrap();
    assert_eq!(latch.cause, StopCause::StuckSensor);
    // The counter still counts: the samples kept coming, in sequence.
    let counted = h
        .seen
        .forces
        .iter()
        .rev()
        .take(20)
        .map(|f| f.device_counter)
        .collect::<Vec<_>>();
    assert!(
        counted.windows(2).all(|w| w[0] > w[1]),
        "the board's counter stood still: {counted:?}"
    );
    // Once it converts again, the brush is withdrawn from the hair (40 mm
    // at the withdrawal's feed, on the firmware's slow clock), then the
    // STOP clears and the session goes on.
    assert!(
        h.pump_until(Duration::from_secs(120), |s| s.safety[before..]
            .iter()
            .skip_while(|s| !s.latched)
            .any(|s| !s.latched)),
        "the STOP was not cleared after the reading changed; logs in {}",
        dir.display()
    );
    let cleared = h.seen.safety[before..]
        .iter()
        .skip_while(|s| !s.latched)
        .find(|s| !s.latched)
        .unwrap();
    let held_ms = (cleared.stamp.timestamp_ns - latch.stamp.timestamp_ns) as f64 / 1e6;
    let stopped_ms = (latch.stamp.timestamp_ns - sent_ns) as f64 / 1e6;
    eprintln!(
        "frozen reading with a counter: stopped {stopped_ms:.0} ms after the rig was told, cleared {held_ms:.0} ms later"
    );
    // The rig froze the reading after it was told, for `freeze_ms`.
    let thawed_ns = sent_ns + u64::from(freeze_ms) * 1_000_000;
    assert!(
        cleared.stamp.timestamp_ns >= thawed_ns,
        "cleared {held_ms:.0} ms after the STOP, while the reading was still frozen"
    );
    drop(rig);
    let (_, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A withdrawal of a snagged brush is stopped by a rising pull. Neither a
/// restarted controller nor a restarted watchdog tries it again: the
/// restarted controller gets no session over the latched STOP, and the
/// session a restarted watchdog's start-up latch lets in gets no leave to
/// withdraw. The arm makes no move and the pull rises no further until a
/// person frees the brush and the operator clears.
#[test]
fn on_the_real_firmware_a_stopped_withdrawal_is_not_tried_again_after_a_restart() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("withdrawal-stopped");
    let Some(mut config) = util::firmware_config("withdrawal-stopped", &dir) else {
        return;
    };
    // As in the snag test: the STOP must not clear while the firmware brakes.
    config.watchdog.release_dwell_ms = 2000.0;
    let rise_n = config.watchdog.withdraw_rise_n;
    let mut h = Harness::start(config.clone(), &dir);
    let rig = ipc::publisher(h.system.node(), &ipc::RIG_COMMAND).unwrap();
    let mut stamper = Stamper::default();
    wait_for_a_stroke(&mut h);
    // Well down in the hair, below the root, where a snag holds.
    let top_mm = h.seen.arm.map_or(0.0, |a| a.z_mm);
    assert!(
        h.pump_until(Duration::from_secs(60), |s| s.stroking()
            && s.arm.is_some_and(|a| a.z_mm < top_mm - 10.0)),
        "the stroke did not go down into the hair; logs in {}",
        dir.display()
    );
    let stops = h.seen.stops.len();
    let spike_n = config.session.pain_threshold_n * 1.5;
    ipc::send(
        &rig,
        rig_command(&mut stamper, LineFault::Spike, spike_n, 0),
    );
    assert!(
        h.pump_until(Duration::from_secs(5), |s| s.stops.len() > stops),
        "the spike brought no STOP"
    );
    ipc::send(&rig, rig_command(&mut stamper, LineFault::Snag, 6.0, 0));
    let before = h.seen.safety.len();
    let leave_force = h.seen.forces.len();
    assert!(
        h.pump_until(Duration::from_secs(60), |s| s.safety[before..]
            .iter()
            .any(|s| s.withdraw_allowed)),
        "no leave to withdraw the snagged brush; logs in {}",
        dir.display()
    );
    // Something pulls harder as the brush backs out: a mass of 1 N on it.
    ipc::send(&rig, rig_command(&mut stamper, LineFault::Load, 1.0, 0));
    assert!(
        h.pump_until(Duration::from_secs(10), |s| s.safety[before..]
            .iter()
            .skip_while(|s| !s.withdraw_allowed)
            .any(|s| s.latched && !s.withdraw_allowed)),
        "the rising pull did not stop the withdrawal; logs in {}",
        dir.display()
    );
    assert!(
        h.pump_until(Duration::from_secs(30), |s| s.session_over()),
        "the session did not end after the stopped withdrawal; logs in {}",
        dir.display()
    );
    // The most the pull reached from the leave on: the first withdrawal's
    // ceiling, and the mass that stopped it.
    let pull_before_n = h.seen.forces[leave_force..]
        .iter()
        .map(|f| f.force_n.abs())
        .fold(0.0, f64::max);

    // A restarted controller: no session starts over the latched STOP.
    restart(&mut h, Role::Controller);
    let restarted_ns = now_ns();
    let from_state = h.seen.safety.len();
    let from_force = h.seen.forces.len();
    let shutdown = util::shutdown();
    match h
        .system
        .start_session(&Start::default(), Duration::from_secs(30), &shutdown)
    {
        Err(LaunchError::Refused { why }) => {
            assert!(why.contains("STOP is latched"), "{why}")
        }
        other => panic!("a session started over the latched STOP: {other:?}"),
    }
    // A restarted watchdog too: its start-up latch lets a session in, but
    // it remembers the stopped withdrawal (its predecessor's file).
    restart(&mut h, Role::Watchdog);
    h.start_session(&Start::default());
    // It ends (its clear refused), or a leave was granted, which the
    // assertions below name.
    assert!(
        h.pump_until(Duration::from_secs(60), |s| s.session_over()
            || s.safety[from_state..].iter().any(|s| s.withdraw_allowed)),
        "the session over the restarted watchdog did not end; logs in {}",
        dir.display()
    );
    let ended_ns = now_ns();
    let states = &h.seen.safety[from_state..];
    assert!(
        states.iter().all(|s| s.latched && !s.withdraw_allowed),
        "a leave or a clear after the stopped withdrawal; logs in {}",
        dir.display()
    );
    let refusals: Vec<ClearRefusal> = states.iter().map(|s| s.clear_refusal).collect();
    assert!(
        refusals.contains(&ClearRefusal::WithdrawalStopped),
        "the restarted watchdog did not refuse the leave for its predecessor's stopped withdrawal: \
         {refusals:?}"
    );
    let pull_after_n = h.seen.forces[from_force..]
        .iter()
        .map(|f| f.force_n.abs())
        .fold(0.0, f64::max);

    // A person frees the brush; the operator's clear ends the STOP.
    ipc::send(&rig, rig_command(&mut stamper, LineFault::Snag, 0.0, 0));
    ipc::send(&rig, rig_command(&mut stamper, LineFault::Load, 0.0, 0));
    h.pump_for(Duration::from_millis(500));
    let bus = Bus::on(config.clone(), "the test's configuration", "clear").unwrap();
    operate::clear(&bus, false).unwrap();
    assert!(
        h.pump_until(Duration::from_secs(5), |s| s
            .safety
            .last()
            .is_some_and(|s| !s.latched)),
        "the operator's clear did not end the STOP; logs in {}",
        dir.display()
    );
    // The operator's command ends (its seat is given back) before the system.
    drop((rig, bus));
    let (_, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
    let rows = read_record(&dir.join("rig-record.csv"));
    let jogs = lines_written(&rows, restarted_ns, ended_ns);
    eprintln!(
        "stopped withdrawal: pull at most {pull_before_n:.2} N before the restarts, \
         {pull_after_n:.2} N after; {jogs} jog lines after"
    );
    assert_eq!(jogs, 0, "the arm was moved after the stopped withdrawal");
    assert!(
        pull_after_n <= pull_before_n + rise_n,
        "the pull rose to {pull_after_n:.2} N after the restarts (before: {pull_before_n:.2} N)"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
