//! The serial line to the arm: opening it, reading whole lines, writing bytes,
//! and telling a quiet line from a broken one.

use std::fs::File;
use std::io::{self, Read, Write};
use std::os::fd::{AsRawFd, BorrowedFd};
use std::time::Duration;

use serialport::TTYPort;

/// How long one read waits for the arm; it paces the main loop.
pub const READ_TIMEOUT: Duration = Duration::from_millis(1);
/// Longest line GRBL sends is well under this; more without a newline is noise.
const MAX_LINE_BYTES: usize = 512;

/// Why the serial line to the arm cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The port could not be opened.
    #[error("arm.port {port}: {source}")]
    Open {
        /// The device.
        port: String,
        /// What the OS said.
        source: serialport::Error,
    },
    /// Reading or writing failed.
    #[error("arm.port {port}: {source}")]
    Io {
        /// The device.
        port: String,
        /// What the OS said.
        source: io::Error,
    },
    /// The other end closed the line (end of file or hang-up).
    #[error("arm.port {port}: the line hung up")]
    HungUp {
        /// The device.
        port: String,
    },
    /// The arm stopped answering status queries.
    #[error("arm.port {port}: no status report for {seconds} s")]
    Silent {
        /// The device.
        port: String,
        /// How long it has been quiet.
        seconds: f64,
    },
}

/// An open serial line to GRBL, split into lines as they arrive.
pub struct Link {
    port: TTYPort,
    name: String,
    partial: Vec<u8>,
}

impl Link {
    /// Opens `path` at `baud`, raw, with a [`READ_TIMEOUT`] read timeout.
    ///
    /// The port is not opened exclusively (`TIOCEXCL`): on a pseudo-terminal
    /// that flag outlives the process that set it, and would lock a restarted
    /// bridge out of the simulated arm.
    pub fn open(path: &str, baud: u32) -> Result<Link, LinkError> {
        let port = serialport::new(path, baud)
            .timeout(READ_TIMEOUT)
            .exclusive(false)
            .open_native()
            .map_err(|source| LinkError::Open {
                port: path.to_string(),
                source,
            })?;
        Ok(Link {
            port,
            name: path.to_string(),
            partial: Vec::new(),
        })
    }

    /// The device this link was opened on.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// A second descriptor on the same line, for the stop thread: it writes
    /// the stop byte there without waiting for this link's reads.
    pub fn duplicate(&self) -> Result<File, LinkError> {
        // SAFETY: the descriptor belongs to `self.port`, which stays open for this borrow.
        let fd = unsafe { BorrowedFd::borrow_raw(self.port.as_raw_fd()) };
        fd.try_clone_to_owned()
            .map(File::from)
            .map_err(|source| self.error(source))
    }

    /// Waits up to [`READ_TIMEOUT`] for input and returns every complete,
    /// non-empty line received, without line endings.
    pub fn read_lines(&mut self) -> Result<Vec<String>, LinkError> {
        let mut buffer = [0u8; 1024];
        match self.port.read(&mut buffer) {
            Ok(0) => return Err(self.hung_up()),
            Ok(n) => self.partial.extend_from_slice(&buffer[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut
                        | io::ErrorKind::WouldBlock
                        | io::ErrorKind::Interrupted
                ) =>
            {
                return Ok(Vec::new());
            }
            Err(e) if e.kind() == io::ErrorKind::BrokenPipe => return Err(self.hung_up()),
            Err(source) => return Err(self.error(source)),
        }
        let mut lines = Vec::new();
        while let Some(end) = self.partial.iter().position(|b| *b == b'\n') {
            let raw: Vec<u8> = self.partial.drain(..=end).collect();
            let text = String::from_utf8_lossy(&raw);
            let text = text.trim_end_matches(['\r', '\n']);
            if !text.is_empty() {
                lines.push(text.to_string());
            }
        }
        if self.partial.len() > MAX_LINE_BYTES {
            tracing::warn!(
                port = self.name,
                bytes = self.partial.len(),
                "discarding input with no line ending"
            );
            self.partial.clear();
        }
        Ok(lines)
    }

    /// Writes every byte, in order; nothing to write is not an error.
    pub fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        if bytes.is_empty() {
            return Ok(());
        }
        self.port
            .write_all(bytes)
            .map_err(|source| self.error(source))
    }

    fn hung_up(&self) -> LinkError {
        LinkError::HungUp {
            port: self.name.clone(),
        }
    }

    /// A failed read or write on this line, named after its device.
    pub fn error(&self, source: io::Error) -> LinkError {
        LinkError::Io {
            port: self.name.clone(),
            source,
        }
    }
}

#[cfg(test)]
mod tests {
    use serialport::SerialPort;

    use super::*;

    #[test]
    fn a_missing_port_is_named_in_the_error() {
        let err = Link::open("/dev/detangle-no-such-tty", 115_200)
            .err()
            .unwrap();
        assert_eq!(
            err.to_string(),
            "arm.port /dev/detangle-no-such-tty: No such file or directory"
        );
    }

    #[test]
    fn lines_are_split_and_a_hang_up_is_reported() {
        let (mut master, slave) = TTYPort::pair().unwrap();
        let path = slave.name().unwrap();
        let mut link = Link::open(&path, 115_200).unwrap();
        drop(slave);
        master
            .write_all(b"ok\r\n\r\n<Idle|MPos:0.000,0.000,0.000|Bf:15,128>\r\nerr")
            .unwrap();
        let mut lines = Vec::new();
        for _ in 0..1000 {
            lines.extend(link.read_lines().unwrap());
            if lines.len() == 2 {
                break;
            }
        }
        assert_eq!(lines, ["ok", "<Idle|MPos:0.000,0.000,0.000|Bf:15,128>"]);
        master.write_all(b"or:9\n").unwrap();
        let mut rest = Vec::new();
        while rest.is_empty() {
            rest = link.read_lines().unwrap();
        }
        assert_eq!(rest, ["error:9"]);
        link.write(b"?").unwrap();
        (&link.duplicate().unwrap()).write_all(b"!").unwrap();
        let mut bytes = [0u8; 2];
        master.read_exact(&mut bytes).unwrap();
        assert_eq!(&bytes, b"?!", "the duplicate writes to the same line");
        drop(master);
        let err = (0..1000).find_map(|_| link.read_lines().err()).unwrap();
        assert!(
            err.to_string().starts_with(&format!("arm.port {path}: ")),
            "{err}"
        );
    }
}
