//! The bridge over a real pseudo-terminal to the rig's GRBL model, the
//! rig running on a thread of the test as its own process would run it,
//! with a stand-in watchdog publishing on a private iceoryx2 instance:
//! connection, streaming under a lease with flow control, a STOP
//! mid-stroke that the STOP thread writes on its own (and no line after
//! it), refusal while latched, release, the watchdog falling silent and
//! coming back, and the line hanging up. What the arm received is read
//! from the rig's record.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use detangle_arm::bridge::Bridge;
use detangle_arm::cycle;
use detangle_arm::grbl::{JOG_CANCEL, Position};
use detangle_arm::link::{Link, LinkError};
use detangle_arm::plan::{Jog, MotionPlan, MotionSettings};
use detangle_arm::stop_link::StopLink;
use detangle_arm::stop_thread::{self, StopSettings};
use detangle_shared::clock;
use detangle_shared::config::{ArmConfig, Config, IpcConfig, RigArm, StopAction};
use detangle_shared::ipc;
use detangle_shared::messages::{
    ArmPhase, ArmState, ClearRefusal, Lease, MotionKind, Role, SafetyState, Stamper, StopCause,
    StopReport, StrokeCommand,
};
use detangle_testkit::{Instance, ServiceThread, wait_until};

/// How long any wait of this test may take.
const PATIENCE: Duration = Duration::from_secs(20);

/// What the arm received, in order, from the rig's record.
#[derive(Debug, Clone, PartialEq)]
enum Received {
    /// A jog line, when the arm's controller executed it.
    Line(String),
    /// A realtime byte other than a status query, when it arrived.
    Realtime(u8),
}

/// One row of the rig's record, as far as this test reads it.
#[derive(Debug, Clone)]
struct Row {
    event: String,
    /// Where the arm was at the row's time: X and Z (Y stays 0 here).
    x_mm: f64,
    z_mm: f64,
    detail: String,
}

/// The rows of the rig's record, read as they reach its file.
struct Record {
    file: Option<File>,
    path: PathBuf,
    read: u64,
    partial: String,
    rows: Vec<Row>,
}

impl Record {
    /// Reads what reached the file since the last call; a row is taken
    /// once its line is whole.
    fn update(&mut self) -> &[Row] {
        if self.file.is_none() {
            self.file = File::open(&self.path).ok();
        }
        if let Some(file) = &mut self.file {
            let mut text = String::new();
            file.seek(SeekFrom::Start(self.read)).unwrap();
            let n = file.read_to_string(&mut text).unwrap();
            self.read += n as u64;
            self.partial.push_str(&text);
            while let Some(end) = self.partial.find('\n') {
                let line: String = self.partial.drain(..=end).collect();
                let fields: Vec<&str> = line.trim_end().splitn(5, ',').collect();
                if let [_, event, x, z, detail] = fields[..]
                    && let (Ok(x_mm), Ok(z_mm)) = (x.parse(), z.parse())
                {
                    self.rows.push(Row {
                        event: event.to_string(),
                        x_mm,
                        z_mm,
                        detail: detail.to_string(),
                    });
                }
            }
        }
        &self.rows
    }
}

/// The rig, its arm at `arm.port`, and its record of what the arm received.
struct Rig {
    service: ServiceThread,
    record: Mutex<Record>,
}

impl Rig {
    /// Starts the rig with `config` and waits for its arm's terminal.
    fn start(config: &Config) -> Rig {
        let service = ServiceThread::spawn(Role::Rig, config.clone(), detangle_rig::run);
        let port = Path::new(&config.arm.port);
        assert!(
            wait_until(PATIENCE, || port.exists()),
            "the rig's arm never appeared at {}",
            port.display()
        );
        Rig {
            service,
            record: Mutex::new(Record {
                file: None,
                path: PathBuf::from(&config.rig.record),
                read: 0,
                partial: String::new(),
                rows: Vec::new(),
            }),
        }
    }

    /// Every row of the record that has reached its file.
    fn rows(&self) -> Vec<Row> {
        self.record.lock().unwrap().update().to_vec()
    }

    /// Waits until every row so far has reached the file: the rig writes
    /// its record out every [`detangle_rig::record::FLUSH_PERIOD_NS`].
    fn catch_up(&self) {
        let flush = Duration::from_nanos(detangle_rig::record::FLUSH_PERIOD_NS);
        std::thread::sleep(2 * flush);
    }

    /// The jog lines and realtime bytes the arm received so far.
    fn received(&self) -> Vec<Received> {
        let record = &mut *self.record.lock().unwrap();
        record
            .update()
            .iter()
            .filter_map(|row| match row.event.as_str() {
                "line" if row.detail.starts_with("$J=") => Some(Received::Line(row.detail.clone())),
                "rt" => Some(Received::Realtime(realtime_byte(&row.detail))),
                _ => None,
            })
            .collect()
    }

    /// The jog lines the arm received so far.
    fn lines(&self) -> Vec<String> {
        self.received()
            .into_iter()
            .filter_map(|r| match r {
                Received::Line(l) => Some(l),
                Received::Realtime(_) => None,
            })
            .collect()
    }

    /// Stops the rig, which closes its end of the line.
    fn hang_up(self) {
        self.service.stop().unwrap();
    }
}

/// The byte a record's `rt` row names (`!`, `~`, `0x85`, `0x18`).
fn realtime_byte(detail: &str) -> u8 {
    match detail.strip_prefix("0x") {
        Some(hex) => u8::from_str_radix(hex, 16).unwrap(),
        None => detail.as_bytes()[0],
    }
}

/// The most of `jogs` the arm's controller held at once: a jog counts from
/// its line's row (when it entered the planner) until the arm's position,
/// as the record has it, has reached its target.
fn deepest_planner(rows: &[Row], jogs: &[Jog]) -> usize {
    let (mut planned, mut finished, mut deepest) = (0, 0, 0);
    for row in rows {
        let at = Position {
            x: row.x_mm,
            y: 0.0,
            z: row.z_mm,
        };
        while finished < planned && jogs[finished].reached(&at) {
            finished += 1;
        }
        if row.event == "line" && row.detail.starts_with("$J=") && planned < jogs.len() {
            planned += 1;
            deepest = deepest.max(planned - finished);
        }
    }
    deepest
}

/// What the stand-in watchdog publishes.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Verdict {
    Clear,
    Latched,
    Silent,
}

/// The watchdog reduced to its outputs: the safety state every 10 ms
/// (unless silent), and the STOP event rung with a newly latched state.
struct FakeWatchdog {
    verdict: mpsc::Sender<Verdict>,
    thread: JoinHandle<()>,
}

impl FakeWatchdog {
    fn spawn(ipc_config: IpcConfig) -> FakeWatchdog {
        let (verdict, verdicts) = mpsc::channel();
        let (ready, started) = mpsc::channel();
        let thread = std::thread::spawn(move || {
            let node = ipc::node(&ipc_config, "pty-test-watchdog").unwrap();
            let publisher = ipc::publisher(&node, &ipc::SAFETY).unwrap();
            let notifier = ipc::notifier(&node, &ipc::STOP_EVENT).unwrap();
            ready.send(()).unwrap();
            let mut stamper = Stamper::default();
            let mut current = Verdict::Silent;
            loop {
                match verdicts.recv_timeout(Duration::from_millis(10)) {
                    Ok(next) => {
                        let newly_latched = next == Verdict::Latched && current != next;
                        current = next;
                        if newly_latched {
                            ipc::send(&publisher, safety(&mut stamper, true));
                            ipc::notify(&notifier);
                            continue;
                        }
                    }
                    Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => return,
                }
                if current != Verdict::Silent {
                    let latched = current == Verdict::Latched;
                    ipc::send(&publisher, safety(&mut stamper, latched));
                }
            }
        });
        started.recv().unwrap();
        FakeWatchdog { verdict, thread }
    }

    fn set(&self, verdict: Verdict) {
        self.verdict.send(verdict).unwrap();
    }

    fn stop(self) {
        drop(self.verdict);
        self.thread.join().unwrap();
    }
}

fn safety(stamper: &mut Stamper, latched: bool) -> SafetyState {
    let now = clock::now_ns();
    SafetyState {
        stamp: stamper.stamp_at(now),
        latched,
        cause: if latched {
            StopCause::ForceThreshold
        } else {
            StopCause::None
        },
        force_n: if latched { 10.4 } else { 0.0 },
        sample_timestamp_ns: if latched { now - 200_000 } else { 0 },
        clear_request: 0,
        clear_refusal: ClearRefusal::None,
        withdraw_allowed: false,
    }
}

struct Harness {
    bridge: Bridge,
    link: Link,
    stop: Arc<StopLink>,
    states: Vec<ArmState>,
    /// The motion whose lease every pass renews, as a live controller does
    /// (the bridge holds a lease for `controller.lease_ms` at most).
    renewing: Option<u32>,
}

impl Harness {
    fn pass(&mut self, leases: &[Lease], commands: &[StrokeCommand]) -> Result<(), LinkError> {
        if let Some(granted) = leases.last() {
            self.renewing = Some(granted.stroke);
        }
        let renewed: Vec<Lease> = self.renewing.map(lease).into_iter().collect();
        let leases = if leases.is_empty() { &renewed } else { leases };
        let result = cycle(
            &mut self.bridge,
            &mut self.link,
            &self.stop,
            leases,
            commands,
        );
        self.states.extend(self.bridge.take_states());
        result
    }

    fn until(&mut self, what: &str, done: impl Fn(&Harness) -> bool) {
        let reached = wait_until(PATIENCE, || {
            if done(self) {
                return true;
            }
            self.pass(&[], &[]).unwrap();
            false
        });
        assert!(
            reached,
            "timed out waiting for {what}; states: {:?}",
            self.states.last()
        );
    }

    fn last(&self) -> (ArmPhase, u32, StopCause) {
        let state = self.states.last().unwrap();
        (state.phase, state.stroke, state.stop_cause)
    }
}

fn command(stroke: u32) -> StrokeCommand {
    StrokeCommand {
        stamp: Stamper::default().stamp(),
        stroke,
        kind: MotionKind::Stroke,
        y_mm: 0.0,
        start_z_mm: 120.0,
        end_z_mm: 5.0,
        feed_mm_per_min: 6000.0,
    }
}

/// A lease of `controller.lease_ms` from now, for `stroke`.
fn lease(stroke: u32) -> Lease {
    Lease {
        stamp: Stamper::default().stamp(),
        stroke,
        valid_until_ns: clock::now_ns() + 100_000_000,
    }
}

fn jog_cancels(rig: &Rig) -> usize {
    rig.received()
        .iter()
        .filter(|r| **r == Received::Realtime(JOG_CANCEL))
        .count()
}

#[test]
fn the_stop_thread_stops_a_stroke_before_any_further_line() {
    let instance = Instance::new("arm");
    let ipc_config = instance.ipc().clone();
    let dir = std::env::temp_dir().join(format!("detangle-arm-pty-{}", std::process::id()));
    let mut config = Config {
        ipc: ipc_config.clone(),
        arm: ArmConfig {
            port: dir.join("arm").display().to_string(),
            status_hz: 200.0,
            watchdog_timeout_ms: 1000.0,
            // The jog cancel, whose every byte the rig's record shows.
            stop_action: StopAction::JogCancel,
            ..ArmConfig::default()
        },
        ..Config::default()
    };
    config.sensor.port = dir.join("loadcell").display().to_string();
    config.rig.record = dir.join("record.csv").display().to_string();
    config.validate().unwrap();
    let path = config.arm.port.clone();
    let grbl = Rig::start(&config);
    let node = ipc::node(&ipc_config, "pty-test").unwrap();
    let reports = ipc::subscriber(&node, &ipc::STOP_REPORT).unwrap();
    let next_report = || {
        let mut got: Vec<StopReport> = Vec::new();
        let reported = wait_until(PATIENCE, || {
            ipc::drain(&reports, |r| got.push(*r));
            !got.is_empty()
        });
        assert!(reported, "timed out waiting for a stop report");
        got[0]
    };
    let stop_link = Arc::new(StopLink::default());
    let stop_thread = stop_thread::spawn(StopSettings::from(&config), stop_link.clone()).unwrap();
    let watchdog = FakeWatchdog::spawn(ipc_config.clone());
    let link = Link::open(&path, config.arm.baud).unwrap();
    stop_link.attach(link.duplicate().unwrap());
    let mut harness = Harness {
        bridge: Bridge::new(&config),
        link,
        stop: stop_link,
        states: Vec::new(),
        renewing: None,
    };
    harness.bridge.link_opened(clock::now_ns());
    harness.link.write(&harness.bridge.take_output()).unwrap();
    harness.until("the arm to answer", |h| {
        h.bridge.phase() != ArmPhase::Connecting
    });
    assert_eq!(
        harness.last(),
        (ArmPhase::Stopped, 0, StopCause::WatchdogSilent),
        "stopped until the watchdog is heard"
    );
    watchdog.set(Verdict::Clear);
    harness.until("the watchdog's release", |h| {
        h.bridge.phase() == ArmPhase::Idle
    });
    assert_eq!(harness.last(), (ArmPhase::Idle, 0, StopCause::None));

    // A whole stroke: exactly the planned lines, never more than two blocks queued.
    // As the bridge plans once the board's `$$` gave its accelerations.
    let mut settings = MotionSettings::new(&config);
    settings.on_board([config.rig.accel_mm_per_s2; 3]);
    let expected: Vec<String> = MotionPlan::new(&command(1), &settings, &Position::default())
        .unwrap()
        .jogs()
        .iter()
        .map(|j| j.line())
        .collect();
    let from = harness.states.len();
    harness.pass(&[lease(1)], &[command(1)]).unwrap();
    harness.until("stroke 1 to finish", |h| {
        h.last() == (ArmPhase::Idle, 1, StopCause::None)
    });
    grbl.catch_up();
    assert_eq!(grbl.lines(), expected);
    let jogs = MotionPlan::new(&command(1), &settings, &Position::default())
        .unwrap()
        .jogs()
        .to_vec();
    assert_eq!(deepest_planner(&grbl.rows(), &jogs), 2);
    // The phases of stroke 1, after the status reports that came before it.
    let phases: Vec<ArmPhase> = harness.states[from..]
        .iter()
        .map(|s| s.phase)
        .skip_while(|p| *p == ArmPhase::Idle)
        .fold(Vec::new(), |mut seen, p| {
            if seen.last() != Some(&p) {
                seen.push(p);
            }
            seen
        });
    assert_eq!(
        phases,
        [
            ArmPhase::Approaching,
            ArmPhase::Stroking,
            ArmPhase::Retracting,
            ArmPhase::Idle
        ]
    );

    // Stroke 2, stopped in the middle of the brushing while the main loop
    // is not running: the stop byte is the stop thread's alone.
    let before = grbl.lines().len();
    harness.pass(&[lease(2)], &[command(2)]).unwrap();
    harness.until("stroke 2 to be brushing", |h| {
        h.bridge.phase() == ArmPhase::Stroking && grbl.lines().len() >= before + 6
    });
    watchdog.set(Verdict::Latched);
    assert!(
        wait_until(PATIENCE, || jog_cancels(&grbl) == 1),
        "timed out waiting for the jog cancel to reach the arm"
    );
    let report = next_report();
    assert_eq!(
        (report.cause, report.stop_byte),
        (StopCause::ForceThreshold, JOG_CANCEL)
    );
    assert!(
        report.trigger_ns < report.latched_ns
            && report.latched_ns <= report.received_ns
            && report.received_ns <= report.written_ns,
        "{report:?}"
    );
    // The main loop catches up: it halts the motion and writes no further line.
    let stop_seen = Instant::now();
    while stop_seen.elapsed() < Duration::from_millis(200) {
        harness.pass(&[], &[]).unwrap();
    }
    grbl.catch_up();
    let received = grbl.received();
    let stop_at = received
        .iter()
        .position(|r| *r == Received::Realtime(JOG_CANCEL))
        .unwrap();
    assert!(
        received[stop_at..]
            .iter()
            .all(|r| matches!(r, Received::Realtime(_))),
        "a line followed the jog cancel: {received:?}"
    );
    // Stroke 2 starts where stroke 1 ended, clear of the hair at its end height.
    let end_of_one = Position {
        z: command(1).end_z_mm,
        ..Position::default()
    };
    let expected: Vec<String> = MotionPlan::new(&command(2), &settings, &end_of_one)
        .unwrap()
        .jogs()
        .iter()
        .map(|j| j.line())
        .collect();
    let stroke_two = &grbl.lines()[before..];
    assert!(
        stroke_two.len() < expected.len(),
        "the STOP came before the stroke ended"
    );
    assert_eq!(stroke_two, &expected[..stroke_two.len()]);
    assert_eq!(
        harness.last(),
        (ArmPhase::Stopped, 2, StopCause::ForceThreshold)
    );
    // One stop byte for the STOP, and one more for each jog written before
    // it whose `ok` came after it (it may have entered the planner after
    // the cancel, as on GRBL when the line still waited in its receive
    // buffer): at most the two lines flow control lets be in flight.
    let cancels = jog_cancels(&grbl);
    assert!(
        (1..=3).contains(&cancels),
        "{cancels} stop bytes for one STOP"
    );

    // Refused while latched: published as Stopped for that stroke, nothing sent.
    let sent = grbl.lines().len();
    harness.pass(&[lease(3)], &[command(3)]).unwrap();
    assert_eq!(
        harness.last(),
        (ArmPhase::Stopped, 3, StopCause::ForceThreshold)
    );
    for _ in 0..50 {
        harness.pass(&[], &[]).unwrap();
    }
    grbl.catch_up();
    assert_eq!(grbl.lines().len(), sent);

    // Released: Idle again, still reporting stroke 1 as the last one completed.
    watchdog.set(Verdict::Clear);
    harness.until("the release", |h| h.bridge.phase() == ArmPhase::Idle);
    assert_eq!(harness.last(), (ArmPhase::Idle, 1, StopCause::None));

    // The watchdog falls silent: after its timeout the stop thread stops the arm.
    watchdog.set(Verdict::Silent);
    harness.until("the silence to be noticed", |h| {
        h.bridge.phase() == ArmPhase::Stopped
    });
    assert_eq!(
        harness.last(),
        (ArmPhase::Stopped, 1, StopCause::WatchdogSilent)
    );
    assert!(
        wait_until(PATIENCE, || jog_cancels(&grbl) == cancels + 1),
        "timed out waiting for the silence's jog cancel"
    );
    let report = next_report();
    assert_eq!(report.cause, StopCause::WatchdogSilent);
    assert!(
        report.trigger_ns <= report.latched_ns
            && report.latched_ns == report.received_ns
            && report.received_ns <= report.written_ns,
        "{report:?}"
    );
    harness.pass(&[lease(4)], &[command(4)]).unwrap();
    assert_eq!(
        harness.last(),
        (ArmPhase::Stopped, 4, StopCause::WatchdogSilent),
        "refused while the watchdog is silent"
    );
    watchdog.set(Verdict::Clear);
    harness.until("the watchdog to be heard again", |h| {
        h.bridge.phase() == ArmPhase::Idle
    });

    // The other end goes away: the pass fails, and the bridge reports Connecting.
    grbl.hang_up();
    let mut failed = None;
    let noticed = wait_until(Duration::from_secs(10), || {
        failed = harness.pass(&[], &[]).err();
        failed.is_some()
    });
    assert!(noticed, "the hang-up was not noticed");
    let err = failed.unwrap();
    assert!(
        err.to_string().starts_with(&format!("arm.port {path}: ")),
        "{err}"
    );
    harness.stop.detach();
    harness.bridge.link_lost(clock::now_ns());
    harness.states.extend(harness.bridge.take_states());
    assert_eq!(harness.last().0, ArmPhase::Connecting);

    watchdog.stop();
    stop_thread.stop();
    drop(reports);
    drop(node);
    // SAFETY: every node of this test's instance is gone.
    let left = unsafe { instance.remove() };
    assert_eq!(left, Vec::<PathBuf>::new(), "shared memory left behind");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The lines other than jogs the arm received so far, in order.
fn other_lines(rig: &Rig) -> Vec<String> {
    rig.rows()
        .into_iter()
        .filter(|row| row.event == "line" && !row.detail.starts_with("$J="))
        .map(|row| row.detail)
        .collect()
}

/// A bridge on a new line to `port`, with its own stop thread.
fn connect(config: &Config) -> (Harness, stop_thread::StopThread) {
    let stop_link = Arc::new(StopLink::default());
    let stop_thread = stop_thread::spawn(StopSettings::from(config), stop_link.clone()).unwrap();
    let link = Link::open(&config.arm.port, config.arm.baud).unwrap();
    stop_link.attach(link.duplicate().unwrap());
    let mut harness = Harness {
        bridge: Bridge::new(config),
        link,
        stop: stop_link,
        states: Vec::new(),
        renewing: None,
    };
    harness.bridge.link_opened(clock::now_ns());
    harness.link.write(&harness.bridge.take_output()).unwrap();
    (harness, stop_thread)
}

/// A test of the alarm lock: its own instance and directory, the rig with
/// `arm` and `homing`, and a watchdog that has released the arm.
struct AlarmTest {
    instance: Instance,
    dir: PathBuf,
    config: Config,
    rig: Rig,
    watchdog: FakeWatchdog,
}

impl AlarmTest {
    fn start(tag: &str, arm: RigArm, homing: bool) -> AlarmTest {
        let instance = Instance::new(tag);
        let dir = std::env::temp_dir().join(format!("detangle-{tag}-{}", std::process::id()));
        let mut config = Config {
            ipc: instance.ipc().clone(),
            arm: ArmConfig {
                port: dir.join("arm").display().to_string(),
                status_hz: 200.0,
                watchdog_timeout_ms: 1000.0,
                ..ArmConfig::default()
            },
            ..Config::default()
        };
        config.sensor.port = dir.join("loadcell").display().to_string();
        config.rig.record = dir.join("record.csv").display().to_string();
        config.rig.arm = arm;
        config.rig.homing = homing;
        config.validate().unwrap();
        let rig = Rig::start(&config);
        let watchdog = FakeWatchdog::spawn(config.ipc.clone());
        watchdog.set(Verdict::Clear);
        AlarmTest {
            instance,
            dir,
            config,
            rig,
            watchdog,
        }
    }

    /// The board raised `ALARM:alarm` during stroke 1: the bridge published
    /// it once, then refuses stroke 2 with the alarm, sends no jog, and
    /// never unlocks the board.
    fn check_locked(&self, harness: &mut Harness, alarm: u16) {
        let alarmed = *harness.states.last().unwrap();
        assert_eq!(
            (alarmed.phase, alarmed.stroke, alarmed.alarm),
            (ArmPhase::Fault, 1, alarm)
        );
        assert_eq!(harness.bridge.take_alarm(), Some(alarm));
        assert_eq!(harness.bridge.take_alarm(), None, "published once");
        self.rig.catch_up();
        let jogs = self.rig.lines().len();
        harness.pass(&[lease(2)], &[command(2)]).unwrap();
        let quiet = Instant::now();
        while quiet.elapsed() < Duration::from_secs(1) {
            harness.pass(&[], &[]).unwrap();
        }
        let refused = *harness.states.last().unwrap();
        assert_eq!(
            (refused.phase, refused.stroke, refused.alarm),
            (ArmPhase::Fault, 2, alarm)
        );
        self.rig.catch_up();
        assert_eq!(
            self.rig.lines().len(),
            jogs,
            "no jog while the board is in Alarm"
        );
        assert!(
            !other_lines(&self.rig).iter().any(|l| l.starts_with("$X")),
            "never unlocked"
        );
    }

    fn finish(self, harness: Harness, stop_thread: stop_thread::StopThread) {
        stop_thread.stop();
        self.watchdog.stop();
        drop(harness);
        self.rig.hang_up();
        // SAFETY: every node of this test's instance is gone.
        let left = unsafe { self.instance.remove() };
        assert_eq!(left, Vec::<PathBuf>::new(), "shared memory left behind");
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The rig's board with limit switches and homing on (`rig.homing`), as
/// it powers up, in Alarm: refused by a bridge that does not home, homed
/// by one that does; then a stroke driven into the Z switch trips the
/// hard limit, and the bridge publishes the alarm, resets the board to be
/// heard, refuses every motion and never unlocks it.
#[test]
fn a_board_in_alarm_is_refused_or_homed_and_a_hard_limit_locks_it() {
    let mut test = AlarmTest::start("arm-homing", RigArm::Model, true);
    let rig = &test.rig;

    // arm.home = false: refused with the settings named, nothing moved or unlocked.
    let (mut refused, stop_thread) = connect(&test.config);
    refused.until("the refusal", |h| h.bridge.refusal().is_some());
    let reason = refused.bridge.refusal().unwrap().to_string();
    for named in ["$22", "$H", "$X"] {
        assert!(reason.contains(named), "{named}: {reason}");
    }
    assert_eq!(refused.last().0, ArmPhase::Connecting);
    stop_thread.stop();
    drop(refused);
    rig.catch_up();
    assert!(rig.lines().is_empty(), "no jog: {:?}", rig.lines());
    assert!(
        other_lines(rig).iter().all(|l| l.is_empty() || l == "$$"),
        "neither homed nor unlocked: {:?}",
        other_lines(rig)
    );

    // arm.home = true: $I, $H, the home checked, then in service.
    test.config.arm.home = true;
    let (mut harness, stop_thread) = connect(&test.config);
    let rig = &test.rig;
    harness.until("the arm to be homed", |h| {
        h.bridge.phase() == ArmPhase::Idle || h.bridge.refusal().is_some()
    });
    assert_eq!(harness.bridge.refusal(), None);
    let homed = *harness.states.last().unwrap();
    assert_eq!((homed.x_mm, homed.z_mm, homed.alarm), (0.0, 0.0, 0));
    rig.catch_up();
    let said = other_lines(rig);
    assert!(
        said.ends_with(&["$$".into(), "$I".into(), "$H".into()]),
        "{said:?}"
    );

    // A stroke whose end lies below the Z switch (1 mm under the origin).
    let into_the_switch = StrokeCommand {
        start_z_mm: 20.0,
        end_z_mm: -5.0,
        ..command(1)
    };
    harness.pass(&[lease(1)], &[into_the_switch]).unwrap();
    harness.until("the hard limit", |h| {
        h.states.last().is_some_and(|s| s.alarm != 0)
    });
    // GRBL asks for a reset and answers nothing until then: the bridge
    // resets it, and hears it again, still in Alarm.
    harness.until("the board to be heard after its reset", |h| {
        rig.received().contains(&Received::Realtime(0x18)) && h.bridge.phase() == ArmPhase::Fault
    });
    test.check_locked(&mut harness, 1);
    test.finish(harness, stop_thread);
}

/// The real firmware (grbl-sim) reset in the middle of a stroke, as a
/// machine's e-stop wired to GRBL's reset pin does it: `ALARM:3`, then its
/// banner and lock. The bridge publishes the alarm with its code, refuses
/// every motion while the board stays in Alarm, and never unlocks it.
#[test]
fn an_alarm_from_the_firmware_mid_stroke_locks_the_bridge() {
    match detangle_rig::firmware::build() {
        Ok(_) => {}
        Err(e @ detangle_rig::error::FirmwareError::NoSource(_)) => {
            assert!(std::env::var("CI").as_deref() != Ok("true"), "{e}");
            eprintln!("SKIPPED: no test on the real GRBL firmware here: {e}");
            return;
        }
        Err(e) => panic!("{e}"),
    }
    let test = AlarmTest::start("arm-alarm", RigArm::Grbl11h, false);
    let (mut harness, stop_thread) = connect(&test.config);
    harness.until("the arm to be idle", |h| h.bridge.phase() == ArmPhase::Idle);
    harness.pass(&[lease(1)], &[command(1)]).unwrap();
    harness.until("stroke 1 to be brushing", |h| {
        h.bridge.phase() == ArmPhase::Stroking
    });
    harness.link.write(&[0x18]).unwrap();
    harness.until("the alarm", |h| {
        h.states.last().is_some_and(|s| s.alarm != 0)
    });
    test.check_locked(&mut harness, 3);
    test.finish(harness, stop_thread);
}
