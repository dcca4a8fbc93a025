//! The bridge over a real pseudo-terminal, with a minimal GRBL played by a
//! thread on the other end and a stand-in watchdog publishing on a private
//! iceoryx2 instance: connection, streaming under a lease with flow control,
//! a STOP mid-stroke that the STOP thread writes on its own (and no line
//! after it), refusal while latched, release, the watchdog falling silent
//! and coming back, and the line hanging up.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use detangle_arm::bridge::Bridge;
use detangle_arm::cycle;
use detangle_arm::grbl::{JOG_CANCEL, Position};
use detangle_arm::link::{Link, LinkError};
use detangle_arm::plan::{MotionPlan, MotionSettings};
use detangle_arm::stop_link::StopLink;
use detangle_arm::stop_thread::{self, StopSettings};
use detangle_shared::clock;
use detangle_shared::config::{ArmConfig, Config, IpcConfig, StopAction};
use detangle_shared::ipc;
use detangle_shared::messages::{
    ArmPhase, ArmState, ClearRefusal, Lease, MotionKind, SafetyState, Stamper, StopCause,
    StopReport, StrokeCommand,
};
use serialport::{SerialPort, TTYPort};

/// What `$$` prints: GRBL 1.1h's status mask and limits, with feed,
/// acceleration and travel set up for the rig.
const SETTINGS: &str = "$10=1\r\n$20=0\r\n$110=20000.000\r\n$111=20000.000\r\n$112=20000.000\r\n\
    $120=2000.000\r\n$121=2000.000\r\n$122=2000.000\r\n$130=200.000\r\n$131=1000.000\r\n$132=1000.000\r\n";

/// What the fake GRBL received, in order.
#[derive(Debug, Clone, PartialEq)]
enum Received {
    Line(String),
    Realtime(u8),
}

#[derive(Default)]
struct Record {
    received: Vec<Received>,
    deepest_planner: usize,
}

/// GRBL reduced to what the bridge relies on: `ok` per line (a jog enters the
/// planner at once), its settings for `$$`, one planner block finished per
/// status query, `0x85` empties the planner.
struct FakeGrbl {
    record: Arc<Mutex<Record>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl FakeGrbl {
    fn spawn(mut port: TTYPort) -> FakeGrbl {
        port.set_timeout(Duration::from_millis(1)).unwrap();
        let record = Arc::new(Mutex::new(Record::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (thread_record, thread_stop) = (record.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut planner: VecDeque<[Option<f64>; 3]> = VecDeque::new();
            let mut position = [0.0f64; 3];
            let mut line = String::new();
            let mut buffer = [0u8; 256];
            while !thread_stop.load(Ordering::SeqCst) {
                let n = match port.read(&mut buffer) {
                    Ok(n) => n,
                    Err(_) => continue,
                };
                let mut reply = String::new();
                let mut record = thread_record.lock().unwrap();
                for &byte in &buffer[..n] {
                    match byte {
                        b'?' => {
                            if let Some(target) = planner.pop_front() {
                                for (axis, value) in position.iter_mut().zip(target) {
                                    *axis = value.unwrap_or(*axis);
                                }
                            }
                            let state = if planner.is_empty() { "Idle" } else { "Jog" };
                            let [x, y, z] = position;
                            reply += &format!(
                                "<{state}|MPos:{x:.3},{y:.3},{z:.3}|Bf:{},128|FS:0,0>\r\n",
                                15 - planner.len()
                            );
                        }
                        JOG_CANCEL | b'!' | b'~' | 0x18 => {
                            record.received.push(Received::Realtime(byte));
                            if byte == JOG_CANCEL {
                                planner.clear();
                            }
                        }
                        b'\r' | b'\n' => {
                            let text = std::mem::take(&mut line);
                            if text == "$$" {
                                reply += SETTINGS;
                            }
                            if let Some(jog) = text.strip_prefix("$J=G90 ") {
                                let mut target = [None; 3];
                                for word in jog.split(' ') {
                                    if let Some(axis) = "XYZ".find(&word[..1]) {
                                        target[axis] = Some(word[1..].parse().unwrap());
                                    }
                                }
                                planner.push_back(target);
                                record.deepest_planner = record.deepest_planner.max(planner.len());
                                record.received.push(Received::Line(text));
                            }
                            reply += "ok\r\n";
                        }
                        other => line.push(other as char),
                    }
                }
                drop(record);
                port.write_all(reply.as_bytes()).unwrap();
            }
        });
        FakeGrbl {
            record,
            stop,
            thread: Some(thread),
        }
    }

    fn received(&self) -> Vec<Received> {
        self.record.lock().unwrap().received.clone()
    }

    fn lines(&self) -> Vec<String> {
        self.received()
            .into_iter()
            .filter_map(|r| match r {
                Received::Line(l) => Some(l),
                Received::Realtime(_) => None,
            })
            .collect()
    }

    /// Stops the thread and closes its end of the line.
    fn hang_up(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.thread.take().unwrap().join().unwrap();
    }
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
}

impl Harness {
    fn pass(&mut self, leases: &[Lease], commands: &[StrokeCommand]) -> Result<(), LinkError> {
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
        let deadline = Instant::now() + Duration::from_secs(20);
        while !done(self) {
            assert!(
                Instant::now() < deadline,
                "timed out waiting for {what}; states: {:?}",
                self.states.last()
            );
            self.pass(&[], &[]).unwrap();
        }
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

/// A lease long enough for the whole test, as a live controller keeps renewing it.
fn lease(stroke: u32) -> Lease {
    Lease {
        stamp: Stamper::default().stamp(),
        stroke,
        valid_until_ns: clock::now_ns() + 60_000_000_000,
    }
}

/// Waits for something to become true, checking every millisecond.
fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The files of an iceoryx2 instance in `/dev/shm`.
fn shared_memory_of(ipc_config: &IpcConfig) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| name.starts_with(&ipc_config.prefix))
        .collect()
}

/// Removes a failed test's instance, which its threads may still hold, so
/// that nothing stays in `/dev/shm`; a passing test removes it properly.
struct RemoveOnFailure(IpcConfig);

impl Drop for RemoveOnFailure {
    fn drop(&mut self) {
        if std::thread::panicking() {
            for name in shared_memory_of(&self.0) {
                let _ = std::fs::remove_file(format!("/dev/shm/{name}"));
            }
            let _ = std::fs::remove_dir_all(&self.0.root_path);
        }
    }
}

fn jog_cancels(grbl: &FakeGrbl) -> usize {
    grbl.received()
        .iter()
        .filter(|r| **r == Received::Realtime(JOG_CANCEL))
        .count()
}

#[test]
fn the_stop_thread_stops_a_stroke_before_any_further_line() {
    let pid = std::process::id();
    let ipc_config = IpcConfig::private(&format!("dtarm{pid}_"));
    let _cleanup = RemoveOnFailure(ipc_config.clone());
    let (master, slave) = TTYPort::pair().unwrap();
    let path = slave.name().unwrap();
    let mut grbl = FakeGrbl::spawn(master);
    let config = Config {
        ipc: ipc_config.clone(),
        arm: ArmConfig {
            port: path.clone(),
            status_hz: 200.0,
            watchdog_timeout_ms: 1000.0,
            // The jog cancel, which this GRBL stand-in knows.
            stop_action: StopAction::JogCancel,
            ..ArmConfig::default()
        },
        ..Config::default()
    };
    let node = ipc::node(&ipc_config, "pty-test").unwrap();
    let reports = ipc::subscriber(&node, &ipc::STOP_REPORT).unwrap();
    let next_report = || {
        let mut got: Vec<StopReport> = Vec::new();
        wait_for("a stop report", || {
            ipc::drain(&reports, |r| got.push(*r));
            !got.is_empty()
        });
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
    };
    drop(slave);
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
    let settings = MotionSettings::from(&config.arm);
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
    assert_eq!(grbl.lines(), expected);
    assert_eq!(grbl.record.lock().unwrap().deepest_planner, 2);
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
    wait_for("the jog cancel to reach the arm", || {
        jog_cancels(&grbl) == 1
    });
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
    wait_for("the silence's jog cancel", || {
        jog_cancels(&grbl) == cancels + 1
    });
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
    let deadline = Instant::now() + Duration::from_secs(10);
    let err = loop {
        if let Err(e) = harness.pass(&[], &[]) {
            break e;
        }
        assert!(Instant::now() < deadline, "the hang-up was not noticed");
    };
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
    unsafe { ipc::remove_instance(&ipc_config) }.unwrap();
    assert_eq!(
        shared_memory_of(&ipc_config),
        Vec::<String>::new(),
        "shared memory left behind"
    );
}
