//! System tests of the load-cell line: the real sensor process reads the
//! real rig process's firmware over a pseudo-terminal, in each format, and
//! the tests compare what the board sent (its counter, the rig's record of
//! every bad input) with what the sensor published; and a tare is taken
//! only with the arm at rest clear of the hair.

use std::time::Duration;

use detangle::launch::System;
use detangle_shared::Config;
use detangle_shared::config::SensorFormat;
use detangle_shared::ipc::{self, Service};
use detangle_shared::messages::{
    ArmPhase, ArmState, BadInput, ForceSample, LineFault, RigCommand, Role, SensorHealth,
    SensorLink, Stamper, StopCause, TareOutcome, TareRequest,
};
use detangle_testkit::wait_until;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;

use crate::util::{self, Row, bin_dir, read_record, run_dir};

/// The rig and the sensor, and everything the sensor published.
struct LoadCellLine {
    system: System,
    ports: Option<Ports>,
    stamper: Stamper,
    samples: Vec<ForceSample>,
    health: Vec<SensorHealth>,
    dir: std::path::PathBuf,
}

struct Ports {
    forces: Subscriber<Service, ForceSample, ()>,
    health: Subscriber<Service, SensorHealth, ()>,
    rig: Publisher<Service, RigCommand, ()>,
}

impl LoadCellLine {
    /// Starts the rig and the sensor with the default configuration as
    /// `tweak` changes it, and waits for the first sample.
    fn start(name: &str, tweak: impl FnOnce(&mut Config)) -> LoadCellLine {
        let dir = run_dir(&format!("sensor-{name}"));
        let mut config = util::config(name, &dir);
        tweak(&mut config);
        config.validate().unwrap();
        let mut system =
            System::start_some(config, &bin_dir(), &dir, &[Role::Rig, Role::Sensor]).unwrap();
        let node = system.node();
        let ports = Ports {
            forces: ipc::subscriber(node, &ipc::FORCE).unwrap(),
            health: ipc::subscriber(node, &ipc::SENSOR_HEALTH).unwrap(),
            rig: ipc::publisher(node, &ipc::RIG_COMMAND).unwrap(),
        };
        system
            .wait_ready(Duration::from_secs(60), &util::shutdown())
            .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
        let mut line = LoadCellLine {
            system,
            ports: Some(ports),
            stamper: Stamper::default(),
            samples: vec![],
            health: vec![],
            dir,
        };
        let flowing = line.pump_until(Duration::from_secs(20), |l| !l.samples.is_empty());
        assert!(flowing, "no sample; logs in {}", line.dir.display());
        line
    }

    fn pump(&mut self) {
        let ports = self.ports.as_ref().unwrap();
        ipc::drain(&ports.forces, |f| self.samples.push(*f));
        ipc::drain(&ports.health, |h| self.health.push(*h));
    }

    fn pump_for(&mut self, duration: Duration) {
        self.pump_until(duration, |_| false);
    }

    fn pump_until(&mut self, timeout: Duration, done: impl Fn(&Self) -> bool) -> bool {
        wait_until(timeout, || {
            self.pump();
            done(self)
        })
    }

    /// The latest health, published after `after_ns`.
    fn health_after(&mut self, after_ns: u64) -> SensorHealth {
        let fresh = self.pump_until(Duration::from_secs(5), |l| {
            l.health
                .last()
                .is_some_and(|h| h.stamp.timestamp_ns > after_ns)
        });
        assert!(fresh, "no health published; logs in {}", self.dir.display());
        *self.health.last().unwrap()
    }

    fn command(&mut self, fault: LineFault, duration_ms: u32, bad_input: BadInput) {
        let command = RigCommand {
            stamp: self.stamper.stamp(),
            fault,
            force_n: 0.0,
            duration_ms,
            bad_input,
            wig: 0,
        };
        ipc::send(&self.ports.as_ref().unwrap().rig, command);
    }

    /// Sends one `Malformed` fault per kind, each over `ms` milliseconds
    /// with readings between them, and returns the health once the last
    /// has been counted.
    fn inject(&mut self, kinds: &[BadInput], ms: u32) -> SensorHealth {
        for &kind in kinds {
            self.command(LineFault::Malformed, ms, kind);
            self.pump_for(Duration::from_millis(u64::from(ms) * 3));
        }
        let done = util::now_ns();
        self.pump_for(Duration::from_millis(100));
        self.health_after(done)
    }

    /// Stops both processes and returns the rig's record; they must leave
    /// nothing behind.
    fn finish(mut self) -> Vec<Row> {
        self.ports = None;
        let record = self.system.config().rig.record.clone();
        let leftovers = self.system.shutdown();
        assert!(leftovers.is_clean(), "{leftovers:?}");
        let rows = read_record(std::path::Path::new(&record));
        let _ = std::fs::remove_dir_all(&self.dir);
        rows
    }
}

/// How many malformed inputs of `kind` the rig wrote.
fn written(rows: &[Row], kind: BadInput) -> u64 {
    rows.iter()
        .filter(|r| r.event == "bad" && r.detail == kind.name())
        .count() as u64
}

/// Checks that the counters of `samples` run on by one with no gap (modulo
/// `modulus`), and returns how many samples that is.
fn assert_no_gap(samples: &[ForceSample], modulus: u64) -> usize {
    for pair in samples.windows(2) {
        let (a, b) = (pair[0].device_counter, pair[1].device_counter);
        assert_eq!(
            (a + 1) % modulus,
            b,
            "a sample was lost between counters {a} and {b}"
        );
        assert!(b != ForceSample::NO_COUNTER);
        assert!(pair[1].stamp.timestamp_ns >= pair[0].stamp.timestamp_ns);
    }
    samples.len()
}

/// Runs a line for `seconds` and checks that every sample the board
/// counted arrived, none lost, at the configured rate.
fn every_sample_arrives(name: &str, seconds: u64, tweak: impl FnOnce(&mut Config)) {
    let _turn = util::one_at_a_time();
    let mut line = LoadCellLine::start(name, tweak);
    let rate = line.system.config().sensor.rate_hz;
    let binary = line.system.config().sensor.format == SensorFormat::Binary;
    line.pump_for(Duration::from_secs(seconds));
    let health = line.health_after(util::now_ns());
    let samples = std::mem::take(&mut line.samples);
    line.finish();

    let modulus = if binary { 1 << 16 } else { u64::MAX };
    let count = assert_no_gap(&samples, modulus);
    let expected = rate * seconds as f64;
    assert!(
        count as f64 >= 0.98 * expected,
        "{count} samples in {seconds} s at {rate} Hz"
    );
    assert_eq!(health.lost, 0, "{health:?}");
    // The health was published just before the last samples were taken in.
    let published_after = count as u64 - health.samples.min(count as u64);
    assert!(
        published_after < rate as u64,
        "{count} samples seen; {health:?}"
    );
    for kind in BadInput::ALL {
        if kind != BadInput::Banner {
            assert_eq!(health.rejected(kind), 0, "{}: {health:?}", kind.name());
        }
    }
    assert!(
        samples.iter().all(|s| s.force_n.abs() < 1.0),
        "a reading was decoded wrongly"
    );
    println!("{name}: {count} samples in {seconds} s at {rate} Hz, none lost");
}

/// The binary format, with the calibration of the simulated board's ADC.
fn binary_calibrated(config: &mut Config) {
    config.sensor.format = SensorFormat::Binary;
    config.sensor.zero = config.rig.adc_zero_counts;
    config.sensor.scale = 1.0 / config.rig.adc_counts_per_newton;
}

#[test]
fn every_csv_sample_arrives_at_1_khz_for_30_seconds() {
    every_sample_arrives("csv", 30, |config| {
        config.sensor.format = SensorFormat::Csv;
        config.sensor.csv_field = 3;
        config.sensor.csv_counter_field = 1;
        config.sensor.rate_hz = 1000.0;
    });
}

#[test]
fn every_binary_frame_arrives_at_2_khz_for_30_seconds() {
    every_sample_arrives("binary", 30, |config| {
        binary_calibrated(config);
        config.sensor.rate_hz = 2000.0;
        config.sensor.baud = 230_400;
    });
}

/// Injects every kind in `kinds` and checks that each was counted once per
/// input the rig wrote, and (with a counter) that none became a sample.
fn bad_inputs_are_counted(name: &str, kinds: &[BadInput], tweak: impl FnOnce(&mut Config)) {
    let _turn = util::one_at_a_time();
    let mut line = LoadCellLine::start(name, tweak);
    let sensor = &line.system.config().sensor;
    let counted = match sensor.format {
        SensorFormat::Binary => true,
        SensorFormat::Csv => sensor.csv_counter_field > 0,
        _ => false,
    };
    let before = line.health_after(0);
    let health = line.inject(kinds, 20);
    let samples = std::mem::take(&mut line.samples);
    let rows = line.finish();

    let mut total = 0;
    for &kind in kinds {
        let sent = written(&rows, kind);
        let got = health.rejected(kind) - before.rejected(kind);
        assert!(sent >= 10, "{name}: only {sent} {} written", kind.name());
        if kind == BadInput::Unframed {
            // Back-to-back junk is one run of bytes outside any frame.
            assert!((1..=sent).contains(&got), "{name}: {got} runs of {sent}");
        } else {
            assert_eq!(
                got,
                sent,
                "{name}: {} counted of those written",
                kind.name()
            );
        }
        total += sent;
    }
    if counted {
        // Each bad input took the board's counter on: its gap is the proof
        // that none of them became a sample.
        assert_eq!(health.lost - before.lost, total, "{name}: {health:?}");
    }
    // What the board could not measure reaches the watchdog as NaN, one
    // each; nothing else bad became a reading.
    let (invalid, readings): (Vec<&ForceSample>, Vec<&ForceSample>) =
        samples.iter().partition(|s| s.force_n.is_nan());
    assert_eq!(
        invalid.len() as u64,
        written(&rows, BadInput::NotFinite),
        "{name}"
    );
    assert!(
        readings.iter().all(|s| s.force_n.abs() < 1.0),
        "{name}: a bad input became a reading"
    );
}

#[test]
fn each_bad_text_line_is_counted_by_kind_and_gives_no_sample() {
    bad_inputs_are_counted(
        "badcsv",
        &[
            BadInput::Empty,
            BadInput::NotUtf8,
            BadInput::NotANumber,
            BadInput::NotFinite,
            BadInput::Overlong,
            BadInput::MissingField,
        ],
        |config| {
            config.sensor.format = SensorFormat::Csv;
            config.sensor.csv_field = 2;
            config.sensor.csv_counter_field = 1;
        },
    );
    bad_inputs_are_counted(
        "badlab",
        &[
            BadInput::UnknownUnit,
            BadInput::MissingField,
            BadInput::NotFinite,
        ],
        |config| config.sensor.format = SensorFormat::Labelled,
    );
}

#[test]
fn each_bad_frame_is_counted_by_kind_and_gives_no_sample() {
    bad_inputs_are_counted(
        "badbin",
        &[
            BadInput::BadChecksum,
            BadInput::NotFinite,
            BadInput::Unframed,
        ],
        binary_calibrated,
    );
}

#[test]
fn a_board_that_resets_on_open_and_a_pulled_cable_give_no_false_sample() {
    let _turn = util::one_at_a_time();
    let mut line = LoadCellLine::start("replug", |config| {
        config.rig.reset_on_open = true;
    });
    // Opened once: the tail of the line the open cut into, then the two
    // lines of the banner of the reset board.
    let first = line.health_after(util::now_ns());
    assert_eq!(
        (first.opened, first.rejected(BadInput::Banner)),
        (1, 3),
        "{first:?}"
    );

    line.command(LineFault::Unplug, 200, BadInput::Empty);
    let back = line.pump_until(Duration::from_secs(10), |l| {
        l.health.iter().any(|h| h.link == SensorLink::Vanished)
            && l.health.last().is_some_and(|h| h.opened == 2)
    });
    assert!(
        back,
        "the sensor did not reopen; logs in {}",
        line.dir.display()
    );
    let reopened = line.samples.len();
    line.pump_for(Duration::from_millis(300));
    let after = line.health_after(util::now_ns());
    let samples = std::mem::take(&mut line.samples);
    line.finish();

    assert!(samples.len() > reopened + 200, "samples did not flow again");
    assert_eq!(after.link, SensorLink::Open);
    // Each open: the tail of the line it cut into, the line the reset cut
    // off running into the banner, and the banner's second line.
    assert_eq!(after.rejected(BadInput::Banner), 6, "{after:?}");
    // A cut line such as `500` of `1.2500` never became a reading.
    let largest = samples.iter().map(|s| s.force_n.abs()).fold(0.0, f64::max);
    assert!(largest < 1.0, "a false reading of {largest} N");
}

#[test]
fn calibrate_finds_the_boards_zero_and_scale_and_keeps_the_rest_of_the_file() {
    use std::io::{BufRead, BufReader, Write};
    use std::process::{Command, Stdio};

    let _turn = util::one_at_a_time();
    let dir = run_dir("sensor-calibrate");
    let mut config = util::config("calib", &dir);
    config.sensor.format = SensorFormat::Counts;
    let mut system = System::start_some(config.clone(), &bin_dir(), &dir, &[Role::Rig]).unwrap();
    let rig = ipc::publisher(system.node(), &ipc::RIG_COMMAND).unwrap();
    system
        .wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap();
    // The file as an operator keeps it: a comment of their own on top.
    let path = dir.join("detangle.toml");
    let original = format!(
        "# rig 3, bench B\n{}",
        std::fs::read_to_string(&path).unwrap()
    );
    std::fs::write(&path, &original).unwrap();

    let mut calibrate = Command::new(bin_dir().join("detangle"))
        .args([
            "calibrate",
            "--mass-g",
            "500",
            "--samples",
            "500",
            "--config",
        ])
        .arg(&path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut input = calibrate.stdin.take().unwrap();
    let mut output = BufReader::new(calibrate.stdout.take().unwrap()).lines();
    let mut wait_for = |prompt: &str| loop {
        let line = output.next().expect("calibrate ended early").unwrap();
        if line.starts_with(prompt) {
            break;
        }
    };
    wait_for("Take everything off the brush");
    writeln!(input).unwrap();
    wait_for("Hang 500 g");
    let load = RigCommand {
        stamp: Stamper::default().stamp(),
        fault: LineFault::Load,
        force_n: 0.5 * detangle::calibrate::G,
        duration_ms: 0,
        bad_input: BadInput::Empty,
        wig: 0,
    };
    ipc::send(&rig, load);
    std::thread::sleep(Duration::from_millis(100));
    writeln!(input).unwrap();
    wait_for("wrote sensor.zero");
    assert!(calibrate.wait().unwrap().success());
    drop(rig);
    assert!(system.shutdown().is_clean());

    let written = std::fs::read_to_string(&path).unwrap();
    let calibrated = Config::parse(&written, "calibrated").unwrap();
    let (zero, scale) = (calibrated.sensor.zero, calibrated.sensor.scale);
    let true_scale = 1.0 / config.rig.adc_counts_per_newton;
    // Noise of 0.03 N averaged over 500 readings: the zero within 0.01 N,
    // the scale within 0.5 %.
    assert!(
        (zero - config.rig.adc_zero_counts).abs() * true_scale < 0.01,
        "zero {zero}"
    );
    assert!((scale / true_scale - 1.0).abs() < 0.005, "scale {scale}");
    // Everything but the two values is as it was.
    let changed: Vec<&str> = original
        .lines()
        .zip(written.lines())
        .filter(|(a, b)| a != b)
        .map(|(a, _)| a)
        .collect();
    assert_eq!(changed, ["zero = 0.0", "scale = 1.0"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_tare_is_refused_unless_the_arm_is_at_rest_clear_of_the_hair() {
    let _turn = util::one_at_a_time();
    let mut line = LoadCellLine::start("tare", |_| {});
    let node = line.system.node();
    let tares = ipc::publisher(node, &ipc::TARE_REQUEST).unwrap();
    let arm = ipc::publisher(node, &ipc::ARM_STATE).unwrap();
    let mut stamper = Stamper::default();
    let mut tare = |line: &mut LoadCellLine, state: Option<(ArmPhase, f64)>| {
        if let Some((phase, x_mm)) = state {
            let state = ArmState {
                stamp: stamper.stamp(),
                stroke: 1,
                phase,
                z_mm: 100.0,
                x_mm,
                stop_cause: StopCause::None,
                alarm: 0,
            };
            ipc::send(&arm, state);
        }
        let stamp = stamper.stamp();
        ipc::send(&tares, TareRequest { stamp });
        let answered = line.pump_until(Duration::from_secs(5), |l| {
            l.health.last().is_some_and(|h| {
                h.tare_request_ns == stamp.timestamp_ns && h.tare != TareOutcome::Running
            })
        });
        assert!(
            answered,
            "no answer to the tare; logs in {}",
            line.dir.display()
        );
        line.health.last().unwrap().tare
    };
    // No arm state known, mid-stroke, and at rest but with the brush in the hair.
    for state in [
        None,
        Some((ArmPhase::Stroking, 30.0)),
        Some((ArmPhase::Stopped, 0.0)),
        Some((ArmPhase::Idle, 30.0)),
    ] {
        assert_eq!(
            tare(&mut line, state),
            TareOutcome::ArmNotClear,
            "{state:?}"
        );
    }
    assert_eq!(
        tare(&mut line, Some((ArmPhase::Idle, 0.0))),
        TareOutcome::Done
    );
    drop((tares, arm));
    line.finish();
}
