//! The real GRBL 1.1h firmware as the rig's arm: grbl-sim, which compiles
//! the unmodified firmware for a PC, built from `../shared/peers/grbl-1.1h`
//! and run as its own process on a pseudo-terminal the rig owns.
//!
//! [`build`] compiles it once into `target/grbl-1.1h/` (a few seconds,
//! `cc` and `make` only), under a lock so that parallel tests build it
//! once. [`Firmware::start`] runs it in a directory of its own (its
//! settings live in `EEPROM.DAT` there), sets the board up as an operator
//! would (`$110=…`), reads its steps per millimetre from `$$`, and follows
//! its step trace, which gives the machine position as the firmware's own
//! steppers move, for the hair to follow.
//!
//! Bytes reach the firmware one at a time, as a UART delivers them:
//! grbl-sim polls its standard input with `select` and then `getchar`, so
//! of several bytes waiting it takes the first and leaves the rest in
//! stdio's buffer, where `select` no longer sees them, until more bytes
//! arrive. Its standard input is therefore a pipe, whose unread count is
//! exact the moment a byte is written (a terminal's is not: it hands bytes
//! over to its reader from a kernel worker), and a feeder thread writes
//! each byte only once the firmware has read the one before. Its standard
//! output is the terminal, which the rig reads: a terminal keeps its
//! replies line-buffered, as they are on the wire.
//!
//! The firmware runs on one CPU. grbl-sim plays the AVR's interrupts on a
//! second thread, and its ring buffers and stepper state are shared
//! between the two threads unsynchronised, as they safely are on the
//! single-core AVR. Run on two cores at once they race: characters of its
//! replies and of the lines it receives come out swapped or repeated, and
//! its stepper can stop in the middle of a jog while it reports `Jog` (seen
//! here within two strokes). Kept on one core, as on the AVR, neither
//! happened in hundreds of jogs. It also runs at the lowest priority
//! (nice 19): it keeps its CPU busy, and the real firmware runs on a
//! board of its own, so it must not take the CPU from the sensor, the
//! watchdog and the bridge. Its clock is approximate anyway (it slows
//! down when starved), and tests judge it by the positions it reports.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::os::fd::{AsFd, BorrowedFd};
use std::os::unix::fs::OpenOptionsExt;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nix::fcntl::{Flock, FlockArg};

use crate::error::FirmwareError;
use crate::motion::Vec3;
use crate::pty::{Pty, queued};

/// What the rig's `rig.arm` calls the real firmware.
pub const NAME: &str = "grbl-1.1h";
/// Where the firmware's source is looked for when `DETANGLE_GRBL_SOURCE` is not set:
/// `../shared/peers/grbl-1.1h` beside the checkout.
const DEFAULT_SOURCE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/peers/grbl-1.1h"
);
/// The checkout's `target/`, where the firmware is built unless `CARGO_TARGET_DIR` says otherwise.
const DEFAULT_TARGET: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../target");
/// Simulated time between two rows of the step trace, seconds.
const TRACE_PERIOD_S: &str = "0.001";
/// With no new row of the step trace for this long, the arm stands still
/// (at nice 19, a starved firmware can go some milliseconds between rows
/// while it moves).
const TRACE_QUIET: Duration = Duration::from_millis(100);
/// While waiting for the banner, a status query this often: grbl-sim can
/// leave what it printed unsent until it next writes (its two threads race
/// over the transmit flag), and a query makes it write.
const NUDGE_EVERY: Duration = Duration::from_millis(500);
/// The firmware's nice value: the lowest priority.
const LOWEST_PRIORITY: nix::libc::c_int = 19;
/// How often the feeder looks whether the firmware has read the last byte.
const FEED_POLL: Duration = Duration::from_micros(50);
/// How long the firmware may take to start and to answer each setup line.
/// Generous: grbl-sim runs slower than real time on a busy machine.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(20);

fn io_error<'a>(
    what: &'static str,
    path: &'a Path,
) -> impl FnOnce(io::Error) -> FirmwareError + 'a {
    move |source| FirmwareError::Io {
        what,
        path: path.to_path_buf(),
        source,
    }
}

/// The firmware's source folder: `DETANGLE_GRBL_SOURCE`, or `../shared/peers/grbl-1.1h` beside the checkout.
pub fn source_dir() -> PathBuf {
    std::env::var_os("DETANGLE_GRBL_SOURCE")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(DEFAULT_SOURCE))
}

/// Builds the firmware into `target/grbl-1.1h/grbl_sim.exe` unless it is
/// there already, and returns its path. Parallel callers wait for one build.
pub fn build() -> Result<PathBuf, FirmwareError> {
    let source = source_dir();
    if !source.join("grbl/grbl/grbl-sim/Makefile").is_file() {
        return Err(FirmwareError::NoSource(source));
    }
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(DEFAULT_TARGET));
    let out = target.join(NAME);
    fs::create_dir_all(&out).map_err(io_error("create", &out))?;
    let exe = out.join("grbl_sim.exe");
    let lock_path = out.join("build.lock");
    let lock_file = File::create(&lock_path).map_err(io_error("create", &lock_path))?;
    let _lock = Flock::lock(lock_file, FlockArg::LockExclusive)
        .map_err(|(_, errno)| io_error("lock", &lock_path)(errno.into()))?;
    if exe.is_file() {
        return Ok(exe);
    }
    let work = out.join("build");
    if work.exists() {
        fs::remove_dir_all(&work).map_err(io_error("remove", &work))?;
    }
    // A copy, writable: the peer's folder is read-only in CI.
    run_logged(
        Command::new("cp").arg("-R").arg(&source).arg(&work),
        &out.join("copy.log"),
    )?;
    run_logged(
        Command::new("chmod").arg("-R").arg("u+w").arg(&work),
        &out.join("copy.log"),
    )?;
    let sim = work.join("grbl/grbl/grbl-sim");
    run_logged(
        Command::new("make")
            .arg("-C")
            .arg(&sim)
            .arg("new")
            .arg("FLAGS=-g -O3 -fcommon"),
        &out.join("build.log"),
    )?;
    let built = sim.join("grbl_sim.exe");
    fs::rename(&built, &exe).map_err(io_error("move", &built))?;
    Ok(exe)
}

/// Runs `command` with its output in `log`; an error names the log.
fn run_logged(command: &mut Command, log: &Path) -> Result<(), FirmwareError> {
    let file = File::create(log).map_err(io_error("create", log))?;
    let err = file.try_clone().map_err(io_error("open", log))?;
    let status = command
        .stdout(file)
        .stderr(err)
        .status()
        .map_err(io_error("run the build for", log))?;
    if status.success() {
        Ok(())
    } else {
        Err(FirmwareError::Build {
            status,
            log: log.to_path_buf(),
        })
    }
}

/// Writes bytes to the firmware's terminal one at a time, each once the
/// firmware has read the one before it, in the order they were handed over.
#[derive(Debug)]
struct Feeder {
    bytes: Option<Sender<Vec<u8>>>,
    /// Set when the feeder must end, even with bytes still unread (the firmware is gone).
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Feeder {
    fn spawn(input: File) -> io::Result<Feeder> {
        let (bytes, queue) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let thread_stop = stop.clone();
        let thread = std::thread::Builder::new()
            .name("grbl-feeder".into())
            .spawn(move || feed(input, &queue, &thread_stop))?;
        Ok(Feeder {
            bytes: Some(bytes),
            stop,
            thread: Some(thread),
        })
    }

    fn write(&self, bytes: &[u8]) {
        if let Some(sender) = &self.bytes {
            // Fails only once the thread ended on a terminal error, logged there.
            let _ = sender.send(bytes.to_vec());
        }
    }
}

impl Drop for Feeder {
    fn drop(&mut self) {
        self.bytes = None;
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn feed(mut input: File, queue: &Receiver<Vec<u8>>, stop: &AtomicBool) {
    while let Ok(bytes) = queue.recv() {
        for byte in bytes {
            loop {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                match queued(input.as_fd()) {
                    Ok(0) => break,
                    Ok(_) => std::thread::sleep(FEED_POLL),
                    Err(e) => {
                        tracing::warn!(error = %e, "cannot count the firmware's unread bytes");
                        return;
                    }
                }
            }
            if let Err(e) = input.write_all(&[byte]) {
                tracing::warn!(error = %e, "cannot write to the firmware");
                return;
            }
        }
    }
}

/// The firmware running on a pseudo-terminal, and where its steppers are.
#[derive(Debug)]
pub struct Firmware {
    child: Child,
    pty: Pty,
    feeder: Feeder,
    exe: PathBuf,
    dir: PathBuf,
    trace: File,
    trace_text: Vec<u8>,
    steps_per_mm: Vec3,
    position: Vec3,
    /// The simulated time of the last trace row, seconds.
    trace_time_s: f64,
    speed_mm_per_s: f64,
    last_row: Instant,
}

impl Firmware {
    /// Starts `exe` in a fresh directory `dir`, waits for its banner, sends
    /// each `$N=value` of `settings` (each must be answered `ok`), and reads
    /// the steps per millimetre from `$$`. The firmware dies with the
    /// thread that started it.
    pub fn start(
        exe: &Path,
        dir: &Path,
        settings: &[(u16, f64)],
    ) -> Result<Firmware, FirmwareError> {
        if dir.exists() {
            fs::remove_dir_all(dir).map_err(io_error("remove", dir))?;
        }
        fs::create_dir_all(dir).map_err(io_error("create", dir))?;
        let fifo = dir.join("steps");
        nix::unistd::mkfifo(&fifo, nix::sys::stat::Mode::S_IRWXU)
            .map_err(|errno| io_error("create the fifo", &fifo)(errno.into()))?;
        // Open for reading first, without waiting for a writer, so the
        // firmware's own open of the trace does not block.
        let trace = OpenOptions::new()
            .read(true)
            .custom_flags(nix::libc::O_NONBLOCK)
            .open(&fifo)
            .map_err(io_error("open", &fifo))?;
        let pty = Pty::open("rig.arm")?;
        let (child, feeder) = launch(exe, dir, &fifo, &pty)?;
        let mut firmware = Firmware {
            child,
            pty,
            feeder,
            exe: exe.to_path_buf(),
            dir: dir.to_path_buf(),
            trace,
            trace_text: Vec::new(),
            steps_per_mm: [250.0; 3],
            position: [0.0; 3],
            trace_time_s: 0.0,
            speed_mm_per_s: 0.0,
            last_row: Instant::now(),
        };
        firmware.read_until(
            |text| text.contains("['$' for help]\r\n"),
            "its banner",
            true,
        )?;
        for (number, value) in settings {
            firmware.command(&format!("${number}={value}"))?;
        }
        let table = firmware.command("$$")?;
        for (axis, steps) in firmware.steps_per_mm.iter_mut().enumerate() {
            let key = format!("${}=", 100 + axis);
            *steps = table
                .lines()
                .find_map(|line| line.strip_prefix(key.as_str()))
                .and_then(|value| value.trim().parse().ok())
                .filter(|steps: &f64| *steps > 0.0)
                .ok_or_else(|| FirmwareError::Dialogue(format!("$$ gave no {key} in {table:?}")))?;
        }
        Ok(firmware)
    }

    /// Turns the board off and on again: the firmware restarts from its
    /// EEPROM (the settings stored so far), at machine zero, as a board
    /// does at power-up (with homing on, `$22=1`, it comes up in Alarm).
    /// Returns what it said up to its banner.
    pub fn power_cycle(&mut self) -> Result<String, FirmwareError> {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let fifo = self.dir.join("steps");
        let (child, feeder) = launch(&self.exe, &self.dir, &fifo, &self.pty)?;
        self.child = child;
        self.feeder = feeder;
        self.read_until(
            |text| text.contains("['$' for help]\r\n"),
            "its banner after the power cycle",
            true,
        )
    }
}

/// Starts the firmware `exe` in `dir`, its step trace into `fifo`, its
/// replies on `pty`, its input fed by a new feeder, on one CPU at the
/// lowest priority.
fn launch(
    exe: &Path,
    dir: &Path,
    fifo: &Path,
    pty: &Pty,
) -> Result<(Child, Feeder), FirmwareError> {
    let terminal = |what| {
        let path = pty.path().to_path_buf();
        move |source| FirmwareError::Io { what, path, source }
    };
    let (stdin, input) = nix::unistd::pipe2(nix::fcntl::OFlag::O_CLOEXEC)
        .map_err(|errno| io_error("make the input pipe for", exe)(errno.into()))?;
    let stdout = pty
        .slave()
        .try_clone_to_owned()
        .map_err(terminal("share"))?;
    let log = dir.join("stderr.log");
    let stderr = File::create(&log).map_err(io_error("create", &log))?;
    let mut command = Command::new(exe);
    command
        .args(["-n", "-r", TRACE_PERIOD_S, "-b", "/dev/null", "-s"])
        .arg(fifo)
        .current_dir(dir)
        .stdin(Stdio::from(stdin))
        .stdout(Stdio::from(stdout))
        .stderr(stderr);
    let one_cpu = one_cpu().map_err(|errno| io_error("choose a CPU for", exe)(errno.into()))?;
    // SAFETY: the closure makes only async-signal-safe system calls
    // (prctl, sched_setaffinity, setpriority) and allocates nothing.
    unsafe {
        command.pre_exec(move || {
            nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGKILL)?;
            nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &one_cpu)?;
            if nix::libc::setpriority(nix::libc::PRIO_PROCESS, 0, LOWEST_PRIORITY) != 0 {
                return Err(io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let child = command.spawn().map_err(io_error("start", exe))?;
    let feeder = Feeder::spawn(File::from(input)).map_err(io_error("start the feeder for", exe))?;
    Ok((child, feeder))
}

impl Firmware {
    /// Sends one line and returns what came back up to its `ok`; an `error:N` is an error.
    pub fn command(&mut self, line: &str) -> Result<String, FirmwareError> {
        self.write(format!("{line}\n").as_bytes());
        let answer = self.read_until(
            |text| text.ends_with("ok\r\n") || text.contains("error:"),
            line,
            false,
        )?;
        if answer.contains("error:") {
            return Err(FirmwareError::Dialogue(format!(
                "{line:?} was answered {answer:?}"
            )));
        }
        Ok(answer)
    }

    /// Reads until `done` accepts what came; with `nudge`, asks for a
    /// status report now and then meanwhile.
    fn read_until(
        &mut self,
        done: impl Fn(&str) -> bool,
        waiting_for: &str,
        nudge: bool,
    ) -> Result<String, FirmwareError> {
        let deadline = Instant::now() + ANSWER_TIMEOUT;
        let mut nudged = Instant::now();
        let mut text = String::new();
        let mut buf = [0u8; 1024];
        while !done(&text) {
            if Instant::now() > deadline {
                return Err(FirmwareError::Dialogue(format!(
                    "no answer to {waiting_for} in {} s; it said {text:?}",
                    ANSWER_TIMEOUT.as_secs()
                )));
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                return Err(FirmwareError::Dialogue(format!(
                    "exited ({status}) while waiting for {waiting_for}; see {}",
                    self.dir.join("stderr.log").display()
                )));
            }
            let n = self.read(&mut buf).map_err(|errno| FirmwareError::Io {
                what: "read from",
                path: self.pty.path().to_path_buf(),
                source: errno.into(),
            })?;
            if n == 0 {
                std::thread::sleep(Duration::from_millis(2));
            }
            if nudge && nudged.elapsed() > NUDGE_EVERY {
                self.write(b"?");
                nudged = Instant::now();
            }
            text.push_str(&String::from_utf8_lossy(&buf[..n]));
            self.follow_trace();
        }
        Ok(text)
    }

    /// Hands bytes to the firmware's serial line, which delivers them in
    /// order, one at a time.
    pub fn write(&self, bytes: &[u8]) {
        self.feeder.write(bytes);
    }

    /// Reads what the firmware sent; `Ok(0)` when nothing is waiting.
    pub fn read(&self, buf: &mut [u8]) -> nix::Result<usize> {
        self.pty.read(buf)
    }

    /// The firmware's side of its terminal, for polling.
    pub fn fd(&self) -> BorrowedFd<'_> {
        self.pty.master()
    }

    /// True while the firmware process runs.
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Takes in the step trace written since the last call: the newest
    /// row is where the arm is, the one before it gives its speed. Older
    /// rows are passed over unparsed, so a backlog costs one scan. True
    /// when a new row came.
    ///
    /// grbl-sim flushes a row only while a block runs: the row of a
    /// motion's very end waits in its stdio buffer until the next motion
    /// (`grbl_interface.c`), so at rest the trace can lag the arm by the
    /// last millimetres of braking (see [`crate::arm::Relay`]).
    pub fn follow_trace(&mut self) -> bool {
        let mut buf = [0u8; 8192];
        while let Ok(n) = self.trace.read(&mut buf) {
            if n == 0 {
                break;
            }
            self.trace_text.extend_from_slice(&buf[..n]);
        }
        let Some(end) = self.trace_text.iter().rposition(|&b| b == b'\n') else {
            self.note_quiet();
            return false;
        };
        let complete = &self.trace_text[..end];
        let mut rows = complete
            .rsplit(|&b| b == b'\n')
            .filter_map(|row| parse_trace_row(&String::from_utf8_lossy(row)));
        let new_row = rows.next();
        let came = new_row.is_some();
        if let Some((time_s, steps)) = new_row {
            let position: Vec3 = std::array::from_fn(|i| steps[i] / self.steps_per_mm[i]);
            let (before_s, before) = rows
                .next()
                .map(|(t, steps)| (t, std::array::from_fn(|i| steps[i] / self.steps_per_mm[i])))
                .unwrap_or((self.trace_time_s, self.position));
            let dt = time_s - before_s;
            if dt > 0.0 {
                let moved = (0..3)
                    .map(|i| (position[i] - before[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                self.speed_mm_per_s = moved / dt;
            }
            self.position = position;
            self.trace_time_s = time_s;
            self.last_row = Instant::now();
        }
        self.trace_text.drain(..=end);
        self.note_quiet();
        came
    }

    /// With no new row for a while, the arm stands still.
    fn note_quiet(&mut self) {
        if self.last_row.elapsed() > TRACE_QUIET {
            self.speed_mm_per_s = 0.0;
        }
    }

    /// Machine position from the step trace, millimetres.
    pub fn position(&self) -> Vec3 {
        self.position
    }

    /// Speed along the path from the step trace, millimetres per second.
    pub fn speed_mm_per_s(&self) -> f64 {
        self.speed_mm_per_s
    }
}

impl Drop for Firmware {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = fs::remove_dir_all(&self.dir);
    }
}

/// The last CPU this process may run on, alone in a set.
fn one_cpu() -> nix::Result<nix::sched::CpuSet> {
    let allowed = nix::sched::sched_getaffinity(nix::unistd::Pid::from_raw(0))?;
    let last = (0..nix::sched::CpuSet::count())
        .rev()
        .find(|&cpu| allowed.is_set(cpu).unwrap_or(false))
        .unwrap_or(0);
    let mut one = nix::sched::CpuSet::new();
    one.set(last)?;
    Ok(one)
}

/// One row of grbl-sim's step trace, `   1.37500 10, 0, 0, 0`: simulated
/// seconds and the step counts of X, Y and Z. Block headers (`# block
/// number 3`) and anything else give `None`.
fn parse_trace_row(row: &str) -> Option<(f64, Vec3)> {
    let mut fields = row.split([' ', ',']).filter(|f| !f.is_empty());
    let time_s = fields.next()?.parse().ok()?;
    let mut steps = [0.0; 3];
    for slot in &mut steps {
        *slot = fields.next()?.trim().parse::<i64>().ok()? as f64;
    }
    Some((time_s, steps))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trace_rows_give_time_and_steps() {
        assert_eq!(
            parse_trace_row("     1.37500 10, -250, 7500, 0\n"),
            Some((1.375, [10.0, -250.0, 7500.0]))
        );
        assert_eq!(parse_trace_row("# block number 3\n"), None);
        assert_eq!(parse_trace_row("     1.37500 10, 0\n"), None);
        assert_eq!(parse_trace_row(""), None);
    }
}
