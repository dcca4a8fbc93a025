//! The rig's record: a CSV of what the arm did and what it was told, with
//! monotonic timestamps, so that tests can check, for example, how soon
//! the arm stopped after a STOP.
//!
//! Columns `t_ns,event,x_mm,z_mm,detail`; events:
//! - `pos`: the arm's position, every 5 ms while it moves and once when it
//!   comes to rest; detail is the GRBL state (`Jog`, `Hold:0`, `Idle`).
//!   The position columns of every row are where the arm was at `t_ns`.
//! - `rt`: a realtime byte as it arrived (`!`, `~`, `0x85`, `0x18`; status
//!   queries `?` are left out).
//! - `line`: a command line, without its line end, when it was executed
//!   (at once, or when planner space let a waiting jog in).
//! - `planner`: a jog entered the planner of the rig's model of GRBL
//!   (just before its `line` row, or later for a jog that waited for
//!   space), detail the blocks it now holds, the one running included
//!   (the real firmware's planner is not seen).
//! - `force`: the hair's pull crossing 1 N, detail `up` or `down`.
//! - `fault`: an injected load-cell fault starting, detail `spike <force_n>`
//!   (newtons), `stuck <ms>`, `silence <ms>`, `garbage <ms>`, `unplug <ms>`,
//!   `malformed <kind> <ms>`, `load <force_n>`, `snag <force_n>` or
//!   `hook <n_per_mm>`.
//! - `spike`: the spike's sample written to the load cell's terminal,
//!   stamped just before the write; detail is its force in newtons.
//!   With the next `rt` row it gives the rig-to-rig stop latency.
//! - `bad`: one malformed input written, detail its kind (`not-utf8`, …).
//!
//! Rows collect in memory and reach the file only when [`Recorder::flush`]
//! runs, so recording a row never waits on the disk.

use std::borrow::Cow;
use std::fs::File;
use std::io::Write;

use detangle_shared::messages::BadInput;

use crate::error::RigError;
use crate::loadcell::Fault;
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
    /// A jog entered the planner, which holds this many blocks now.
    Planner(usize),
    /// The pull rose through 1 N (`true`) or fell through it.
    Force(bool),
    /// A load-cell fault started.
    Fault(Fault),
    /// The spike's sample, of this many newtons, was written.
    Spike(f64),
    /// One malformed input of this kind was written.
    Bad(BadInput),
}

/// Writes the record file.
#[derive(Debug)]
pub struct Recorder {
    file: File,
    /// Rows not yet written to the file.
    rows: Vec<u8>,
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
            file,
            rows: Vec::with_capacity(64 * 1024),
            path: path.to_string(),
            last_flush_ns: now_ns,
        };
        recorder.rows.extend_from_slice(HEADER.as_bytes());
        recorder.flush(now_ns)?;
        Ok(recorder)
    }

    /// Adds a row stamped `t_ns` with the arm at `position`, in memory.
    pub fn row(&mut self, t_ns: u64, position: Vec3, row: Row) {
        let (event, detail): (&str, Cow<str>) = match row {
            Row::Position(state) => ("pos", state.into()),
            Row::Realtime(byte) => ("rt", realtime_name(byte)),
            Row::Line(line) => ("line", csv_field(line)),
            Row::Planner(blocks) => ("planner", Cow::Owned(blocks.to_string())),
            Row::Force(up) => ("force", if up { "up" } else { "down" }.into()),
            Row::Fault(fault) => ("fault", fault.to_string().into()),
            Row::Spike(force_n) => ("spike", Cow::Owned(format!("{force_n:.4}"))),
            Row::Bad(kind) => ("bad", Cow::Borrowed(kind.name())),
        };
        // Writing to a Vec cannot fail.
        let _ = writeln!(
            self.rows,
            "{t_ns},{event},{:.4},{:.4},{detail}",
            position[0], position[2]
        );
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
        let result = self.file.write_all(&self.rows);
        self.rows.clear();
        result.map_err(|source| RigError::Io {
            key: KEY,
            path: self.path.clone(),
            what: "write",
            source,
        })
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
        recorder.row(10, at, Row::Position("Jog"));
        recorder.row(11, at, Row::Realtime(0x85));
        recorder.row(12, at, Row::Realtime(0x18));
        recorder.row(13, at, Row::Realtime(b'!'));
        recorder.row(14, at, Row::Line("$J=G91 Z-5 F6000"));
        recorder.row(15, at, Row::Line("a,\"b\""));
        recorder.row(16, at, Row::Force(true));
        recorder.row(17, at, Row::Fault(Fault::Spike { force_n: 25.0 }));
        recorder.row(18, at, Row::Spike(25.0));
        recorder.row(19, at, Row::Fault(Fault::Stuck { duration_ms: 200 }));
        recorder.row(20, at, Row::Fault(Fault::Silence { duration_ms: 50 }));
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
             16,force,1.5000,-0.2500,up\n\
             17,fault,1.5000,-0.2500,spike 25\n\
             18,spike,1.5000,-0.2500,25.0000\n\
             19,fault,1.5000,-0.2500,stuck 200\n\
             20,fault,1.5000,-0.2500,silence 50\n"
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
