//! System tests of what `deploy/` installs: each service binary tells
//! systemd it is ready once its channels are open and keeps pinging its
//! watchdog (a fake `NOTIFY_SOCKET`, as systemd would give it),
//! `install.sh` is idempotent, writes a robot's configuration and udev
//! rules, and `uninstall.sh` undoes it; a robot's configuration is taken by
//! its processes and refused by the rig.

use std::collections::BTreeMap;
use std::os::unix::net::UnixDatagram;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use detangle::launch::System;
use detangle_shared::Config;
use detangle_shared::config::FrameSourceKind;
use detangle_shared::ipc;
use detangle_shared::messages::Role;
use detangle_testkit::wait_until;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

use crate::util::{self, bin_dir, run_dir};

/// The services systemd runs (the rig is the simulator, not a service).
const SERVICES: [Role; 7] = [
    Role::Recorder,
    Role::Sensor,
    Role::Watchdog,
    Role::Arm,
    Role::Camera,
    Role::Controller,
    Role::Live,
];

/// systemd's watchdog timeout handed to each process: it must ping every 150 ms.
const WATCHDOG_USEC: u64 = 300_000;

/// One service started as systemd would start it, and its notify socket,
/// read at once by a thread of its own as systemd reads it: a unix datagram
/// socket queues only `net.unix.max_dgram_qlen` (10) messages, and a full
/// queue makes the service's notification fail. The child is killed when
/// dropped, so that a failing test leaves no process behind (a stray sensor
/// would reopen its port's link, which may by then name another test's
/// pseudo-terminal).
struct Notified {
    role: Role,
    child: Reaped,
    said: mpsc::Receiver<(Instant, String)>,
}

impl Notified {
    fn start(role: Role, run_dir: &Path) -> Notified {
        let path = run_dir.join(format!("notify-{}.sock", role.name()));
        let socket = UnixDatagram::bind(&path).unwrap();
        let (tell, said) = mpsc::channel();
        std::thread::spawn(move || {
            let mut buffer = [0u8; 256];
            // Ends when the test drops the receiver and the next message comes.
            while let Ok(n) = socket.recv(&mut buffer) {
                let at = Instant::now();
                for line in String::from_utf8_lossy(&buffer[..n]).lines() {
                    if tell.send((at, line.to_string())).is_err() {
                        return;
                    }
                }
            }
        });
        let log = std::fs::File::create(run_dir.join(format!("{}.log", role.name()))).unwrap();
        let child = Command::new(bin_dir().join(format!("detangle-{}", role.name())))
            .arg("--config")
            .arg(run_dir.join("detangle.toml"))
            .env("NOTIFY_SOCKET", &path)
            .env("WATCHDOG_USEC", WATCHDOG_USEC.to_string())
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap();
        Notified {
            role,
            child: Reaped(child),
            said,
        }
    }

    /// The notifications received within `window`, each with when it came.
    fn receive_for(&self, window: Duration) -> Vec<(Instant, String)> {
        self.receive_until(None, window)
    }

    /// The notifications received until `last` came (it included), or
    /// until `window` passed.
    fn receive_until(&self, last: Option<&str>, window: Duration) -> Vec<(Instant, String)> {
        let until = Instant::now() + window;
        let mut got = vec![];
        while let Some(left) = until.checked_duration_since(Instant::now()) {
            let Ok(message) = self.said.recv_timeout(left) else {
                break;
            };
            let done = last == Some(message.1.as_str());
            got.push(message);
            if done {
                break;
            }
        }
        got
    }
}

/// A child process killed when dropped.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

#[test]
fn every_service_says_ready_once_its_channels_are_open_and_keeps_pinging_the_watchdog() {
    let _turn = util::one_at_a_time();
    let name = "deploy-notify";
    let dir = run_dir(name);
    let mut config = util::config(name, &dir);
    config.live.bind = format!("127.0.0.1:{}", util::free_port());
    // The simulated rig gives the sensor and the arm their lines.
    let mut rig = System::start_some(config.clone(), &bin_dir(), &dir, &[Role::Rig]).unwrap();
    rig.wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
    let node = ipc::node(&config.ipc, "deploy-test").unwrap();
    let heartbeats = ipc::subscriber(&node, &ipc::HEARTBEAT).unwrap();

    let mut services: Vec<Notified> = SERVICES
        .iter()
        .map(|&role| Notified::start(role, &dir))
        .collect();
    let mut ready_at: BTreeMap<&str, Instant> = BTreeMap::new();
    wait_until(Duration::from_secs(60), || {
        for service in &services {
            for (at, line) in service.receive_for(Duration::from_millis(20)) {
                let ready = ready_at.contains_key(service.role.name());
                assert!(
                    ready || line != "WATCHDOG=1",
                    "{:?} pinged before READY",
                    service.role
                );
                if line == "READY=1" {
                    assert!(
                        ready_at.insert(service.role.name(), at).is_none(),
                        "{:?} said READY twice",
                        service.role
                    );
                }
            }
        }
        ready_at.len() == services.len()
    });
    assert_eq!(
        ready_at.len(),
        services.len(),
        "ready: {ready_at:?}; logs in {}",
        dir.display()
    );
    // Ready means its channels are open: its heartbeat is on the bus.
    let mut beating = std::collections::BTreeSet::new();
    wait_until(Duration::from_secs(5), || {
        ipc::drain(&heartbeats, |beat| {
            if let Some(service) = services.iter().find(|s| s.child.0.id() == beat.pid) {
                beating.insert(service.role.name());
            }
        });
        beating.len() == services.len()
    });
    assert_eq!(beating.len(), services.len(), "heartbeats from {beating:?}");

    // Then WATCHDOG=1 at about half the timeout, from every one.
    for service in &services {
        let pings: Vec<Instant> = service
            .receive_for(Duration::from_millis(1200))
            .into_iter()
            .filter(|(_, line)| line == "WATCHDOG=1")
            .map(|(at, _)| at)
            .collect();
        assert!(
            pings.len() >= 5,
            "{:?}: {} pings in 1.2 s with a 300 ms watchdog",
            service.role,
            pings.len()
        );
        let longest = pings.windows(2).map(|w| w[1] - w[0]).max().unwrap();
        assert!(
            longest < Duration::from_micros(WATCHDOG_USEC),
            "{:?}: {longest:?} between pings",
            service.role
        );
    }

    // A clean stop says STOPPING=1 and exits 0 (systemd waits far longer
    // than the 5 s given here before it kills).
    for service in &mut services {
        kill(Pid::from_raw(service.child.0.id() as i32), Signal::SIGTERM).unwrap();
        let said: Vec<String> = service
            .receive_until(Some("STOPPING=1"), Duration::from_secs(5))
            .into_iter()
            .map(|(_, line)| line)
            .collect();
        assert!(
            said.contains(&"STOPPING=1".to_string()),
            "{:?}: {said:?}",
            service.role
        );
        let status = service.child.0.wait().unwrap();
        assert!(status.success(), "{:?}: {status}", service.role);
    }
    drop(heartbeats);
    drop(node);
    let leftovers = rig.shutdown();
    assert!(leftovers.shm_files.is_empty(), "{leftovers:?}");
    let _ = std::fs::remove_dir_all(dir);
}

/// Every file under `root`, with its contents' length and modification time.
fn listing(root: &Path) -> BTreeMap<PathBuf, (u64, std::time::SystemTime, u32)> {
    use std::os::unix::fs::PermissionsExt;
    let mut files = BTreeMap::new();
    let mut dirs = vec![root.to_path_buf()];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let meta = std::fs::metadata(&path).unwrap();
            if meta.is_dir() {
                dirs.push(path);
            } else {
                let key = path.strip_prefix(root).unwrap().to_path_buf();
                files.insert(
                    key,
                    (
                        meta.len(),
                        meta.modified().unwrap(),
                        meta.permissions().mode(),
                    ),
                );
            }
        }
    }
    files
}

#[test]
fn install_twice_is_install_once_and_uninstall_removes_it() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("deploy-install");
    let root = dir.join("root");
    std::fs::create_dir_all(&root).unwrap();
    let script = |name: &str, args: &[&str]| {
        let output = Command::new(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("deploy")
                .join(name),
        )
        .args(args)
        .env("DESTDIR", &root)
        .env("DETANGLE_BIN_DIR", bin_dir())
        .output()
        .unwrap();
        assert!(
            output.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&output.stderr)
        );
    };
    script("install.sh", &[]);
    let first = listing(&root);
    for expected in [
        "usr/local/bin/detangle",
        "usr/local/bin/detangle-watchdog",
        "usr/local/bin/detangle-arm",
        "usr/local/bin/detangle-live",
        "etc/detangle/detangle.toml",
        "etc/detangle/devices.conf",
        "etc/systemd/system/detangle.target",
        "etc/systemd/system/detangle-arm.service",
        "etc/systemd/system/detangle-live.service",
        "etc/udev/rules.d/99-detangle.rules",
        "etc/sudoers.d/detangle",
    ] {
        assert!(
            first.contains_key(Path::new(expected)),
            "{expected} missing: {first:?}"
        );
    }
    // The installed configuration is valid and names the robot PC's paths.
    let config = Config::load(Some(&root.join("etc/detangle/detangle.toml"))).unwrap();
    assert_eq!(config.ipc.root_path, "/run/detangle/iceoryx2/");
    assert_eq!(config.sensor.port, "/dev/detangle-loadcell");
    assert_eq!(config.arm.port, "/dev/detangle-arm");
    assert_eq!(config.recorder.dir, "/var/lib/detangle/sessions");
    assert_eq!(config.camera.source, FrameSourceKind::Webcam);
    assert_eq!(config.camera.path, "/dev/detangle-camera");
    let text = std::fs::read_to_string(root.join("etc/detangle/detangle.toml")).unwrap();
    let table: toml_edit::DocumentMut = text.parse().unwrap();
    assert!(
        !table.contains_key("rig") && !table.contains_key("wigs"),
        "a robot's configuration has nothing of the simulated rig: {:?}",
        table.iter().map(|(key, _)| key).collect::<Vec<_>>()
    );
    let rules = std::fs::read_to_string(root.join("etc/udev/rules.d/99-detangle.rules")).unwrap();
    assert!(
        rules.contains(
            r#"ATTRS{idVendor}=="1a86", ATTRS{idProduct}=="7523", SYMLINK+="detangle-loadcell""#
        ),
        "{rules}"
    );
    assert!(!rules.contains('@'), "{rules}");

    // An operator's edit survives a second install, which changes nothing else.
    let config_path = root.join("etc/detangle/detangle.toml");
    let edited = std::fs::read_to_string(&config_path).unwrap() + "\n# edited\n";
    std::fs::write(&config_path, &edited).unwrap();
    let before = listing(&root);
    std::thread::sleep(Duration::from_millis(20));
    script("install.sh", &[]);
    let after = listing(&root);
    assert_eq!(
        before.keys().collect::<Vec<_>>(),
        after.keys().collect::<Vec<_>>()
    );
    assert_eq!(std::fs::read_to_string(&config_path).unwrap(), edited);
    for (path, (len, _, mode)) in &after {
        assert_eq!(
            (before[path].0, before[path].2),
            (*len, *mode),
            "{}",
            path.display()
        );
    }

    // Uninstall keeps the configuration; --purge removes it too.
    script("uninstall.sh", &[]);
    let kept: Vec<PathBuf> = listing(&root).into_keys().collect();
    assert_eq!(
        kept,
        [
            PathBuf::from("etc/detangle/detangle.toml"),
            PathBuf::from("etc/detangle/devices.conf")
        ]
    );
    script("uninstall.sh", &["--purge"]);
    assert!(listing(&root).is_empty());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn two_devices_with_the_same_usb_ids_are_told_apart_by_serial_number() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("deploy-serial");
    let root = dir.join("root");
    let devices = root.join("etc/detangle/devices.conf");
    std::fs::create_dir_all(devices.parent().unwrap()).unwrap();
    let install = |conf: &str| {
        std::fs::write(&devices, conf).unwrap();
        Command::new(Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/install.sh"))
            .env("DESTDIR", &root)
            .env("DETANGLE_BIN_DIR", bin_dir())
            .output()
            .unwrap()
    };
    // Two FTDI adapters: the load cell's and the arm's.
    let shipped = include_str!("../../deploy/devices.conf");
    let two_ftdi = shipped
        .replace("LOADCELL_VENDOR=1a86", "LOADCELL_VENDOR=0403")
        .replace("LOADCELL_PRODUCT=7523", "LOADCELL_PRODUCT=6001")
        .replace("LOADCELL_SERIAL=\n", "LOADCELL_SERIAL=A10K3ZQ1\n")
        .replace("ARM_SERIAL=\n", "ARM_SERIAL=AB0LX2_9.b\n");
    let output = install(&two_ftdi);
    assert!(output.status.success(), "{output:?}");
    let rules = std::fs::read_to_string(root.join("etc/udev/rules.d/99-detangle.rules")).unwrap();
    for (serial, name) in [("A10K3ZQ1", "loadcell"), ("AB0LX2_9.b", "arm")] {
        let rule = format!(
            r#"ATTRS{{idVendor}}=="0403", ATTRS{{idProduct}}=="6001", ATTRS{{serial}}=="{serial}", SYMLINK+="detangle-{name}""#
        );
        assert!(rules.contains(&rule), "{rule} in {rules}");
    }
    assert!(
        rules.contains(r#"ATTRS{idProduct}=="082d", ATTR{index}"#),
        "no serial, no match on it: {rules}"
    );
    // A serial number that is not one is refused by name.
    let output = install(&shipped.replace("CAMERA_SERIAL=\n", "CAMERA_SERIAL=\"a/b\"\n"));
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains(r#"CAMERA_SERIAL="a/b""#) && stderr.contains("a serial number is"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_robots_hair_of_any_length_is_taken_by_its_processes_and_refused_by_the_rig() {
    let _turn = util::one_at_a_time();
    let name = "deploy-robot-hair";
    let dir = run_dir(name);
    let mut config = util::config(name, &dir);
    config.session.hair_length_mm = 230.0;
    config.validate().unwrap();
    let refusal = "session.hair_length_mm = 230: must be the length of the wig in the rig";

    // A robot's process starts on it.
    let mut robot =
        System::start_some(config.clone(), &bin_dir(), &dir, &[Role::Watchdog]).unwrap();
    robot
        .wait_ready(Duration::from_secs(30), &util::shutdown())
        .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
    assert!(robot.shutdown().is_clean());

    // The rig refuses it, in the launcher (the demo, the benches) and in its own process.
    let err = System::start_some(config.clone(), &bin_dir(), &dir, &[Role::Rig])
        .err()
        .expect("the launcher refuses a rig whose wig is not the hair's length");
    assert!(err.to_string().starts_with(refusal), "{err}");
    let file = dir.join("robot.toml");
    std::fs::write(&file, config.to_toml()).unwrap();
    let output = Command::new(bin_dir().join("detangle-rig"))
        .arg("--config")
        .arg(&file)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains(refusal), "{stderr}");
    let _ = std::fs::remove_dir_all(dir);
}

/// Where [`probe_opening_the_clear_request_channel`] finds the configuration.
const PROBE_ENV: &str = "DETANGLE_PROBE_CONFIG";
/// The probe's full name in the test binary, for `--exact`.
const PROBE_TEST: &str = "deploy::probe_opening_the_clear_request_channel";

/// Run by [`a_process_of_another_user_cannot_open_the_channels`] as another
/// user, from this very test binary: opens the watchdog's clear-request
/// channel and says whether it could.
#[test]
#[ignore = "a helper: the permission test runs it as another user"]
fn probe_opening_the_clear_request_channel() {
    let path = std::env::var(PROBE_ENV).expect("run by the permission test");
    let config = Config::load(Some(Path::new(&path))).unwrap();
    let opened = ipc::node(&config.ipc, "probe")
        .and_then(|node| ipc::publisher(&node, &ipc::CLEAR_REQUEST).map(drop));
    match opened {
        Ok(()) => println!("PROBE opened"),
        Err(e) => println!("PROBE refused: {e}"),
    }
}

#[test]
fn a_process_of_another_user_cannot_open_the_channels() {
    let _turn = util::one_at_a_time();
    if !nix::unistd::Uid::effective().is_root() {
        eprintln!("skipped: only root can start processes as two other users here");
        return;
    }
    // Two users with no account: the services' user, and anyone else.
    const SERVICE_USER: u32 = 61_001;
    const OTHER_USER: u32 = 61_002;
    let mut watchdog = util::WatchdogAs::start("deploy-users", SERVICE_USER);
    let (config, config_path) = (watchdog.config.clone(), watchdog.config_path.clone());
    std::thread::sleep(Duration::from_millis(500));

    let probe = |uid: u32| -> String {
        let output = Command::new(std::env::current_exe().unwrap())
            .args([PROBE_TEST, "--exact", "--ignored", "--nocapture"])
            .env(PROBE_ENV, &config_path)
            .uid(uid)
            .gid(uid)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&output.stdout);
        stdout
            .lines()
            .find(|l| l.starts_with("PROBE"))
            .unwrap_or_else(|| {
                panic!(
                    "no probe line: {stdout} {}",
                    String::from_utf8_lossy(&output.stderr)
                )
            })
            .to_string()
    };
    // The services' own user opens it (the test would see a refusal for any
    // other reason as well), another user is refused.
    assert_eq!(probe(SERVICE_USER), "PROBE opened");
    let other = probe(OTHER_USER);
    assert!(other.starts_with("PROBE refused: "), "{other}");

    watchdog.stop();
    // SAFETY: the watchdog and both probes have exited.
    unsafe { ipc::remove_instance(&config.ipc) }.unwrap();
    assert!(ipc::shm_files(&config.ipc).is_empty());
    let _ = std::fs::remove_dir_all(&watchdog.dir);
}
