//! Repairing the recordings a killed recorder cut short.
//!
//! A recorder killed with SIGKILL leaves a file without its summary and
//! footer: streaming readers read it up to the cut, but indexed readers
//! (the Python `mcap` package's default reader, Foxglove's seeking) refuse
//! it. When the recorder starts it lists the files of `recorder.dir` that
//! do not end with the MCAP magic and, in a thread of its own, rewrites
//! each as `mcap recover` does: every record read whole up to the cut
//! (schemas, channels, attachments, metadata) and every message a
//! streaming read gets up to it (those of every complete chunk, and of a
//! cut chunk those that decompress whole) go through the `mcap` crate's writer into a new file, which
//! then gets the summary (statistics, chunk, attachment and metadata
//! indexes) and the footer, and replaces the cut file by an atomic rename.
//! A file that cannot be repaired is left untouched.
//!
//! A recorder holds an exclusive advisory lock ([`hold`]) on the file it
//! writes, so another recorder sharing the folder never takes a file being
//! written for a cut one; the kernel drops the lock of a killed process.

use std::borrow::Cow;
use std::collections::HashSet;
use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::thread::JoinHandle;
use std::time::Instant;

use mcap::records::Record;
use mcap::{Attachment, MAGIC, WriteOptions};

/// What a repair kept of a cut file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Repaired {
    /// Messages kept: every one a streaming reader gets up to the cut
    /// (those of every complete chunk, and of a cut chunk those that
    /// decompress whole).
    pub messages: u64,
    /// Complete chunks of the cut file.
    pub chunks: u32,
    /// Attachments kept.
    pub attachments: u32,
    /// Metadata records kept.
    pub metadata: u32,
    /// Log time of the first message kept, ns (0 without messages).
    pub start_ns: u64,
    /// Log time of the last message kept, ns (0 without messages).
    pub end_ns: u64,
    /// Bytes of the cut file up to the end of its last complete record.
    pub bytes_read: u64,
    /// Bytes after it, of the record the cut went through (of a cut chunk,
    /// the messages that decompress whole are kept all the same).
    pub bytes_dropped: u64,
}

/// Why a cut file could not be repaired; the file is then left as it was.
#[derive(Debug, thiserror::Error)]
pub enum RepairError {
    /// Reading the file, or writing or renaming its repaired copy, failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// Not even the file's header could be read: nothing to keep.
    #[error("{path}: nothing to keep, not even an MCAP header could be read ({reason})")]
    NothingToKeep {
        /// The file.
        path: PathBuf,
        /// What the reader said.
        reason: String,
    },
    /// The MCAP writer refused a record of the file.
    #[error("{path}: writing its repaired copy: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What the writer said.
        source: mcap::McapError,
    },
}

/// Locks `file`, the recording being written, against repair by another
/// recorder sharing its folder (an advisory lock, dropped by the kernel
/// when the process dies however it dies).
pub fn hold(file: &File) -> std::io::Result<()> {
    file.lock()
}

/// True when `path` does not end with the MCAP magic: its writer never
/// wrote the footer. Reads only the last eight bytes.
pub fn is_cut(path: &Path) -> std::io::Result<bool> {
    let mut file = File::open(path)?;
    let len = file.metadata()?.len();
    if len < MAGIC.len() as u64 {
        return Ok(true);
    }
    file.seek(SeekFrom::End(-(MAGIC.len() as i64)))?;
    let mut end = [0; 8];
    file.read_exact(&mut end)?;
    Ok(end != MAGIC)
}

/// The `.mcap` files of `dir` that are cut, in name order (oldest first).
pub fn cut_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut cut = vec![];
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if path.extension().is_some_and(|e| e == "mcap") && is_cut(&path)? {
            cut.push(path);
        }
    }
    cut.sort();
    Ok(cut)
}

/// Lists the cut files of `dir` now (before the recorder makes its own
/// file there) and repairs them in a thread, logging what each kept, so
/// that recording never waits for a repair.
pub fn repair_in_background(dir: &Path) -> JoinHandle<()> {
    let cut = match cut_files(dir) {
        Ok(cut) => cut,
        Err(e) => {
            if e.kind() != std::io::ErrorKind::NotFound {
                tracing::warn!(dir = %dir.display(), error = %e, "cannot look for cut recordings");
            }
            vec![]
        }
    };
    std::thread::spawn(move || {
        for path in cut {
            let started = Instant::now();
            match repair(&path) {
                Ok(Some(kept)) => tracing::info!(
                    path = %path.display(),
                    messages = kept.messages,
                    chunks = kept.chunks,
                    attachments = kept.attachments,
                    start_ns = kept.start_ns,
                    end_ns = kept.end_ns,
                    span_s = kept.end_ns.saturating_sub(kept.start_ns) as f64 / 1e9,
                    bytes_kept = kept.bytes_read,
                    bytes_dropped = kept.bytes_dropped,
                    ms = started.elapsed().as_secs_f64() * 1e3,
                    "cut recording repaired"
                ),
                Ok(None) => tracing::info!(
                    path = %path.display(),
                    "cut-looking recording left alone: another recorder is writing it"
                ),
                Err(e) => tracing::warn!(error = %e, "cut recording not repaired; left as it was"),
            }
        }
    })
}

/// Repairs the cut file `path` in place: its repaired copy is written
/// beside it (`<name>.repairing`), synced, and renamed over it. `None` when
/// another recorder holds the file (it is being written, not cut). On an
/// error the file is left untouched and the copy removed.
pub fn repair(path: &Path) -> Result<Option<Repaired>, RepairError> {
    let io = |source| RepairError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io)?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => return Ok(None),
        Err(std::fs::TryLockError::Error(e)) => return Err(io(e)),
    }
    let bytes = std::fs::read(path).map_err(io)?;
    let mut name = path.as_os_str().to_owned();
    name.push(".repairing");
    let copy = PathBuf::from(name);
    let result = (|| {
        let out = File::create(&copy).map_err(io)?;
        let (kept, out) = recover(&bytes, BufWriter::new(out), path)?;
        let out = out.into_inner().map_err(|e| io(e.into_error()))?;
        out.sync_all().map_err(io)?;
        std::fs::rename(&copy, path).map_err(io)?;
        Ok(kept)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&copy);
    }
    result.map(Some)
}

/// Writes to `out` every record of the cut MCAP `bytes` read whole, then
/// the summary and the footer; returns what was kept and `out`. `path`
/// names the file in errors.
pub fn recover<W: Write + Seek>(
    bytes: &[u8],
    out: W,
    path: &Path,
) -> Result<(Repaired, W), RepairError> {
    let nothing = |reason: String| RepairError::NothingToKeep {
        path: path.to_path_buf(),
        reason,
    };
    let write = |source| RepairError::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut records = mcap::read::LinearReader::new_with_options(
        bytes,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .map_err(|e| nothing(e.to_string()))?;
    let header = match records.next() {
        Some(Ok(Record::Header(header))) => header,
        Some(Ok(other)) => {
            return Err(nothing(format!(
                "it begins with opcode {:#04x}",
                other.opcode()
            )));
        }
        Some(Err(e)) => return Err(nothing(e.to_string())),
        None => return Err(nothing("it is empty".into())),
    };
    let mut writer = WriteOptions::new()
        .profile(header.profile)
        .library(header.library)
        .chunk_size(Some(1 << 20))
        .create(out)
        .map_err(write)?;
    let mut kept = Repaired {
        bytes_read: (MAGIC.len() + frame_len(bytes, MAGIC.len())) as u64,
        ..Repaired::default()
    };
    let mut copy = Copy {
        kept: &mut kept,
        schemas: HashSet::new(),
        channels: HashSet::new(),
    };
    // Whole records: the schemas and channels (of complete chunks too),
    // attachments and metadata, and how far the file reads whole.
    for record in records {
        let Ok(record) = record else { break };
        let at = copy.kept.bytes_read as usize;
        copy.kept.bytes_read += frame_len(bytes, at) as u64;
        if let Record::Chunk { header, data } = record {
            let Ok(inner) = mcap::read::ChunkReader::new(header, &data) else {
                break;
            };
            let inner: Result<Vec<Record>, _> = inner.collect();
            let Ok(inner) = inner else { break };
            for record in inner {
                copy.record(&mut writer, record).map_err(write)?;
            }
            copy.kept.chunks += 1;
        } else {
            copy.record(&mut writer, record).map_err(write)?;
        }
    }
    // The messages, as a streaming reader gets them up to the cut (those of
    // a cut chunk that decompress whole included).
    let messages =
        mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
            .map_err(write)?;
    for message in messages {
        let Ok(message) = message else { break };
        copy.message(&mut writer, &message).map_err(write)?;
    }
    writer.finish().map_err(write)?;
    kept.bytes_dropped = bytes.len() as u64 - kept.bytes_read;
    Ok((kept, writer.into_inner()))
}

/// The length of the record framed at `at` in `bytes`: opcode, length, body.
fn frame_len(bytes: &[u8], at: usize) -> usize {
    let len = bytes.get(at + 1..at + 9).map_or(0, |b| {
        u64::from_le_bytes(b.try_into().expect("eight bytes"))
    });
    9 + len as usize
}

/// The state of one file's copy: what was kept, and the schemas and
/// channels already written.
struct Copy<'k> {
    kept: &'k mut Repaired,
    schemas: HashSet<u16>,
    channels: HashSet<u16>,
}

impl Copy<'_> {
    /// Writes one record read whole but its messages, which come from the
    /// streaming read; the index and summary records of the cut file are
    /// left to the writer, which makes its own.
    fn record<W: Write + Seek>(
        &mut self,
        writer: &mut mcap::Writer<W>,
        record: Record,
    ) -> mcap::McapResult<()> {
        match record {
            Record::Schema { header, data } if self.schemas.insert(header.id) => {
                writer.add_schema_with_id(header.id, &header.name, &header.encoding, &data)?;
            }
            Record::Channel(c) if self.channels.insert(c.id) => {
                writer.add_channel_with_id(
                    c.id,
                    c.schema_id,
                    &c.topic,
                    &c.message_encoding,
                    &c.metadata,
                )?;
            }
            Record::Attachment { header, data, .. } => {
                writer.attach(&Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data: Cow::Borrowed(&data[..]),
                })?;
                self.kept.attachments += 1;
            }
            Record::Metadata(metadata) => {
                writer.write_metadata(&metadata)?;
                self.kept.metadata += 1;
            }
            _ => {}
        }
        Ok(())
    }
}

impl Copy<'_> {
    /// Writes one message, with its channel and schema if not written yet.
    fn message<W: Write + Seek>(
        &mut self,
        writer: &mut mcap::Writer<W>,
        message: &mcap::Message,
    ) -> mcap::McapResult<()> {
        let channel = &message.channel;
        let schema_id = channel.schema.as_ref().map_or(0, |schema| schema.id);
        if let Some(schema) = &channel.schema
            && self.schemas.insert(schema.id)
        {
            writer.add_schema_with_id(schema.id, &schema.name, &schema.encoding, &schema.data)?;
        }
        if self.channels.insert(channel.id) {
            writer.add_channel_with_id(
                channel.id,
                schema_id,
                &channel.topic,
                &channel.message_encoding,
                &channel.metadata,
            )?;
        }
        let header = mcap::records::MessageHeader {
            channel_id: channel.id,
            sequence: message.sequence,
            log_time: message.log_time,
            publish_time: message.publish_time,
        };
        writer.write_to_known_channel(&header, &message.data)?;
        let kept = &mut *self.kept;
        if kept.messages == 0 || message.log_time < kept.start_ns {
            kept.start_ns = message.log_time;
        }
        kept.end_ns = kept.end_ns.max(message.log_time);
        kept.messages += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::io::Cursor;

    use mcap::records::{MessageHeader, Metadata};

    use super::*;

    /// A file as the recorder writes it: a metadata record and an
    /// attachment, then (in the first chunk) a schema and two channels and
    /// `messages` on them, written out in chunks
    /// of `per_chunk` messages; and where each chunk begins and ends.
    fn recording(messages: u32, per_chunk: u32) -> (Vec<u8>, Vec<(usize, usize)>) {
        let mut writer = WriteOptions::new()
            .chunk_size(Some(1 << 20))
            .create(Cursor::new(Vec::new()))
            .unwrap();
        writer
            .write_metadata(&Metadata {
                name: "detangle.toml".into(),
                metadata: BTreeMap::from([("toml".into(), "[rig]\n".into())]),
            })
            .unwrap();
        writer
            .attach(&Attachment {
                log_time: 5,
                create_time: 5,
                name: "frame.png".into(),
                media_type: "image/png".into(),
                data: Cow::Borrowed(&[1u8, 2, 3][..]),
            })
            .unwrap();
        let schema = writer.add_schema("Force", "jsonschema", b"{}").unwrap();
        let channels = [
            writer
                .add_channel(schema, "force", "json", &BTreeMap::new())
                .unwrap(),
            writer
                .add_channel(schema, "safety", "json", &BTreeMap::new())
                .unwrap(),
        ];
        for i in 0..messages {
            let header = MessageHeader {
                channel_id: channels[(i % 2) as usize],
                sequence: i,
                log_time: 1_000 + u64::from(i) * 1_000_000,
                publish_time: u64::from(i),
            };
            let data = format!("{{\"force_n\":{i}}}");
            writer
                .write_to_known_channel(&header, data.as_bytes())
                .unwrap();
            if (i + 1) % per_chunk == 0 {
                writer.flush().unwrap();
            }
        }
        writer.finish().unwrap();
        let bytes = writer.into_inner().into_inner();
        let mut chunks = vec![];
        let mut at = MAGIC.len();
        for record in mcap::read::LinearReader::new(&bytes).unwrap() {
            let end = at + frame_len(&bytes, at);
            if let Record::Chunk { .. } = record.unwrap() {
                chunks.push((at, end));
            }
            at = end;
        }
        (bytes, chunks)
    }

    /// The messages a streaming read gets, up to the cut.
    fn streamed(bytes: &[u8]) -> Vec<(u16, u32, Vec<u8>)> {
        mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
            .map(|s| {
                s.map_while(Result::ok)
                    .map(|m| (m.channel.id, m.sequence, m.data.into_owned()))
                    .collect()
            })
            .unwrap_or_default()
    }

    fn repaired(cut: &[u8]) -> Result<(Repaired, Vec<u8>), RepairError> {
        recover(cut, Cursor::new(Vec::new()), Path::new("cut.mcap"))
            .map(|(kept, out)| (kept, out.into_inner()))
    }

    /// The repaired file opens with an indexed reader, and holds exactly
    /// what a streaming read of the cut one got.
    fn assert_complete(repaired: &[u8], cut: &[u8], kept: &Repaired) {
        let summary = mcap::Summary::read(repaired).unwrap().expect("a summary");
        let stats = summary.stats.expect("statistics");
        let before = streamed(cut);
        assert_eq!(stats.message_count, before.len() as u64);
        assert_eq!(kept.messages, before.len() as u64);
        assert_eq!(streamed(repaired), before);
        let channels = if before.is_empty() { 0 } else { 2 };
        assert_eq!(summary.channels.len(), channels);
        assert_eq!(summary.metadata_indexes.len(), 1);
        assert_eq!(summary.attachment_indexes.len(), 1);
        assert!(
            mcap::MessageStream::new(repaired)
                .unwrap()
                .all(|m| m.is_ok())
        );
        assert_eq!(kept.bytes_read + kept.bytes_dropped, cut.len() as u64);
    }

    #[test]
    fn a_file_cut_inside_a_chunk_keeps_the_chunks_before_it() {
        let (bytes, chunks) = recording(40, 10);
        assert_eq!(chunks.len(), 4);
        let (start, end) = chunks[2];
        let cut = &bytes[..(start + end) / 2];
        let (kept, out) = repaired(cut).unwrap();
        assert_complete(&out, cut, &kept);
        // The two complete chunks, and what of the third decompresses whole.
        assert_eq!(kept.chunks, 2);
        assert!((20..30).contains(&kept.messages), "{kept:?}");
        assert_eq!((kept.attachments, kept.metadata), (1, 1));
        let last = kept.messages - 1;
        assert_eq!(
            (kept.start_ns, kept.end_ns),
            (1_000, 1_000 + last * 1_000_000)
        );
        // Read up to the chunk the cut went through (and its indexes before).
        assert_eq!(kept.bytes_read, start as u64);
    }

    #[test]
    fn a_file_cut_between_records_drops_nothing() {
        let (bytes, chunks) = recording(40, 10);
        let cut = &bytes[..chunks[1].1];
        let (kept, out) = repaired(cut).unwrap();
        assert_complete(&out, cut, &kept);
        assert_eq!((kept.messages, kept.chunks, kept.bytes_dropped), (20, 2, 0));
        // Cut before the first chunk: the header, metadata and attachment.
        let cut = &bytes[..chunks[0].0];
        let (kept, out) = repaired(cut).unwrap();
        assert_complete(&out, cut, &kept);
        assert_eq!((kept.messages, kept.chunks, kept.attachments), (0, 0, 1));
    }

    #[test]
    fn a_file_cut_in_its_magic_or_header_has_nothing_to_keep() {
        let (bytes, _) = recording(4, 2);
        for len in [0, 5, 8, 12] {
            let err = repaired(&bytes[..len]).unwrap_err().to_string();
            assert!(
                err.starts_with("cut.mcap: nothing to keep, not even an MCAP header could be read"),
                "{len}: {err}"
            );
        }
    }

    #[test]
    fn a_cut_file_is_repaired_in_place_and_one_that_cannot_be_is_left_as_it_was() {
        let dir = std::env::temp_dir().join(format!("detangle-repair-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let (bytes, chunks) = recording(40, 10);
        let cut = &bytes[..chunks[3].0 + 7];
        let (path, broken, whole) = (
            dir.join("session-1.mcap"),
            dir.join("session-2.mcap"),
            dir.join("session-3.mcap"),
        );
        std::fs::write(&path, cut).unwrap();
        std::fs::write(&broken, &bytes[..6]).unwrap();
        std::fs::write(&whole, &bytes).unwrap();
        assert_eq!(cut_files(&dir).unwrap(), vec![path.clone(), broken.clone()]);

        // Held by a recorder writing it: left alone.
        let held = File::open(&path).unwrap();
        hold(&held).unwrap();
        assert_eq!(repair(&path).unwrap(), None);
        drop(held);

        let kept = repair(&path).unwrap().expect("repaired");
        assert_eq!(kept.chunks, 3);
        assert_complete(&std::fs::read(&path).unwrap(), cut, &kept);
        assert!(repair(&broken).is_err());
        assert_eq!(std::fs::read(&broken).unwrap(), &bytes[..6], "untouched");
        assert_eq!(cut_files(&dir).unwrap(), vec![broken]);
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(left.len(), 3, "no copy left behind");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
