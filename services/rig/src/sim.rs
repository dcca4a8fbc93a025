//! The rig's real-time loop: one thread owns the arm, the hair, the load
//! cell and both terminals, steps the simulation at 1 kHz on the monotonic
//! clock, and wakes at once when the arm's client writes, so realtime bytes
//! act without waiting for the next step. Faults for the load-cell line
//! arrive on a channel, which the loop looks at once per pass without ever
//! waiting on it.
//!
//! Time is kept causal for the record: bytes from the arm's client are read
//! first and stamped as they are read, then the simulation is brought up to
//! that stamp, and only then do the bytes act, so they change only the steps
//! after it. Nothing slow runs on this thread: rows of the record collect in
//! memory and reach the file after the pass's writes to the terminals.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender};
use std::thread::JoinHandle;
use std::time::Duration;

use detangle_shared::Config;
use detangle_shared::clock::now_ns;
use nix::errno::Errno;
use nix::poll::{PollFd, PollFlags, ppoll};
use nix::sys::time::TimeSpec;

use crate::arm::Arm;
use crate::error::RigError;
use crate::grbl::{Event, STATUS_QUERY};
use crate::hair::Hair;
use crate::loadcell::{Fault, Firmware, LoadCell, Sent};
use crate::pty::{Delivery, ExclusiveWatch, Link, Pty};
use crate::record::{Recorder, Row};

/// Length of one simulation step, nanoseconds (1 kHz).
pub const STEP_NS: u64 = 1_000_000;
/// Interval of `pos` rows while the arm moves, nanoseconds.
const POSITION_EVERY_NS: u64 = 5_000_000;
/// The pull whose crossings the record marks, newtons.
const FORCE_MARK_N: f64 = 1.0;

/// Every section of the head, each its own hair at its own Y; the brush
/// touches the one nearest to it, and the others hang free.
struct Head {
    sections: Vec<(f64, Hair)>,
    brushed: usize,
}

impl Head {
    fn new(config: &Config) -> Head {
        let sections = config
            .sections()
            .iter()
            .map(|section| {
                let wig = section
                    .wig
                    .as_deref()
                    .and_then(|name| config.wigs.get(name))
                    .expect("check_rig checks that every section names a wig of its library");
                (section.y_mm, Hair::new(wig, config))
            })
            .collect();
        Head {
            sections,
            brushed: 0,
        }
    }

    /// The library's `wig`-th, freshly tangled, hung alone at Y 0 in
    /// place of the head `config` describes; `None` for a wig the library
    /// does not have.
    fn hanging(config: &Config, wig: u32) -> Option<Head> {
        let wig = config.wigs.iter().nth(wig as usize)?;
        Some(Head {
            sections: vec![(0.0, Hair::new(wig, config))],
            brushed: 0,
        })
    }

    /// Moves the brush to `[x, y, z]` over `dt_s` seconds; `arm_at_rest`
    /// is the arm's own word that its motion has ended, without which no
    /// snag catches.
    fn advance(&mut self, [x, y, z]: [f64; 3], dt_s: f64, arm_at_rest: bool) {
        self.brushed = (0..self.sections.len())
            .min_by(|&a, &b| {
                let distance = |i: usize| (self.sections[i].0 - y).abs();
                distance(a).total_cmp(&distance(b))
            })
            .unwrap_or(0);
        for (i, (_, hair)) in self.sections.iter_mut().enumerate() {
            let engaged_x = if i == self.brushed { x } else { 0.0 };
            hair.advance(engaged_x, z, dt_s);
            if !arm_at_rest {
                hair.arm_moving();
            }
        }
        // A snag or a hook catches once: the section that caught it keeps it.
        let (snag, hook) = (self.brushed().snag_caught(), self.brushed().hook_caught());
        for (i, (_, hair)) in self.sections.iter_mut().enumerate() {
            if i != self.brushed {
                if snag {
                    hair.arm_snag(0.0);
                }
                if hook {
                    hair.arm_hook(0.0);
                }
            }
        }
    }

    /// Arms a snag of `force_n` on every section, since the brush may come
    /// to rest in any of them; the first to catch it keeps it.
    fn snag(&mut self, force_n: f64) {
        for (_, hair) in &mut self.sections {
            hair.arm_snag(force_n);
        }
    }

    /// Arms a hook of `n_per_mm` on every section, since the brush may
    /// move in X in any of them; the first to catch it keeps it.
    fn hook(&mut self, n_per_mm: f64) {
        for (_, hair) in &mut self.sections {
            hair.arm_hook(n_per_mm);
        }
    }

    /// The section the brush is at.
    fn brushed(&self) -> &Hair {
        &self.sections[self.brushed].1
    }

    fn brushed_mut(&mut self) -> &mut Hair {
        &mut self.sections[self.brushed].1
    }
}

/// The simulation and its two devices.
struct Sim {
    /// The rig's configuration, for the wig library a new wig comes from.
    config: Config,
    controller: Arm,
    /// The head: each section's hair at its Y.
    head: Head,
    cell: LoadCell,
    board: Firmware,
    /// The board resets when its port is opened (DTR).
    reset_on_open: bool,
    /// A client holds the load cell's port open (it set the exclusive flag).
    cell_client: bool,
    /// Bytes to send to the load-cell client before the next sample (a boot).
    cell_pending: Vec<u8>,
    /// Creep of the load cell's zero, newtons per second.
    drift_n_per_s: f64,
    faults: Receiver<Fault>,
    loadcell: Pty,
    /// Where the load cell is linked, and the link made after an unplug.
    cell_port: String,
    cell_link: Option<Link>,
    /// When an unplugged load cell comes back.
    unplugged_until: Option<u64>,
    /// Hands the main thread the terminal to watch after each replug.
    watches: Sender<ExclusiveWatch>,
    arm: Pty,
    /// What the arm's client wrote, read in this pass.
    arm_input: Vec<u8>,
    recorder: Option<Recorder>,
    start_ns: u64,
    steps: u64,
    last_position_row_ns: u64,
    was_moving: bool,
    above_mark: bool,
    /// The load-cell client stopped reading (its unread lines were
    /// discarded) and has not caught up since.
    cell_idle: bool,
}

/// The channels between the loop and the rig's main thread.
pub struct Channels {
    /// Faults to start on the load-cell line.
    pub faults: Receiver<Fault>,
    /// The load cell's new terminal to watch, after each unplug.
    pub watches: Sender<ExclusiveWatch>,
    /// Set to end the loop.
    pub stop: Arc<AtomicBool>,
}

/// Starts the real-time loop on its own thread; it runs until `stop` is
/// set, then flushes the record. Each fault sent on `faults` starts on the
/// load-cell line as soon as the loop takes it; an unplug closes the load
/// cell's terminal, removes `sensor.port` and links a new terminal there
/// when it ends. It returns an error only if a device or the record fails.
pub fn spawn(
    config: &Config,
    controller: Arm,
    loadcell: Pty,
    arm: Pty,
    recorder: Option<Recorder>,
    channels: Channels,
) -> std::io::Result<JoinHandle<Result<(), RigError>>> {
    let Channels {
        faults,
        watches,
        stop,
    } = channels;
    let start_ns = now_ns();
    let sim = Sim {
        config: config.clone(),
        controller,
        head: Head::new(config),
        cell: LoadCell::new(&config.sensor, start_ns),
        board: Firmware::new(config, start_ns),
        reset_on_open: config.rig.reset_on_open,
        cell_client: false,
        cell_pending: Vec::new(),
        drift_n_per_s: config.rig.drift_n_per_s,
        faults,
        loadcell,
        cell_port: config.sensor.port.clone(),
        cell_link: None,
        unplugged_until: None,
        watches,
        arm,
        arm_input: Vec::with_capacity(1024),
        recorder,
        start_ns,
        steps: 0,
        last_position_row_ns: start_ns,
        was_moving: false,
        above_mark: false,
        cell_idle: false,
    };
    std::thread::Builder::new()
        .name("rig-loop".into())
        .spawn(move || sim.run(&stop))
}

impl Sim {
    fn run(mut self, stop: &AtomicBool) -> Result<(), RigError> {
        self.head.advance(
            self.controller.position(),
            0.0,
            self.controller.reports_rest(),
        );
        let start = self.start_ns;
        self.record_position(start);
        self.send_to_arm()?;
        while !stop.load(Ordering::Relaxed) {
            let read_ns = self.read_arm()?;
            let now = read_ns.unwrap_or_else(now_ns);
            self.advance_to(now)?;
            if let Some(t) = read_ns {
                self.controller.receive(&self.arm_input);
                self.record_events(t);
            }
            self.take_faults()?;
            self.send_to_arm()?;
            self.housekeeping(now)?;
            self.wait()?;
        }
        match &mut self.recorder {
            Some(recorder) => recorder.flush(now_ns()),
            None => Ok(()),
        }
    }

    fn step_time(&self, step: u64) -> u64 {
        self.start_ns + step * STEP_NS
    }

    /// Runs every step due by `now`, with the load-cell samples due
    /// between them, so that each sample reads the hair as it was then.
    fn advance_to(&mut self, now: u64) -> Result<(), RigError> {
        while self.step_time(self.steps + 1) <= now {
            self.steps += 1;
            let t = self.step_time(self.steps);
            self.controller.step(STEP_NS as f64 * 1e-9);
            let arm_at_rest = self.controller.reports_rest();
            self.head.advance(
                self.controller.position(),
                STEP_NS as f64 * 1e-9,
                arm_at_rest,
            );
            self.controller.pull(self.head.brushed().force_n());
            self.record_events(t);
            self.record_step(t);
            self.send_samples(t)?;
        }
        self.send_samples(now)
    }

    fn record_step(&mut self, t: u64) {
        let moving = self.controller.speed_mm_per_min() > 0.0;
        let due = t - self.last_position_row_ns >= POSITION_EVERY_NS;
        if (moving && due) || (self.was_moving && !moving) {
            self.last_position_row_ns = t;
            self.record_position(t);
        }
        self.was_moving = moving;
        let above = self.head.brushed().force_n() >= FORCE_MARK_N;
        if above != self.above_mark {
            self.above_mark = above;
            self.record(t, Row::Force(above));
        }
    }

    /// Sends every sample due by `t`, as the board prints it: a silent line
    /// skips its samples. A spike's sample and each bad input are recorded
    /// with the time they were written.
    fn send_samples(&mut self, t: u64) -> Result<(), RigError> {
        while self.cell.take_due(t) {
            // The noise is drawn for every sample, faulty or not, so that a
            // fault leaves the readings after it as they would have been.
            let drift = self.drift_n_per_s * t.saturating_sub(self.start_ns) as f64 * 1e-9;
            let reading = self.head.brushed_mut().sample_n() + drift;
            if self.unplugged_until.is_some() {
                continue;
            }
            let Some(line) = self.board.sample(t, reading) else {
                continue;
            };
            // As on a UART, what the board sends while no one has the port
            // open is lost.
            if !self.cell_client {
                continue;
            }
            let sent = line.sent;
            let mut bytes = std::mem::take(&mut self.cell_pending);
            bytes.extend_from_slice(line.bytes);
            let written_ns = now_ns();
            let delivered = self.send_to_cell(&bytes)?;
            if delivered {
                let row = match sent {
                    Sent::Reading | Sent::Garbage => None,
                    Sent::Spike(force_n) => Some(Row::Spike(force_n)),
                    Sent::Bad(kind) => Some(Row::Bad(kind)),
                };
                if let (Some(row), Some(recorder)) = (row, &mut self.recorder) {
                    recorder.row(written_ns, self.controller.position(), row);
                }
            }
        }
        Ok(())
    }

    /// Writes `bytes` to the load-cell client, discarding what it left
    /// unread beyond the backlog limit; false if they were dropped.
    fn send_to_cell(&mut self, bytes: &[u8]) -> Result<bool, RigError> {
        let key = self.loadcell.key();
        let fail = |what| move |source| RigError::Pty { key, what, source };
        let unread = self
            .loadcell
            .unread()
            .map_err(fail("count the unread bytes of"))?;
        let mut discarded = unread > self.cell.backlog_limit_bytes();
        if discarded {
            self.loadcell.discard_unread().map_err(fail("flush"))?;
        } else if unread == 0 {
            self.cell_idle = false;
        }
        let delivery = self.loadcell.send(bytes).map_err(fail("write to"))?;
        discarded |= delivery != Delivery::Sent;
        if discarded && !self.cell_idle {
            self.cell_idle = true;
            tracing::info!(
                key,
                "load-cell client not reading: unread samples discarded"
            );
        }
        Ok(delivery != Delivery::Dropped)
    }

    /// Notices a client opening the load cell's port (it sets the
    /// exclusive flag, as `serialport` does); only then does the line carry
    /// the board's output. The client's first bytes are the tail of the line
    /// in progress and, if the board resets on open, the start of the next
    /// line cut off by the reset, and its banner.
    fn watch_cell_client(&mut self, now: u64) -> Result<(), RigError> {
        let key = self.loadcell.key();
        let open = self.loadcell.exclusive().map_err(|source| RigError::Pty {
            key,
            what: "read the exclusive flag of",
            source,
        })?;
        if open && !self.cell_client {
            self.loadcell
                .discard_unread()
                .map_err(|source| RigError::Pty {
                    key,
                    what: "flush",
                    source,
                })?;
            self.cell_pending = self.board.cut_tail();
            if self.reset_on_open {
                let banner = self.board.boot(now);
                self.cell_pending.extend_from_slice(&banner);
            }
            tracing::info!(
                key,
                reset = self.reset_on_open,
                "load-cell client opened the port"
            );
        }
        self.cell_client = open;
        Ok(())
    }

    /// Reads everything the arm's client wrote into `arm_input`; returns
    /// when the first of it was read, or `None` if nothing was waiting.
    fn read_arm(&mut self) -> Result<Option<u64>, RigError> {
        self.arm_input.clear();
        let mut read_ns = None;
        let mut buf = [0u8; 1024];
        loop {
            let n = self.arm.read(&mut buf).map_err(|source| RigError::Pty {
                key: self.arm.key(),
                what: "read from",
                source,
            })?;
            if n == 0 {
                return Ok(read_ns);
            }
            read_ns.get_or_insert_with(now_ns);
            self.arm_input.extend_from_slice(&buf[..n]);
        }
    }

    /// Records what the controller received: realtime bytes when they
    /// arrived, lines when they were executed (a line waiting for planner
    /// space is executed by a later step).
    fn record_events(&mut self, t: u64) {
        for event in self.controller.take_events() {
            match event {
                Event::Realtime(STATUS_QUERY) => {}
                Event::Realtime(byte) => self.record(t, Row::Realtime(byte)),
                Event::Line(line) => self.record(t, Row::Line(&line)),
                Event::Planned(blocks) => self.record(t, Row::Planner(blocks)),
            }
        }
    }

    /// Starts every fault sent since the last pass, each recorded as it
    /// starts: a snag on the hair, the others on the load-cell line.
    fn take_faults(&mut self) -> Result<(), RigError> {
        while let Ok(fault) = self.faults.try_recv() {
            let t = now_ns();
            self.board.start(fault, t);
            self.record(t, Row::Fault(fault));
            match fault {
                Fault::Unplug { duration_ms } => {
                    self.unplug(t + u64::from(duration_ms) * 1_000_000)?
                }
                Fault::Snag { force_n } => self.head.snag(force_n),
                Fault::Hook { n_per_mm } => self.head.hook(n_per_mm),
                Fault::LimitSwitch => self.controller.limit_pin_changed(),
                Fault::HangWig { wig } => match Head::hanging(&self.config, wig) {
                    Some(head) => self.head = head,
                    None => tracing::warn!(wig, "no such wig in the library; the old one stays"),
                },
                _ => {}
            }
        }
        Ok(())
    }

    /// Pulls the load cell out until `until_ns`: its terminal closes (the
    /// client's reads hang up) and its path goes; a fresh terminal waits,
    /// unlinked and silent, to be plugged in.
    fn unplug(&mut self, until_ns: u64) -> Result<(), RigError> {
        let fresh = Pty::open(self.loadcell.key())?;
        drop(std::mem::replace(&mut self.loadcell, fresh));
        self.cell_link = None;
        if std::fs::symlink_metadata(&self.cell_port).is_ok_and(|m| m.file_type().is_symlink()) {
            let _ = std::fs::remove_file(&self.cell_port);
        }
        self.unplugged_until = Some(until_ns);
        tracing::info!(key = self.loadcell.key(), "load cell unplugged");
        Ok(())
    }

    /// Plugs the load cell back in once its unplug is over.
    fn replug_if_due(&mut self, now: u64) -> Result<(), RigError> {
        if self.unplugged_until.is_none_or(|until| now < until) {
            return Ok(());
        }
        self.unplugged_until = None;
        let key = self.loadcell.key();
        self.cell_link = Some(Link::create(key, &self.cell_port, self.loadcell.path())?);
        // A new terminal, with no client yet.
        self.cell_client = false;
        let watch = self
            .loadcell
            .exclusive_watch()
            .map_err(|source| RigError::Io {
                key,
                path: self.cell_port.clone(),
                what: "watch",
                source,
            })?;
        // Fails only when the main thread is gone, and then the rig is stopping.
        let _ = self.watches.send(watch);
        tracing::info!(key, terminal = %self.loadcell.path().display(), "load cell plugged in again");
        Ok(())
    }

    fn send_to_arm(&mut self) -> Result<(), RigError> {
        let out = self.controller.take_output();
        if out.is_empty() {
            return Ok(());
        }
        let key = self.arm.key();
        match self.arm.send(&out).map_err(|source| RigError::Pty {
            key,
            what: "write to",
            source,
        })? {
            Delivery::Sent => {}
            Delivery::Replaced => {
                tracing::warn!(key, "arm client not reading: unread replies discarded")
            }
            Delivery::Dropped => tracing::warn!(key, bytes = out.len(), "arm replies lost"),
        }
        Ok(())
    }

    fn housekeeping(&mut self, now: u64) -> Result<(), RigError> {
        if !self.controller.is_alive() {
            if matches!(self.controller, Arm::FrankySim(_)) {
                return Err(RigError::FrankySim(
                    "the simulator exited; its last lines are in the rig's log".into(),
                ));
            }
            return Err(RigError::FirmwareExited);
        }
        self.replug_if_due(now)?;
        if self.unplugged_until.is_none() {
            self.watch_cell_client(now)?;
        }
        if let Some(recorder) = &mut self.recorder {
            recorder.flush_if_due(now)?;
        }
        Ok(())
    }

    /// Sleeps until the next step or sample is due, or the arm's client writes.
    fn wait(&self) -> Result<(), RigError> {
        let next = self.step_time(self.steps + 1).min(self.cell.next_due_ns());
        let timeout = Duration::from_nanos(next.saturating_sub(now_ns()));
        let mut fds = vec![PollFd::new(self.arm.master(), PollFlags::POLLIN)];
        if let Arm::Firmware(relay) = &self.controller {
            fds.push(PollFd::new(relay.fd(), PollFlags::POLLIN));
        }
        match ppoll(&mut fds, Some(TimeSpec::from_duration(timeout)), None) {
            Ok(_) | Err(Errno::EINTR) => Ok(()),
            Err(source) => Err(RigError::Pty {
                key: self.arm.key(),
                what: "poll",
                source,
            }),
        }
    }

    /// A `pos` row: where the arm is, with its state.
    fn record_position(&mut self, t: u64) {
        if let Some(recorder) = &mut self.recorder {
            let row = Row::Position(self.controller.state_name());
            recorder.row(t, self.controller.position(), row);
        }
    }

    fn record(&mut self, t: u64, row: Row) {
        if let Some(recorder) = &mut self.recorder {
            recorder.row(t, self.controller.position(), row);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs::{File, OpenOptions};
    use std::io::{Read, Write};
    use std::os::fd::AsFd;
    use std::time::Instant;

    use nix::poll::{PollTimeout, poll};

    /// Reads from `file` until `done` accepts what was read, or fails after `timeout`.
    fn read_until(file: &mut File, timeout: Duration, done: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + timeout;
        let mut text = String::new();
        while !done(&text) {
            let left = deadline.saturating_duration_since(Instant::now());
            assert!(!left.is_zero(), "timed out; read so far: {text:?}");
            let mut fds = [PollFd::new(file.as_fd(), PollFlags::POLLIN)];
            let ms = u16::try_from(left.as_millis()).unwrap_or(u16::MAX);
            if poll(&mut fds, PollTimeout::from(ms)).unwrap() == 0 {
                continue;
            }
            let mut buf = [0u8; 512];
            let n = file.read(&mut buf).unwrap();
            text.push_str(&String::from_utf8_lossy(&buf[..n]));
        }
        text
    }

    #[test]
    fn a_snag_is_kept_by_the_section_the_brush_rests_in() {
        let text = "[[sections]]\nname = \"left\"\ny_mm = 0.0\nlength_mm = 200.0\nwig = \"wavy-200\"\n\
                    [[sections]]\nname = \"right\"\ny_mm = 40.0\nlength_mm = 200.0\nwig = \"wavy-200\"\n";
        let mut config = Config::parse(text, "test").unwrap();
        config.rig.noise_n = 0.0;
        let mut head = Head::new(&config);
        let x = config.arm.engage_x_mm;
        head.advance([x, 40.0, 150.0], 0.0, true);
        head.snag(6.0);
        head.advance([x, 40.0, 150.0], crate::hair::SNAG_CATCH_S, true);
        assert_eq!((head.brushed, head.brushed().force_n()), (1, 6.0));
        // Out of the hair in X: free, and the other section was disarmed.
        head.advance([0.0, 40.0, 150.0], 0.001, true);
        head.advance([0.0, 0.0, 150.0], 0.001, true);
        head.advance([x, 0.0, 150.0], 0.001, true);
        head.advance([x, 0.0, 150.0], 0.001, true);
        assert_eq!((head.brushed, head.brushed().force_n()), (0, 0.0));
    }

    #[test]
    fn clients_open_the_devices_like_serial_ports() {
        let dir = std::env::temp_dir().join(format!("detangle-rig-sim-{}", std::process::id()));
        let mut config = Config::default();
        config.rig.record = dir.join("record.csv").to_str().unwrap().to_string();
        let loadcell = Pty::open("sensor.port").unwrap();
        let arm = Pty::open("arm.port").unwrap();
        let arm_link =
            crate::pty::Link::create("arm.port", dir.join("arm").to_str().unwrap(), arm.path())
                .unwrap();
        let cell_path = loadcell.path().to_path_buf();
        let recorder = Recorder::create(&config.rig.record, now_ns()).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let (_faults, faults) = std::sync::mpsc::channel();
        let (watches, _watched) = std::sync::mpsc::channel();
        let channels = Channels {
            faults,
            watches,
            stop: stop.clone(),
        };
        let controller = Arm::Model(crate::grbl::Grbl::new(crate::settings::Settings::new(
            &config.rig,
        )));
        let handle = spawn(&config, controller, loadcell, arm, Some(recorder), channels).unwrap();

        // The arm, through its symlink: banner, status report, a jog.
        let mut arm = OpenOptions::new()
            .read(true)
            .write(true)
            .open(arm_link.path())
            .unwrap();
        let banner = read_until(&mut arm, Duration::from_secs(5), |t| {
            t.contains("for help]\r\n")
        });
        assert!(banner.contains("Grbl 1.1h ['$' for help]"), "{banner}");
        arm.write_all(b"?").unwrap();
        let report = read_until(&mut arm, Duration::from_secs(5), |t| t.ends_with(">\r\n"));
        assert_eq!(
            report,
            "<Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>\r\n"
        );
        arm.write_all(b"$J=G91 Z5 F3000\n").unwrap();
        assert_eq!(
            read_until(&mut arm, Duration::from_secs(5), |t| t.ends_with("\r\n")),
            "ok\r\n"
        );
        std::thread::sleep(Duration::from_millis(400));
        arm.write_all(b"?").unwrap();
        let report = read_until(&mut arm, Duration::from_secs(5), |t| t.ends_with(">\r\n"));
        assert!(
            report.starts_with("<Idle|MPos:0.000,0.000,5.000|"),
            "{report}"
        );

        // The load cell, by its device path, opened as the sensor opens it:
        // the lines the open and the board's reset cut, its banner, then
        // whole lines with 4 decimals at 1 kHz.
        let mut cell = serialport::new(cell_path.to_str().unwrap(), 115_200)
            .timeout(Duration::from_millis(20))
            .open_native()
            .unwrap();
        let mut read_lines = |count: usize| {
            let deadline = Instant::now() + Duration::from_secs(5);
            let mut text = String::new();
            while text.matches('\n').count() < count {
                assert!(
                    Instant::now() < deadline,
                    "timed out; read so far: {text:?}"
                );
                let mut buf = [0u8; 512];
                match cell.read(&mut buf) {
                    Ok(n) => text.push_str(&String::from_utf8_lossy(&buf[..n])),
                    Err(e) => assert_eq!(e.kind(), std::io::ErrorKind::TimedOut),
                }
            }
            text
        };
        let boot = read_lines(3);
        assert!(boot.contains(crate::loadcell::BANNER[1]), "{boot:?}");
        let started = Instant::now();
        let text = read_lines(1000);
        let elapsed = started.elapsed().as_secs_f64();
        assert!(
            (0.8..1.3).contains(&elapsed),
            "1000 samples took {elapsed} s"
        );
        let text = boot + &text;
        let lines: Vec<&str> = text.lines().skip(3).collect();
        for line in &lines[..lines.len() - 1] {
            let force: f64 = line
                .trim_end()
                .parse()
                .unwrap_or_else(|_| panic!("{line:?}"));
            assert!(force.abs() < 0.5, "{force}");
            assert_eq!(
                line.trim_end().split_once('.').unwrap().1.len(),
                4,
                "{line:?}"
            );
        }

        stop.store(true, Ordering::Relaxed);
        handle.join().unwrap().unwrap();
        let record = std::fs::read_to_string(&config.rig.record).unwrap();
        assert!(
            record.starts_with("t_ns,event,x_mm,z_mm,detail\n"),
            "{record}"
        );
        assert!(
            record.contains(",line,0.0000,0.0000,$J=G91 Z5 F3000\n"),
            "{record}"
        );
        assert!(record.contains(",pos,0.0000,5.0000,Idle\n"), "{record}");
        assert!(
            record.lines().filter(|l| l.contains(",pos,")).count() > 10,
            "{record}"
        );
        drop(arm_link);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
