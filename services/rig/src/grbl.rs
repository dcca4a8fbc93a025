//! A model of the GRBL 1.1h firmware for the simulated arm, for what
//! detangle uses: jogging, the realtime commands, status reports, alarms
//! and settings. The firmware's source (`../shared/peers/grbl-1.1h`) is
//! the reference, and `tests/differential.rs` runs the same byte scripts
//! through this model and through the firmware itself (grbl-sim) and
//! checks that replies, states and positions agree.
//!
//! A plain state machine: [`Grbl::receive`] takes the bytes a client sent,
//! [`Grbl::step`] advances time, and the replies collect until
//! [`Grbl::take_output`]. The serial line itself is the caller's business.
//!
//! What it models, as the firmware does it:
//! - The serial receive buffer (128 bytes; bytes that find it full are
//!   lost, as on a board) and the main loop's line handling: `\r` and
//!   `\n` each end a line (so `\r\n` is answered twice), spaces, control
//!   characters, `/` and comments are dropped, letters upper-cased, a line
//!   over 79 characters is `error:11`.
//! - Realtime bytes act when they arrive, wherever they fall. `?` reports
//!   the state; `0x85` cancels a jog and is ignored in any other state; a
//!   feed hold `!` during a jog is a jog cancel (the state stays `Jog`
//!   while the arm brakes, then `Idle`), at rest it enters `Hold:0`, which
//!   only `~` ends; a soft reset `0x18` at rest prints the banner and
//!   keeps the position, and while moving it kills the steppers, reports
//!   `ALARM:3` and, half a second later (the firmware's `delay_ms(500)`),
//!   the banner and `[MSG:'$H'|'$X' to unlock]`, leaving `Alarm` until `$X`.
//!   A reset flushes the receive buffer and the planner.
//! - While a jog cancel brakes, or while held, the main loop is suspended
//!   and parses no line: lines wait in the receive buffer and run once the
//!   suspend ends. A jog cancel flushes the planner, not the receive
//!   buffer. A jog waiting for planner space (`ok` withheld) survives a
//!   cancel and is planned afterwards from where the arm stopped.
//! - `$J=` jogs parsed and checked as `gc_execute_line` does (see
//!   [`gcode`]), planned and run as the planner and stepper do (see
//!   [`motion`]): blending through junctions, braking after the step
//!   segments already queued.
//! - Status reports as `$10` asks (`MPos` or `WPos`, `Bf:` with bit 1),
//!   `FS:` with the feed the step preparation has reached, `WCO:` and
//!   `Ov:` on the firmware's refresh counts. The simulator's `Pn:` field
//!   (its pins all read as triggered) is not modelled.
//! - `$`, `$$`, `$#`, `$G`, `$I`, `$N`, `$X` and `$N=value` with the
//!   firmware's checks and codes, and soft limits (`$20`, which needs
//!   homing `$22`) over GRBL's machine space (negative, or positive on an
//!   axis homed to its low end by a build with `HOMING_FORCE_SET_ORIGIN`).
//! - Homing on (`$22=1`): the board powers up in `Alarm` with
//!   `[MSG:'$H'|'$X' to unlock]`, where g-code is `error:9` and a jog
//!   `error:8`; `$H` (error:5 with homing off) runs the homing cycle over
//!   the model's limit switches (see [`crate::homing`]) in the state
//!   `Home`, parsing no line and answering no query until it ends: then
//!   a query that came meanwhile is answered, `$H` is answered `ok`, and
//!   the machine stands at its home. A failed cycle (or a reset during
//!   it) reports `ALARM:n`, then, as the firmware's reset does, `ok`, the
//!   banner and the lock message, in `Alarm`.
//! - Hard limits (`$21=1`): a limit switch closing or opening outside the
//!   homing cycle kills the steppers where they are and reports `ALARM:1`,
//!   then `[MSG:Reset to continue]`, and GRBL answers nothing, not even
//!   `?`, until a soft reset, after which it stays in `Alarm` (with
//!   `[MSG:Check Limits]` first while a switch is still closed).
//!
//! Not modelled: g-code other than jogs (its words are checked as GRBL
//! checks them, then it is answered `error:20` instead of run), check mode
//! `$C`, sleep `$SLP`, `$RST=`, stored startup lines and build info
//! (`$Nx=`, `$I=`), a feed hold or jog cancel during the
//! homing cycle (dropped), the safety door and the override bytes (`0x84`,
//! `0x90`–`0xA1`), which are dropped.
//!
//! It is one file of about 860 lines before its tests: one state machine,
//! kept whole so that it reads beside GRBL's `protocol.c`, `serial.c` and
//! `jog.c`, which it follows transition by transition.

use std::collections::VecDeque;

use crate::gcode::{self, Jog};
use crate::homing::{self, Homing, Progress};
use crate::motion::{self, Motion, Vec3};
use crate::settings::{Settings, print_float};
use crate::status::GrblError;

/// What GRBL prints when it starts or is reset.
pub const BANNER: &str = "\r\nGrbl 1.1h ['$' for help]\r\n";
/// Blocks GRBL 1.1h's planner holds at once on an Uno: its ring of
/// `BLOCK_BUFFER_SIZE` 16 keeps one slot free. Other builds hold more
/// (`rig.planner_blocks`).
pub const PLANNER_BLOCKS: usize = motion::PLANNER_BLOCKS;
/// GRBL's serial receive buffer, which clients count characters against.
pub const RX_BUFFER_SIZE: usize = 128;
/// GRBL's line buffer; a line may keep one character less.
const LINE_BUFFER_SIZE: usize = 80;
/// `$`: GRBL's help line.
const HELP: &str = "[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]\r\n";
/// `$G`: the parser's modes, which only g-code (never a jog) changes.
const GCODE_MODES: &str = "[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]\r\n";
/// `$I`: the build info's version line; the options line follows.
const BUILD_VERSION: &str = "[VER:1.1h.20190830:]\r\n";
/// `$N`: the startup lines, none stored.
const STARTUP_LINES: &str = "$N0=\r\n$N1=\r\n";
/// What a reset prints after the banner while in alarm.
const ALARM_LOCK: &str = "[MSG:'$H'|'$X' to unlock]\r\n";
/// What `$X` prints when it clears an alarm.
const ALARM_UNLOCK: &str = "[MSG:Caution: Unlocked]\r\n";
/// A reset while moving: the position may be lost (`EXEC_ALARM_ABORT_CYCLE`).
const ALARM_ABORT_CYCLE: &str = "ALARM:3\r\n";
/// `EXEC_ALARM_HARD_LIMIT`: a limit switch changed while hard limits are on.
const ALARM_HARD_LIMIT: &str = "ALARM:1\r\n";
/// After a hard limit's alarm: GRBL answers nothing until reset.
const RESET_TO_CONTINUE: &str = "[MSG:Reset to continue]\r\n";
/// At start with hard limits on and a switch closed (`CHECK_LIMITS_AT_INIT`).
const CHECK_LIMITS: &str = "[MSG:Check Limits]\r\n";
/// `EXEC_ALARM_HOMING_FAIL_RESET`: a reset during the homing cycle.
const ALARM_HOMING_RESET: u8 = 6;
/// `report_alarm_message` waits this long before the reset goes on, seconds.
const ALARM_DELAY_S: f64 = 0.5;
/// Status reports between two `WCO:` fields, busy and idle (`config.h`).
const WCO_REFRESH: (u8, u8) = (30, 10);
/// Status reports between two `Ov:` fields, busy and idle.
const OVR_REFRESH: (u8, u8) = (20, 10);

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
    /// A jog entered the planner, which now holds this many blocks
    /// (the one running included).
    Planned(usize),
}

/// The machine state a status report shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// At rest with nothing to do.
    Idle,
    /// Running jogs (also while a jog cancel, or a feed hold, brakes them).
    Jog,
    /// Feed hold taken while idle, at rest (`Hold:0`).
    Hold,
    /// Locked after a reset while moving (or at power-up with homing on), until `$X`.
    Alarm,
    /// Running the homing cycle `$H`.
    Home,
}

impl State {
    /// The state as GRBL names it in a status report.
    pub fn name(self) -> &'static str {
        match self {
            State::Idle => "Idle",
            State::Jog => "Jog",
            State::Hold => "Hold:0",
            State::Alarm => "Alarm",
            State::Home => "Home",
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
        if self.overflow || self.in_semicolon_comment || self.in_parentheses {
            // Everything up to the line end is dropped, except that `)` ends a `(` comment.
            if byte == b')' {
                self.in_parentheses = false;
            }
            return;
        }
        match byte {
            // Spaces and control characters; `/` (block delete) is not supported.
            0..=b' ' | b'/' => {}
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
    state: State,
    /// A jog cancel (or a feed hold during a jog) brakes; the planner is
    /// flushed when the arm stands.
    cancelling: bool,
    rx: VecDeque<u8>,
    overflowing: bool,
    line: Line,
    /// A jog waiting for planner space; its `ok` is withheld.
    waiting: Option<Jog>,
    /// The g-code parser's position, the reference of incremental jogs.
    parser_position: Vec3,
    /// A reset while moving: seconds until it completes.
    resetting: Option<f64>,
    /// The reset ends a failed `$H`, whose line is answered `ok` before the banner.
    homing_failed: bool,
    /// The homing cycle `$H` runs.
    homing: Option<Homing>,
    /// A status query came during the homing cycle, which answers it at its end.
    report_pending: bool,
    /// Some limit switch was closed at the last step: the limit pin's level.
    switches_closed: bool,
    /// A hard limit's alarm: seconds until it asks for a reset, then
    /// `Some(0.0)` while it waits for one, answering nothing.
    hard_limit: Option<f64>,
    wco_counter: u8,
    ovr_counter: u8,
    out: Vec<u8>,
    events: Vec<Event>,
}

impl Grbl {
    /// A controller that has just powered up at machine zero, its banner
    /// ready to send; in alarm if homing is enabled, as GRBL's homing lock.
    pub fn new(settings: Settings) -> Grbl {
        let mut out = BANNER.to_string();
        let state = if settings.homing() {
            out.push_str(ALARM_LOCK);
            State::Alarm
        } else {
            State::Idle
        };
        Grbl {
            settings,
            motion: Motion::new([0.0; 3]),
            state,
            cancelling: false,
            rx: VecDeque::with_capacity(RX_BUFFER_SIZE),
            overflowing: false,
            line: Line::default(),
            waiting: None,
            parser_position: [0.0; 3],
            resetting: None,
            homing_failed: false,
            homing: None,
            report_pending: false,
            switches_closed: false,
            hard_limit: None,
            wco_counter: 0,
            ovr_counter: 0,
            out: out.into_bytes(),
            events: Vec::new(),
        }
    }

    /// Turns the board off and on again: it keeps its settings (its
    /// EEPROM) and comes up at machine zero, in Alarm if homing is on.
    pub fn power_cycle(&mut self) {
        *self = Grbl::new(self.settings.clone());
    }

    /// The limit pin changed without the axes moving (noise on the line, a
    /// switch knocked): with hard limits on, outside the homing cycle and
    /// the alarm state, a hard limit (`LIMIT_INT_vect`).
    pub fn limit_pin_changed(&mut self) {
        if self.settings.hard_limits()
            && self.homing.is_none()
            && self.state != State::Alarm
            && self.resetting.is_none()
        {
            self.hit_hard_limit();
        }
    }

    /// Takes bytes from the serial line. Realtime commands act at once,
    /// wherever they fall; other bytes go through the 128-byte receive
    /// buffer (bytes that find it full are lost, as on GRBL) into lines.
    pub fn receive(&mut self, bytes: &[u8]) {
        for &byte in bytes {
            match byte {
                STATUS_QUERY | FEED_HOLD | CYCLE_START | JOG_CANCEL | SOFT_RESET
                    if self.hard_limit.is_some() =>
                {
                    // protocol_exec_rt_system spins until a reset, which
                    // counts only once the alarm has asked for it.
                    self.events.push(Event::Realtime(byte));
                    if byte == SOFT_RESET && self.hard_limit == Some(0.0) {
                        self.hard_limit = None;
                        self.reinitialise();
                    }
                }
                _ if self.hard_limit.is_some() => {}
                STATUS_QUERY | FEED_HOLD | CYCLE_START | JOG_CANCEL | SOFT_RESET => {
                    self.events.push(Event::Realtime(byte));
                    // During a reset's alarm report, realtime requests are
                    // cleared with the rest of the state.
                    if self.resetting.is_none() {
                        self.realtime(byte);
                    }
                }
                // Other extended-ASCII realtime commands (overrides, safety
                // door) are not modelled; GRBL never buffers such bytes.
                0x80..=0xFF => {}
                // Flushed by the reset under way.
                _ if self.resetting.is_some() => {}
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

    /// Advances the arm by `dt_s` seconds; then ends a jog cancel whose
    /// braking has finished, plans a waiting jog if a block made room for
    /// it, and parses what the receive buffer holds.
    pub fn step(&mut self, dt_s: f64) {
        if let Some(left) = self.resetting {
            if left > dt_s {
                self.resetting = Some(left - dt_s);
            } else {
                self.resetting = None;
                if std::mem::take(&mut self.homing_failed) {
                    // system_execute_line returns STATUS_OK after the aborted cycle.
                    self.out.extend_from_slice(b"ok\r\n");
                }
                self.reinitialise();
            }
            return;
        }
        if let Some(left) = self.hard_limit {
            if left > dt_s {
                self.hard_limit = Some(left - dt_s);
            } else if left > 0.0 {
                self.hard_limit = Some(0.0);
                self.out.extend_from_slice(RESET_TO_CONTINUE.as_bytes());
            }
            return;
        }
        if let Some(homing) = self.homing.as_mut() {
            match homing.step(dt_s) {
                Progress::Running => {}
                Progress::Homed(position) => self.homed(position),
                Progress::Failed(code) => self.homing_alarm(code),
            }
            // The limit pins are disabled during the cycle.
            self.switches_closed = self.any_switch_closed();
            return;
        }
        self.motion.step(dt_s);
        let closed = self.any_switch_closed();
        if closed != std::mem::replace(&mut self.switches_closed, closed)
            && self.settings.hard_limits()
            && self.state != State::Alarm
        {
            self.hit_hard_limit();
            return;
        }
        if self.cancelling && self.motion.held() {
            // plan_reset, st_reset, gc_sync_position, plan_sync_position.
            self.motion.stop(&self.settings.machine());
            self.parser_position = self.motion.position();
            self.cancelling = false;
            self.state = State::Idle;
        }
        if self.state == State::Jog && !self.cancelling && !self.motion.busy() {
            self.state = State::Idle;
        }
        if !self.cancelling
            && self.motion.queued() < self.settings.planner_blocks()
            && let Some(jog) = self.waiting.take()
        {
            self.plan(jog);
            self.out.extend_from_slice(b"ok\r\n");
        }
        self.process();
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
        match &self.homing {
            Some(homing) => homing.position(),
            None => self.motion.position(),
        }
    }

    /// Current speed along the path, millimetres per minute.
    pub fn speed_mm_per_min(&self) -> f64 {
        self.motion.speed_mm_per_s() * 60.0
    }

    /// The state a status report would show now.
    pub fn state(&self) -> State {
        self.state
    }

    /// The status report `?` would answer now, e.g.
    /// `<Jog|MPos:x,y,z|FS:feed,0>` (fields as `$10` asks).
    pub fn status_report(&self) -> String {
        self.report_fields().0
    }

    /// The report and the refresh counters after it (`report_realtime_status`).
    fn report_fields(&self) -> (String, u8, u8) {
        let busy = matches!(self.state, State::Jog | State::Hold | State::Home);
        let pick = |(busy_count, idle_count): (u8, u8)| {
            let count = if busy { busy_count } else { idle_count };
            count - 1
        };
        let (mut wco, mut ovr) = (self.wco_counter, self.ovr_counter);
        let show_wco = if wco > 0 {
            wco -= 1;
            false
        } else {
            wco = pick(WCO_REFRESH);
            if ovr == 0 {
                ovr = 1;
            }
            true
        };
        let show_ovr = if ovr > 0 {
            ovr -= 1;
            false
        } else {
            ovr = pick(OVR_REFRESH);
            true
        };
        let inches = self.settings.report_inches();
        let coord = |mm: f64| {
            if inches {
                print_float((mm / 25.4) as f32, 4)
            } else {
                print_float(mm as f32, 3)
            }
        };
        let machine = self.settings.machine();
        let position = self.position();
        let steps: Vec<String> = (0..3)
            .map(|i| {
                coord((position[i] * machine.steps_per_mm[i]).round() / machine.steps_per_mm[i])
            })
            .collect();
        let mut report = format!(
            "<{}|{}:{}",
            self.state.name(),
            if self.settings.report_machine_position() {
                "MPos"
            } else {
                "WPos"
            },
            steps.join(",")
        );
        if self.settings.report_buffer_state() {
            report.push_str(&format!(
                "|Bf:{},{}",
                self.settings.planner_blocks() - self.motion.queued(),
                RX_BUFFER_SIZE - self.rx.len()
            ));
        }
        let feed = if self.state == State::Jog {
            self.motion.prepared_speed_mm_per_s() * 60.0
        } else {
            0.0
        };
        let feed = if inches {
            print_float((feed / 25.4) as f32, 1)
        } else {
            print_float(feed as f32, 0)
        };
        report.push_str(&format!("|FS:{feed},0"));
        if show_wco {
            report.push_str(&format!("|WCO:{0},{0},{0}", coord(0.0)));
        }
        if show_ovr {
            report.push_str("|Ov:100,100,100");
        }
        report.push_str(">\r\n");
        (report, wco, ovr)
    }

    fn realtime(&mut self, byte: u8) {
        if self.state == State::Home {
            // limits_go_home runs no realtime command: a query waits for the
            // cycle's end, a reset aborts it, the rest are not modelled.
            match byte {
                STATUS_QUERY => self.report_pending = true,
                SOFT_RESET => self.homing_alarm(ALARM_HOMING_RESET),
                _ => {}
            }
            return;
        }
        match byte {
            STATUS_QUERY => self.report(),
            FEED_HOLD => match self.state {
                // GRBL turns a feed hold during a jog into a jog cancel.
                State::Jog => self.jog_cancel(),
                State::Idle => self.state = State::Hold,
                State::Hold | State::Alarm | State::Home => {}
            },
            CYCLE_START => {
                if self.state == State::Hold {
                    self.state = State::Idle;
                    self.process();
                }
            }
            JOG_CANCEL => {
                if self.state == State::Jog {
                    self.jog_cancel();
                }
            }
            _ => self.soft_reset(),
        }
    }

    /// Answers a status query, moving on the refresh counters.
    fn report(&mut self) {
        let (report, wco, ovr) = self.report_fields();
        (self.wco_counter, self.ovr_counter) = (wco, ovr);
        self.out.extend_from_slice(report.as_bytes());
    }

    fn jog_cancel(&mut self) {
        // A second cancel while braking changes nothing.
        if !self.cancelling {
            self.cancelling = true;
            self.motion.hold();
        }
    }

    fn soft_reset(&mut self) {
        if self.state == State::Jog {
            // mc_reset kills the steppers mid-move: the position may be lost.
            self.motion.stop(&self.settings.machine());
            self.state = State::Alarm;
            self.out.extend_from_slice(ALARM_ABORT_CYCLE.as_bytes());
            self.resetting = Some(ALARM_DELAY_S);
        } else {
            self.reinitialise();
        }
    }

    /// What `main` does after an abort: buffers, planner and parser
    /// cleared, the position kept, the banner, and the alarm lock message
    /// if in alarm.
    fn reinitialise(&mut self) {
        self.motion.stop(&self.settings.machine());
        self.parser_position = self.motion.position();
        self.cancelling = false;
        self.waiting = None;
        self.rx.clear();
        self.line = Line::default();
        self.overflowing = false;
        self.wco_counter = 0;
        self.ovr_counter = 0;
        self.out.extend_from_slice(BANNER.as_bytes());
        if self.settings.hard_limits() && self.any_switch_closed() {
            self.state = State::Alarm;
            self.out.extend_from_slice(CHECK_LIMITS.as_bytes());
        }
        if self.state == State::Alarm {
            self.out.extend_from_slice(ALARM_LOCK.as_bytes());
        } else {
            self.state = State::Idle;
        }
    }

    /// True when some axis stands on its limit switch.
    fn any_switch_closed(&self) -> bool {
        self.position().iter().any(|&mm| mm <= homing::SWITCH_MM)
    }

    /// The limit pin changed with hard limits on (`LIMIT_INT_vect`):
    /// `mc_reset` kills the steppers where they are, `ALARM:1`, and half a
    /// second later GRBL asks for a reset and answers nothing until then.
    fn hit_hard_limit(&mut self) {
        self.motion.stop(&self.settings.machine());
        self.parser_position = self.motion.position();
        self.cancelling = false;
        self.waiting = None;
        self.state = State::Alarm;
        self.out.extend_from_slice(ALARM_HARD_LIMIT.as_bytes());
        self.hard_limit = Some(ALARM_DELAY_S);
    }

    /// The main loop: turns buffered bytes into lines and executes them,
    /// unless a suspend (jog cancel, hold) is active or a jog waits for
    /// planner space.
    fn process(&mut self) {
        while self.waiting.is_none()
            && !self.cancelling
            && !matches!(self.state, State::Hold | State::Home)
        {
            let Some(byte) = self.rx.pop_front() else {
                return;
            };
            match byte {
                b'\n' | b'\r' => {
                    let line = std::mem::take(&mut self.line);
                    self.execute(line);
                }
                _ => self.line.push(byte),
            }
        }
    }

    fn execute(&mut self, line: Line) {
        let result = if line.overflow {
            Err(GrblError::Overflow)
        } else if line.clean.is_empty() {
            Ok(Reply::Ok)
        } else if line.clean.starts_with('$') {
            self.system(&line.clean)
        } else if matches!(self.state, State::Alarm | State::Jog) {
            Err(GrblError::SystemGcLock)
        } else {
            // G-code other than jogs is not modelled.
            gcode::check_words(&line.clean).and(Err(GrblError::UnsupportedCommand))
        };
        self.events.push(Event::Line(line.raw));
        match result {
            Ok(Reply::Ok) => self.out.extend_from_slice(b"ok\r\n"),
            Ok(Reply::Waiting) => {}
            Err(e) => self.out.extend_from_slice(e.reply().as_bytes()),
        }
    }

    /// A `$` line, as `system_execute_line` handles it.
    fn system(&mut self, line: &str) -> Result<Reply, GrblError> {
        let rest = &line[1..];
        let Some(command) = rest.bytes().next() else {
            self.out.extend_from_slice(HELP.as_bytes());
            return Ok(Reply::Ok);
        };
        let at_rest = matches!(self.state, State::Idle | State::Alarm);
        match command {
            b'J' => {
                if !matches!(self.state, State::Idle | State::Jog) {
                    return Err(GrblError::IdleError);
                }
                if !rest.starts_with("J=") {
                    return Err(GrblError::InvalidStatement);
                }
                return self.jog(line);
            }
            b'$' | b'G' | b'C' | b'X' => {
                if rest.len() > 1 {
                    return Err(GrblError::InvalidStatement);
                }
                match command {
                    b'$' => {
                        let report = self.settings.report();
                        self.out.extend_from_slice(report.as_bytes());
                    }
                    b'G' => self.out.extend_from_slice(GCODE_MODES.as_bytes()),
                    b'C' => return Err(GrblError::UnsupportedCommand),
                    _ => {
                        if self.state == State::Alarm {
                            self.out.extend_from_slice(ALARM_UNLOCK.as_bytes());
                            self.state = State::Idle;
                        }
                    }
                }
            }
            _ if !at_rest => return Err(GrblError::IdleError),
            b'#' => {
                if rest.len() > 1 {
                    return Err(GrblError::InvalidStatement);
                }
                let parameters = self.parameters();
                self.out.extend_from_slice(parameters.as_bytes());
            }
            b'H' => {
                if !self.settings.homing() {
                    return Err(GrblError::SettingDisabled);
                }
                if rest.len() > 1 {
                    // HOMING_SINGLE_AXIS_COMMANDS is off.
                    return Err(GrblError::InvalidStatement);
                }
                self.state = State::Home;
                self.homing = Some(Homing::start(
                    self.settings.homing_setup(),
                    self.motion.position(),
                ));
                return Ok(Reply::Waiting);
            }
            b'S' => {
                if rest != "SLP" {
                    return Err(GrblError::InvalidStatement);
                }
                return Err(GrblError::UnsupportedCommand);
            }
            b'I' if rest.len() == 1 => {
                // `report_build_info`: `Z` for HOMING_FORCE_SET_ORIGIN, then
                // BLOCK_BUFFER_SIZE − 1 and the receive buffer's size.
                let options = if self.settings.forces_origin() {
                    "VZ"
                } else {
                    "V"
                };
                let info = format!(
                    "{BUILD_VERSION}[OPT:{options},{},{RX_BUFFER_SIZE}]\r\n",
                    self.settings.planner_blocks()
                );
                self.out.extend_from_slice(info.as_bytes());
            }
            b'I' => {
                if !rest.starts_with("I=") {
                    return Err(GrblError::InvalidStatement);
                }
                return Err(GrblError::UnsupportedCommand);
            }
            b'R' => {
                let valid = rest.len() == 5
                    && rest.starts_with("RST=")
                    && matches!(rest.as_bytes()[4], b'$' | b'#' | b'*');
                if !valid {
                    return Err(GrblError::InvalidStatement);
                }
                return Err(GrblError::UnsupportedCommand);
            }
            b'N' if rest.len() == 1 => self.out.extend_from_slice(STARTUP_LINES.as_bytes()),
            b'N' => {
                if self.state != State::Idle {
                    return Err(GrblError::IdleError);
                }
                let mut at = 1;
                gcode::read_float(rest.as_bytes(), &mut at).ok_or(GrblError::BadNumberFormat)?;
                if rest.as_bytes().get(at) != Some(&b'=') {
                    return Err(GrblError::InvalidStatement);
                }
                // Storing a startup line runs it as g-code first.
                return Err(GrblError::UnsupportedCommand);
            }
            _ => self.settings.set(rest)?,
        }
        Ok(Reply::Ok)
    }

    /// `$#`: the coordinate offsets, which only g-code changes, all zero.
    fn parameters(&self) -> String {
        let zero = if self.settings.report_inches() {
            "0.0000"
        } else {
            "0.000"
        };
        let axes = format!("{zero},{zero},{zero}");
        let mut out: String = [
            "G54", "G55", "G56", "G57", "G58", "G59", "G28", "G30", "G92",
        ]
        .iter()
        .map(|name| format!("[{name}:{axes}]\r\n"))
        .collect();
        out.push_str(&format!("[TLO:{zero}]\r\n[PRB:{axes}:0]\r\n"));
        out
    }

    /// The cycle ended at the home `position`: the parser and planner are
    /// synced to it, a query that came meanwhile is answered (still in
    /// `Home`), then `$H`'s `ok`, and GRBL is idle.
    fn homed(&mut self, position: Vec3) {
        self.homing = None;
        self.motion = Motion::new(position);
        self.parser_position = position;
        if std::mem::take(&mut self.report_pending) {
            self.report();
        }
        self.state = State::Idle;
        self.out.extend_from_slice(b"ok\r\n");
        self.process();
    }

    /// The cycle failed with `ALARM:code` (or was reset): the arm stops
    /// where it is, GRBL reports the alarm and resets into Alarm, answering
    /// `$H` with `ok` first.
    fn homing_alarm(&mut self, code: u8) {
        let position = self.position();
        self.homing = None;
        self.report_pending = false;
        self.motion = Motion::new(position);
        self.state = State::Alarm;
        self.out
            .extend_from_slice(format!("ALARM:{code}\r\n").as_bytes());
        self.resetting = Some(ALARM_DELAY_S);
        self.homing_failed = true;
    }

    fn jog(&mut self, line: &str) -> Result<Reply, GrblError> {
        let jog = gcode::parse_jog(line, self.parser_position)?;
        if self.settings.soft_limits() && self.settings.exceeds_travel(jog.target) {
            return Err(GrblError::TravelExceeded);
        }
        if self.motion.queued() >= self.settings.planner_blocks() {
            // mc_line waits for planner space.
            self.waiting = Some(jog);
            return Ok(Reply::Waiting);
        }
        self.plan(jog);
        Ok(Reply::Ok)
    }

    /// Plans a jog from the end of the plan (`mc_line`, `jog_execute`).
    fn plan(&mut self, jog: Jog) {
        let planned = self
            .motion
            .plan(jog.target, jog.feed_mm_per_min, &self.settings.machine());
        self.parser_position = jog.target;
        if planned {
            self.events.push(Event::Planned(self.motion.queued()));
        }
        if planned && self.state == State::Idle {
            self.state = State::Jog;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::config::RigConfig;

    const DT: f64 = 0.001;
    const ACCEL: f64 = 2000.0;

    fn grbl() -> Grbl {
        let mut grbl = Grbl::new(Settings::new(&RigConfig::default()));
        assert_eq!(text(&mut grbl), BANNER);
        grbl
    }

    /// A controller that reports the buffer state too (`$10=3`).
    fn grbl_bf() -> Grbl {
        let mut g = grbl();
        assert_eq!(send(&mut g, b"$10=3\n"), "ok\r\n");
        g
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

    /// Steps until idle; returns what was said meanwhile.
    fn run_until_idle(grbl: &mut Grbl) -> String {
        let mut said = String::new();
        for _ in 0..1_000_000 {
            said.push_str(&text(grbl));
            if grbl.state() == State::Idle {
                return said;
            }
            grbl.step(DT);
        }
        panic!("never idle");
    }

    fn status(grbl: &mut Grbl) -> String {
        send(grbl, b"?")
    }

    #[test]
    fn status_reports_follow_10_and_the_refresh_counts() {
        let mut g = grbl();
        // $10=1: MPos, no buffer state; WCO first, then Ov, then neither.
        assert_eq!(
            status(&mut g),
            "<Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>\r\n"
        );
        assert_eq!(
            status(&mut g),
            "<Idle|MPos:0.000,0.000,0.000|FS:0,0|Ov:100,100,100>\r\n"
        );
        assert_eq!(status(&mut g), "<Idle|MPos:0.000,0.000,0.000|FS:0,0>\r\n");
        // Idle: WCO every 10 reports.
        let fields: Vec<bool> = (0..20).map(|_| status(&mut g).contains("WCO:")).collect();
        assert_eq!(fields.iter().filter(|&&w| w).count(), 2, "{fields:?}");
        assert_eq!(send(&mut g, b"$10=2\n"), "ok\r\n");
        assert!(status(&mut g).starts_with("<Idle|WPos:0.000,0.000,0.000|Bf:15,128|FS:0,0"));
        assert_eq!(send(&mut g, b"$10=3\n"), "ok\r\n");
        assert!(status(&mut g).starts_with("<Idle|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0"));
        // The pure report does not advance the counters.
        let peek = g.status_report();
        assert_eq!(g.status_report(), peek);
        assert_eq!(status(&mut g), peek);
    }

    /// Codes the firmware gave for these lines (see tests/differential.rs).
    #[test]
    fn lines_get_ok_or_the_firmware_s_error_codes() {
        let mut g = grbl();
        let cases: &[(&[u8], &str)] = &[
            (b"\n", "ok\r\n"),
            // `\r` and `\n` each end a line.
            (b"\r\n", "ok\r\nok\r\n"),
            (b"$X\n", "ok\r\n"),
            (b"$Q\n", "error:2\r\n"),
            (b"$XX\n", "error:3\r\n"),
            (b"$J\n", "error:3\r\n"),
            (b"$J=X10\n", "error:22\r\n"),
            (b"$J=G0X10F100\n", "error:16\r\n"),
            (b"$J=X1.2.3F100\n", "error:1\r\n"),
            (b"$J=XF100\n", "error:2\r\n"),
            (b"$J=X1X2F100\n", "error:25\r\n"),
            (b"$J=X10F100S100\n", "error:36\r\n"),
            (b"$J=X1;F100\n", "error:22\r\n"),
            (b"G0X1\n", "error:20\r\n"),
            (b"G0X\n", "error:2\r\n"),
            (b"1\n", "error:1\r\n"),
            (b"$H\n", "error:5\r\n"),
            (b"$20=1\n", "error:10\r\n"),
            (b"$0=2\n", "error:6\r\n"),
            (b"$110=1e3\n", "error:3\r\n"),
            (
                b"$G\n",
                "[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]\r\nok\r\n",
            ),
            (b"$I\n", "[VER:1.1h.20190830:]\r\n[OPT:V,15,128]\r\nok\r\n"),
            (b"$N\n", "$N0=\r\n$N1=\r\nok\r\n"),
            (
                b"$\n",
                "[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]\r\nok\r\n",
            ),
        ];
        for (line, reply) in cases {
            assert_eq!(
                send(&mut g, line),
                *reply,
                "{}",
                String::from_utf8_lossy(line)
            );
        }
        let long = format!("$J=X1F100{}\n", "0".repeat(90));
        assert_eq!(send(&mut g, long.as_bytes()), "error:11\r\n");
        let parameters = send(&mut g, b"$#\n");
        assert!(
            parameters.starts_with("[G54:0.000,0.000,0.000]\r\n")
                && parameters.ends_with("[TLO:0.000]\r\n[PRB:0.000,0.000,0.000:0]\r\nok\r\n"),
            "{parameters}"
        );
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
        assert_eq!(g.state(), State::Jog);
        run_until_idle(&mut g);
        assert_eq!(g.position(), [10.0, 0.0, 5.0]);
        assert_eq!(send(&mut g, b"$J=X2Z1F600\n"), "ok\r\n");
        run_until_idle(&mut g);
        assert_eq!(g.position(), [2.0, 0.0, 1.0]);
        let events = g.take_events();
        assert_eq!(
            events[..2],
            [
                Event::Planned(1),
                Event::Line("$j=g91 x10 (ten) z5 f6000 ; go".into())
            ]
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
                Event::Planned(1),
                Event::Line("$J=G91 X10 F6000".into())
            ]
        );
    }

    #[test]
    fn planner_full_withholds_ok_until_a_block_is_prepared() {
        let mut g = grbl_bf();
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
        // The first block (10 mm, rest to rest at 100 mm/s, 2000 mm/s²)
        // takes 150 ms; it leaves the planner once fully prepared, with
        // 40-50 ms of it still to run.
        assert!((100..=110).contains(&steps), "{steps}");
        // The 17th was taken in too and waits in its turn.
        assert!(status(&mut g).contains("|Bf:0,128|"));
    }

    /// A long jog at 200 mm/s with the planner full, a jog waiting for
    /// space and lines behind it, then `stop_byte`: the arm runs the
    /// queued segments and brakes, the planner is flushed, and then the
    /// waiting jog runs from where the arm stopped and the lines behind it
    /// after it, as on the firmware.
    fn stop_a_jog(stop_byte: u8) -> Grbl {
        let mut g = grbl_bf();
        assert_eq!(send(&mut g, b"$J=Z500F12000\n"), "ok\r\n");
        let mut lines = String::new();
        for i in 1..=19 {
            lines.push_str(&format!("$J=G91Z{i}F12000\n"));
        }
        // 14 more fill the planner; the 15th (Z+15, to 620) waits.
        assert_eq!(
            send(&mut g, lines.as_bytes()).matches("ok").count(),
            PLANNER_BLOCKS - 1
        );
        run(&mut g, 0.3);
        let v = g.speed_mm_per_min() / 60.0;
        assert!((v - 200.0).abs() < 1e-9, "{v}");
        let z0 = g.position()[2];
        assert_eq!(send(&mut g, &[stop_byte]), "");
        assert_eq!(g.state(), State::Jog);
        assert!(status(&mut g).starts_with("<Jog|"));
        // The waiting jog is answered once the cancel is over.
        let mut steps = 0;
        let mut said = String::new();
        while !said.contains("ok") {
            assert_eq!(g.state(), State::Jog);
            g.step(DT);
            steps += 1;
            said = text(&mut g);
        }
        let stopped = g.position()[2];
        let travelled = stopped - z0;
        let brake = v * v / (2.0 * ACCEL);
        assert!(
            (brake + v * 0.04 - 0.01..=brake + v * 0.05 + 0.01).contains(&travelled),
            "{travelled}"
        );
        assert!(steps as f64 * DT <= 0.05 + v / ACCEL + 0.002, "{steps}");
        // The waiting jog goes to its own target, the lines after it from there.
        said.push_str(&run_until_idle(&mut g));
        assert_eq!(said.matches("ok").count(), 5, "{said}");
        assert!((g.position()[2] - (620.0 + 16.0 + 17.0 + 18.0 + 19.0)).abs() < 1e-9);
        let rt: Vec<Event> = g
            .take_events()
            .into_iter()
            .filter(|e| matches!(e, Event::Realtime(_)))
            .collect();
        assert_eq!(
            rt,
            vec![Event::Realtime(stop_byte), Event::Realtime(STATUS_QUERY)]
        );
        g
    }

    #[test]
    fn jog_cancel_brakes_flushes_the_planner_but_not_the_receive_buffer() {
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
        // Mid-line too: the rest of the line arrives during the cancel and
        // runs after it.
        let (before, after): (&[u8], &[u8]) = (b"$J=G91X1", b"F600\n");
        for (g, stop) in [(&mut hold, FEED_HOLD), (&mut cancel, JOG_CANCEL)] {
            g.receive(before);
            g.receive(&[stop]);
            g.receive(after);
        }
        for _ in 0..400 {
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
    fn a_line_sent_with_a_jog_cancel_runs_after_it() {
        let mut g = grbl();
        assert_eq!(send(&mut g, b"$J=G91X100F6000\n"), "ok\r\n");
        run(&mut g, 0.3);
        assert_eq!(send(&mut g, b"\x85$J=G91X5F3000\n"), "");
        let said = run_until_idle(&mut g);
        assert_eq!(said, "ok\r\n");
        let stopped_at = g.position()[0];
        let brake = 2.5;
        assert!(
            (27.5 + 4.0 + brake + 5.0 - 0.1..=27.5 + 5.0 + brake + 5.0 + 0.1).contains(&stopped_at),
            "{stopped_at}"
        );
    }

    #[test]
    fn feed_hold_when_idle_is_hold_0_until_cycle_start() {
        let mut g = grbl_bf();
        send(&mut g, b"!");
        assert_eq!(g.state(), State::Hold);
        let held = status(&mut g);
        assert!(
            held.starts_with("<Hold:0|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0"),
            "{held}"
        );
        // Lines wait in the receive buffer, unanswered.
        assert_eq!(send(&mut g, b"$J=X1F600\n$$\n"), "");
        assert!(status(&mut g).contains("|Bf:15,115|"));
        // Neither a second hold nor a jog cancel ends it.
        send(&mut g, b"!");
        send(&mut g, &[JOG_CANCEL]);
        run(&mut g, 0.1);
        assert_eq!(g.state(), State::Hold);
        assert_eq!(g.position(), [0.0; 3]);
        // Cycle start: the waiting lines run.
        let out = send(&mut g, b"~");
        assert!(
            out.starts_with("ok\r\n$0=10\r\n") && out.ends_with("ok\r\n"),
            "{out}"
        );
        assert_eq!(g.state(), State::Jog);
        run_until_idle(&mut g);
        assert_eq!(g.position(), [1.0, 0.0, 0.0]);
    }

    #[test]
    fn jog_cancel_outside_a_jog_does_nothing() {
        let mut g = grbl();
        send(&mut g, &[JOG_CANCEL]);
        assert_eq!(g.state(), State::Idle);
        assert_eq!(send(&mut g, b"$J=X1F600\n"), "ok\r\n");
        run_until_idle(&mut g);
        assert_eq!(g.position(), [1.0, 0.0, 0.0]);
    }

    #[test]
    fn soft_reset_at_rest_prints_the_banner_and_keeps_the_position() {
        let mut g = grbl_bf();
        send(&mut g, b"$J=G91Z5F6000\n");
        run_until_idle(&mut g);
        send(&mut g, b"$J=G9");
        assert_eq!(send(&mut g, &[SOFT_RESET]), BANNER);
        assert_eq!(g.state(), State::Idle);
        assert_eq!(g.position(), [0.0, 0.0, 5.0]);
        // The half line before the reset is gone.
        assert_eq!(send(&mut g, b"1Z1F100\n"), "error:1\r\n");
        let report = status(&mut g);
        assert!(
            report.starts_with("<Idle|MPos:0.000,0.000,5.000|Bf:15,128|"),
            "{report}"
        );
        assert!(report.contains("|WCO:"), "counters restart: {report}");
        // A reset in a hold ends it, without alarm.
        send(&mut g, b"!");
        assert_eq!(send(&mut g, &[SOFT_RESET]), BANNER);
        assert_eq!(g.state(), State::Idle);
    }

    #[test]
    fn soft_reset_while_moving_kills_the_steppers_and_alarms() {
        let mut g = grbl();
        send(&mut g, b"$J=G91Z100F6000\n$J=G91Z100F6000\n");
        run(&mut g, 0.2);
        let z = g.position()[2];
        assert_eq!(send(&mut g, &[SOFT_RESET]), ALARM_ABORT_CYCLE);
        assert_eq!(g.state(), State::Alarm);
        assert_eq!(g.speed_mm_per_min(), 0.0);
        // During the alarm report's delay, requests are lost and lines flushed.
        run(&mut g, 0.25);
        assert_eq!(send(&mut g, b"?$X\n"), "");
        run(&mut g, 0.26);
        assert_eq!(text(&mut g), format!("{BANNER}{ALARM_LOCK}"));
        assert!((g.position()[2] - z).abs() <= 0.002);
        assert!(status(&mut g).starts_with("<Alarm|"));
        assert_eq!(send(&mut g, b"$J=X1F100\n"), "error:8\r\n");
        assert_eq!(send(&mut g, b"G0X1\n"), "error:9\r\n");
        assert!(send(&mut g, b"$$\n").ends_with("ok\r\n"));
        // A reset in alarm stays in alarm.
        assert_eq!(send(&mut g, &[SOFT_RESET]), format!("{BANNER}{ALARM_LOCK}"));
        assert_eq!(send(&mut g, b"$X\n"), format!("{ALARM_UNLOCK}ok\r\n"));
        assert_eq!(g.state(), State::Idle);
        assert_eq!(send(&mut g, b"$X\n"), "ok\r\n");
    }

    #[test]
    fn homing_enabled_powers_up_in_alarm() {
        let mut settings = Settings::new(&RigConfig::default());
        settings.set("22=1").unwrap();
        let mut g = Grbl::new(settings);
        assert_eq!(text(&mut g), format!("{BANNER}{ALARM_LOCK}"));
        assert_eq!(g.state(), State::Alarm);
    }

    /// A board set up for homing as `rig.homing` sets it: in Alarm at power-up.
    fn homing_board() -> Grbl {
        let rig = RigConfig {
            homing: true,
            ..RigConfig::default()
        };
        let mut g = Grbl::new(Settings::new(&rig));
        assert_eq!(text(&mut g), format!("{BANNER}{ALARM_LOCK}"));
        g
    }

    #[test]
    fn in_alarm_gcode_is_locked_and_jogs_refused_until_homed() {
        let mut g = homing_board();
        assert_eq!(send(&mut g, b"G1X1F100\n"), "error:9\r\n");
        assert_eq!(send(&mut g, b"$J=X1F600\n"), "error:8\r\n");
        assert_eq!(send(&mut g, b"$HX\n"), "error:3\r\n");
        assert!(send(&mut g, b"$I\n").contains("[OPT:VZ,15,128]"));
        assert_eq!(send(&mut g, b"$H\n"), "");
        assert_eq!(g.state(), State::Home);
        // No query is answered and no line parsed during the cycle.
        assert_eq!(send(&mut g, b"?$J=X1F600\n"), "");
        let mut said = String::new();
        while g.state() == State::Home {
            g.step(DT);
            said.push_str(&text(&mut g));
        }
        assert_eq!(
            said,
            "<Home|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>\r\nok\r\nok\r\n"
        );
        assert_eq!(g.position(), [0.0, 0.0, 1.0 - 1.0]);
        // The jog sent during the cycle ran after it; soft limits are positive now.
        run_until_idle(&mut g);
        assert_eq!(g.position(), [1.0, 0.0, 0.0]);
        assert_eq!(send(&mut g, b"$20=1\n$J=X-1F600\n"), "ok\r\nerror:15\r\n");
        assert_eq!(send(&mut g, b"$J=X200F600\n"), "ok\r\n");
        assert_eq!(send(&mut g, b"$J=X201F600\n"), "error:15\r\n");
    }

    #[test]
    fn a_hard_limit_alarms_and_answers_nothing_until_reset() {
        let mut g = homing_board();
        assert_eq!(
            send(&mut g, b"$X\n$J=Z-5F600\n"),
            format!("{ALARM_UNLOCK}ok\r\nok\r\n")
        );
        let mut said = String::new();
        while g.hard_limit != Some(0.0) {
            g.step(DT);
            said.push_str(&text(&mut g));
        }
        assert_eq!(said, format!("ALARM:1\r\n{RESET_TO_CONTINUE}"));
        // Stopped dead on the switch, 1 mm below the origin.
        assert!(
            (g.position()[2] - homing::SWITCH_MM).abs() < 0.02,
            "{:?}",
            g.position()
        );
        assert_eq!(send(&mut g, b"?$X\n"), "");
        run(&mut g, 1.0);
        assert_eq!(text(&mut g), "");
        assert_eq!(
            send(&mut g, &[SOFT_RESET]),
            format!("{BANNER}{CHECK_LIMITS}{ALARM_LOCK}")
        );
        assert_eq!(g.state(), State::Alarm);
        assert_eq!(send(&mut g, b"$J=Z1F600\n"), "error:8\r\n");
    }

    #[test]
    fn a_failed_or_reset_homing_cycle_alarms_and_stays_locked() {
        let mut g = homing_board();
        assert_eq!(send(&mut g, b"$23=0\n$H\n"), "ok\r\n");
        let mut said = String::new();
        while g.state() != State::Alarm || g.resetting.is_some() {
            g.step(DT);
            said.push_str(&text(&mut g));
        }
        assert_eq!(said, format!("ALARM:9\r\nok\r\n{BANNER}{ALARM_LOCK}"));
        // Z searched 1.5 × its 1000 mm of travel upwards for a switch at the bottom.
        assert!((g.position()[2] - 1500.0).abs() < 1e-6);

        let mut g = homing_board();
        send(&mut g, b"$H\n");
        run(&mut g, 0.5);
        assert_eq!(send(&mut g, &[SOFT_RESET]), "ALARM:6\r\n");
        run(&mut g, 0.6);
        assert_eq!(text(&mut g), format!("ok\r\n{BANNER}{ALARM_LOCK}"));
        assert_eq!(g.state(), State::Alarm);
    }

    #[test]
    fn soft_limits_keep_jogs_in_the_negative_machine_space() {
        let mut g = grbl();
        assert_eq!(send(&mut g, b"$22=1\n$20=1\n"), "ok\r\nok\r\n");
        assert_eq!(send(&mut g, b"$J=X1F600\n"), "error:15\r\n");
        assert_eq!(send(&mut g, b"$J=X-250F600\n"), "error:15\r\n");
        assert_eq!(send(&mut g, b"$J=X-1F600\n"), "ok\r\n");
        run_until_idle(&mut g);
        assert_eq!(g.position(), [-1.0, 0.0, 0.0]);
    }

    #[test]
    fn collinear_jogs_blend_at_full_feed() {
        let mut g = grbl();
        let lines: String = (0..4).map(|_| "$J=G91Z10F6000\n").collect();
        assert_eq!(send(&mut g, lines.as_bytes()).matches("ok").count(), 4);
        let mut slowest = f64::INFINITY;
        while g.state() == State::Jog {
            g.step(DT);
            let z = g.position()[2];
            if (5.0..35.0).contains(&z) {
                slowest = slowest.min(g.speed_mm_per_min());
            }
            // The reported feed runs up to 50 ms (5 mm) ahead of the arm.
            if (5.0..30.0).contains(&z) {
                assert!(g.status_report().contains("|FS:6000,0"), "{z}");
            }
        }
        assert!((slowest - 6000.0).abs() < 1e-6, "{slowest}");
        assert_eq!(g.position(), [0.0, 0.0, 40.0]);
    }

    #[test]
    fn settings_can_be_written_when_idle() {
        let mut g = grbl();
        assert_eq!(send(&mut g, b"$120=100\n"), "ok\r\n");
        assert!(send(&mut g, b"$$\n").contains("$120=100.000\r\n"));
        send(&mut g, b"$J=X10F6000\n");
        run(&mut g, 0.1);
        // 100 mm/s² for 0.1 s: 10 mm/s (a segment averages ±0.5 of it).
        assert!(
            (g.speed_mm_per_min() - 600.0).abs() <= 30.0 + 1e-6,
            "{}",
            g.speed_mm_per_min()
        );
        assert_eq!(send(&mut g, b"$120=2000\n"), "error:8\r\n");
        assert_eq!(send(&mut g, b"$20=0\n"), "error:8\r\n");
        // But $$ and $G are answered while jogging.
        assert!(send(&mut g, b"$$\n").ends_with("ok\r\n"));
    }

    #[test]
    fn a_build_with_a_bigger_planner_reports_and_holds_its_size() {
        // Grbl-Mega: BLOCK_BUFFER_SIZE 36.
        let rig = RigConfig {
            planner_blocks: 35,
            ..RigConfig::default()
        };
        let mut g = Grbl::new(Settings::new(&rig));
        g.take_output();
        send(&mut g, b"$10=3\n");
        assert!(status(&mut g).contains("|Bf:35,128|"));
        assert!(send(&mut g, b"$I\n").contains("[OPT:V,35,128]"));
        let mut lines = String::new();
        for i in 0..36 {
            let z = if i % 2 == 0 { 1 } else { 0 };
            lines.push_str(&format!("$J=Z{z}F60\n"));
        }
        for chunk in lines.as_bytes().chunks(100) {
            send(&mut g, chunk);
        }
        assert!(status(&mut g).contains("|Bf:0,"));
        let planned: Vec<usize> = g
            .take_events()
            .into_iter()
            .filter_map(|e| match e {
                Event::Planned(n) => Some(n),
                _ => None,
            })
            .collect();
        assert_eq!(planned, (1..=35).collect::<Vec<_>>());
    }

    #[test]
    fn bytes_beyond_the_receive_buffer_are_lost() {
        let mut g = grbl_bf();
        let mut lines = String::new();
        for _ in 0..PLANNER_BLOCKS + 1 {
            lines.push_str("$J=G91X1F60\n");
        }
        send(&mut g, lines.as_bytes());
        g.receive(&[b'('; 200]);
        assert!(status(&mut g).contains("|Bf:0,0|"));
    }
}
