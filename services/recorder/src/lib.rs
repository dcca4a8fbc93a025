//! The session recorder: subscribes to every service and writes each
//! session to an MCAP file of its own, named by the session's id and start
//! time, from the controller's word that it started to its word that it
//! ended ([`ipc::SESSION`]); between sessions it records nothing. Every
//! message goes in as JSON on a channel named after
//! its service, with its JSON Schema embedded, so that any MCAP reader
//! (Foxglove among them) opens it. Beside them go the channels in
//! Foxglove's well-known schemas that the live view serves too (see
//! `detangle_view`): the camera frame, the brush's position, a log line per
//! STOP and stroke, and the pain threshold. The configuration used is the
//! file's metadata and an attachment; the frame each curl estimate came
//! from is an attachment (PNG) beside it, and a message on the camera
//! channel.
//!
//! Messages wait in memory for at most `recorder.flush_ms`; then the chunk
//! is closed and written out. A recorder killed with SIGKILL leaves a file
//! without its summary, readable up to its last completed chunk; on SIGTERM
//! it writes the summary and the footer.

pub mod recording;
pub mod repair;

use std::error::Error;
use std::fmt::Debug;
use std::time::{Duration, Instant};

use detangle_shared::Config;
use detangle_shared::ipc::{self, Service, Topic};
use detangle_shared::messages::{
    CurlEstimate, FrameHeader, SessionPhase, SessionState, StrokeCommand, StrokeReport,
};
use detangle_shared::process::Context;
use detangle_view::{Limits, SafetyLog};
use foxglove::messages::{CompressedImage, FrameTransform, Log};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;
use schemars::JsonSchema;
use serde::Serialize;

pub use recording::{Recording, RecordingError};

/// How long the loop sleeps between looks at the services.
const POLL: Duration = Duration::from_millis(2);

/// One service as the recorder taps it: its subscriber and its channel in
/// the current file.
struct Tap<T: Debug + ZeroCopySend + 'static> {
    topic: &'static Topic<T>,
    subscriber: Subscriber<Service, T, ()>,
    channel: u16,
}

impl<T> Tap<T>
where
    T: Debug + ZeroCopySend + Serialize + JsonSchema + Copy + 'static,
{
    fn open(ctx: &Context, topic: &'static Topic<T>) -> Result<Tap<T>, ipc::IpcError> {
        Ok(Tap {
            topic,
            subscriber: ipc::subscriber(&ctx.node, topic)?,
            channel: 0,
        })
    }

    fn add_to(&mut self, recording: &mut Recording) -> Result<(), RecordingError> {
        self.channel = recording.channel::<T>(self.topic.name)?;
        Ok(())
    }

    /// Writes every waiting message, oldest first, handing each to `seen`.
    fn drain(
        &self,
        recording: &mut Recording,
        mut seen: impl FnMut(&T),
    ) -> Result<(), RecordingError> {
        let mut result = Ok(());
        ipc::drain(&self.subscriber, |message| {
            seen(message);
            if result.is_ok() {
                result = recording.write(self.channel, message);
            }
        });
        result
    }
}

/// Every service the recorder writes.
struct Taps {
    force: Tap<detangle_shared::messages::ForceSample>,
    sensor: Tap<detangle_shared::messages::SensorHealth>,
    curl: Tap<CurlEstimate>,
    commands: Tap<StrokeCommand>,
    leases: Tap<detangle_shared::messages::Lease>,
    arm: Tap<detangle_shared::messages::ArmState>,
    safety: Tap<detangle_shared::messages::SafetyState>,
    clears: Tap<detangle_shared::messages::ClearRequest>,
    tares: Tap<detangle_shared::messages::TareRequest>,
    stops: Tap<detangle_shared::messages::StopReport>,
    stop_requests: Tap<detangle_shared::messages::StopRequest>,
    reports: Tap<StrokeReport>,
    sessions: Tap<SessionState>,
    frames: ipc::FrameSubscriber,
    /// The latest frame, kept to attach to the next session's file too.
    last_frame: Option<(FrameHeader, Vec<u8>)>,
    /// The curl of the frame attached last, and when.
    attached: Option<(f64, Instant)>,
    /// The current file's channels in Foxglove's own schemas.
    view: ViewChannels,
    /// Turns the safety states into log lines for their changes.
    safety_log: SafetyLog,
    /// When [`Limits`] was last written.
    limits_written: Instant,
}

/// The channels of one file that carry Foxglove's well-known schemas (and
/// the limits), as the live view serves them.
#[derive(Default)]
struct ViewChannels {
    camera: u16,
    brush: u16,
    log: u16,
    limits: u16,
}

/// How often [`Limits`] is written, as the live view sends it.
const LIMITS_EVERY: Duration = Duration::from_secs(1);

/// A frame is attached when its curl differs by this much from the one
/// attached last, or [`FRAME_EVERY`] after it: a webcam's frame a second
/// would otherwise grow a file by a PNG a second.
const FRAME_CHANGE: f64 = 0.02;
/// The longest a recording goes without a new frame while frames come.
const FRAME_EVERY: Duration = Duration::from_secs(30);

impl Taps {
    fn open(ctx: &Context) -> Result<Taps, ipc::IpcError> {
        Ok(Taps {
            force: Tap::open(ctx, &ipc::FORCE)?,
            sensor: Tap::open(ctx, &ipc::SENSOR_HEALTH)?,
            curl: Tap::open(ctx, &ipc::CURL)?,
            commands: Tap::open(ctx, &ipc::STROKE_COMMAND)?,
            leases: Tap::open(ctx, &ipc::LEASE)?,
            arm: Tap::open(ctx, &ipc::ARM_STATE)?,
            safety: Tap::open(ctx, &ipc::SAFETY)?,
            clears: Tap::open(ctx, &ipc::CLEAR_REQUEST)?,
            tares: Tap::open(ctx, &ipc::TARE_REQUEST)?,
            stops: Tap::open(ctx, &ipc::STOP_REPORT)?,
            stop_requests: Tap::open(ctx, &ipc::STOP_REQUEST)?,
            reports: Tap::open(ctx, &ipc::STROKE_REPORT)?,
            sessions: Tap::open(ctx, &ipc::SESSION)?,
            frames: ipc::frame_subscriber(&ctx.node)?,
            last_frame: None,
            attached: None,
            view: ViewChannels::default(),
            safety_log: SafetyLog::default(),
            limits_written: Instant::now(),
        })
    }

    /// A new file for the session `session_id`, with a channel for every service.
    fn start(&mut self, config: &Config, session_id: u64) -> Result<Recording, RecordingError> {
        let mut recording = Recording::create(config, session_id)?;
        self.force.add_to(&mut recording)?;
        self.sensor.add_to(&mut recording)?;
        self.curl.add_to(&mut recording)?;
        self.commands.add_to(&mut recording)?;
        self.leases.add_to(&mut recording)?;
        self.arm.add_to(&mut recording)?;
        self.safety.add_to(&mut recording)?;
        self.clears.add_to(&mut recording)?;
        self.tares.add_to(&mut recording)?;
        self.stops.add_to(&mut recording)?;
        self.stop_requests.add_to(&mut recording)?;
        self.reports.add_to(&mut recording)?;
        self.sessions.add_to(&mut recording)?;
        self.view = ViewChannels {
            camera: recording.well_known_channel::<CompressedImage>(detangle_view::CAMERA)?,
            brush: recording.well_known_channel::<FrameTransform>(detangle_view::BRUSH)?,
            log: recording.well_known_channel::<Log>(detangle_view::LOG)?,
            limits: recording.channel::<Limits>(detangle_view::LIMITS)?,
        };
        self.write_limits(&mut recording, config)?;
        if let Some((header, pixels)) = &self.last_frame {
            recording.write_frame(self.view.camera, header, pixels)?;
            self.attached = Some((header.curl_ratio, Instant::now()));
        }
        tracing::info!(path = %recording.path().display(), "recording");
        Ok(recording)
    }
}

impl Taps {
    /// Writes the configured limits, for a plot's F_T line.
    fn write_limits(
        &mut self,
        recording: &mut Recording,
        config: &Config,
    ) -> Result<(), RecordingError> {
        let limits = Limits {
            pain_threshold_n: config.session.pain_threshold_n,
        };
        self.limits_written = Instant::now();
        recording.write(self.view.limits, &limits)
    }

    /// Writes what the arm, the watchdog and the controller said in
    /// Foxglove's own schemas too: the brush's position, and a log line for
    /// each change of the safety state, each stop the arm carried out and
    /// each stroke.
    fn drain_viewed(&mut self, recording: &mut Recording) -> Result<(), RecordingError> {
        let view = &self.view;
        let mut transforms = vec![];
        self.arm.drain(recording, |arm| {
            transforms.push(detangle_view::brush_transform(arm))
        })?;
        for transform in &transforms {
            recording.write_well_known(view.brush, transform)?;
        }
        let mut lines = vec![];
        let safety_log = &mut self.safety_log;
        self.safety
            .drain(recording, |state| lines.extend(safety_log.next(state)))?;
        self.stops.drain(recording, |report| {
            lines.push(detangle_view::stop_report_log(report))
        })?;
        self.reports.drain(recording, |report| {
            lines.push(detangle_view::stroke_log(report));
        })?;
        for line in &lines {
            recording.write_well_known(view.log, line)?;
        }
        Ok(())
    }

    /// Writes everything waiting on every service into `recording`.
    fn drain_all(
        &mut self,
        recording: &mut Recording,
        config: &Config,
    ) -> Result<(), RecordingError> {
        self.commands.drain(recording, |_| {})?;
        self.curl.drain(recording, |_| {})?;
        self.attach_frames(recording)?;
        self.force.drain(recording, |_| {})?;
        self.sensor.drain(recording, |_| {})?;
        self.leases.drain(recording, |_| {})?;
        self.clears.drain(recording, |_| {})?;
        self.stop_requests.drain(recording, |_| {})?;
        self.tares.drain(recording, |_| {})?;
        self.drain_viewed(recording)?;
        if self.limits_written.elapsed() >= LIMITS_EVERY {
            self.write_limits(recording, config)?;
        }
        Ok(())
    }

    /// Between sessions: lets everything waiting go, but for the latest
    /// frame, which the next session's file starts with, and the safety
    /// states, which the log lines of the next file follow on from.
    fn discard_all(&mut self) {
        let (mut frame, mut safety) = (None, None);
        while let Ok(Some(sample)) = self.frames.receive() {
            frame = Some((*sample.user_header(), sample.payload().to_vec()));
        }
        if frame.is_some() {
            self.last_frame = frame;
        }
        ipc::drain(&self.safety.subscriber, |state| safety = Some(*state));
        if let Some(state) = safety {
            // Only the change to it is logged when the next file starts.
            let _ = self.safety_log.next(&state);
        }
        ipc::drain(&self.force.subscriber, |_| {});
        ipc::drain(&self.sensor.subscriber, |_| {});
        ipc::drain(&self.curl.subscriber, |_| {});
        ipc::drain(&self.commands.subscriber, |_| {});
        ipc::drain(&self.leases.subscriber, |_| {});
        ipc::drain(&self.arm.subscriber, |_| {});
        ipc::drain(&self.clears.subscriber, |_| {});
        ipc::drain(&self.stop_requests.subscriber, |_| {});
        ipc::drain(&self.tares.subscriber, |_| {});
        ipc::drain(&self.stops.subscriber, |_| {});
        ipc::drain(&self.reports.subscriber, |_| {});
    }

    /// Attaches the frames that arrived whose curl changed or whose time
    /// came ([`FRAME_CHANGE`], [`FRAME_EVERY`]), and keeps the latest.
    fn attach_frames(&mut self, recording: &mut Recording) -> Result<(), RecordingError> {
        loop {
            let sample = match self.frames.receive() {
                Ok(Some(sample)) => sample,
                Ok(None) => return Ok(()),
                Err(e) => {
                    tracing::warn!(error = ?e, "receiving a frame failed");
                    return Ok(());
                }
            };
            let header = *sample.user_header();
            let due = self.attached.is_none_or(|(curl, at)| {
                (header.curl_ratio - curl).abs() >= FRAME_CHANGE || at.elapsed() >= FRAME_EVERY
            });
            if due {
                recording.write_frame(self.view.camera, &header, sample.payload())?;
                self.attached = Some((header.curl_ratio, Instant::now()));
            }
            self.last_frame = Some((header, sample.payload().to_vec()));
        }
    }
}

/// Runs the recorder until shutdown: a file per session, from the
/// controller's word that the session started to its word that it ended.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    let mut taps = Taps::open(ctx)?;
    let repairs = repair::repair_in_background(std::path::Path::new(&ctx.config.recorder.dir));
    let mut recording: Option<(u64, Recording)> = None;
    while !ctx.shutdown.requested() {
        ctx.heartbeat.tick();
        let mut states = vec![];
        ipc::drain(&taps.sessions.subscriber, |s| states.push(*s));
        for state in &states {
            let current = recording.as_ref().map(|(id, _)| *id);
            let running = state.phase != SessionPhase::Idle;
            if running && current != Some(state.session_id) {
                if let Some((_, mut old)) = recording.take() {
                    taps.drain_all(&mut old, &ctx.config)?;
                    finish(old)?;
                }
                let mut new = taps.start(&session_config(&ctx.config, state), state.session_id)?;
                tracing::info!(session = state.session_id, "a session began");
                new.write(taps.sessions.channel, state)?;
                recording = Some((state.session_id, new));
            } else if let Some((_, file)) = &mut recording {
                file.write(taps.sessions.channel, state)?;
                // At rest, whatever session it names: a controller restarted
                // mid-session knows nothing of the one it lost.
                if !running {
                    // The session's last messages went out before its end.
                    taps.drain_all(file, &ctx.config)?;
                    let (_, file) = recording.take().expect("a recording is open");
                    finish(file)?;
                }
            }
        }
        match &mut recording {
            Some((_, file)) => {
                taps.drain_all(file, &ctx.config)?;
                file.flush_if_due()?;
            }
            None => taps.discard_all(),
        }
        std::thread::sleep(POLL);
    }
    if let Some((_, mut file)) = recording.take() {
        taps.drain_all(&mut file, &ctx.config)?;
        finish(file)?;
    }
    let _ = repairs.join();
    Ok(())
}

/// The configuration a session ran with: the file's, with the hair length
/// and strategy its start asked for, as the controller took them.
fn session_config(config: &Config, state: &SessionState) -> Config {
    let mut config = config.clone();
    if config.sections.is_empty() {
        config.session.hair_length_mm = state.hair_length_mm;
    }
    config.controller.strategy = state.strategy;
    config
}

/// Closes a session's file with its summary and footer.
fn finish(recording: Recording) -> Result<(), RecordingError> {
    let path = recording.path().to_path_buf();
    let messages = recording.finish()?;
    tracing::info!(path = %path.display(), messages, "recording closed");
    Ok(())
}
