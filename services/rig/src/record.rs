//! The rig's record: a CSV of what the arm did and what it was told, with
//! monotonic timestamps, so that tests can check, for example, how soon
//! the arm stopped after a STOP.
//!
//! Columns `t_ns,event,x_mm,z_mm,detail`; events:
//! - `pos`: the arm's position, every 5 ms while it moves and once when it
//!   comes to rest; detail is the GRBL state (`Jog`, `Hold:1`, `Idle`…).
//! - `rt`: a realtime byte as it arrived (`!`, `~`, `0x85`, `0x18`; status
//!   queries `?` are left out).
//! - `line`: a command line, without its line end, when it was executed
//!   (at once, or when planner space let a waiting jog in).
//! - `force`: the hair's pull crossing 1 N, detail `up` or `down`.

use std::borrow::Cow;
use std::fs::File;
use std::io::{BufWriter, Write};

use crate::error::RigError;
use crate::motion::Vec3;

/// The first line of every record.
pub const HEADER: &str = "t_ns,event,x_mm,z_mm,detail\n";
/// Longest time rows wait in memory before they are written out, nanoseconds.
pub const FLUSH_PERIOD_NS: u64 = 100_000_000;

/// The key the record's path is configured under, for messages.
const KEY: &str = "rig.record";

/// One row of the record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Row<'a> {
    /// Where the arm is, with its GRBL state.
    Position(&'a str),
    /// A realtime byte arrived.
    Realtime(u8),
    /// A command line arrived.
    Line(&'a str),
    /// The pull rose through 1 N (`true`) or fell through it.
    Force(bool),
}

/// Writes the record file.
#[derive(Debug)]
pub struct Recorder {
    out: BufWriter<File>,
    path: String,
    last_flush_ns: u64,
}

impl Recorder {
    /// Creates (or truncates) the record at `path`, with its header,
    /// creating parent directories.
    pub fn create(path: &str, now_ns: u64) -> Result<Recorder, RigError> {
        let fail = |what| {
            move |source| RigError::Io {
                key: KEY,
                path: path.to_string(),
                what,
                source,
            }
        };
        if let Some(parent) = std::path::Path::new(path)
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
        {
            std::fs::create_dir_all(parent).map_err(fail("create its directory"))?;
        }
        let file = File::create(path).map_err(fail("create"))?;
        let mut recorder = Recorder {
            out: BufWriter::new(file),
            path: path.to_string(),
            last_flush_ns: now_ns,
        };
        recorder.write(HEADER.as_bytes())?;
        recorder.flush(now_ns)?;
        Ok(recorder)
    }

    /// Adds a row stamped `t_ns` with the arm at `position`.
    pub fn row(&mut self, t_ns: u64, position: Vec3, row: Row) -> Result<(), RigError> {
        let (event, detail): (&str, Cow<str>) = match row {
            Row::Position(state) => ("pos", state.into()),
            Row::Realtime(byte) => ("rt", realtime_name(byte)),
            Row::Line(line) => ("line", csv_field(line)),
            Row::Force(up) => ("force", if up { "up" } else { "down" }.into()),
        };
        let text = format!(
            "{t_ns},{event},{:.4},{:.4},{detail}\n",
            position[0], position[2]
        );
        self.write(text.as_bytes())
    }

    /// Writes buffered rows out if the last flush was [`FLUSH_PERIOD_NS`] ago.
    pub fn flush_if_due(&mut self, now_ns: u64) -> Result<(), RigError> {
        if now_ns.saturating_sub(self.last_flush_ns) >= FLUSH_PERIOD_NS {
            self.flush(now_ns)?;
        }
        Ok(())
    }

    /// Writes buffered rows out now.
    pub fn flush(&mut self, now_ns: u64) -> Result<(), RigError> {
        self.last_flush_ns = now_ns;
        let result = self.out.flush();
        result.map_err(|source| self.error("write", source))
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), RigError> {
        let result = self.out.write_all(bytes);
        result.map_err(|source| self.error("write", source))
    }

    fn error(&self, what: &'static str, source: std::io::Error) -> RigError {
        RigError::Io {
            key: KEY,
            path: self.path.clone(),
            what,
            source,
        }
    }
}

/// How a realtime byte is written in the record.
fn realtime_name(byte: u8) -> Cow<'static, str> {
    if byte.is_ascii_graphic() {
        char::from(byte).to_string().into()
    } else {
        format!("0x{byte:02x}").into()
    }
}

/// Quotes a field that holds a comma, a quote or a line break (RFC 4180).
fn csv_field(text: &str) -> Cow<'_, str> {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\"")).into()
    } else {
        text.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_written_in_the_documented_format() {
        let path =
            std::env::temp_dir().join(format!("detangle-rig-record-{}.csv", std::process::id()));
        let path_str = path.to_str().unwrap();
        let mut recorder = Recorder::create(path_str, 0).unwrap();
        let at = [1.5, 2.0, -0.25];
        recorder.row(10, at, Row::Position("Jog")).unwrap();
        recorder.row(11, at, Row::Realtime(0x85)).unwrap();
        recorder.row(12, at, Row::Realtime(0x18)).unwrap();
        recorder.row(13, at, Row::Realtime(b'!')).unwrap();
        recorder.row(14, at, Row::Line("$J=G91 Z-5 F6000")).unwrap();
        recorder.row(15, at, Row::Line("a,\"b\"")).unwrap();
        recorder.row(16, at, Row::Force(true)).unwrap();
        // Not yet due: rows wait in memory.
        recorder.flush_if_due(FLUSH_PERIOD_NS - 1).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), HEADER);
        recorder.flush_if_due(FLUSH_PERIOD_NS).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(
            text,
            "t_ns,event,x_mm,z_mm,detail\n\
             10,pos,1.5000,-0.2500,Jog\n\
             11,rt,1.5000,-0.2500,0x85\n\
             12,rt,1.5000,-0.2500,0x18\n\
             13,rt,1.5000,-0.2500,!\n\
             14,line,1.5000,-0.2500,$J=G91 Z-5 F6000\n\
             15,line,1.5000,-0.2500,\"a,\"\"b\"\"\"\n\
             16,force,1.5000,-0.2500,up\n"
        );
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn an_unwritable_path_is_named() {
        let err = Recorder::create("/proc/detangle/record.csv", 0).unwrap_err();
        assert!(
            err.to_string()
                .starts_with("rig.record /proc/detangle/record.csv: cannot"),
            "{err}"
        );
    }
}
