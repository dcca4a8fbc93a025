//! System test: `detangle status`, the real binary, against a session on
//! the simulated rig, against no instance at all, and as a user the
//! channels do not belong to.

use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use detangle::status::{EXIT_MISSING, EXIT_NO_INSTANCE, EXIT_PERMISSION, EXPECTED};
use detangle_shared::ipc;
use detangle_testkit::unique_prefix;
use serde_json::Value;

use crate::util::{self, Harness, run_dir};

/// Long enough for a heartbeat of each process (every 100 ms) on a busy
/// machine running debug builds.
const WINDOW_MS: &str = "1000";

fn status(config: &Path, extra: &[&str]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_detangle"));
    command
        .args(["status", "--window-ms", WINDOW_MS, "--config"])
        .arg(config)
        .args(extra)
        .stdin(Stdio::null());
    command
}

fn text(output: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&output.stdout).into_owned(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

#[test]
fn status_shows_every_process_the_safety_state_the_force_and_the_arm_of_a_session() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("status");
    let mut h = Harness::start(util::config("status", &dir), &dir);
    // A stroke report says where the session stands.
    assert!(
        h.pump_until(Duration::from_secs(120), |seen| !seen.reports.is_empty()),
        "no stroke report; logs in {}",
        dir.display()
    );
    let config = dir.join("detangle.toml");

    let screen = status(&config, &[]).output().unwrap();
    let (stdout, stderr) = text(&screen);
    assert_eq!(screen.status.code(), Some(0), "{stdout}{stderr}");
    assert!(
        stdout.starts_with(&format!(
            "detangle status: configuration {}; instance {}",
            config.display(),
            h.system.config().ipc.prefix
        )),
        "{stdout}"
    );
    for role in EXPECTED {
        let line = format!("  {:<12}alive    heartbeat ", role.name());
        assert!(stdout.contains(&line), "{line:?} missing: {stdout}");
    }
    assert!(stdout.contains("  rig         alive"), "{stdout}");
    for start in [
        "safety      ",
        "force       ",
        "sensor      link Open",
        "arm         ",
        "session     section 0 (hair), ",
    ] {
        assert!(
            stdout.lines().any(|l| l.starts_with(start)),
            "no line starting {start:?}: {stdout}"
        );
    }
    assert!(!stdout.contains("no sample heard"), "{stdout}");

    let json = status(&config, &["--json"]).output().unwrap();
    let (stdout, stderr) = text(&json);
    assert_eq!(json.status.code(), Some(0), "{stdout}{stderr}");
    let value: Value = serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    assert_eq!(value["config"], config.display().to_string());
    assert_eq!(value["all_alive"], true, "{value:#}");
    for role in EXPECTED {
        let process = value["processes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == role.name())
            .unwrap_or_else(|| panic!("{} missing: {value:#}", role.name()));
        assert_eq!(process["alive"], true, "{process}");
        let age = process["heartbeat_age_ms"].as_f64().unwrap();
        assert!((0.0..1000.0).contains(&age), "{process}");
        assert_eq!(
            process["pid"].as_u64(),
            h.system.pid(role).map(u64::from),
            "{process}"
        );
    }
    assert!(value["safety"]["latched"].is_boolean(), "{value:#}");
    assert!(value["force"]["force_n"].is_f64(), "{value:#}");
    // The sensor sends 1000 samples a second.
    assert!(
        value["force"]["samples_in_window"].as_u64().unwrap() > 100,
        "{value:#}"
    );
    assert_eq!(value["sensor_health"]["link"], "Open", "{value:#}");
    assert!(value["sensor_health"]["samples"].as_u64().unwrap() > 0);
    assert!(value["arm"]["phase"].is_string(), "{value:#}");
    assert!(value["arm"]["z_mm"].is_f64(), "{value:#}");
    let report = &value["session"]["last_report"];
    assert!(report["stroke"].as_u64().unwrap() >= 1, "{value:#}");
    assert_eq!(value["session"]["section"], 0, "{value:#}");

    let (_, leftovers) = h.shutdown();
    assert!(
        leftovers.is_clean(),
        "{leftovers:?}; logs in {}",
        dir.display()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn status_without_an_instance_says_where_it_looked_and_exits_4() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("status-none");
    std::fs::create_dir_all(&dir).unwrap();
    let mut config = util::config("status-none", &dir);
    config.ipc = detangle_shared::config::IpcConfig::private(&unique_prefix("stnone"));
    let path = dir.join("detangle.toml");
    std::fs::write(&path, config.to_toml()).unwrap();

    // No root path: nothing ever started there.
    let output = status(&path, &[]).output().unwrap();
    let (stdout, stderr) = text(&output);
    assert_eq!(
        output.status.code(),
        Some(i32::from(EXIT_NO_INSTANCE)),
        "{stdout}{stderr}"
    );
    assert!(stdout.is_empty(), "{stdout}");
    for named in [&config.ipc.prefix, &config.ipc.root_path] {
        assert!(
            stderr.contains(named.as_str()),
            "{named} not named: {stderr}"
        );
    }
    assert!(stderr.contains("no detangle instance runs"), "{stderr}");
    assert!(!Path::new(&config.ipc.root_path).exists());

    // A root path, but no process: no heartbeat channel.
    std::fs::create_dir_all(&config.ipc.root_path).unwrap();
    let output = status(&path, &["--json"]).output().unwrap();
    let (stdout, stderr) = text(&output);
    assert_eq!(
        output.status.code(),
        Some(i32::from(EXIT_NO_INSTANCE)),
        "{stdout}{stderr}"
    );
    assert!(stderr.contains(ipc::HEARTBEAT.name), "{stderr}");
    // A script reading stdout gets an object saying so, with the exit code.
    let value: Value = serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout:?}"));
    assert_eq!(value["command"], "detangle status", "{value}");
    assert_eq!(value["exit_code"], EXIT_NO_INSTANCE, "{value}");
    let error = value["error"].as_str().unwrap();
    assert!(
        stderr.contains(error),
        "{error} is not what stderr says: {stderr}"
    );
    assert!(error.contains(ipc::HEARTBEAT.name), "{error}");
    // SAFETY: status has exited; nothing else uses this instance.
    unsafe { ipc::remove_instance(&config.ipc) }.unwrap();
    assert!(ipc::shm_files(&config.ipc).is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn status_as_another_user_than_the_services_is_refused_with_exit_5() {
    let _turn = util::one_at_a_time();
    if !nix::unistd::Uid::effective().is_root() {
        eprintln!("skipped: only root can start processes as two other users here");
        return;
    }
    const SERVICE_USER: u32 = 61_011;
    const OTHER_USER: u32 = 61_012;
    let mut watchdog = util::WatchdogAs::start("status-users", SERVICE_USER);
    let (config, path, dir) = (
        watchdog.config.clone(),
        watchdog.config_path.clone(),
        watchdog.dir.clone(),
    );

    // The services' own user reads it: the watchdog alone, so the others
    // are missing.
    let own = status(&path, &["--json"])
        .uid(SERVICE_USER)
        .gid(SERVICE_USER)
        .output()
        .unwrap();
    let (stdout, stderr) = text(&own);
    assert_eq!(
        own.status.code(),
        Some(i32::from(EXIT_MISSING)),
        "{stdout}{stderr}"
    );
    let value: Value = serde_json::from_str(&stdout).unwrap();
    let alive: Vec<&str> = value["processes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["alive"] == true)
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    assert_eq!(alive, ["watchdog"], "{value:#}");

    // Anyone else is told why and what to do.
    let other = status(&path, &[])
        .uid(OTHER_USER)
        .gid(OTHER_USER)
        .output()
        .unwrap();
    let (stdout, stderr) = text(&other);
    assert_eq!(
        other.status.code(),
        Some(i32::from(EXIT_PERMISSION)),
        "{stdout}{stderr}"
    );
    assert!(stderr.contains("permission denied on "), "{stderr}");
    assert!(stderr.contains(&config.ipc.root_path), "{stderr}");
    assert!(stderr.contains("group `detangle`"), "{stderr}");

    watchdog.stop();
    // SAFETY: the watchdog and both runs of status have exited.
    unsafe { ipc::remove_instance(&config.ipc) }.unwrap();
    assert!(ipc::shm_files(&config.ipc).is_empty());
    let _ = std::fs::remove_dir_all(dir);
}
