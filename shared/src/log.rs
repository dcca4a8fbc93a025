//! Logging that never blocks the thread that logs.
//!
//! Each `tracing` event is formatted on the thread that logs it and handed
//! to a bounded queue; one writer thread empties the queue into stderr.
//! When stderr does not keep up (journald stalled, a pipe nobody reads),
//! the queue fills, and further lines are dropped and counted, never waited
//! for. The stop threads of the watchdog and the arm bridge log right after
//! they act: parked in `write(2)`, a stop thread would leave the next STOP
//! unwritten. The writer says how many lines were dropped as soon as it
//! writes again; [`flush`] lets a process that ends write out what is queued.

use std::io::{self, Write};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use tracing_subscriber::fmt::MakeWriter;

/// Lines the queue holds while the writer waits on stderr.
pub const QUEUE_LINES: usize = 1024;

/// What the logging threads and the writer share.
#[derive(Debug, Default)]
struct Counts {
    /// Lines taken into the queue.
    queued: AtomicU64,
    /// Lines the writer has written (or failed to write) and is done with.
    written: AtomicU64,
    /// Lines dropped because the queue was full, not yet reported.
    dropped: AtomicU64,
    /// Lines dropped since the queue started, reported or not.
    dropped_total: AtomicU64,
}

/// A bounded queue of log lines and the thread that writes them out.
#[derive(Debug, Clone)]
pub struct LogQueue {
    sender: SyncSender<Vec<u8>>,
    counts: Arc<Counts>,
}

impl LogQueue {
    /// A queue of `lines` lines whose writer thread writes each to `sink`.
    pub fn start(lines: usize, sink: impl Write + Send + 'static) -> io::Result<LogQueue> {
        let (sender, receiver) = mpsc::sync_channel(lines);
        let counts = Arc::new(Counts::default());
        let writer_counts = counts.clone();
        std::thread::Builder::new()
            .name("log-writer".into())
            .spawn(move || write_out(receiver, sink, &writer_counts))?;
        Ok(LogQueue { sender, counts })
    }

    /// Queues one line without waiting: a full queue drops it and counts it.
    pub fn send(&self, line: &[u8]) {
        match self.sender.try_send(line.to_vec()) {
            Ok(()) => {
                self.counts.queued.fetch_add(1, Ordering::SeqCst);
            }
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.counts.dropped.fetch_add(1, Ordering::SeqCst);
                self.counts.dropped_total.fetch_add(1, Ordering::SeqCst);
            }
        }
    }

    /// Lines dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.counts.dropped_total.load(Ordering::SeqCst)
    }

    /// Waits until every line queued before the call is written, for at
    /// most `timeout`; false if the writer did not get there in time.
    pub fn flush(&self, timeout: Duration) -> bool {
        let target = self.counts.queued.load(Ordering::SeqCst);
        let deadline = Instant::now() + timeout;
        while self.counts.written.load(Ordering::SeqCst) < target {
            if Instant::now() > deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        true
    }
}

/// The writer thread: each line to `sink`, then, if lines were dropped
/// meanwhile, an event that says how many (queued like any other). It ends
/// once every [`LogQueue`] is dropped.
fn write_out(receiver: Receiver<Vec<u8>>, mut sink: impl Write, counts: &Counts) {
    for line in receiver {
        // A failed write cannot be logged anywhere else: the line is lost.
        let _ = sink.write_all(&line).and_then(|()| sink.flush());
        counts.written.fetch_add(1, Ordering::SeqCst);
        let dropped = counts.dropped.swap(0, Ordering::SeqCst);
        if dropped > 0 {
            tracing::warn!(
                dropped,
                "log lines dropped: stderr did not take them in time"
            );
        }
    }
}

/// What `tracing` writes each event through: one `write` per event, queued.
#[derive(Debug)]
pub struct QueuedLine<'a>(&'a LogQueue);

impl Write for QueuedLine<'_> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.send(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl<'a> MakeWriter<'a> for LogQueue {
    type Writer = QueuedLine<'a>;

    fn make_writer(&'a self) -> QueuedLine<'a> {
        QueuedLine(self)
    }
}

/// The process's queue to stderr, once [`stderr_queue`] started it.
static STDERR: OnceLock<LogQueue> = OnceLock::new();

/// The process's queue to stderr, started at the first call; `None` if
/// its writer thread could not be started.
pub fn stderr_queue() -> Option<&'static LogQueue> {
    if let Some(queue) = STDERR.get() {
        return Some(queue);
    }
    let queue = LogQueue::start(QUEUE_LINES, io::stderr()).ok()?;
    Some(STDERR.get_or_init(|| queue))
}

/// Writes out what the process queued for stderr, for at most `timeout`:
/// the last lines of a process that ends.
pub fn flush(timeout: Duration) {
    if let Some(queue) = STDERR.get() {
        queue.flush(timeout);
    }
}

#[cfg(test)]
mod tests {
    use std::fs::File;
    use std::io::Read;
    use std::os::fd::OwnedFd;

    use super::*;

    #[test]
    fn lines_reach_the_sink_in_order() {
        let (reader, writer) = io::pipe().unwrap();
        let queue = LogQueue::start(8, File::from(OwnedFd::from(writer))).unwrap();
        for i in 0..5 {
            queue.send(format!("line {i}\n").as_bytes());
        }
        assert!(queue.flush(Duration::from_secs(5)));
        drop(queue);
        let mut text = String::new();
        let mut reader = reader;
        reader.read_to_string(&mut text).unwrap();
        assert_eq!(text, "line 0\nline 1\nline 2\nline 3\nline 4\n");
    }

    #[test]
    fn a_sink_that_blocks_never_blocks_the_thread_that_logs() {
        // A pipe nobody reads: the writer parks in write(2) once it is full.
        let (reader, writer) = io::pipe().unwrap();
        let queue = LogQueue::start(16, File::from(OwnedFd::from(writer))).unwrap();
        let line = vec![b'x'; 8192];
        let started = Instant::now();
        // 64 KiB of pipe (8 lines) and 16 lines of queue: most are dropped.
        for _ in 0..1000 {
            queue.send(&line);
        }
        let took = started.elapsed();
        assert!(queue.dropped() > 900, "{} dropped", queue.dropped());
        assert!(
            !queue.flush(Duration::from_millis(50)),
            "the writer is stuck"
        );
        // Generous: a thousand sends that never wait take microseconds each.
        assert!(took < Duration::from_secs(2), "{took:?}");
        drop(reader);
    }
}
