//! What the stop thread and the main loop share: a duplicate of the serial
//! line's descriptor for the stop byte, the gate that keeps jog lines from
//! following it, and the stop thread's decision.
//!
//! Jog lines are written through the same gate as the stop byte. The stop
//! thread closes the gate before it takes the port, and the main loop
//! checks the gate while holding the port, so a jog line is either written
//! wholly before the stop byte or not at all. The most the stop thread can
//! wait for is one jog line being written, a wait the kernel's own tty
//! write lock imposes on two writers anyway; it never waits for a read, a
//! status query or anything else the main loop does.

use std::fs::File;
use std::io::{self, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};

use detangle_shared::clock;

use crate::stop::StopState;

/// The serial line as the stop path sees it.
#[derive(Debug)]
pub struct StopLink {
    /// A duplicate of the open line's descriptor; `None` while no line is open.
    port: Mutex<Option<File>>,
    /// Closed (true) while the arm is stopped, unless for a withdrawal: no
    /// jog line may be written.
    halted: AtomicBool,
    /// The stop thread's latest decision.
    state: Mutex<StopState>,
    /// Passes the stop thread has made through its loop: the main loop
    /// watches it advance ([`crate::stop_thread::Watch`]).
    beats: AtomicU64,
}

/// What became of a stop byte.
#[derive(Debug)]
pub enum StopWrite {
    /// Written, with the clock read just before the write.
    Written {
        /// Monotonic nanoseconds just before the write syscall.
        at_ns: u64,
    },
    /// No serial line is open.
    NoLine,
    /// The write failed.
    Failed(io::Error),
}

impl Default for StopLink {
    fn default() -> Self {
        StopLink {
            port: Mutex::new(None),
            halted: AtomicBool::new(StopState::INITIAL.cause.is_some()),
            state: Mutex::new(StopState::INITIAL),
            beats: AtomicU64::new(0),
        }
    }
}

/// Takes a lock even if a panicking thread held it: the stop path must not fail on that.
fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

impl StopLink {
    /// A new serial line is open: the stop byte goes to `port` from now on.
    pub fn attach(&self, port: File) {
        *lock(&self.port) = Some(port);
    }

    /// The serial line is gone: no stop byte can be written until the next [`attach`](Self::attach).
    pub fn detach(&self) {
        *lock(&self.port) = None;
    }

    /// Closes the gate to jog lines, then writes `byte` with one write
    /// syscall. Nothing is allocated or logged on the way.
    pub fn write_stop(&self, byte: u8) -> StopWrite {
        self.halted.store(true, Ordering::SeqCst);
        let port = lock(&self.port);
        let Some(file) = port.as_ref() else {
            return StopWrite::NoLine;
        };
        let at_ns = clock::now_ns();
        match (&*file).write(&[byte]) {
            Ok(1) => StopWrite::Written { at_ns },
            Ok(_) => StopWrite::Failed(io::ErrorKind::WriteZero.into()),
            Err(e) => StopWrite::Failed(e),
        }
    }

    /// Writes one jog line unless the arm is stopped, or a STOP came after
    /// number `stops_seen` (the last the main loop took in), even one
    /// already released: that STOP ended the motion this line belongs to.
    /// `Ok(false)` when nothing was written.
    pub fn write_line(&self, line: &[u8], stops_seen: u64) -> io::Result<bool> {
        let port = lock(&self.port);
        if self.halted.load(Ordering::SeqCst) || lock(&self.state).count != stops_seen {
            return Ok(false);
        }
        let Some(file) = port.as_ref() else {
            return Err(io::Error::new(
                io::ErrorKind::NotConnected,
                "no duplicate of the serial line for jog lines",
            ));
        };
        (&*file).write_all(line)?;
        Ok(true)
    }

    /// The stop thread's new decision: the gate is closed while it names a
    /// cause, unless a withdrawal is allowed, and open once it names none.
    /// (The bridge streams nothing but the withdrawal then.)
    pub fn publish(&self, state: StopState) {
        self.halted
            .store(state.cause.is_some() && !state.withdraw, Ordering::SeqCst);
        *lock(&self.state) = state;
    }

    /// The stop thread is alive and looking: one more pass through its loop.
    pub fn beat(&self) {
        self.beats.fetch_add(1, Ordering::SeqCst);
    }

    /// Passes the stop thread has made through its loop so far.
    pub fn beats(&self) -> u64 {
        self.beats.load(Ordering::SeqCst)
    }

    /// The stop thread's latest decision.
    pub fn state(&self) -> StopState {
        *lock(&self.state)
    }
}

#[cfg(test)]
mod tests {
    use std::io::Read;
    use std::os::fd::OwnedFd;

    use detangle_shared::messages::StopCause;

    use super::*;

    /// STOP number 1, a force STOP, still stopped for `cause` (or released).
    fn force_stop(cause: Option<StopCause>) -> StopState {
        StopState {
            cause,
            count: 1,
            written: true,
            tripped: StopCause::ForceThreshold,
            withdraw: false,
        }
    }

    fn piped() -> (StopLink, io::PipeReader) {
        let (reader, writer) = io::pipe().unwrap();
        let link = StopLink::default();
        link.attach(File::from(OwnedFd::from(writer)));
        (link, reader)
    }

    /// Everything written so far; detaching closes the only write end.
    fn written(link: &StopLink, mut reader: io::PipeReader) -> Vec<u8> {
        link.detach();
        let mut bytes = Vec::new();
        reader.read_to_end(&mut bytes).unwrap();
        bytes
    }

    #[test]
    fn lines_wait_until_the_watchdog_releases_the_arm() {
        let (link, reader) = piped();
        assert_eq!(link.state(), StopState::INITIAL);
        assert!(!link.write_line(b"$J=G90 X0.000 F100.000\n", 0).unwrap());
        link.publish(StopState {
            cause: None,
            ..StopState::INITIAL
        });
        assert!(link.write_line(b"$J=G90 X1.000 F100.000\n", 0).unwrap());
        assert_eq!(written(&link, reader), b"$J=G90 X1.000 F100.000\n");
    }

    #[test]
    fn no_line_follows_a_stop_byte_until_released() {
        let (link, reader) = piped();
        link.publish(StopState {
            cause: None,
            ..StopState::INITIAL
        });
        let before = clock::now_ns();
        let StopWrite::Written { at_ns } = link.write_stop(0x85) else {
            panic!("the stop byte was not written");
        };
        assert!(at_ns >= before);
        assert!(
            !link.write_line(b"late\n", 0).unwrap(),
            "the gate closed first"
        );
        link.publish(force_stop(Some(StopCause::ForceThreshold)));
        assert!(!link.write_line(b"later\n", 1).unwrap());
        link.publish(force_stop(None));
        assert!(
            !link.write_line(b"stale\n", 0).unwrap(),
            "a line of the motion before STOP 1 never follows it"
        );
        assert!(link.write_line(b"after\n", 1).unwrap());
        assert_eq!(written(&link, reader), b"\x85after\n");
    }

    #[test]
    fn without_a_line_nothing_is_written() {
        let link = StopLink::default();
        assert!(matches!(link.write_stop(b'!'), StopWrite::NoLine));
        link.publish(StopState {
            written: false,
            ..force_stop(None)
        });
        let err = link.write_line(b"x\n", 1).unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::NotConnected);
    }

    #[test]
    fn a_broken_line_is_reported() {
        let (link, reader) = piped();
        drop(reader);
        assert!(matches!(link.write_stop(0x85), StopWrite::Failed(_)));
    }
}
