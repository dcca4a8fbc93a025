//! One session's MCAP file.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use detangle_shared::Config;
use detangle_shared::clock;
use detangle_shared::messages::FrameHeader;
use foxglove::Encode;
use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, Writer};
use schemars::JsonSchema;
use serde::Serialize;

/// Why the recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The folder or the file could not be made.
    #[error("{path}: {source}")]
    File {
        /// The file or folder.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("writing {path}: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What the writer said.
        source: mcap::McapError,
    },
    /// A message or a schema would not serialise.
    #[error("encoding a message: {0}")]
    Encode(#[from] serde_json::Error),
    /// A message would not take Foxglove's form.
    #[error("encoding a message: {0}")]
    View(#[from] detangle_view::ViewError),
}

/// The name of the attachment holding the configuration, and of the
/// metadata record with it.
pub const CONFIG_NAME: &str = "detangle.toml";

/// A session's MCAP file being written.
pub struct Recording {
    writer: Writer<BufWriter<File>>,
    path: PathBuf,
    sequence: u32,
    flush_every: Duration,
    flushed: Instant,
}

fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl Recording {
    /// A new file `session-<id>-<UTC start>.mcap` in `recorder.dir` (for
    /// example `session-1798057962999-20261223T203242Z.mcap`), with the
    /// configuration as metadata and as an attachment.
    pub fn create(config: &Config, session_id: u64) -> Result<Recording, RecordingError> {
        let dir = Path::new(&config.recorder.dir);
        std::fs::create_dir_all(dir).map_err(|source| RecordingError::File {
            path: dir.to_path_buf(),
            source,
        })?;
        let now = wall_ns();
        // A recorder restarted within the same second as its predecessor
        // began the session's file must not truncate it: a suffix tells
        // them apart.
        let stem = format!(
            "session-{session_id}-{}",
            clock::utc_compact(now / 1_000_000)
        );
        let (path, file) = (1..)
            .map(|n| match n {
                1 => dir.join(format!("{stem}.mcap")),
                n => dir.join(format!("{stem}-{n}.mcap")),
            })
            .map(|path| {
                let file = File::options().write(true).create_new(true).open(&path);
                (path, file)
            })
            .find(|(_, file)| {
                !matches!(file, Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists)
            })
            .expect("some suffix is free");
        let file = file
            .and_then(|file| crate::repair::hold(&file).map(|()| file))
            .map_err(|source| RecordingError::File {
                path: path.clone(),
                source,
            })?;
        let writer = mcap::WriteOptions::new()
            .chunk_size(Some(1 << 20))
            .create(BufWriter::new(file))
            .map_err(|source| RecordingError::Mcap {
                path: path.clone(),
                source,
            })?;
        let mut recording = Recording {
            writer,
            path,
            sequence: 0,
            flush_every: Duration::from_secs_f64(config.recorder.flush_ms / 1000.0),
            flushed: Instant::now(),
        };
        let text = config.to_toml();
        let metadata = Metadata {
            name: CONFIG_NAME.into(),
            metadata: BTreeMap::from([("toml".to_string(), text.clone())]),
        };
        recording.mcap(|w| w.write_metadata(&metadata))?;
        let attachment = Attachment {
            log_time: now,
            create_time: now,
            name: CONFIG_NAME.into(),
            media_type: "application/toml".into(),
            data: Cow::Owned(text.into_bytes()),
        };
        recording.mcap(|w| w.attach(&attachment))?;
        Ok(recording)
    }

    fn mcap<T>(
        &mut self,
        op: impl FnOnce(&mut Writer<BufWriter<File>>) -> mcap::McapResult<T>,
    ) -> Result<T, RecordingError> {
        op(&mut self.writer).map_err(|source| RecordingError::Mcap {
            path: self.path.clone(),
            source,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A channel for the service `topic` carrying `T` as JSON, with `T`'s
    /// JSON Schema embedded, as the live view serves it; returns its id.
    pub fn channel<T: JsonSchema>(&mut self, topic: &str) -> Result<u16, RecordingError> {
        let schema = detangle_view::json_schema::<T>()?;
        self.add_channel(&schema, topic, detangle_view::JSON_ENCODING)
    }

    /// A channel carrying one of Foxglove's well-known types `T`
    /// (protobuf), as the live view serves it; returns its id.
    pub fn well_known_channel<T: Encode>(&mut self, topic: &str) -> Result<u16, RecordingError> {
        let (schema, encoding) = detangle_view::well_known_schema::<T>();
        self.add_channel(&schema, topic, &encoding)
    }

    fn add_channel(
        &mut self,
        schema: &foxglove::Schema,
        topic: &str,
        encoding: &str,
    ) -> Result<u16, RecordingError> {
        let schema_id =
            self.mcap(|w| w.add_schema(&schema.name, &schema.encoding, &schema.data))?;
        self.mcap(|w| w.add_channel(schema_id, topic, encoding, &BTreeMap::new()))
    }

    /// Writes `message` on `channel` as JSON.
    pub fn write<T: Serialize>(&mut self, channel: u16, message: &T) -> Result<(), RecordingError> {
        let data = serde_json::to_vec(message)?;
        self.write_data(channel, &data)
    }

    /// Writes `message`, one of Foxglove's well-known types, on `channel`.
    pub fn write_well_known<T: Encode>(
        &mut self,
        channel: u16,
        message: &T,
    ) -> Result<(), RecordingError> {
        let data = detangle_view::encode(message)?;
        self.write_data(channel, &data)
    }

    /// Writes `data` on `channel`, logged now (wall clock) and published at
    /// the monotonic time now.
    fn write_data(&mut self, channel: u16, data: &[u8]) -> Result<(), RecordingError> {
        self.sequence += 1;
        let header = MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: wall_ns(),
            publish_time: clock::now_ns(),
        };
        self.mcap(|w| w.write_to_known_channel(&header, data))
    }

    /// Attaches, as a PNG, the frame an estimate came from, named with the
    /// estimate's sequence and curl, and writes it on `camera` (a
    /// `foxglove.CompressedImage` channel) too. A frame whose size does not
    /// match its pixels is logged and left out, never written half.
    pub fn write_frame(
        &mut self,
        camera: u16,
        header: &FrameHeader,
        pixels: &[u8],
    ) -> Result<(), RecordingError> {
        let png = match detangle_view::frame_png(header, pixels) {
            Ok(png) => png,
            Err(e) => {
                tracing::warn!(error = %e, "the curl estimate's frame is not kept");
                return Ok(());
            }
        };
        let now = wall_ns();
        let attachment = Attachment {
            log_time: now,
            create_time: now,
            name: format!(
                "curl-frame {} curl={:.3}.png",
                header.estimate.sequence, header.curl_ratio
            ),
            media_type: "image/png".into(),
            data: Cow::Borrowed(&png),
        };
        self.mcap(|w| w.attach(&attachment))?;
        self.write_well_known(camera, &detangle_view::camera_image(png, header))
    }

    /// Closes the chunk and writes it out if `recorder.flush_ms` has passed.
    pub fn flush_if_due(&mut self) -> Result<(), RecordingError> {
        if self.flushed.elapsed() >= self.flush_every {
            self.flushed = Instant::now();
            self.mcap(|w| w.flush())?;
        }
        Ok(())
    }

    /// Writes the summary and the footer; returns the messages written.
    pub fn finish(mut self) -> Result<u32, RecordingError> {
        self.mcap(|w| w.finish().map(|_| ()))?;
        Ok(self.sequence)
    }
}
