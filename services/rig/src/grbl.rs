//! A GRBL 1.1 controller for the simulated arm, as its interface documents
//! describe it, for what detangle uses: jogging, the realtime commands,
//! status reports and settings.
//!
//! A plain state machine: [`Grbl::receive`] takes the bytes a client sent,
//! [`Grbl::step`] advances time, and the replies collect until
//! [`Grbl::take_output`]. The serial line itself is the caller's business.
//!
//! As in GRBL 1.1, a feed hold `!` during a jog cancels the jog exactly as
//! a jog cancel `0x85` does: the arm decelerates to a stop, every queued jog
//! is flushed, and the state goes from `Jog` to `Idle` (never `Hold`). As
//! jogging is the only motion simulated, a feed hold holds (`Hold:0`) only
//! when it arrives while idle, until `~` resumes.
//!
//! Two departures remain. Where detangle's design asks more than GRBL 1.1
//! gives, the rig follows the design: a jog cancel (or a feed hold during a
//! jog) also discards jog lines received before it that still wait for
//! planner space, answering each `ok`, so that nothing sent before a stop
//! moves the arm after it. And a jog cancel ends a feed hold taken while
//! idle, where GRBL ignores `0x85` outside `Jog` and only `~` ends the hold.

use std::collections::VecDeque;

use crate::gcode;
use crate::motion::{Block, Motion, Vec3};
use crate::settings::Settings;
use crate::status::GrblError;

/// What GRBL prints when it starts or is reset.
pub const BANNER: &str = "\r\nGrbl 1.1h ['$' for help]\r\n";
/// GRBL's planner ring size (`BLOCK_BUFFER_SIZE`).
pub const BLOCK_BUFFER_SIZE: usize = 16;
/// Blocks the planner holds at once: the ring keeps one slot free.
pub const PLANNER_BLOCKS: usize = BLOCK_BUFFER_SIZE - 1;
/// GRBL's serial receive buffer, which clients count characters against.
pub const RX_BUFFER_SIZE: usize = 128;
/// GRBL's line buffer; a line may keep one character less.
const LINE_BUFFER_SIZE: usize = 80;
/// The `$` help line, listing what this controller supports.
const HELP: &str = "[HLP:$$ $x=val $J=line $X ~ ! ? ctrl-x]\r\n";

/// Realtime command: status report query.
pub const STATUS_QUERY: u8 = b'?';
/// Realtime command: feed hold.
pub const FEED_HOLD: u8 = b'!';
/// Realtime command: cycle start / resume.
pub const CYCLE_START: u8 = b'~';
/// Realtime command: jog cancel.
pub const JOG_CANCEL: u8 = 0x85;
/// Realtime command: soft reset (ctrl-x).
pub const SOFT_RESET: u8 = 0x18;

/// Something the controller received, for the rig's record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// A realtime command byte, acted on when it arrived.
    Realtime(u8),
    /// A command line as received, without its line end.
    Line(String),
}

/// The machine state a status report shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// At rest with nothing to do.
    Idle,
    /// Running jogs (also while a jog cancel, or a feed hold, decelerates
    /// them to a stop).
    Jog,
    /// Feed hold taken while idle, at rest (`Hold:0`).
    Hold,
}

impl State {
    /// The state as GRBL names it in a status report.
    pub fn name(self) -> &'static str {
        match self {
            State::Idle => "Idle",
            State::Jog => "Jog",
            State::Hold => "Hold:0",
        }
    }
}

/// How a line was answered.
enum Reply {
    /// `ok` now.
    Ok,
    /// `ok` once its block enters the planner.
    Waiting,
}

/// A line being read: what GRBL executes (upper case, no spaces or
/// comments) and what was received, for the record.
#[derive(Debug, Default)]
struct Line {
    clean: String,
    raw: String,
    overflow: bool,
    in_parentheses: bool,
    in_semicolon_comment: bool,
}

impl Line {
    /// Adds one received byte, filtered as GRBL's protocol loop filters it.
    fn push(&mut self, byte: u8) {
        self.raw.push(char::from(byte));
        if self.in_parentheses {
            self.in_parentheses = byte != b')';
            return;
        }
        // Comments, spaces and control characters are dropped.
        if self.in_semicolon_comment || byte <= b' ' {
            return;
        }
        match byte {
            b'(' => self.in_parentheses = true,
            b';' => self.in_semicolon_comment = true,
            _ if self.clean.len() >= LINE_BUFFER_SIZE - 1 => self.overflow = true,
            _ => self.clean.push(char::from(byte.to_ascii_uppercase())),
        }
    }
}

/// The simulated GRBL controller and its arm.
#[derive(Debug)]
pub struct Grbl {
    settings: Settings,
    motion: Motion,
    mode: State,
    /// A jog cancel (or a feed hold during a jog) is decelerating; the
    /// planner is flushed when it stops.
    cancelling: bool,
    rx: VecDeque<u8>,
    overflowing: bool,
    line: Line,
    /// A jog whose block waits for planner space; its `ok` is withheld.
    waiting: Option<Block>,
    /// Bytes taken out of the receive buffer so far.
    consumed: u64,
    /// Jog lines ending at or before this byte count were received before
    /// the last jog cancel and are discarded.
    discard_jogs_through: u64,
    out: Vec<u8>,
    events: Vec<Event>,
}

impl Grbl {
    /// A controller that has just started at machine zero, its banner ready to send.
    pub fn new(settings: Settings) -> Grbl {
        Grbl {
            settings,
            motion: Motion::new([0.0; 3]),
            mode: State::Idle,
            cancelling: false,
            rx: VecDeque::with_capacity(RX_BUFFER_SIZE),
            overflowing: false,
            line: Line::default(),
            waiting: None,
            consumed: 0,
            discard_jogs_through: 0,
            out: BANNER.as_bytes().to_vec(),
            events: Vec::new(),
        }
    }

    /// Takes bytes from the serial line. Realtime commands act at once,
    /// wherever they fall; other bytes go through the 128-byte receive
    /// buffer (bytes that find it full are lost, as on GRBL) into lines.
    pub fn receive(&mut self, bytes: &[u8]) {
        for &byte in bytes {
            match byte {
                STATUS_QUERY | FEED_HOLD | CYCLE_START | JOG_CANCEL | SOFT_RESET => {
                    self.events.push(Event::Realtime(byte));
                    self.realtime(byte);
                }
                // Other extended-ASCII realtime commands (overrides, safety
                // door) are not simulated; GRBL never buffers such bytes.
                0x80..=0xFF => {}
                _ if self.rx.len() >= RX_BUFFER_SIZE => {
                    if !self.overflowing {
                        tracing::warn!(
                            size = RX_BUFFER_SIZE,
                            "grbl receive buffer full: bytes lost"
                        );
                        self.overflowing = true;
                    }
                }
                _ => {
                    self.overflowing = false;
                    self.rx.push_back(byte);
                    self.process();
                }
            }
        }
    }

    /// Advances the arm by `dt_s` seconds, then plans a waiting jog if a
    /// block finished and made room for it.
    pub fn step(&mut self, dt_s: f64) {
        self.motion.step(dt_s, self.cancelling);
        if self.cancelling && self.motion.speed_mm_per_s() == 0.0 {
            self.finish_cancel();
        }
        if self.mode == State::Jog && self.motion.queued() == 0 {
            self.mode = State::Idle;
        }
        if self.motion.queued() < PLANNER_BLOCKS
            && let Some(block) = self.waiting.take()
        {
            self.plan(block);
            self.out.extend_from_slice(b"ok\r\n");
            self.process();
        }
    }

    /// Replies and reports produced since the last call.
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }

    /// What was received since the last call.
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    /// Machine position, millimetres.
    pub fn position(&self) -> Vec3 {
        self.motion.position()
    }

    /// Current speed along the path, millimetres per minute.
    pub fn speed_mm_per_min(&self) -> f64 {
        self.motion.speed_mm_per_s() * 60.0
    }

    /// The state a status report would show now.
    pub fn state(&self) -> State {
        self.mode
    }

    /// The status report `?` answers:
    /// `<State|MPos:x,y,z|Bf:blocks free,bytes free|FS:feed,0>`.
    pub fn status_report(&self) -> String {
        let [x, y, z] = self
            .position()
            .map(|v| if v.abs() < 0.0005 { 0.0 } else { v });
        format!(
            "<{}|MPos:{x:.3},{y:.3},{z:.3}|Bf:{},{}|FS:{},0>\r\n",
            self.state().name(),
            PLANNER_BLOCKS - self.motion.queued(),
            RX_BUFFER_SIZE - self.rx.len(),
            self.speed_mm_per_min().round() as u64,
        )
    }

    fn realtime(&mut self, byte: u8) {
        match byte {
            STATUS_QUERY => {
                let report = self.status_report();
                self.out.extend_from_slice(report.as_bytes());
            }
            FEED_HOLD => match self.mode {
                // GRBL turns a feed hold during a jog into a jog cancel.
                State::Jog => self.jog_cancel(),
                // Nothing moves (jogs are refused while holding).
                State::Idle => self.mode = State::Hold,
                State::Hold => {}
            },
            CYCLE_START => {
                if self.mode == State::Hold {
                    self.mode = State::Idle;
                }
            }
            JOG_CANCEL => self.jog_cancel(),
            _ => self.soft_reset(),
        }
    }

    fn jog_cancel(&mut self) {
        if self.mode == State::Idle {
            return;
        }
        if self.waiting.take().is_some() {
            self.out.extend_from_slice(b"ok\r\n");
        }
        self.discard_jogs_through = self.consumed + self.rx.len() as u64;
        self.cancelling = true;
        if self.motion.speed_mm_per_s() == 0.0 {
            self.finish_cancel();
        }
        self.process();
    }

    fn finish_cancel(&mut self) {
        self.motion.clear();
        self.cancelling = false;
        self.mode = State::Idle;
    }

    fn soft_reset(&mut self) {
        self.motion.clear();
        self.mode = State::Idle;
        self.cancelling = false;
        self.waiting = None;
        self.rx.clear();
        self.line = Line::default();
        self.overflowing = false;
        self.out.extend_from_slice(BANNER.as_bytes());
    }

    /// Turns buffered bytes into lines and executes them, until a jog has
    /// to wait for planner space.
    fn process(&mut self) {
        while self.waiting.is_none() {
            let Some(byte) = self.rx.pop_front() else {
                return;
            };
            self.consumed += 1;
            match byte {
                b'\n' => {
                    let line = std::mem::take(&mut self.line);
                    self.execute(line);
                }
                b'\r' => {}
                _ => self.line.push(byte),
            }
        }
    }

    fn execute(&mut self, line: Line) {
        let result = if line.overflow {
            Err(GrblError::Overflow)
        } else {
            self.command(&line.clean)
        };
        self.events.push(Event::Line(line.raw));
        match result {
            Ok(Reply::Ok) => self.out.extend_from_slice(b"ok\r\n"),
            Ok(Reply::Waiting) => {}
            Err(e) => self.out.extend_from_slice(e.reply().as_bytes()),
        }
    }

    fn command(&mut self, line: &str) -> Result<Reply, GrblError> {
        if line.is_empty() {
            return Ok(Reply::Ok);
        }
        let Some(system) = line.strip_prefix('$') else {
            // G-code other than jogs is not simulated.
            gcode::words(line)?;
            return Err(GrblError::UnsupportedCommand);
        };
        match system {
            "" => self.out.extend_from_slice(HELP.as_bytes()),
            "$" => {
                if self.mode == State::Hold {
                    return Err(GrblError::IdleError);
                }
                let report = self.settings.report();
                self.out.extend_from_slice(report.as_bytes());
            }
            // No alarm is simulated, so there is nothing to unlock.
            "X" => {}
            _ => {
                if let Some(body) = system.strip_prefix("J=") {
                    return self.jog(body);
                }
                if !system.starts_with(|c: char| c.is_ascii_digit()) {
                    return Err(GrblError::InvalidStatement);
                }
                if self.mode != State::Idle {
                    return Err(GrblError::IdleError);
                }
                self.settings.set(system)?;
            }
        }
        Ok(Reply::Ok)
    }

    fn jog(&mut self, body: &str) -> Result<Reply, GrblError> {
        if self.mode == State::Hold {
            return Err(GrblError::IdleError);
        }
        let jog = gcode::parse_jog(body)?;
        let start = self.motion.planned_end();
        let target = jog.target(start);
        let travel = self.settings.travel_mm();
        if self.settings.soft_limits() && (0..3).any(|i| !(0.0..=travel[i]).contains(&target[i])) {
            return Err(GrblError::TravelExceeded);
        }
        if self.cancelling || self.consumed <= self.discard_jogs_through {
            tracing::debug!(jog = body, "jog discarded by jog cancel");
            return Ok(Reply::Ok);
        }
        let Some(block) = Block::new(start, target, jog.feed_mm_per_min, &self.settings.limits())
        else {
            return Ok(Reply::Ok);
        };
        if self.motion.queued() >= PLANNER_BLOCKS {
            self.waiting = Some(block);
            return Ok(Reply::Waiting);
        }
        self.plan(block);
        Ok(Reply::Ok)
    }

    fn plan(&mut self, block: Block) {
        self.motion.push(block);
        if self.mode == State::Idle {
            self.mode = State::Jog;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::config::RigConfig;

    const DT: f64 = 0.001;

    fn grbl() -> Grbl {
        let mut grbl = Grbl::new(Settings::new(&RigConfig::default()));
        assert_eq!(text(&mut grbl), BANNER);
        grbl
    }

    fn text(grbl: &mut Grbl) -> String {
        String::from_utf8(grbl.take_output()).unwrap()
    }

    fn send(grbl: &mut Grbl, bytes: &[u8]) -> String {
        grbl.receive(bytes);
        text(grbl)
    }

    fn run(grbl: &mut Grbl, seconds: f64) {
        for _ in 0..(seconds / DT).round() as usize {
            grbl.step(DT);
        }
    }

    fn run_until_idle(grbl: &mut Grbl) {
        for _ in 0..1_000_000 {
            if grbl.state() == State::Idle {
                return;
            }
            grbl.step(DT);
        }
        panic!("never idle");
    }

    fn status(grbl: &mut Grbl) -> String {
        send(grbl, b"?")
    }

    #[test]
    fn status_report_has_grbl_format() {
        let mut g = grbl();
        assert_eq!(
            status(&mut g),
            "<Idle|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0>\r\n"
        );
    }

    #[test]
    fn lines_get_ok_or_grbl_error_codes() {
        let mut g = grbl();
        let cases: [(&[u8], &str); 14] = [
            (b"\n", "ok\r\n"),
            (b"\r\n", "ok\r\n"),
            (b"$X\n", "ok\r\n"),
            (b"$Q\n", "error:3\r\n"),
            (b"$J=X10\n", "error:16\r\n"),
            (b"$J=G0X10F100\n", "error:16\r\n"),
            (b"$J=X250F100\n", "error:15\r\n"),
            (b"$J=G91Z-1F100\n", "error:15\r\n"),
            (b"$J=X1.2.3F100\n", "error:1\r\n"),
            (b"$J=XF100\n", "error:2\r\n"),
            (b"$J=X1X2F100\n", "error:25\r\n"),
            (b"G0X1\n", "error:20\r\n"),
            (b"G0X\n", "error:2\r\n"),
            (b"1\n", "error:1\r\n"),
        ];
        for (line, reply) in cases {
            assert_eq!(
                send(&mut g, line),
                reply,
                "{}",
                String::from_utf8_lossy(line)
            );
        }
        let long = format!("$J=X1F100{}\n", "0".repeat(90));
        assert_eq!(send(&mut g, long.as_bytes()), "error:11\r\n");
        assert_eq!(send(&mut g, b"$\n"), format!("{HELP}ok\r\n"));
        let settings = send(&mut g, b"$$\n");
        assert!(
            settings.starts_with("$0=10\r\n") && settings.ends_with("$132=1000.000\r\nok\r\n"),
            "{settings}"
        );
        // Nothing moved.
        assert_eq!(g.state(), State::Idle);
    }

    #[test]
    fn a_jog_runs_to_its_target_spaces_case_and_comments_allowed() {
        let mut g = grbl();
        assert_eq!(send(&mut g, b"$j=g91 x10 (ten) z5 f6000 ; go\n"), "ok\r\n");
        g.step(DT);
        assert_eq!(g.state(), State::Jog);
        run_until_idle(&mut g);
        assert_eq!(g.position(), [10.0, 0.0, 5.0]);
        assert_eq!(send(&mut g, b"$J=X2Z1F600\n"), "ok\r\n");
        run_until_idle(&mut g);
        assert_eq!(g.position(), [2.0, 0.0, 1.0]);
        let events = g.take_events();
        assert_eq!(
            events[0],
            Event::Line("$j=g91 x10 (ten) z5 f6000 ; go".into())
        );
    }

    #[test]
    fn realtime_bytes_act_mid_line() {
        let mut g = grbl();
        let out = send(&mut g, b"$J=G91 X1?0 F6000\n");
        assert!(out.starts_with("<Idle|"), "{out}");
        assert!(out.ends_with(">\r\nok\r\n"), "{out}");
        run_until_idle(&mut g);
        assert_eq!(g.position(), [10.0, 0.0, 0.0]);
        assert_eq!(
            g.take_events(),
            vec![
                Event::Realtime(b'?'),
                Event::Line("$J=G91 X10 F6000".into())
            ]
        );
    }

    #[test]
    fn planner_full_withholds_ok_until_a_block_finishes() {
        let mut g = grbl();
        let mut lines = String::new();
        for i in 0..17 {
            let z = if i % 2 == 0 { 10 } else { 0 };
            lines.push_str(&format!("$J=Z{z}F6000\n"));
        }
        let out = send(&mut g, lines.as_bytes());
        assert_eq!(out.matches("ok").count(), PLANNER_BLOCKS);
        let report = status(&mut g);
        // 15 queued, the 16th waits; the 17th (12 bytes) sits in the receive buffer.
        assert!(report.contains("|Bf:0,116|"), "{report}");
        let mut steps = 0;
        while !text(&mut g).contains("ok") {
            g.step(DT);
            steps += 1;
        }
        // The first block (10 mm, rest to rest at 100 mm/s, 2000 mm/s²) takes about 150 ms.
        assert!((140..=160).contains(&steps), "{steps}");
        // The 17th was taken in too and waits in its turn.
        assert!(status(&mut g).contains("|Bf:0,128|"));
    }

    /// A long jog at 200 mm/s with the planner full and lines waiting
    /// behind it, then `stop_byte`: the arm decelerates within `v²/2a`,
    /// every queued and waiting jog is flushed and answered, and the state
    /// goes from `Jog` to `Idle`. Returns the controller, stopped.
    fn stop_a_jog(stop_byte: u8) -> Grbl {
        let mut g = grbl();
        send(&mut g, b"$J=Z500F12000\n");
        let mut lines = String::new();
        for i in 0..20 {
            lines.push_str(&format!("$J=G91Z{}F12000\n", i + 1));
        }
        assert_eq!(
            send(&mut g, lines.as_bytes()).matches("ok").count(),
            PLANNER_BLOCKS - 1
        );
        run(&mut g, 0.3);
        let v = g.speed_mm_per_min() / 60.0;
        assert!((v - 200.0).abs() < 1e-9, "{v}");
        let z0 = g.position()[2];
        // The waiting jog is answered, the lines behind it too, and none moves the arm.
        let out = send(&mut g, &[stop_byte]);
        assert_eq!(out.matches("ok").count(), 6, "{out}");
        assert_eq!(g.state(), State::Jog);
        assert!(status(&mut g).starts_with("<Jog|"));
        run(&mut g, 0.2);
        assert_eq!(g.state(), State::Idle);
        let travelled = g.position()[2] - z0;
        assert!(travelled <= v * v / (2.0 * 2000.0) + 1e-9, "{travelled}");
        assert!(status(&mut g).contains("|Bf:15,128|"));
        run(&mut g, 0.5);
        assert_eq!(g.position()[2], z0 + travelled);
        // Jogs sent after the stop run normally, from where the arm stopped.
        assert_eq!(send(&mut g, b"$J=G91Z1F600\n"), "ok\r\n");
        run_until_idle(&mut g);
        assert!((g.position()[2] - (z0 + travelled + 1.0)).abs() < 1e-9);
        let rt: Vec<Event> = g
            .take_events()
            .into_iter()
            .filter(|e| matches!(e, Event::Realtime(_)))
            .collect();
        assert_eq!(
            rt,
            vec![
                Event::Realtime(stop_byte),
                Event::Realtime(STATUS_QUERY),
                Event::Realtime(STATUS_QUERY)
            ]
        );
        g
    }

    #[test]
    fn jog_cancel_decelerates_and_flushes_every_queued_jog() {
        stop_a_jog(JOG_CANCEL);
    }

    #[test]
    fn feed_hold_during_a_jog_cancels_it() {
        let mut g = stop_a_jog(FEED_HOLD);
        // Nothing is held, so there is nothing to resume.
        let at = g.position();
        send(&mut g, b"~");
        run(&mut g, 0.2);
        assert_eq!((g.state(), g.position()), (State::Idle, at));
    }

    #[test]
    fn feed_hold_during_a_jog_matches_jog_cancel_step_for_step() {
        let mut hold = grbl();
        let mut cancel = grbl();
        let jogs = b"$J=G91X40Z30F6000\n$J=G91X40Z30F6000\n";
        assert_eq!(send(&mut hold, jogs), "ok\r\nok\r\n");
        assert_eq!(send(&mut cancel, jogs), "ok\r\nok\r\n");
        run(&mut hold, 0.15);
        run(&mut cancel, 0.15);
        assert_eq!(hold.state(), State::Jog);
        // Mid-line too: the rest of the line still arrives after the stop.
        let (before, after): (&[u8], &[u8]) = (b"$J=G91X1", b"F600\n");
        for (g, stop) in [(&mut hold, FEED_HOLD), (&mut cancel, JOG_CANCEL)] {
            g.receive(before);
            g.receive(&[stop]);
            g.receive(after);
        }
        for _ in 0..300 {
            assert_eq!(text(&mut hold), text(&mut cancel));
            assert_eq!(hold.state(), cancel.state());
            assert_eq!(hold.position(), cancel.position());
            assert_eq!(hold.speed_mm_per_min(), cancel.speed_mm_per_min());
            hold.step(DT);
            cancel.step(DT);
        }
        assert_eq!(hold.state(), State::Idle);
        assert_eq!(status(&mut hold), status(&mut cancel));
    }

    #[test]
    fn feed_hold_when_idle_is_hold_0_until_cycle_start() {
        let mut g = grbl();
        send(&mut g, b"!");
        assert_eq!(g.state(), State::Hold);
        let held = status(&mut g);
        assert_eq!(held, "<Hold:0|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0>\r\n");
        // Jogs and the settings report are refused while holding.
        assert_eq!(send(&mut g, b"$J=X1F100\n"), "error:8\r\n");
        assert_eq!(send(&mut g, b"$$\n"), "error:8\r\n");
        send(&mut g, b"!");
        assert_eq!(g.state(), State::Hold);
        send(&mut g, b"~");
        assert_eq!(g.state(), State::Idle);
        // A jog cancel when idle does nothing.
        send(&mut g, &[JOG_CANCEL]);
        assert_eq!(send(&mut g, b"$J=X1F600\n"), "ok\r\n");
    }

    #[test]
    fn jog_cancel_ends_a_hold_taken_while_idle() {
        let mut g = grbl();
        send(&mut g, b"!");
        send(&mut g, &[JOG_CANCEL]);
        assert_eq!(g.state(), State::Idle);
        assert_eq!(send(&mut g, b"$J=X1F600\n"), "ok\r\n");
        run_until_idle(&mut g);
        assert_eq!(g.position(), [1.0, 0.0, 0.0]);
    }

    #[test]
    fn soft_reset_stops_at_once_flushes_and_prints_the_banner() {
        let mut g = grbl();
        send(&mut g, b"$J=G91Z100F6000\n$J=G91Z100F6000\n$J=G9");
        run(&mut g, 0.2);
        let z = g.position()[2];
        assert_eq!(send(&mut g, &[SOFT_RESET]), BANNER);
        assert_eq!(g.state(), State::Idle);
        assert_eq!(g.speed_mm_per_min(), 0.0);
        run(&mut g, 0.1);
        assert_eq!(g.position()[2], z);
        // The half line before the reset is gone.
        assert_eq!(send(&mut g, b"1Z1F100\n"), "error:1\r\n");
        assert!(status(&mut g).contains("|Bf:15,128|"));
    }

    #[test]
    fn settings_can_be_written_when_idle() {
        let mut g = grbl();
        assert_eq!(send(&mut g, b"$120=100\n"), "ok\r\n");
        assert!(send(&mut g, b"$$\n").contains("$120=100.000\r\n"));
        send(&mut g, b"$J=X10F6000\n");
        run(&mut g, 0.1);
        // 100 mm/s² for 0.1 s: 10 mm/s.
        assert!(
            (g.speed_mm_per_min() - 600.0).abs() < 1e-6,
            "{}",
            g.speed_mm_per_min()
        );
        assert_eq!(send(&mut g, b"$120=2000\n"), "error:8\r\n");
        assert_eq!(send(&mut g, b"$20=0\n"), "error:8\r\n");
    }

    #[test]
    fn bytes_beyond_the_receive_buffer_are_lost() {
        let mut g = grbl();
        let mut lines = String::new();
        for _ in 0..PLANNER_BLOCKS + 1 {
            lines.push_str("$J=G91X1F60\n");
        }
        send(&mut g, lines.as_bytes());
        g.receive(&[b'('; 200]);
        assert!(status(&mut g).contains("|Bf:0,0|"));
    }
}
