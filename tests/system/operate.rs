//! The operator's commands on a running robot, run as an operator runs
//! them (the `detangle` binary, on the instance's configuration file), on
//! the real GRBL 1.1h firmware: nothing moves before a start; a start is
//! refused, saying why, while a process is not ready, while a STOP is
//! latched and while a session runs; sessions run one after another; an emergency stop mid-stroke stops the arm within
//! its braking bound and holds it until `detangle clear`; a start is
//! refused while a STOP is latched; a session stop ends the session after
//! its current stroke; a user outside the services' group is refused.

use std::os::unix::process::CommandExt as _;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use detangle::bus::{EXIT_MISSING, EXIT_PERMISSION};
use detangle::operate::{EXIT_LATCHED, EXIT_SESSION};
use detangle_shared::Config;
use detangle_shared::ipc;
use detangle_shared::messages::{Role, SessionOutcome, SessionPhase, StopCause};
use serde_json::Value;

use crate::util::{
    self, FIRMWARE_MARGIN_MM, Harness, bin_dir, braking_mm, now_ns, read_record, run_dir, said,
    travel,
};

/// The `detangle` binary with `args`, on the instance of `dir`'s
/// configuration, as an operator runs it.
fn detangle(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_detangle"))
        .args(args)
        .arg("--config")
        .arg(dir.join("detangle.toml"))
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

/// The firmware's configuration, or `None` (said) where it cannot be built.
fn firmware(name: &str) -> Option<(Config, std::path::PathBuf)> {
    let dir = run_dir(name);
    util::firmware_config(name, &dir).map(|config| (config, dir))
}

/// The arm's travel recorded in `[from, to)`, with the lines sent to it.
fn motion(dir: &Path, from: u64, to: u64) -> (f64, usize) {
    let rows = read_record(&dir.join("rig-record.csv"));
    let lines = rows
        .iter()
        .filter(|r| r.event == "line" && r.t_ns >= from && r.t_ns < to && r.detail.contains("$J"))
        .count();
    (travel(&rows, from, to), lines)
}

#[test]
fn nothing_moves_before_a_start_and_sessions_run_one_after_another_without_a_restart() {
    let _turn = util::one_at_a_time();
    let Some((config, dir)) = firmware("op-sessions") else {
        return;
    };
    let mut h = Harness::start_idle(config.clone(), &dir);
    let ready = now_ns();
    h.pump_for(Duration::from_secs(8));
    let (moved, jogs) = motion(&dir, 0, now_ns());
    assert_eq!(jogs, 0, "jogs sent before any start");
    assert!(moved < 1e-3, "the arm moved {moved} mm before any start");
    assert!(
        h.seen
            .sessions
            .iter()
            .all(|s| s.phase == SessionPhase::Idle),
        "{:?}",
        h.seen.sessions
    );
    assert!(h.seen.reports.is_empty());
    let recordings = Path::new(&config.recorder.dir);
    let files = || std::fs::read_dir(recordings).map_or(0, |d| d.count());
    assert_eq!(files(), 0, "a recording before any session");

    // The operator clears the watchdog's start-up latch; then a process
    // that is not ready is named, and the STOP its absence latched given.
    let cleared = detangle(&dir, &["clear"]);
    assert_eq!(cleared.status.code(), Some(0), "{}", said(&cleared));
    h.system.crash(Role::Sensor);
    std::thread::sleep(Duration::from_millis(1500));
    let refused = detangle(&dir, &["session", "start"]);
    assert_eq!(
        refused.status.code(),
        Some(i32::from(EXIT_MISSING)),
        "{}",
        said(&refused)
    );
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("refused: detangle-sensor is not ready"),
        "{}",
        said(&refused)
    );
    h.system.spawn(Role::Sensor, &bin_dir()).unwrap();
    let back = now_ns();
    assert!(
        h.pump_until(Duration::from_secs(30), |s| s
            .forces
            .last()
            .is_some_and(|f| f.stamp.timestamp_ns > back)),
        "the sensor did not come back"
    );
    std::thread::sleep(Duration::from_millis(500));
    let latched = detangle(&dir, &["session", "start"]);
    assert_eq!(
        latched.status.code(),
        Some(i32::from(EXIT_LATCHED)),
        "{}",
        said(&latched)
    );
    assert!(
        String::from_utf8_lossy(&latched.stderr).contains("refused: a STOP is latched ("),
        "{}",
        said(&latched)
    );
    let cleared = detangle(&dir, &["clear"]);
    assert_eq!(cleared.status.code(), Some(0), "{}", said(&cleared));
    assert!(
        motion(&dir, ready, now_ns()).1 == 0,
        "jogs sent before any start"
    );

    for n in 1..=2 {
        let first = Command::new(env!("CARGO_BIN_EXE_detangle"))
            .args(["session", "start", "--wait", "--config"])
            .arg(dir.join("detangle.toml"))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        assert!(
            h.pump_until(Duration::from_secs(60), |s| s
                .sessions
                .last()
                .is_some_and(|s| s.phase == SessionPhase::Running)),
            "session {n} did not start"
        );
        let second = detangle(&dir, &["session", "start"]);
        assert_eq!(
            second.status.code(),
            Some(i32::from(EXIT_SESSION)),
            "{}",
            said(&second)
        );
        assert!(
            String::from_utf8_lossy(&second.stderr).contains("is already running"),
            "{}",
            said(&second)
        );
        let out = first.wait_with_output().unwrap();
        assert_eq!(out.status.code(), Some(0), "session {n}: {}", said(&out));
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            stdout.contains("started") && stdout.contains("finished"),
            "{stdout}"
        );
        h.seen.pump();
        assert_eq!(files(), n, "one recording per session");
    }
    h.pump_for(Duration::from_millis(300));
    let ended: Vec<_> = h
        .seen
        .sessions
        .iter()
        .filter(|s| s.phase == SessionPhase::Idle && s.session_id != 0)
        .map(|s| (s.session_id, s.outcome))
        .collect();
    let mut ids: Vec<u64> = ended.iter().map(|e| e.0).collect();
    ids.dedup();
    assert_eq!(ids.len(), 2, "{ended:?}");
    assert!(
        ended.iter().all(|e| e.1 == SessionOutcome::Finished),
        "{ended:?}"
    );
    let (_, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_emergency_stop_mid_stroke_stops_the_arm_within_its_braking_and_holds_it_until_clear() {
    let _turn = util::one_at_a_time();
    let Some((config, dir)) = firmware("op-estop") else {
        return;
    };
    let mut h = Harness::start(config.clone(), &dir);
    assert!(
        h.pump_until(Duration::from_secs(120), |s| s.stroking()
            && s.arm
                .is_some_and(|a| a.z_mm > config.session.free_end_z_mm + 40.0)),
        "no stroke; logs in {}",
        dir.display()
    );
    let asked = now_ns();
    let out = detangle(&dir, &["stop", "--json"]);
    assert_eq!(out.status.code(), Some(0), "{}", said(&out));
    let answer: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        answer["state"]["safety"]["cause"], "OperatorStop",
        "{answer:#}"
    );
    assert!(
        answer["state"]["arm"].is_object(),
        "no stop by the arm: {answer:#}"
    );

    // The session ends: a STOP only the operator clears.
    assert!(
        h.pump_until(Duration::from_secs(30), |s| s
            .sessions
            .last()
            .is_some_and(|s| s.phase == SessionPhase::Idle)),
        "the session did not end"
    );
    assert_eq!(
        h.seen.sessions.last().unwrap().outcome,
        SessionOutcome::Stopped
    );
    let stop = *h
        .seen
        .stops
        .iter()
        .find(|s| s.cause == StopCause::OperatorStop && s.written_ns >= asked)
        .expect("the arm bridge's stop");

    // A start is refused while it is latched, and nothing moves.
    let refused = detangle(&dir, &["session", "start"]);
    assert_eq!(
        refused.status.code(),
        Some(i32::from(EXIT_LATCHED)),
        "{}",
        said(&refused)
    );
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("the operator's emergency stop"),
        "{}",
        said(&refused)
    );
    h.pump_for(Duration::from_secs(3));
    let held_until = now_ns();
    assert!(h.seen.safety.last().is_some_and(|s| s.latched));

    let cleared = detangle(&dir, &["clear"]);
    assert_eq!(cleared.status.code(), Some(0), "{}", said(&cleared));
    h.pump_for(Duration::from_millis(300));
    assert!(h.seen.safety.last().is_some_and(|s| !s.latched));

    let speed = config.controller.feed_mm_per_min / 60.0;
    let limit = braking_mm(speed, &config) + FIRMWARE_MARGIN_MM;
    let rows = read_record(&dir.join("rig-record.csv"));
    let ran = travel(&rows, stop.written_ns, held_until);
    assert!(
        ran <= limit,
        "after the stop byte the arm ran {ran:.2} mm (braking from {speed} mm/s: {limit:.2})"
    );
    let (_, jogs) = motion(&dir, stop.written_ns, held_until);
    assert_eq!(jogs, 0, "jogs sent while the operator's stop was latched");
    eprintln!(
        "operator's stop: byte {:.2} ms after the command's request, the arm ran {ran:.2} mm (bound {limit:.2})",
        (stop.written_ns - asked) as f64 / 1e6
    );
    let (_, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_session_stop_ends_the_session_after_its_current_stroke_and_parks() {
    let _turn = util::one_at_a_time();
    let Some((config, dir)) = firmware("op-session-stop") else {
        return;
    };
    let mut h = Harness::start(config.clone(), &dir);
    assert!(
        h.pump_until(Duration::from_secs(120), |s| s.stroking()),
        "no stroke; logs in {}",
        dir.display()
    );
    let during = h.seen.reports.len();
    let out = detangle(&dir, &["session", "stop"]);
    assert_eq!(out.status.code(), Some(0), "{}", said(&out));
    assert!(
        h.pump_until(Duration::from_secs(120), |s| s
            .sessions
            .last()
            .is_some_and(|s| s.phase == SessionPhase::Idle)),
        "the session did not end"
    );
    h.pump_for(Duration::from_secs(1));
    // The stroke under way was finished, and was the last.
    assert_eq!(h.seen.reports.len(), during + 1, "{:#?}", h.seen.reports);
    let last = h.seen.reports.last().unwrap();
    assert!(!last.stopped, "{last:?}");
    assert_eq!(last.outcome, SessionOutcome::OperatorStopped);
    assert_eq!(
        h.seen.sessions.last().unwrap().outcome,
        SessionOutcome::OperatorStopped
    );
    // Parked, clear of the hair.
    let arm = h.seen.arm.unwrap();
    assert!(arm.x_mm.abs() < 0.5, "not parked: {arm:?}");
    let again = detangle(&dir, &["session", "stop"]);
    assert_eq!(
        again.status.code(),
        Some(i32::from(EXIT_SESSION)),
        "{}",
        said(&again)
    );
    let (_, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_operators_commands_are_refused_to_a_user_outside_the_services_group() {
    let _turn = util::one_at_a_time();
    if !nix::unistd::Uid::effective().is_root() {
        eprintln!("skipped: only root can start processes as two other users here");
        return;
    }
    const SERVICE_USER: u32 = 61_021;
    const OTHER_USER: u32 = 61_022;
    let mut watchdog = util::WatchdogAs::start("op-users", SERVICE_USER);
    let run = |args: &[&str], user: u32| {
        Command::new(env!("CARGO_BIN_EXE_detangle"))
            .args(args)
            .arg("--config")
            .arg(&watchdog.config_path)
            .stdin(Stdio::null())
            .uid(user)
            .gid(user)
            .output()
            .unwrap()
    };
    for args in [
        &["session", "start"][..],
        &["session", "stop"],
        &["stop"],
        &["clear"],
    ] {
        let out = run(args, OTHER_USER);
        assert_eq!(
            out.status.code(),
            Some(i32::from(EXIT_PERMISSION)),
            "{args:?}: {}",
            said(&out)
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains("permission denied on ") && stderr.contains("group `detangle`"),
            "{args:?}: {stderr}"
        );
    }
    // The services' own user reaches them: the watchdog answers (with no
    // load cell it clears nothing), and no controller runs.
    let clear = run(&["clear"], SERVICE_USER);
    assert_eq!(
        clear.status.code(),
        Some(i32::from(EXIT_LATCHED)),
        "{}",
        said(&clear)
    );
    let start = run(&["session", "start"], SERVICE_USER);
    assert_eq!(
        start.status.code(),
        Some(i32::from(EXIT_MISSING)),
        "{}",
        said(&start)
    );
    assert!(
        String::from_utf8_lossy(&start.stderr).contains("detangle-controller is not running"),
        "{}",
        said(&start)
    );
    let stop = run(&["stop"], SERVICE_USER);
    assert_eq!(stop.status.code(), Some(0), "{}", said(&stop));
    let config = watchdog.config.clone();
    let dir = watchdog.dir.clone();
    watchdog.stop();
    // SAFETY: the watchdog and every command have exited.
    unsafe { ipc::remove_instance(&config.ipc) }.unwrap();
    assert!(ipc::shm_files(&config.ipc).is_empty());
    let _ = std::fs::remove_dir_all(dir);
}
