//! System tests: GRBL's alarm lock and homing with the real processes. On
//! the real firmware, a board with homing on (`$22=1` stored in its EEPROM
//! and the board power-cycled, as an operator sets it up) comes up in
//! Alarm and the bridge refuses it, without homing (`arm.home = false`) or
//! with it (`arm.home = true`: grbl-sim's stock build lacks
//! `HOMING_FORCE_SET_ORIGIN`); it never unlocks it. On the rig's model,
//! which has limit switches, the bridge homes at connect, and a hard limit
//! mid-session latches a STOP that only the operator clears.

use std::time::Duration;

use detangle::launch::{LaunchError, System};
use detangle_shared::ipc;
use detangle_shared::messages::{BadInput, LineFault, RigCommand, Role, Stamper, StopCause};

use crate::util::{self, Harness};

/// How long the bridge may take to refuse the board (the firmware runs
/// slower than real time).
const REFUSAL_WITHIN: Duration = Duration::from_secs(60);

/// Starts the rig and the bridge, waits for the bridge to exit, and
/// returns the end of its log.
fn refusal(system: &mut System) -> String {
    let deadline = std::time::Instant::now() + REFUSAL_WITHIN;
    // Ready (its heartbeat) once the board answered; refused after.
    while std::time::Instant::now() < deadline {
        match system.wait_ready(Duration::from_millis(200), &util::shutdown()) {
            Err(LaunchError::ChildExited { role, log_tail, .. }) => {
                assert_eq!(role, Role::Arm, "{log_tail}");
                return log_tail;
            }
            _ => std::thread::sleep(Duration::from_millis(50)),
        }
    }
    panic!("the bridge was not refused within {REFUSAL_WITHIN:?}")
}

#[test]
fn a_board_in_alarm_is_refused_at_connect_on_the_firmware() {
    let _turn = util::one_at_a_time();
    let dir = util::run_dir("alarm-connect");
    let Some(mut config) = util::firmware_config("alarm-connect", &dir) else {
        return;
    };
    config.rig.homing = true;
    let record = config.rig.record.clone();
    let mut system = System::start_some(
        config.clone(),
        &util::bin_dir(),
        &dir,
        &[Role::Rig, Role::Arm],
    )
    .unwrap();
    let said = refusal(&mut system);
    for named in ["GRBL is in Alarm", "$22", "$H", "$X"] {
        assert!(said.contains(named), "{named}: {said}");
    }

    // arm.home = true: the firmware's own `$I` shows a build that would
    // home into negative machine space.
    config.arm.home = true;
    std::fs::write(dir.join("detangle.toml"), config.to_toml()).unwrap();
    system.spawn(Role::Arm, &util::bin_dir()).unwrap();
    let said = refusal(&mut system);
    assert!(said.contains("HOMING_FORCE_SET_ORIGIN"), "{said}");
    let leftovers = system.shutdown();
    assert!(
        leftovers.failed.iter().all(|(role, _)| *role == Role::Arm),
        "{leftovers:?}"
    );
    let lines: Vec<String> = util::read_record(std::path::Path::new(&record))
        .into_iter()
        .filter(|row| row.event == "line")
        .map(|row| row.detail)
        .collect();
    assert!(
        lines.iter().all(|l| l.is_empty() || l == "$$" || l == "$I"),
        "neither moved, homed nor unlocked: {lines:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_hard_limit_mid_session_latches_a_stop_that_only_the_operator_clears() {
    let _turn = util::one_at_a_time();
    let dir = util::run_dir("alarm-session");
    let mut config = util::config("alarm-session", &dir);
    config.watchdog.stale_after_ms = 250.0;
    config.arm.watchdog_timeout_ms = 250.0;
    config.rig.homing = true;
    config.arm.home = true;
    let mut h = Harness::start(config, &dir);
    assert!(
        h.pump_until(Duration::from_secs(120), |seen| seen.stroking()),
        "no stroke; logs in {}",
        dir.display()
    );
    // Noise on the limit line mid-stroke, with hard limits on: ALARM:1.
    let rig = ipc::publisher(h.system.node(), &ipc::RIG_COMMAND).unwrap();
    ipc::send(
        &rig,
        RigCommand {
            stamp: Stamper::default().stamp(),
            fault: LineFault::LimitSwitch,
            force_n: 0.0,
            duration_ms: 0,
            bad_input: BadInput::Empty,
            wig: 0,
        },
    );
    let latched = h.pump_until(Duration::from_secs(60), |seen| {
        seen.safety
            .last()
            .is_some_and(|s| s.latched && s.cause == StopCause::ArmAlarm)
            && seen.session_over()
    });
    assert!(latched, "no ArmAlarm STOP; logs in {}", dir.display());
    let arm = h.seen.arm.unwrap();
    assert_eq!(arm.alarm, 1, "{arm:?}");
    // Nothing clears it: the controller may not, and the board stays locked.
    h.pump_for(Duration::from_secs(3));
    let safety = h.seen.safety.last().unwrap();
    assert!(safety.latched && safety.cause == StopCause::ArmAlarm);
    assert_eq!(h.seen.arm.unwrap().alarm, 1);
    drop(rig);
    let (seen, leftovers) = h.shutdown();
    assert!(
        leftovers.is_clean(),
        "{leftovers:?}; logs in {}",
        dir.display()
    );
    let last = seen.reports.last().unwrap();
    eprintln!("the session ended: {:?}", last.outcome);
    let rows = util::read_record(&dir.join("rig-record.csv"));
    let lines: Vec<&str> = rows
        .iter()
        .filter(|r| r.event == "line")
        .map(|r| r.detail.as_str())
        .collect();
    assert!(lines.contains(&"$H"), "homed at connect");
    assert!(!lines.iter().any(|l| l.starts_with("$X")), "never unlocked");
    let _ = std::fs::remove_dir_all(&dir);
}
