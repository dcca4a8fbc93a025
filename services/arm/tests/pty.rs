//! The bridge's main-loop pass over a real pseudo-terminal, with a minimal
//! GRBL played by a thread on the other end: connection, streaming with
//! flow control, a STOP mid-stroke (the stop byte before any further line),
//! refusal while latched, release, and the line hanging up.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use detangle_arm::bridge::Bridge;
use detangle_arm::cycle;
use detangle_arm::grbl::JOG_CANCEL;
use detangle_arm::link::{Link, LinkError};
use detangle_arm::plan::{MotionPlan, MotionSettings};
use detangle_shared::clock;
use detangle_shared::config::ArmConfig;
use detangle_shared::messages::{
    ArmPhase, ArmState, MotionKind, SafetyState, Stamper, StopCause, StrokeCommand,
};
use serialport::{SerialPort, TTYPort};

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
/// planner at once), one planner block finished per status query, `0x85`
/// empties the planner.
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
            let mut planner: VecDeque<(char, f64)> = VecDeque::new();
            let (mut x, mut z) = (0.0, 0.0);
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
                            if let Some((axis, target)) = planner.pop_front() {
                                if axis == 'X' {
                                    x = target;
                                } else {
                                    z = target;
                                }
                            }
                            let state = if planner.is_empty() { "Idle" } else { "Jog" };
                            reply += &format!(
                                "<{state}|MPos:{x:.3},0.000,{z:.3}|Bf:{},128|FS:0,0>\r\n",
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
                            if let Some(jog) = text.strip_prefix("$J=G90 ") {
                                let axis = jog.chars().next().unwrap();
                                let target = jog[1..].split(' ').next().unwrap().parse().unwrap();
                                planner.push_back((axis, target));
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

struct Harness {
    bridge: Bridge,
    link: Link,
    states: Vec<ArmState>,
}

impl Harness {
    fn pass(
        &mut self,
        safety: &[SafetyState],
        commands: &[StrokeCommand],
    ) -> Result<(), LinkError> {
        let result = cycle(&mut self.bridge, &mut self.link, safety, commands);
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

    fn last(&self) -> ArmState {
        *self.states.last().unwrap()
    }
}

fn command(stroke: u32) -> StrokeCommand {
    StrokeCommand {
        stamp: Stamper::default().stamp(),
        stroke,
        kind: MotionKind::Stroke,
        start_z_mm: 120.0,
        end_z_mm: 5.0,
        feed_mm_per_min: 6000.0,
    }
}

fn safety(latched: bool) -> SafetyState {
    SafetyState {
        stamp: Stamper::default().stamp(),
        latched,
        cause: if latched {
            StopCause::ForceThreshold
        } else {
            StopCause::None
        },
        force_n: if latched { 10.4 } else { 0.0 },
        sample_timestamp_ns: clock::now_ns(),
    }
}

#[test]
fn streams_a_stroke_then_stops_before_any_further_line() {
    let (master, slave) = TTYPort::pair().unwrap();
    let path = slave.name().unwrap();
    let mut grbl = FakeGrbl::spawn(master);
    let config = ArmConfig {
        port: path.clone(),
        status_hz: 200.0,
        ..ArmConfig::default()
    };
    let mut harness = Harness {
        bridge: Bridge::new(&config),
        link: Link::open(&path, config.baud).unwrap(),
        states: Vec::new(),
    };
    drop(slave);
    harness.bridge.link_opened(clock::now_ns());
    harness.link.write(&harness.bridge.take_output()).unwrap();
    harness.until("the arm to answer", |h| h.bridge.phase() == ArmPhase::Idle);
    assert_eq!(
        (harness.last().phase, harness.last().stroke),
        (ArmPhase::Idle, 0)
    );

    // A whole stroke: exactly the planned lines, never more than two blocks queued.
    let expected: Vec<String> = MotionPlan::new(&command(1), &MotionSettings::from(&config))
        .unwrap()
        .jogs()
        .iter()
        .map(|j| j.line())
        .collect();
    harness.pass(&[], &[command(1)]).unwrap();
    harness.until("stroke 1 to finish", |h| {
        h.last().phase == ArmPhase::Idle && h.last().stroke == 1
    });
    assert_eq!(grbl.lines(), expected);
    assert_eq!(grbl.record.lock().unwrap().deepest_planner, 2);
    let phases: Vec<ArmPhase> =
        harness
            .states
            .iter()
            .map(|s| s.phase)
            .fold(Vec::new(), |mut seen, p| {
                if seen.last() != Some(&p) {
                    seen.push(p);
                }
                seen
            });
    assert_eq!(
        phases,
        [
            ArmPhase::Idle,
            ArmPhase::Approaching,
            ArmPhase::Stroking,
            ArmPhase::Retracting,
            ArmPhase::Idle
        ]
    );

    // Stroke 2, stopped in the middle of the brushing.
    let before = grbl.lines().len();
    harness.pass(&[], &[command(2)]).unwrap();
    harness.until("stroke 2 to be brushing", |h| {
        h.last().phase == ArmPhase::Stroking && grbl.lines().len() >= before + 6
    });
    harness.pass(&[safety(true)], &[]).unwrap();
    assert_eq!(harness.last().phase, ArmPhase::Stopped);
    let stop_sent = Instant::now();
    while stop_sent.elapsed() < Duration::from_millis(200) {
        harness.pass(&[], &[]).unwrap();
    }
    let received = grbl.received();
    let stop_at = received
        .iter()
        .position(|r| *r == Received::Realtime(JOG_CANCEL))
        .expect("the jog cancel reached the arm");
    assert!(
        received[stop_at..]
            .iter()
            .all(|r| matches!(r, Received::Realtime(_))),
        "a line followed the jog cancel: {received:?}"
    );
    let stroke_two = &grbl.lines()[before..];
    assert!(
        stroke_two.len() < expected.len(),
        "the STOP came before the stroke ended"
    );
    assert_eq!(stroke_two, &expected[..stroke_two.len()]);
    let state = harness.last();
    assert_eq!(
        (state.phase, state.stroke, state.stop_cause),
        (ArmPhase::Stopped, 2, StopCause::ForceThreshold)
    );

    // Refused while latched: published as Stopped for that stroke, nothing sent.
    let sent = grbl.lines().len();
    harness.pass(&[safety(true)], &[command(3)]).unwrap();
    let state = harness.last();
    assert_eq!((state.phase, state.stroke), (ArmPhase::Stopped, 3));
    for _ in 0..50 {
        harness.pass(&[], &[]).unwrap();
    }
    assert_eq!(grbl.lines().len(), sent);

    // Released: Idle again, still reporting stroke 1 as the last one completed.
    harness.pass(&[safety(false)], &[]).unwrap();
    let state = harness.last();
    assert_eq!(
        (state.phase, state.stroke, state.stop_cause),
        (ArmPhase::Idle, 1, StopCause::None)
    );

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
    harness.bridge.link_lost(clock::now_ns());
    harness.states.extend(harness.bridge.take_states());
    assert_eq!(harness.last().phase, ArmPhase::Connecting);
}
