//! System test: `detangle check`, the real binary, against the rig's
//! devices (its load cell and its GRBL model on their pseudo-terminals,
//! the synthetic camera), against the real GRBL 1.1h firmware set up as an
//! operator sets up a board, against a misconfigured version of each, where
//! every item fails naming its own setting, and with the services running,
//! where it reads the bus and opens no device.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use detangle::check::{EXIT_FAILED, EXIT_PASSED};
use detangle::launch::System;
use detangle_arm::grbl::{SOFT_RESET, STATUS_QUERY};
use detangle_arm::link::Link;
use detangle_shared::Config;
use detangle_shared::config::{FrameSourceKind, SensorFormat};
use detangle_shared::ipc;
use detangle_shared::messages::{BadInput, LineFault, RigCommand, Role, Stamper};
use serde_json::Value;

use crate::util::{self, bin_dir, run_dir};

/// What one run of `detangle check --json` gave.
struct Checked {
    code: Option<i32>,
    json: Value,
}

impl Checked {
    fn items(&self) -> &Vec<Value> {
        self.json["items"].as_array().expect("items")
    }

    /// `device/name` of every failed item.
    fn failed(&self) -> Vec<String> {
        self.items()
            .iter()
            .filter(|i| i["pass"] == false)
            .map(|i| {
                format!(
                    "{}/{}",
                    i["device"].as_str().unwrap(),
                    i["name"].as_str().unwrap()
                )
            })
            .collect()
    }

    /// The setting a failed item names, and the value it suggests.
    fn fix(&self, device: &str, name: &str) -> (String, String) {
        let item = self
            .items()
            .iter()
            .find(|i| i["device"] == device && i["name"] == name)
            .unwrap_or_else(|| panic!("no item {device}/{name} in {:#}", self.json));
        assert_eq!(item["pass"], false, "{item:#}");
        let fix = &item["fix"];
        (
            fix["setting"].as_str().unwrap().into(),
            fix["value"].as_str().unwrap().into(),
        )
    }
}

/// Writes `config` to `dir/name.toml` and runs `detangle check --json` on it.
fn spawn_check(config: &Config, dir: &Path, name: &str) -> std::process::Child {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, config.to_toml()).unwrap();
    Command::new(env!("CARGO_BIN_EXE_detangle"))
        .args(["check", "--json", "--config"])
        .arg(&path)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn checked(output: Output) -> Checked {
    let stdout = String::from_utf8_lossy(&output.stdout);
    let json = serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("{e}: {stdout}{}", String::from_utf8_lossy(&output.stderr)));
    Checked {
        code: output.status.code(),
        json,
    }
}

fn check(config: &Config, dir: &Path, name: &str) -> Checked {
    checked(spawn_check(config, dir, name).wait_with_output().unwrap())
}

/// Asserts that every item passed and the exit says so.
fn assert_passes(checked: &Checked) {
    assert_eq!(checked.failed(), Vec::<String>::new(), "{:#}", checked.json);
    assert_eq!(checked.code, Some(i32::from(EXIT_PASSED)));
    assert_eq!(checked.json["passed"], true);
}

/// Reads lines from the board until one satisfies `done`; panics after
/// `timeout`, naming `what` was awaited and every line seen.
fn read_until(link: &mut Link, what: &str, done: impl Fn(&str) -> bool) -> String {
    let timeout = Duration::from_secs(10);
    let end = Instant::now() + timeout;
    let mut seen = vec![];
    while Instant::now() < end {
        for line in link.read_lines().unwrap() {
            if done(&line) {
                return line;
            }
            seen.push(line);
        }
    }
    panic!("no {what} from the board within {timeout:?}; it said {seen:?}");
}

/// Sets the board's settings as an operator does, each line answered `ok`.
pub(crate) fn set(port: &str, lines: &[&str]) {
    let mut link = Link::open(port, 115_200).unwrap();
    for line in lines {
        link.write(format!("{line}\n").as_bytes()).unwrap();
        let answer = read_until(&mut link, line, |l| l == "ok" || l.starts_with("error:"));
        assert_eq!(answer, "ok", "{line}");
    }
}

/// Puts the board in Alarm: a soft reset while it jogs (up, clear of the
/// hair), `ALARM:3`.
fn raise_alarm(port: &str) {
    let mut link = Link::open(port, 115_200).unwrap();
    link.write(b"$J=G91 Z5 F300\n").unwrap();
    read_until(&mut link, "ok to the jog", |l| l == "ok");
    let end = Instant::now() + Duration::from_secs(10);
    loop {
        link.write(&[STATUS_QUERY]).unwrap();
        let report = read_until(&mut link, "status report", |l| l.starts_with('<'));
        if report.starts_with("<Jog") {
            break;
        }
        assert!(Instant::now() < end, "the jog never ran: {report}");
    }
    link.write(&[SOFT_RESET]).unwrap();
    read_until(&mut link, "alarm", |l| l.starts_with("ALARM:"));
    // It restarts: a line sent before its banner would be lost.
    read_until(&mut link, "word to unlock", |l| l.contains("to unlock"));
}

/// The rig alone, with `config`, in `dir`, its board set up as detangle
/// needs it (`$10=3`: GRBL's default reports carry no `Bf:`).
fn rig(config: &Config, dir: &Path) -> System {
    let mut system = System::start_some(config.clone(), &bin_dir(), dir, &[Role::Rig]).unwrap();
    system
        .wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap();
    set(&config.arm.port, &["$10=3"]);
    system
}

#[test]
fn check_passes_on_the_rigs_devices_and_each_misconfiguration_fails_by_name() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("check-rig");
    let config = util::config("check", &dir);
    let mut system = System::start_some(config.clone(), &bin_dir(), &dir, &[Role::Rig]).unwrap();
    let faults = ipc::publisher(system.node(), &ipc::RIG_COMMAND).unwrap();
    system
        .wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap();
    set(&config.arm.port, &["$10=3"]);
    assert_passes(&check(&config, &dir, "good"));

    let variant = |change: &dyn Fn(&mut Config)| {
        let mut c = config.clone();
        change(&mut c);
        c
    };
    let slow = check(&variant(&|c| c.sensor.rate_hz = 100.0), &dir, "rate");
    assert_eq!(slow.failed(), ["load-cell/rate"]);
    assert_eq!(slow.code, Some(i32::from(EXIT_FAILED)));
    assert_eq!(
        slow.fix("load-cell", "rate"),
        ("sensor.rate_hz".into(), "1000".into())
    );

    let binary = check(
        &variant(&|c| c.sensor.format = SensorFormat::Binary),
        &dir,
        "format",
    );
    assert_eq!(
        binary.failed(),
        ["load-cell/format"],
        "nothing else is judged"
    );
    assert_eq!(
        binary.fix("load-cell", "format"),
        ("sensor.format".into(), "\"number\"".into())
    );

    let jumpy = check(
        &variant(&|c| c.watchdog.withdraw_rise_n = 0.05),
        &dir,
        "noise",
    );
    assert_eq!(jumpy.failed(), ["load-cell/noise"]);
    assert_eq!(
        jumpy.fix("load-cell", "noise").0,
        "watchdog.withdraw_rise_n"
    );

    let offset = check(&variant(&|c| c.sensor.zero = 2.0), &dir, "zero");
    assert_eq!(offset.failed(), ["load-cell/zero"]);
    assert_eq!(
        offset.fix("load-cell", "zero").0,
        "sensor.zero and sensor.scale"
    );

    // The board freezes for 60 ms, three times while check reads it (it
    // reads for 2 s after a 0.3 s listen): on a noisy line that is more
    // than half the stuck window (100 ms).
    let running = spawn_check(&config, &dir, "stuck");
    let mut stamper = Stamper::default();
    for _ in 0..3 {
        std::thread::sleep(Duration::from_millis(600));
        let freeze = RigCommand {
            stamp: stamper.stamp(),
            fault: LineFault::Stuck,
            force_n: 0.0,
            duration_ms: 60,
            bad_input: BadInput::Empty,
            wig: 0,
        };
        ipc::send(&faults, freeze);
    }
    let frozen = checked(running.wait_with_output().unwrap());
    assert_eq!(frozen.failed(), ["watchdog/stuck"], "{:#}", frozen.json);
    assert_eq!(frozen.fix("watchdog", "stuck").0, "watchdog.stuck_after_ms");

    // The hair's top beyond the Z axis's 1000 mm.
    let far = check(
        &variant(&|c| c.session.free_end_z_mm = 900.0),
        &dir,
        "reach",
    );
    assert_eq!(far.failed(), ["grbl/$130-$132"]);
    assert_eq!(
        far.fix("grbl", "$130-$132"),
        ("$132".into(), "1100 (the axis's length, at least)".into())
    );

    let text = dir.join("not-an-image.png");
    std::fs::write(&text, "hair, honestly\n").unwrap();
    let blank = dir.join("blank.png");
    image::GrayImage::from_pixel(64, 48, image::Luma([128]))
        .save(&blank)
        .unwrap();
    let camera = |path: &Path| {
        variant(&|c| {
            c.camera.source = FrameSourceKind::File;
            c.camera.path = path.display().to_string();
        })
    };
    let not_image = check(&camera(&text), &dir, "not-image");
    assert_eq!(not_image.failed(), ["camera/frame"]);
    assert_eq!(
        not_image.fix("camera", "frame").0,
        "camera.source and camera.path"
    );
    let no_hair = check(&camera(&blank), &dir, "no-hair");
    assert_eq!(no_hair.failed(), ["camera/hair"]);
    assert_eq!(no_hair.fix("camera", "hair").0, "camera.roi");
    drop(faults);
    assert!(system.shutdown().is_clean());

    // An HX711-like board: 100 Hz, coarse and noisy, under the default rate.
    let mut coarse = config.clone();
    coarse.sensor.rate_hz = 100.0;
    coarse.rig.decimals = 1;
    coarse.rig.noise_n = 0.3;
    let system = rig(&coarse, &dir);
    let mut told = config.clone();
    told.controller.finish_delta_n = 0.2;
    let hx711 = check(&told, &dir, "hx711");
    for item in [
        "load-cell/rate",
        "load-cell/resolution",
        "load-cell/noise",
        "watchdog/staleness",
    ] {
        assert!(
            hx711.failed().contains(&item.to_string()),
            "{item}: {:#}",
            hx711.json
        );
    }
    assert_eq!(
        hx711.fix("load-cell", "rate"),
        ("sensor.rate_hz".into(), "100".into())
    );
    assert_eq!(
        hx711.fix("watchdog", "staleness"),
        ("sensor.rate_hz".into(), "100".into())
    );
    assert_eq!(hx711.fix("load-cell", "resolution").0, "the board's output");
    assert!(system.shutdown().is_clean());

    // A quiet board without a counter: whole digits over 0.03 N of noise.
    let mut quiet = config.clone();
    quiet.rig.decimals = 0;
    let system = rig(&quiet, &dir);
    let repeats = check(&config, &dir, "quiet");
    assert_eq!(
        repeats.failed(),
        ["load-cell/repeats"],
        "{:#}",
        repeats.json
    );
    assert_eq!(repeats.fix("load-cell", "repeats").0, "sensor.format");
    assert!(system.shutdown().is_clean());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_on_the_real_firmware_passes_when_set_up_and_names_each_bad_setting() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("check-firmware");
    let Some(config) = util::firmware_config("check-fw", &dir) else {
        return;
    };
    let system = rig(&config, &dir);
    let good = check(&config, &dir, "good");
    assert_passes(&good);
    let banner = good.items().iter().find(|i| i["name"] == "banner").unwrap();
    assert!(
        banner["measured"]
            .as_str()
            .unwrap()
            .starts_with("Grbl 1.1h"),
        "{banner}"
    );
    let planner = good
        .items()
        .iter()
        .find(|i| i["name"] == "planner")
        .unwrap();
    assert!(
        planner["measured"].as_str().unwrap().starts_with("Bf:15,"),
        "{planner}"
    );

    // Everything an operator can get wrong, at once: the board in Alarm with
    // homing on, soft limits on, WPos reports without Bf:, a slow X, a soft
    // Z, a short X.
    raise_alarm(&config.arm.port);
    set(
        &config.arm.port,
        &[
            "$22=1",
            "$20=1",
            "$10=0",
            "$110=1000",
            "$122=300",
            "$130=20",
        ],
    );
    let bad = check(&config, &dir, "bad");
    assert_eq!(
        bad.failed(),
        [
            "grbl/$10",
            "grbl/$20",
            "grbl/$22",
            "grbl/$110-$112",
            "grbl/$120-$122",
            "grbl/$130-$132",
            "grbl/planner"
        ],
        "{:#}",
        bad.json
    );
    assert_eq!(bad.fix("grbl", "$10"), ("$10".into(), "3".into()));
    assert_eq!(bad.fix("grbl", "$20"), ("$20".into(), "0".into()));
    let (setting, value) = bad.fix("grbl", "$22");
    assert_eq!(setting, "the board's state");
    assert!(value.contains("$H"), "{value}");
    assert_eq!(
        bad.fix("grbl", "$110-$112"),
        ("$110".into(), "15000".into())
    );
    assert_eq!(bad.fix("grbl", "$120-$122"), ("$122".into(), "500".into()));
    assert_eq!(bad.fix("grbl", "$130-$132").0, "$130");
    assert_eq!(bad.fix("grbl", "planner"), ("$10".into(), "3".into()));
    assert!(system.shutdown().is_clean());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_reads_the_bus_while_the_services_run_and_opens_no_device() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("check-running");
    let config = util::config("check-run", &dir);
    let roles = [
        Role::Rig,
        Role::Sensor,
        Role::Watchdog,
        Role::Arm,
        Role::Camera,
    ];
    let mut system = System::start_some(config.clone(), &bin_dir(), &dir, &roles).unwrap();
    system
        .wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap();
    let running = check(&config, &dir, "running");
    assert_passes(&running);
    let sources = running.json["sources"].as_array().unwrap();
    assert_eq!(sources.len(), 3);
    assert!(sources.iter().all(|s| s["bus"] == true), "{sources:#?}");
    let names: Vec<&str> = running
        .items()
        .iter()
        .map(|i| i["name"].as_str().unwrap())
        .collect();
    assert!(
        names.contains(&"bridge") && names.contains(&"curl"),
        "{names:?}"
    );
    assert!(
        names.contains(&"rate") && names.contains(&"staleness"),
        "{names:?}"
    );
    // The rig's board saw one client open its port: the sensor.
    let log = std::fs::read_to_string(system.log_path(Role::Rig)).unwrap();
    assert_eq!(
        log.matches("load-cell client opened the port").count(),
        1,
        "{log}"
    );
    assert!(system.shutdown().is_clean());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_passes_on_the_fr3_rig_and_names_a_robot_that_does_not_answer() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("check-fr3");
    let Some(config) = util::franka_config("checkfr3", &dir) else {
        return;
    };
    let mut system = System::start_some(config.clone(), &bin_dir(), &dir, &[Role::Rig]).unwrap();
    system
        .wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap();
    let good = check(&config, &dir, "good");
    assert_passes(&good);
    assert!(
        good.items()
            .iter()
            .any(|i| i["device"] == "franka" && i["name"] == "mode"),
        "{:#}",
        good.json
    );
    let mut elsewhere = config.clone();
    // A loopback address no robot is bound on.
    elsewhere.franka.hostname = "127.0.0.254".into();
    let refused = check(&elsewhere, &dir, "elsewhere");
    assert_eq!(refused.failed(), ["franka/connect"]);
    assert_eq!(refused.fix("franka", "connect").0, "franka.hostname");
    assert!(system.shutdown().is_clean());
    let _ = std::fs::remove_dir_all(&dir);
}
