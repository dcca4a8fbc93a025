//! The rig's GRBL model against the real GRBL 1.1h firmware (grbl-sim,
//! built and run by `detangle_rig::firmware`): the same byte scripts go
//! into both, and the replies, the states and the positions must agree.
//!
//! The model runs in simulated time (`Grbl::step(0.001)`), the firmware
//! in real time on its own clock, which runs slower than real time on a
//! busy machine: the scripts synchronise on what each side says (replies,
//! and states and positions in status reports polled with `?`), never on
//! wall-clock speed. Each script compares, between the two sides:
//! - every reply line other than status reports (`ok`, `error:N`,
//!   `ALARM:N`, `[MSG:…]`, the banner, `$$`), exactly and in order;
//! - the state of the status report taken at each sync point;
//! - positions: moved distances to 0.01 mm where a motion ran to its
//!   target; where a stop cut it short, the distance run after the stop,
//!   which both must keep within the step segments queued (40–50 ms at
//!   speed) plus braking at `$120` (v²/2a), and agree within
//!   v·15 ms + 0.05 mm: each stops at its own phase of the 10 ms segment
//!   running, and grbl-sim's segment buffer is sometimes a little short.
//!
//! Without the firmware's source the test is skipped, saying so, unless
//! `CI=true`, where it fails.

use std::time::{Duration, Instant};

use detangle_rig::error::FirmwareError;
use detangle_rig::firmware::{self, Firmware};
use detangle_rig::grbl::Grbl;
use detangle_rig::settings::Settings;
use detangle_shared::config::RigConfig;

/// The model's time step, seconds.
const DT_S: f64 = 0.001;
/// How long the model may take to reach a sync point, simulated seconds.
const MODEL_TIMEOUT_S: f64 = 60.0;
/// How long the firmware may take to reach a sync point.
const FIRMWARE_TIMEOUT: Duration = Duration::from_secs(30);
/// Status queries while waiting, simulated seconds (model) or wall time (firmware).
const POLL_S: f64 = 0.01;
/// A silence after which the firmware is asked for a status report, in
/// case its output stalled.
const STALL: Duration = Duration::from_secs(1);
/// A status query the firmware never answered (it drops them during a
/// reset) is sent again after this long.
const REPOLL: Duration = Duration::from_millis(300);
/// Acceleration the rig sets on every axis, mm/s².
const ACCEL: f64 = 2000.0;
/// Time the step segments already queued at a stop take to run, seconds:
/// the one running (0–10 ms left) and four more of 10 ms.
const QUEUED_S: (f64, f64) = (0.040, 0.050);
/// grbl-sim refills its segment buffer from a thread of its own: on a busy
/// machine the buffer is sometimes short of up to this much when a stop
/// comes (seen: 1.4 ms), seconds.
const REFILL_SLACK_S: f64 = 0.005;

/// One status report, `<State|MPos:x,y,z|…>`.
#[derive(Debug, Clone)]
struct Report {
    state: String,
    position: [f64; 3],
    /// The feed of `FS:`, mm/min.
    feed: f64,
    /// The fields `$10` decides, as printed: `MPos:…`/`WPos:…`, `Bf:…`, `FS:…`.
    fields: Vec<String>,
}

impl Report {
    fn parse(line: &str) -> Report {
        let inner = line
            .strip_prefix('<')
            .and_then(|l| l.strip_suffix('>'))
            .unwrap_or_else(|| panic!("not a status report: {line:?}"));
        let mut parts = inner.split('|');
        let state = parts.next().unwrap().to_string();
        let (mut position, mut feed, mut fields) = ([f64::NAN; 3], f64::NAN, Vec::new());
        for field in parts {
            let (name, value) = field.split_once(':').unwrap_or((field, ""));
            let number = |text: &str| -> f64 {
                text.parse()
                    .unwrap_or_else(|e| panic!("bad number {text:?} in {line:?}: {e}"))
            };
            match name {
                "MPos" | "WPos" => {
                    let v: Vec<f64> = value.split(',').map(number).collect();
                    assert_eq!(v.len(), 3, "{line:?}");
                    position = [v[0], v[1], v[2]];
                }
                "FS" => feed = number(value.split(',').next().unwrap_or_default()),
                _ => {}
            }
            // WCO and Ov come on refresh counts, which depend on how often
            // each side was asked; Pn is the simulator's (its pins all read
            // as triggered).
            if !matches!(name, "WCO" | "Ov" | "Pn") {
                fields.push(field.to_string());
            }
        }
        Report {
            state,
            position,
            feed,
            fields,
        }
    }
}

/// What one side said and did during a script.
#[derive(Debug, Default)]
struct Outcome {
    /// Reply lines other than status reports, in order.
    lines: Vec<String>,
    /// What the status report showed at each sync point.
    states: Vec<String>,
    /// Measured figures: name, value, and how closely the sides must agree.
    figures: Vec<(&'static str, f64, f64)>,
}

/// Output read so far, split into lines.
#[derive(Debug, Default)]
struct Log {
    partial: String,
    lines: Vec<String>,
    reports: Vec<Report>,
    /// Status queries sent and not answered yet.
    outstanding: usize,
}

impl Log {
    fn take_in(&mut self, bytes: &[u8]) {
        self.partial.push_str(&String::from_utf8_lossy(bytes));
        while let Some(end) = self.partial.find("\r\n") {
            let line: String = self.partial.drain(..end + 2).collect();
            let line = line.trim_end_matches("\r\n");
            if line.starts_with('<') {
                self.reports.push(Report::parse(line));
                self.outstanding = self.outstanding.saturating_sub(1);
            } else {
                self.lines.push(line.to_string());
            }
        }
    }
}

/// The model or the firmware, as a script sees it.
trait Side {
    fn name(&self) -> &'static str;
    fn write(&mut self, bytes: &[u8]);
    /// Lets a little time pass and takes in what was said.
    fn tick(&mut self);
    /// True when the side has taken too long to reach a sync point.
    fn timed_out(&self, since: &Clock) -> bool;
    /// Whether it is time for another status query.
    fn poll_due(&self, last: &Clock) -> bool;
    fn clock(&self) -> Clock;
    fn log(&mut self) -> &mut Log;
    /// Turns the board off and on again, keeping its settings.
    fn power_cycle(&mut self);
}

/// A moment on a side's own clock.
#[derive(Debug, Clone, Copy)]
enum Clock {
    Simulated(f64),
    Wall(Instant),
}

struct Model {
    grbl: Grbl,
    time_s: f64,
    log: Log,
}

impl Model {
    fn new() -> Model {
        let mut grbl = Grbl::new(Settings::new(&RigConfig::default()));
        grbl.take_output();
        Model {
            grbl,
            time_s: 0.0,
            log: Log::default(),
        }
    }
}

impl Side for Model {
    fn name(&self) -> &'static str {
        "model"
    }

    fn write(&mut self, bytes: &[u8]) {
        self.grbl.receive(bytes);
        let out = self.grbl.take_output();
        self.log.take_in(&out);
    }

    fn tick(&mut self) {
        self.grbl.step(DT_S);
        self.time_s += DT_S;
        let out = self.grbl.take_output();
        self.log.take_in(&out);
    }

    fn timed_out(&self, since: &Clock) -> bool {
        matches!(since, Clock::Simulated(t) if self.time_s - t > MODEL_TIMEOUT_S)
    }

    fn poll_due(&self, last: &Clock) -> bool {
        matches!(last, Clock::Simulated(t) if self.time_s - t >= POLL_S - 1e-9)
    }

    fn clock(&self) -> Clock {
        Clock::Simulated(self.time_s)
    }

    fn log(&mut self) -> &mut Log {
        &mut self.log
    }

    fn power_cycle(&mut self) {
        self.grbl.power_cycle();
        let out = self.grbl.take_output();
        self.log.take_in(&out);
    }
}

struct Board {
    firmware: Firmware,
    log: Log,
    /// When the firmware last said anything.
    last_output: Instant,
}

impl Side for Board {
    fn name(&self) -> &'static str {
        "firmware"
    }

    fn write(&mut self, bytes: &[u8]) {
        self.firmware.write(bytes);
    }

    fn tick(&mut self) {
        let mut buf = [0u8; 4096];
        loop {
            let n = self
                .firmware
                .read(&mut buf)
                .expect("read from the firmware");
            if n == 0 {
                break;
            }
            self.log.take_in(&buf[..n]);
            self.last_output = Instant::now();
        }
        // grbl-sim's UART has a race between its two threads (the main
        // loop sets UDRIE0 after queuing a byte while the hardware thread
        // clears it on finding the ring empty) that can leave output queued
        // until the firmware next writes: a status query after a silence
        // lets it out.
        if self.last_output.elapsed() > STALL {
            self.log.outstanding += 1;
            self.firmware.write(b"?");
            self.last_output = Instant::now();
        }
        // Keeps the step trace's fifo drained, or the firmware blocks on it.
        self.firmware.follow_trace();
        assert!(self.firmware.is_running(), "the firmware exited");
        std::thread::sleep(Duration::from_millis(1));
    }

    fn timed_out(&self, since: &Clock) -> bool {
        matches!(since, Clock::Wall(t) if t.elapsed() > FIRMWARE_TIMEOUT)
    }

    fn poll_due(&self, last: &Clock) -> bool {
        matches!(last, Clock::Wall(t) if t.elapsed().as_secs_f64() >= POLL_S)
    }

    fn clock(&self) -> Clock {
        Clock::Wall(Instant::now())
    }

    fn log(&mut self) -> &mut Log {
        &mut self.log
    }

    fn power_cycle(&mut self) {
        let said = self
            .firmware
            .power_cycle()
            .expect("power-cycle the firmware");
        // Status reports the restart was nudged with are not outstanding.
        self.log.take_in(said.as_bytes());
        self.log.outstanding = 0;
        self.last_output = Instant::now();
    }
}

/// Ticks until `done` holds for the side's log.
fn wait(side: &mut dyn Side, what: &str, done: impl Fn(&Log) -> bool) {
    let start = side.clock();
    while !done(side.log()) {
        assert!(
            !side.timed_out(&start),
            "{}: timed out waiting for {what}; it said {:?}",
            side.name(),
            side.log().lines
        );
        side.tick();
    }
}

/// Waits until `n` reply lines (not status reports) have come since `from`.
fn replies(side: &mut dyn Side, from: usize, n: usize) {
    wait(side, &format!("{n} replies"), |log| {
        log.lines.len() >= from + n
    });
}

/// Waits until the line `text` has come since `from`.
fn line(side: &mut dyn Side, from: usize, text: &str) {
    wait(side, text, |log| {
        log.lines[from..].iter().any(|l| l == text)
    });
}

/// Lets `seconds` pass on the side's clock (simulated or wall).
fn pause(side: &mut dyn Side, seconds: f64) {
    let start = side.clock();
    loop {
        let done = match (start, side.clock()) {
            (Clock::Simulated(a), Clock::Simulated(b)) => b - a >= seconds - 1e-9,
            (Clock::Wall(a), _) => a.elapsed().as_secs_f64() >= seconds,
            _ => unreachable!(),
        };
        if done {
            return;
        }
        side.tick();
    }
}

/// Polls `?` until a report satisfies `ok`, and returns it.
fn poll_until(side: &mut dyn Side, what: &str, ok: impl Fn(&Report) -> bool) -> Report {
    let start = side.clock();
    let mut seen = side.log().reports.len();
    let mut last_poll: Option<(Clock, Instant)> = None;
    loop {
        while seen < side.log().reports.len() {
            let report = side.log().reports[seen].clone();
            seen += 1;
            if ok(&report) {
                return report;
            }
        }
        assert!(
            !side.timed_out(&start),
            "{}: timed out polling for {what}; last report {:?}",
            side.name(),
            side.log().reports.last()
        );
        let due = match last_poll {
            None => true,
            Some((clock, wall)) => {
                side.poll_due(&clock) && (side.log().outstanding == 0 || wall.elapsed() > REPOLL)
            }
        };
        if due {
            side.log().outstanding += 1;
            side.write(b"?");
            last_poll = Some((side.clock(), Instant::now()));
        }
        side.tick();
    }
}

/// A status report once the side is at rest in `state`.
fn settle(side: &mut dyn Side, state: &str) -> Report {
    poll_until(side, state, |r| r.state == state)
}

/// The next status report after a `?` written now.
fn report_now(side: &mut dyn Side) -> Report {
    wait(side, "no status query outstanding", |log| {
        log.outstanding == 0
    });
    let seen = side.log().reports.len();
    side.log().outstanding += 1;
    side.write(b"?");
    wait(side, "a status report", |log| log.reports.len() > seen);
    side.log().reports[seen].clone()
}

/// Sends a realtime byte and lets the firmware's main loop act on it.
fn realtime(side: &mut dyn Side, byte: u8) {
    side.write(&[byte]);
    pause(side, 0.05);
}

/// Sends each line and waits for its answer, up to its `ok` or `error:N`.
fn commands(side: &mut dyn Side, lines: &[&[u8]]) {
    for &bytes in lines {
        // `\r` and `\n` each end a line.
        let ends = bytes.iter().filter(|&&b| b == b'\n' || b == b'\r').count();
        let from = side.log().lines.len();
        side.write(bytes);
        wait(side, &String::from_utf8_lossy(bytes), |log| {
            log.lines[from..]
                .iter()
                .filter(|l| *l == "ok" || l.starts_with("error:"))
                .count()
                >= ends
        });
    }
}

fn moved(from: &Report, to: &Report) -> f64 {
    let d: Vec<f64> = (0..3).map(|i| to.position[i] - from.position[i]).collect();
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

/// Replies to lines, good and bad, and the status report's fields as `$10` sets them.
fn replies_and_reports(side: &mut dyn Side) -> Outcome {
    let mut out = Outcome::default();
    let from = side.log().lines.len();
    let long = format!("$J=G91X1F100{}\n", "0".repeat(90));
    let lines: &[&[u8]] = &[
        b"\n",
        b"\r\n",
        b"$X\n",
        b"$Q\n",
        b"$XX\n",
        b"$J\n",
        b"$J=X10\n",
        b"$J=\n",
        b"$J=G91X10F0\n",
        b"$J=G0X10F100\n",
        b"$J=G1X10F100\n",
        b"$J=X1.2.3F100\n",
        b"$J=XF100\n",
        b"$J=X1X2F100\n",
        b"$J=X10F100S100\n",
        b"$J=X10F100M3\n",
        b"$J=G90G91X1F1\n",
        b"$J=G4X1F1\n",
        b"$J=X1F1T1\n",
        b"$J=N99999999X1F1\n",
        b"$J=X-1F-1\n",
        b"$J=X1;F100\n",
        b"$J=X1F1E1\n",
        long.as_bytes(),
        b"G0X\n",
        b"G5\n",
        b"1\n",
        b"$\n",
        b"$G\n",
        b"$#\n",
        b"$I\n",
        b"$N\n",
        b"$H\n",
        b"$20=1\n",
        b"$0=2\n",
        b"$110=1e3\n",
        b"$110=fast\n",
        b"$999=1\n",
        b"$AB=1\n",
        b"$1=300\n",
        b"$10=1.9\n",
        b"$$\n",
        b"$1=25\n",
    ];
    commands(side, lines);
    for mask in ["1", "3", "2", "0", "1"] {
        commands(side, &[format!("$10={mask}\n").as_bytes()]);
        let r = report_now(side);
        out.states
            .push(format!("$10={mask}: {} {}", r.state, r.fields.join("|")));
    }
    out.lines = side.log().lines[from..].to_vec();
    out
}

/// Collinear jogs streamed at once blend: both pass the junctions without
/// stopping, the reported feed non-zero there, and end at the target.
fn streamed_jogs_blend(side: &mut dyn Side) -> Outcome {
    let mut out = Outcome::default();
    let name = side.name();
    let start = settle(side, "Idle");
    let from = side.log().lines.len();
    let seen = side.log().reports.len();
    side.write("$J=G91Z10F6000\n".repeat(5).as_bytes());
    let end = poll_until(side, "the end of the jogs", |r| r.state == "Idle");
    let mut at_junctions = 0;
    for r in &side.log().reports[seen..] {
        let z = r.position[2] - start.position[2];
        let near = [10.0, 20.0, 30.0, 40.0]
            .iter()
            .any(|j| (z - j).abs() <= 2.0);
        if near && z < 38.0 {
            at_junctions += 1;
            assert!(r.feed > 0.0, "{name}: stopped at a junction: {r:?}");
        }
    }
    assert!(
        at_junctions > 0,
        "{}: no report near a junction",
        side.name()
    );
    out.figures
        .push(("moved by 5 blended jogs, mm", moved(&start, &end), 0.01));
    out.states.push(end.state);
    out.lines = side.log().lines[from..].to_vec();
    out
}

/// A jog at `feed` stopped by `stop` (jog cancel or feed hold), with a jog
/// line in the same write right after it: the arm runs the queued
/// segments, brakes, and the line runs afterwards from where it stopped.
/// The state is `Jog` until the arm stands, never `Hold`.
fn stop_while_jogging(side: &mut dyn Side, stop: u8, feed: f64) -> Outcome {
    let mut out = Outcome::default();
    let v = feed / 60.0;
    let start = settle(side, "Idle");
    let from = side.log().lines.len();
    side.write(format!("$J=G91X300F{feed}\n").as_bytes());
    replies(side, from, 1);
    let cruise = v * v / (2.0 * ACCEL) + 5.0;
    poll_until(side, "cruising", |r| {
        r.position[0] - start.position[0] > cruise && r.feed == feed
    });
    wait(side, "no status query outstanding", |log| {
        log.outstanding == 0
    });
    let seen = side.log().reports.len();
    let mut bytes = vec![b'?', stop];
    bytes.extend_from_slice(b"$J=G91X5F3000\n");
    side.log().outstanding += 1;
    side.write(&bytes);
    wait(side, "the report at the stop", |log| {
        log.reports.len() > seen
    });
    let at = side.log().reports[seen].clone();
    assert_eq!(
        at.feed,
        feed,
        "{}: not cruising at the stop: {at:?}",
        side.name()
    );
    replies(side, from, 2);
    let end = settle(side, "Idle");
    let name = side.name();
    let states: Vec<&str> = side.log().reports[seen..]
        .iter()
        .map(|r| r.state.as_str())
        .collect();
    assert!(
        states.iter().all(|s| *s == "Jog" || *s == "Idle"),
        "{name}: {states:?}"
    );
    let brake = end.position[0] - 5.0 - at.position[0];
    let window = (
        v * QUEUED_S.0 + v * v / (2.0 * ACCEL),
        v * QUEUED_S.1 + v * v / (2.0 * ACCEL),
    );
    eprintln!(
        "{}: stop 0x{stop:02x} from {v} mm/s at {ACCEL} mm/s²: ran {brake:.3} mm after it (queued segments and braking: {:.3}..{:.3} mm)",
        side.name(),
        window.0,
        window.1
    );
    let slack = if name == "firmware" {
        v * REFILL_SLACK_S
    } else {
        0.0
    };
    assert!(
        (window.0 - slack - 0.05..=window.1 + 0.05).contains(&brake),
        "{name}: ran {brake} mm after the stop, outside {window:?}"
    );
    // The two sides stop at their own phase of the running segment.
    out.figures.push((
        "run after the stop, mm",
        brake,
        v * (QUEUED_S.1 - QUEUED_S.0 + REFILL_SLACK_S) + 0.05,
    ));
    out.states.push(at.state);
    out.states.push(end.state);
    out.lines = side.log().lines[from..].to_vec();
    out
}

/// A jog cancel and a feed hold at rest: the cancel does nothing, the hold
/// is `Hold:0`; a jog line sent in the hold waits unanswered, neither a
/// cancel nor another hold ends it, and `~` runs the line.
fn cancel_and_hold_at_rest(side: &mut dyn Side) -> Outcome {
    let mut out = Outcome::default();
    let start = settle(side, "Idle");
    let from = side.log().lines.len();
    // Each realtime byte gets a moment before the next `?`: the firmware
    // acts on the flags it finds in one pass of its main loop in a fixed
    // order, the status report first, so a `?` that arrives in the same
    // pass as a `!` reports the state before the hold.
    realtime(side, 0x85);
    out.states.push(report_now(side).state);
    realtime(side, b'!');
    out.states.push(report_now(side).state);
    side.write(b"$J=G91Y2F3000\n");
    pause(side, 0.3);
    let held = report_now(side);
    out.figures
        .push(("moved while held, mm", moved(&start, &held), 0.001));
    out.states.push(held.state);
    realtime(side, 0x85);
    out.states.push(report_now(side).state);
    realtime(side, b'!');
    out.states.push(report_now(side).state);
    assert_eq!(
        side.log().lines.len(),
        from,
        "{}: answered in the hold",
        side.name()
    );
    side.write(b"~");
    replies(side, from, 1);
    let end = settle(side, "Idle");
    out.figures
        .push(("moved after ~, mm", moved(&start, &end), 0.01));
    out.lines = side.log().lines[from..].to_vec();
    out
}

/// The planner full and a jog waiting for space (its `ok` withheld), one
/// more line in the receive buffer, then a jog cancel: the waiting jog
/// survives it and runs to its target from where the arm stopped, and the
/// line after it too.
fn waiting_jog_survives_a_cancel(side: &mut dyn Side) -> Outcome {
    let mut out = Outcome::default();
    commands(side, &[b"$10=3\n"]);
    let start = settle(side, "Idle");
    let from = side.log().lines.len();
    let mut lines = String::from("$J=G91X30F6000\n");
    lines.push_str(&"$J=G91X1F6000\n".repeat(16));
    side.write(lines.as_bytes());
    replies(side, from, 15);
    // Lets the last two lines arrive in the receive buffer.
    pause(side, 0.05);
    let full = report_now(side);
    let bf = full
        .fields
        .iter()
        .find(|f| f.starts_with("Bf:"))
        .cloned()
        .unwrap_or_default();
    out.states.push(format!("{} {bf}", full.state));
    poll_until(side, "10 mm along", |r| {
        r.position[0] - start.position[0] > 10.0
    });
    side.write(&[0x85]);
    replies(side, from, 17);
    let end = settle(side, "Idle");
    out.figures.push((
        "moved to the waiting jog's target and one more, mm",
        moved(&start, &end),
        0.01,
    ));
    commands(side, &[b"$10=1\n"]);
    out.lines = side.log().lines[from..].to_vec();
    out
}

/// A soft reset at rest keeps the position without alarm; one while
/// jogging raises `ALARM:3`, then the banner and the unlock message, and
/// the board stays in `Alarm` (refusing jogs) until `$X`.
fn soft_resets(side: &mut dyn Side) -> Outcome {
    let mut out = Outcome::default();
    let start = settle(side, "Idle");
    let from = side.log().lines.len();
    side.write(&[0x18]);
    line(side, from, "Grbl 1.1h ['$' for help]");
    let after = settle(side, "Idle");
    out.figures
        .push(("moved by a reset at rest, mm", moved(&start, &after), 0.001));
    out.lines = side.log().lines[from..].to_vec();
    let mut attempts = 0;
    let from = loop {
        attempts += 1;
        let start = settle(side, "Idle");
        let from = side.log().lines.len();
        side.write(b"$J=G91X50F6000\n");
        replies(side, from, 1);
        poll_until(side, "moving", |r| r.position[0] - start.position[0] > 5.0);
        side.write(&[0x18]);
        wait(side, "the alarm", |log| {
            let lines = &log.lines[from..];
            let at = |text: &str| lines.iter().position(|l| l == text);
            let banner = at("Grbl 1.1h ['$' for help]");
            at("[MSG:'$H'|'$X' to unlock]").is_some()
                || at("ALARM:3").is_some_and(|a| banner.is_some_and(|b| a > b))
        });
        // A status query sent during the reset is lost with it.
        side.log().outstanding = 0;
        let name = side.name();
        let lines = &side.log().lines[from..];
        if lines.iter().any(|l| l.starts_with("[MSG:")) || attempts == 3 {
            break from;
        }
        // grbl-sim runs the serial interrupt (and so mc_reset) on a thread
        // of its own: its main loop can see the reset flag before the
        // alarm is raised, reinitialise without it, and report ALARM:3
        // after the banner, without the unlock message. A board's
        // interrupt is atomic; the model does as a board does. Again.
        eprintln!("{name}: reset raced its alarm ({lines:?}); again");
        pause(side, 0.2);
        commands(side, &[b"$X\n"]);
    };
    let alarm = report_now(side);
    out.states.push(alarm.state.clone());
    pause(side, 0.2);
    out.figures.push((
        "moved after the alarm, mm",
        moved(&alarm, &report_now(side)),
        0.001,
    ));
    commands(side, &[b"$J=G91X1F100\n", b"G0X1\n", b"$X\n"]);
    out.states.push(report_now(side).state);
    out.lines.extend_from_slice(&side.log().lines[from..]);
    out
}

/// With homing on (`$22=1`, stored as an operator stores it), a board
/// comes up in `Alarm` after a power cycle and says so; g-code is locked
/// (`error:9`), a jog refused (`error:8`) and `$H` allowed, until `$X`
/// unlocks it. (`$H` itself is not compared: grbl-sim reads every limit
/// pin as triggered, so its cycle fails where the model's switches let it
/// home; see `the_firmwares_homing_fails_on_its_pins`.)
fn homing_lock_at_power_up(side: &mut dyn Side) -> Outcome {
    let mut out = Outcome::default();
    commands(side, &[b"$22=1\n"]);
    let from = side.log().lines.len();
    side.power_cycle();
    line(side, from, "[MSG:'$H'|'$X' to unlock]");
    out.states.push(report_now(side).state);
    commands(
        side,
        &[b"G1X1F100\n", b"$J=G91X1F100\n", b"$20=1\n", b"$X\n"],
    );
    out.states.push(report_now(side).state);
    commands(side, &[b"$22=0\n"]);
    out.lines = side.log().lines[from..].to_vec();
    out
}

type Script = fn(&mut dyn Side) -> Outcome;

fn compare(name: &str, model: &Outcome, board: &Outcome, failures: &mut Vec<String>) {
    if model.lines != board.lines {
        failures.push(format!(
            "{name}: replies differ\n  model:    {:?}\n  firmware: {:?}",
            model.lines, board.lines
        ));
    }
    if model.states != board.states {
        failures.push(format!(
            "{name}: states differ\n  model:    {:?}\n  firmware: {:?}",
            model.states, board.states
        ));
    }
    for ((what, m, tolerance), (_, b, _)) in model.figures.iter().zip(&board.figures) {
        let verdict = if (m - b).abs() <= *tolerance {
            "agree"
        } else {
            "DIFFER"
        };
        eprintln!(
            "{name}: {what}: model {m:.3}, firmware {b:.3} ({verdict} within {tolerance:.3})"
        );
        if verdict == "DIFFER" {
            failures.push(format!(
                "{name}: {what}: model {m}, firmware {b}, tolerance {tolerance}"
            ));
        }
    }
}

#[test]
fn the_model_behaves_as_the_firmware() {
    let exe = match firmware::build() {
        Ok(exe) => exe,
        Err(FirmwareError::NoSource(path)) => {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "CI=true but the GRBL 1.1h source is missing at {}",
                path.display()
            );
            eprintln!(
                "SKIPPED: the GRBL 1.1h source is not at {} (it belongs in ../shared/peers/grbl-1.1h, or set DETANGLE_GRBL_SOURCE), so the model cannot be compared with the firmware",
                path.display()
            );
            return;
        }
        Err(e) => panic!("cannot build the firmware: {e}"),
    };
    let started = Instant::now();
    let rig = RigConfig::default();
    let travel = Settings::new(&rig).travel_mm();
    let mut settings = Vec::new();
    for (axis, travel_mm) in (0..3).zip(travel) {
        settings.push((110 + axis, rig.max_feed_mm_per_min));
        settings.push((120 + axis, rig.accel_mm_per_s2));
        settings.push((130 + axis, travel_mm));
    }
    let dir = std::env::temp_dir().join(format!("detangle-differential-{}", std::process::id()));
    // Under heavy load grbl-sim has been seen to say nothing at all for the
    // 20 s `start` waits (once in some twenty runs): one more try.
    let firmware = Firmware::start(&exe, &dir, &settings)
        .or_else(|e| {
            eprintln!("the firmware did not start ({e}); trying once more");
            Firmware::start(&exe, &dir, &settings)
        })
        .expect("start the firmware");
    let mut board = Board {
        firmware,
        log: Log::default(),
        last_output: Instant::now(),
    };
    let mut model = Model::new();
    let scripts: [(&str, Script); 8] = [
        ("replies and reports", replies_and_reports),
        ("streamed jogs blend", streamed_jogs_blend),
        ("jog cancel while jogging at 100 mm/s", |s| {
            stop_while_jogging(s, 0x85, 6000.0)
        }),
        ("feed hold while jogging at 250 mm/s", |s| {
            stop_while_jogging(s, b'!', 15000.0)
        }),
        ("jog cancel and feed hold at rest", cancel_and_hold_at_rest),
        (
            "a waiting jog survives a cancel",
            waiting_jog_survives_a_cancel,
        ),
        ("soft resets", soft_resets),
        ("homing lock at power-up", homing_lock_at_power_up),
    ];
    let mut failures = Vec::new();
    for (name, script) in scripts {
        let m = script(&mut model);
        let b = script(&mut board);
        compare(name, &m, &b, &mut failures);
    }
    // The firmware keeps a core busy: stop it at once.
    drop(board);
    eprintln!(
        "differential test took {:.1} s",
        started.elapsed().as_secs_f64()
    );
    assert!(
        failures.is_empty(),
        "the model and the firmware disagree:\n{}",
        failures.join("\n")
    );
}

/// grbl-sim reads every input pin as active, so its `$H` finds every limit
/// switch closed: what the real firmware does then, the bridge's homing
/// refusal is built on (a failed cycle's `ALARM:n`, then `ok`, the banner
/// and the lock).
#[test]
fn the_firmwares_homing_fails_on_its_pins() {
    let Ok(exe) = firmware::build() else {
        eprintln!("SKIPPED: no firmware here");
        return;
    };
    let dir = std::env::temp_dir().join(format!("detangle-homing-{}", std::process::id()));
    let mut firmware =
        Firmware::start(&exe, &dir, &[(22, 1.0), (23, 7.0)]).expect("start the firmware");
    let said = firmware.power_cycle().expect("power-cycle");
    let mut board = Board {
        firmware,
        log: Log::default(),
        last_output: Instant::now(),
    };
    board.log.take_in(said.as_bytes());
    board.log.outstanding = 0;
    let from = 0;
    line(&mut board, from, "[MSG:'$H'|'$X' to unlock]");
    let from = board.log.lines.len();
    board.write(b"$H\n");
    wait(&mut board, "the cycle's end", |log| {
        log.lines[from..]
            .iter()
            .any(|l| l == "[MSG:'$H'|'$X' to unlock]")
    });
    let lines = board.log.lines[from..].to_vec();
    // A status query sent during the reset is lost with it.
    board.log.outstanding = 0;
    let state = report_now(&mut board).state;
    drop(board);
    eprintln!("grbl-sim's $H: {lines:?}, then {state}");
    assert_eq!(
        lines,
        [
            "ALARM:8",
            "ok",
            "",
            "Grbl 1.1h ['$' for help]",
            "[MSG:'$H'|'$X' to unlock]"
        ]
    );
    assert_eq!(state, "Alarm");
}
