//! Pseudo-terminals that stand in for the rig's serial devices, and the
//! symlinks that give them their configured names.
//!
//! The rig keeps the slave side of each terminal open for its whole run, so
//! the master never sees a hang-up when a client closes and reopens the
//! device. Holding the slave open has two side effects that a real device
//! does not have, and both are undone here: bytes the client never read stay
//! queued (see [`Pty::send`]), and an exclusive-open flag left by a client
//! that died stays set (see [`ExclusiveWatch::release_abandoned_exclusive`]).

use std::fs;
use std::io;
use std::os::fd::{AsFd, AsRawFd, BorrowedFd, OwnedFd};
use std::path::{Path, PathBuf};

use nix::errno::Errno;
use nix::fcntl::{FcntlArg, FdFlag, OFlag, fcntl};
use nix::sys::termios::{FlushArg, SetArg, cfmakeraw, tcflush, tcgetattr, tcsetattr};

use crate::error::RigError;

mod ioctl {
    //! The terminal ioctls nix does not wrap.
    nix::ioctl_read_bad!(
        /// Reads whether the terminal is in exclusive mode (`TIOCGEXCL`).
        tiocgexcl,
        nix::libc::TIOCGEXCL,
        nix::libc::c_int
    );
    nix::ioctl_none_bad!(
        /// Takes the terminal out of exclusive mode (`TIOCNXCL`).
        tiocnxcl,
        nix::libc::TIOCNXCL
    );
    nix::ioctl_read_bad!(
        /// Counts the bytes queued for reading on the terminal (`FIONREAD`).
        fionread,
        nix::libc::FIONREAD,
        nix::libc::c_int
    );
}

/// One simulated serial device: the rig talks on the master side, a client
/// opens the slave's path like any serial port.
#[derive(Debug)]
pub struct Pty {
    key: &'static str,
    master: OwnedFd,
    slave: OwnedFd,
    path: PathBuf,
}

/// What became of bytes the rig sent toward a client.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Queued for the client.
    Sent,
    /// The client had stopped reading and its queue was full: what it had
    /// not read was discarded, as a closed serial port would have lost it,
    /// and the new bytes were queued.
    Replaced,
    /// Not even an emptied queue took them; they are lost.
    Dropped,
}

impl Pty {
    /// Opens a pseudo-terminal for the device configured under `key`, puts
    /// its slave in raw mode and makes the master non-blocking, so that a
    /// client that stops reading can never stall the simulation.
    pub fn open(key: &'static str) -> Result<Pty, RigError> {
        let fail = |what| move |source| RigError::Pty { key, what, source };
        let pair = nix::pty::openpty(None, None).map_err(fail("open"))?;
        let mut termios = tcgetattr(&pair.slave).map_err(fail("read the settings of"))?;
        cfmakeraw(&mut termios);
        tcsetattr(&pair.slave, SetArg::TCSANOW, &termios).map_err(fail("set raw mode on"))?;
        let flags = OFlag::from_bits_truncate(
            fcntl(&pair.master, FcntlArg::F_GETFL).map_err(fail("read the flags of"))?,
        );
        fcntl(&pair.master, FcntlArg::F_SETFL(flags | OFlag::O_NONBLOCK))
            .map_err(fail("make non-blocking"))?;
        for fd in [&pair.master, &pair.slave] {
            fcntl(fd, FcntlArg::F_SETFD(FdFlag::FD_CLOEXEC))
                .map_err(fail("set close-on-exec on"))?;
        }
        let path = nix::unistd::ttyname(&pair.slave).map_err(fail("name the slave of"))?;
        Ok(Pty {
            key,
            master: pair.master,
            slave: pair.slave,
            path,
        })
    }

    /// The configuration key this terminal stands in for, for messages.
    pub fn key(&self) -> &'static str {
        self.key
    }

    /// The slave's device path, which clients open.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The master side, for polling.
    pub fn master(&self) -> BorrowedFd<'_> {
        self.master.as_fd()
    }

    /// The slave side, for a child process that plays the device's client
    /// on its standard input and output.
    pub fn slave(&self) -> BorrowedFd<'_> {
        self.slave.as_fd()
    }

    /// Reads what the client wrote; `Ok(0)` when nothing is waiting.
    pub fn read(&self, buf: &mut [u8]) -> nix::Result<usize> {
        loop {
            match nix::unistd::read(&self.master, buf) {
                Err(Errno::EINTR) => continue,
                Err(Errno::EAGAIN) => return Ok(0),
                other => return other,
            }
        }
    }

    /// Sends bytes to the client without ever blocking. If the client's
    /// queue is full (nobody has been reading), the stale bytes in it are
    /// discarded first, so a client that comes back reads fresh data and
    /// never half a line.
    pub fn send(&self, bytes: &[u8]) -> nix::Result<Delivery> {
        if self.write_all_or_nothing(bytes)? {
            return Ok(Delivery::Sent);
        }
        self.discard_unread()?;
        if self.write_all_or_nothing(bytes)? {
            Ok(Delivery::Replaced)
        } else {
            self.discard_unread()?;
            Ok(Delivery::Dropped)
        }
    }

    /// Bytes queued for the client that it has not read yet.
    pub fn unread(&self) -> nix::Result<usize> {
        queued(self.slave.as_fd())
    }

    /// Throws away everything queued for the client.
    pub fn discard_unread(&self) -> nix::Result<()> {
        tcflush(&self.slave, FlushArg::TCIFLUSH)
    }

    /// Whether a client holds the terminal in exclusive mode, as
    /// `serialport` does from the moment it opens a port: a cheap ioctl,
    /// so the real-time loop can notice an open within one pass.
    pub fn exclusive(&self) -> nix::Result<bool> {
        let mut exclusive: nix::libc::c_int = 0;
        // SAFETY: TIOCGEXCL writes one c_int through the pointer, which points at `exclusive`.
        unsafe { ioctl::tiocgexcl(self.slave.as_raw_fd(), &mut exclusive) }?;
        Ok(exclusive != 0)
    }

    /// A watcher for this terminal's exclusive-open flag, on its own copy of
    /// the slave descriptor, so that the check (which reads `/proc/locks`,
    /// slow on some kernels) runs off the real-time loop.
    pub fn exclusive_watch(&self) -> io::Result<ExclusiveWatch> {
        Ok(ExclusiveWatch {
            key: self.key,
            slave: self.slave.try_clone()?,
        })
    }

    /// One write; true if every byte went, false if the queue was full
    /// (nothing or only part went).
    fn write_all_or_nothing(&self, bytes: &[u8]) -> nix::Result<bool> {
        loop {
            match nix::unistd::write(&self.master, bytes) {
                Ok(n) => return Ok(n == bytes.len()),
                Err(Errno::EINTR) => continue,
                Err(Errno::EAGAIN) => return Ok(false),
                Err(e) => return Err(e),
            }
        }
    }
}

/// Bytes waiting to be read from `fd` (a terminal or a pipe).
pub(crate) fn queued(fd: BorrowedFd<'_>) -> nix::Result<usize> {
    let mut count: nix::libc::c_int = 0;
    // SAFETY: FIONREAD writes one c_int through the pointer, which points at `count`.
    unsafe { ioctl::fionread(fd.as_raw_fd(), &mut count) }?;
    Ok(usize::try_from(count).unwrap_or(0))
}

/// Clears an exclusive-open flag that a killed client left on a terminal.
#[derive(Debug)]
pub struct ExclusiveWatch {
    key: &'static str,
    slave: OwnedFd,
}

impl ExclusiveWatch {
    /// The configuration key of the terminal watched, for messages.
    pub fn key(&self) -> &'static str {
        self.key
    }

    /// Clears the exclusive-open flag when the client that set it is gone.
    ///
    /// `serialport` opens a port with `TIOCEXCL` and an exclusive `flock`,
    /// and clears `TIOCEXCL` when it closes cleanly. A client that is killed
    /// leaves the flag set; on a real device it would clear with the last
    /// close, but the rig holds the slave open, so an unprivileged restart
    /// would fail with EBUSY. The flock dies with its process, so the flag
    /// is stale exactly when it is set and no flock is held on the terminal.
    /// Returns true when the flag was cleared.
    pub fn release_abandoned_exclusive(&self) -> nix::Result<bool> {
        let mut exclusive: nix::libc::c_int = 0;
        // SAFETY: TIOCGEXCL writes one c_int through the pointer, which points at `exclusive`.
        unsafe { ioctl::tiocgexcl(self.slave.as_raw_fd(), &mut exclusive) }?;
        if exclusive == 0 || self.flock_held()? {
            return Ok(false);
        }
        // SAFETY: TIOCNXCL takes no argument; the descriptor is our open slave.
        unsafe { ioctl::tiocnxcl(self.slave.as_raw_fd()) }?;
        Ok(true)
    }

    /// Whether any process holds a `flock` on the slave, read from
    /// `/proc/locks` (which only reads, so it cannot race a client taking
    /// its lock). An unreadable table counts as held.
    fn flock_held(&self) -> nix::Result<bool> {
        let stat = nix::sys::stat::fstat(&self.slave)?;
        let id = format!(
            "{:02x}:{:02x}:{}",
            nix::sys::stat::major(stat.st_dev),
            nix::sys::stat::minor(stat.st_dev),
            stat.st_ino
        );
        let Ok(table) = fs::read_to_string("/proc/locks") else {
            return Ok(true);
        };
        Ok(table.lines().any(|line| {
            let mut fields = line.split_whitespace();
            fields.nth(1) == Some("FLOCK") && fields.any(|field| field == id)
        }))
    }
}

/// A symlink at a configured device path pointing at a pseudo-terminal,
/// removed again when dropped.
#[derive(Debug)]
pub struct Link {
    key: &'static str,
    path: PathBuf,
    target: PathBuf,
}

impl Link {
    /// Creates `path` (the value of configuration key `key`) as a symlink
    /// to `target`, creating parent directories and replacing an old
    /// symlink. Anything else already at `path` is refused: it may be a
    /// real device.
    pub fn create(key: &'static str, path: &str, target: &Path) -> Result<Link, RigError> {
        let io_error = |what| {
            move |source| RigError::Io {
                key,
                path: path.to_string(),
                what,
                source,
            }
        };
        let link = PathBuf::from(path);
        if let Some(parent) = link.parent().filter(|p| !p.as_os_str().is_empty()) {
            fs::create_dir_all(parent).map_err(io_error("create its directory"))?;
        }
        match fs::symlink_metadata(&link) {
            Ok(meta) if meta.file_type().is_symlink() => {
                fs::remove_file(&link).map_err(io_error("replace the old symlink"))?;
            }
            Ok(_) => {
                return Err(RigError::NotASymlink {
                    key,
                    path: path.to_string(),
                });
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(io_error("inspect")(e)),
        }
        std::os::unix::fs::symlink(target, &link).map_err(io_error("create the symlink"))?;
        Ok(Link {
            key,
            path: link,
            target: target.to_path_buf(),
        })
    }

    /// Where the link is.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Link {
    /// Removes the link, unless something else has replaced it meanwhile.
    fn drop(&mut self) {
        if fs::read_link(&self.path).is_ok_and(|t| t == self.target)
            && let Err(e) = fs::remove_file(&self.path)
        {
            tracing::warn!(key = self.key, path = %self.path.display(), error = %e, "cannot remove symlink");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs::OpenOptions;
    use std::io::{Read, Write};

    fn temp_dir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("detangle-rig-pty-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn client_and_rig_talk_through_the_slave_path() {
        let pty = Pty::open("arm.port").unwrap();
        let mut client = OpenOptions::new()
            .read(true)
            .write(true)
            .open(pty.path())
            .unwrap();
        client.write_all(b"?").unwrap();
        let mut buf = [0u8; 8];
        let mut n = 0;
        for _ in 0..100 {
            n = pty.read(&mut buf).unwrap();
            if n > 0 {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert_eq!(&buf[..n], b"?", "raw mode: no echo, no line buffering");
        assert_eq!(pty.send(b"ok\r\n").unwrap(), Delivery::Sent);
        let mut reply = [0u8; 4];
        client.read_exact(&mut reply).unwrap();
        assert_eq!(&reply, b"ok\r\n");
    }

    #[test]
    fn a_full_queue_is_replaced_by_fresh_lines() {
        let pty = Pty::open("sensor.port").unwrap();
        let mut deliveries = Vec::new();
        for _ in 0..10_000 {
            deliveries.push(pty.send(b"1.0000\n").unwrap());
        }
        assert_eq!(deliveries[0], Delivery::Sent);
        assert!(
            deliveries.contains(&Delivery::Replaced),
            "the queue never filled"
        );
        assert!(!deliveries.contains(&Delivery::Dropped));
        pty.discard_unread().unwrap();
        assert_eq!(pty.unread().unwrap(), 0);
        pty.send(b"2.0000\n").unwrap();
        // The kernel moves written bytes to the reader's queue asynchronously.
        let mut unread = 0;
        for _ in 0..200 {
            unread = pty.unread().unwrap();
            if unread == 7 {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        assert_eq!(unread, 7);
    }

    #[test]
    fn an_abandoned_exclusive_flag_is_cleared_but_a_live_one_is_kept() {
        let pty = Pty::open("sensor.port").unwrap();
        let watch = pty.exclusive_watch().unwrap();
        let excl = |fd: &fs::File| {
            // SAFETY: TIOCEXCL takes no argument; `fd` is an open terminal.
            unsafe { nix::libc::ioctl(fd.as_raw_fd(), nix::libc::TIOCEXCL) }
        };
        // A client that holds its flock keeps exclusive mode.
        let live = OpenOptions::new()
            .read(true)
            .write(true)
            .open(pty.path())
            .unwrap();
        assert_eq!(excl(&live), 0);
        let live =
            nix::fcntl::Flock::lock(live, nix::fcntl::FlockArg::LockExclusiveNonblock).unwrap();
        assert!(!watch.release_abandoned_exclusive().unwrap());
        // Once it is gone without clearing the flag, the flag is cleared.
        drop(live);
        assert!(watch.release_abandoned_exclusive().unwrap());
        assert!(!watch.release_abandoned_exclusive().unwrap());
    }

    #[test]
    fn links_are_created_replaced_and_removed() {
        let dir = temp_dir("links");
        let path = dir.join("sub/arm");
        let path_str = path.to_str().unwrap();
        let first = Link::create("arm.port", path_str, Path::new("/dev/null")).unwrap();
        assert_eq!(fs::read_link(&path).unwrap(), Path::new("/dev/null"));
        std::mem::forget(first);
        let second = Link::create("arm.port", path_str, Path::new("/dev/zero")).unwrap();
        assert_eq!(fs::read_link(&path).unwrap(), Path::new("/dev/zero"));
        assert_eq!(second.path(), path);
        drop(second);
        assert!(fs::symlink_metadata(&path).is_err());
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_regular_file_is_never_replaced() {
        let dir = temp_dir("file");
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("loadcell");
        fs::write(&path, "keep me").unwrap();
        let err = Link::create(
            "sensor.port",
            path.to_str().unwrap(),
            Path::new("/dev/null"),
        )
        .unwrap_err();
        assert_eq!(
            err.to_string(),
            format!(
                "sensor.port {}: exists and is not a symlink",
                path.display()
            )
        );
        assert_eq!(fs::read_to_string(&path).unwrap(), "keep me");
        fs::remove_dir_all(&dir).unwrap();
    }
}
