//! The live view: subscribes to every service and serves what it reads over
//! the Foxglove WebSocket protocol, so that Foxglove or Lichtblick shows a
//! session as it happens, with the channels and schemas a recording of it
//! has (see `detangle_view`).
//!
//! It is read-only. The server advertises no capability: no client
//! publishing, no services, no parameters, so nothing a client sends
//! reaches the bus; this process holds no publisher of any detangle topic.
//!
//! It is off the stop path. Its subscribers are one more reader of topics
//! whose publishers overwrite the oldest sample when a reader falls behind
//! (safe overflow), so a stalled or dead live view slows nobody, and it
//! runs in the idle scheduling class, on CPU time nobody else wants. A client
//! that cannot keep up loses its oldest queued messages once
//! `live.client_backlog` wait for it.

use std::collections::HashMap;
use std::error::Error;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use detangle_shared::ipc::{self, Service, Topic};
use detangle_shared::messages::{
    ArmState, ClearRequest, CurlEstimate, ForceSample, Lease, SafetyState, SensorHealth,
    SessionState, StopReport, StopRequest, StrokeCommand, StrokeReport, TareRequest,
};
use detangle_shared::process::Context;
use detangle_view::{self as view, Limits, SafetyLog};
use foxglove::messages::{CompressedImage, FrameTransform, Log};
use foxglove::{Channel, ChannelBuilder, RawChannel, WebSocketServer};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;
use schemars::JsonSchema;
use serde::Serialize;

/// How long the loop sleeps between looks at the services: a force sample
/// reaches a viewer at most this much later than it could, and the fewer
/// wake-ups the less the live view competes with the stop path.
const POLL: Duration = Duration::from_millis(10);
/// How often [`Limits`] goes out.
const LIMITS_EVERY: Duration = Duration::from_secs(1);
/// How often the newest camera frame goes out again while watched.
const FRAME_AGAIN: Duration = Duration::from_secs(2);
/// How long the server stays up after the last message went to its
/// clients' queues, while a client is connected. The SDK's `stop` drops
/// whatever a client's queue still holds (its poller takes the stop
/// before the queue: foxglove 0.30, `websocket/connected_client/poller.rs`)
/// and it offers no way to see that queue empty; a client that keeps up
/// takes a full backlog in milliseconds. Well inside the five seconds a
/// launcher waits for a process to stop.
const LINGER: Duration = Duration::from_millis(500);

/// The name a client sees in the server's info.
pub const SERVER_NAME: &str = "detangle-live";

/// Why the live view could not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// A channel could not be made.
    #[error("channel {topic}: {source}")]
    Channel {
        /// Its topic.
        topic: String,
        /// What the SDK said.
        source: foxglove::FoxgloveError,
    },
    /// The server could not listen where it was told to.
    #[error("cannot serve on {address} (live.bind): {source}")]
    Bind {
        /// The address.
        address: SocketAddr,
        /// What the SDK said.
        source: foxglove::FoxgloveError,
    },
}

/// One service as the live view forwards it: its subscriber, and its JSON
/// channel named as the service.
struct Tap<T: std::fmt::Debug + ZeroCopySend + 'static> {
    subscriber: Subscriber<Service, T, ()>,
    channel: Arc<RawChannel>,
}

impl<T> Tap<T>
where
    T: std::fmt::Debug + ZeroCopySend + Serialize + JsonSchema + 'static,
{
    fn open(
        ctx: &Context,
        fox: &Arc<foxglove::Context>,
        topic: &Topic<T>,
    ) -> Result<Self, Box<dyn Error>> {
        Ok(Tap {
            subscriber: ipc::subscriber(&ctx.node, topic)?,
            channel: json_channel::<T>(fox, topic.name)?,
        })
    }

    /// Forwards every waiting message, oldest first, handing each to `seen`;
    /// encodes only while a client listens.
    fn forward(&self, mut seen: impl FnMut(&T)) {
        let listened = self.channel.has_sinks();
        ipc::drain(&self.subscriber, |message| {
            seen(message);
            if listened {
                log_json(&self.channel, message);
            }
        });
    }
}

fn json_channel<T: JsonSchema>(
    fox: &Arc<foxglove::Context>,
    topic: &str,
) -> Result<Arc<RawChannel>, Box<dyn Error>> {
    ChannelBuilder::new(topic)
        .schema(view::json_schema::<T>()?)
        .message_encoding(view::JSON_ENCODING)
        .context(fox)
        .build_raw()
        .map_err(|source| {
            LiveError::Channel {
                topic: topic.into(),
                source,
            }
            .into()
        })
}

fn log_json<T: Serialize>(channel: &RawChannel, message: &T) {
    match serde_json::to_vec(message) {
        Ok(data) => channel.log(&data),
        Err(e) => tracing::warn!(topic = channel.topic(), error = %e, "a message would not encode"),
    }
}

/// Every service the live view forwards, and the channels of Foxglove's
/// own schemas made from them.
struct Taps {
    force: Tap<ForceSample>,
    sensor: Tap<SensorHealth>,
    curl: Tap<CurlEstimate>,
    commands: Tap<StrokeCommand>,
    leases: Tap<Lease>,
    arm: Tap<ArmState>,
    safety: Tap<SafetyState>,
    clears: Tap<ClearRequest>,
    tares: Tap<TareRequest>,
    stops: Tap<StopReport>,
    stop_requests: Tap<StopRequest>,
    reports: Tap<StrokeReport>,
    sessions: Tap<SessionState>,
    frames: ipc::FrameSubscriber,
    camera: Channel<CompressedImage>,
    brush: Channel<FrameTransform>,
    log: Channel<Log>,
    limits: Arc<RawChannel>,
    /// The newest frame, and when it was last sent.
    frame: Option<(CompressedImage, Option<Instant>)>,
    safety_log: SafetyLog,
    /// The last force sample's sequence number, to count the samples the
    /// bus overwrote before this process read them (a restarted sensor
    /// counts from 1 again, which is no loss).
    force_sequence: u64,
    /// Force samples lost that way since the start.
    force_lost: u64,
}

impl Taps {
    fn open(ctx: &Context, fox: &Arc<foxglove::Context>) -> Result<Taps, Box<dyn Error>> {
        Ok(Taps {
            force: Tap::open(ctx, fox, &ipc::FORCE)?,
            sensor: Tap::open(ctx, fox, &ipc::SENSOR_HEALTH)?,
            curl: Tap::open(ctx, fox, &ipc::CURL)?,
            commands: Tap::open(ctx, fox, &ipc::STROKE_COMMAND)?,
            leases: Tap::open(ctx, fox, &ipc::LEASE)?,
            arm: Tap::open(ctx, fox, &ipc::ARM_STATE)?,
            safety: Tap::open(ctx, fox, &ipc::SAFETY)?,
            clears: Tap::open(ctx, fox, &ipc::CLEAR_REQUEST)?,
            tares: Tap::open(ctx, fox, &ipc::TARE_REQUEST)?,
            stops: Tap::open(ctx, fox, &ipc::STOP_REPORT)?,
            stop_requests: Tap::open(ctx, fox, &ipc::STOP_REQUEST)?,
            reports: Tap::open(ctx, fox, &ipc::STROKE_REPORT)?,
            sessions: Tap::open(ctx, fox, &ipc::SESSION)?,
            frames: ipc::frame_subscriber(&ctx.node)?,
            camera: ChannelBuilder::new(view::CAMERA).context(fox).build(),
            brush: ChannelBuilder::new(view::BRUSH).context(fox).build(),
            log: ChannelBuilder::new(view::LOG).context(fox).build(),
            limits: json_channel::<Limits>(fox, view::LIMITS)?,
            frame: None,
            safety_log: SafetyLog::default(),
            force_sequence: 0,
            force_lost: 0,
        })
    }

    /// Forwards everything that arrived since the last call.
    fn forward(&mut self) {
        let (mut sequence, mut lost) = (self.force_sequence, 0);
        self.force.forward(|sample| {
            let next = sample.stamp.sequence;
            if next > sequence + 1 && sequence != 0 {
                lost += next - sequence - 1;
            }
            sequence = next;
        });
        self.force_sequence = sequence;
        if lost > 0 {
            self.force_lost += lost;
            tracing::warn!(
                lost,
                since_start = self.force_lost,
                "force samples were overwritten on the bus before the live view read them"
            );
        }
        self.sensor.forward(|_| {});
        self.curl.forward(|_| {});
        self.commands.forward(|_| {});
        self.leases.forward(|_| {});
        self.clears.forward(|_| {});
        self.tares.forward(|_| {});
        self.stop_requests.forward(|_| {});
        self.sessions.forward(|_| {});
        let (brush, log) = (&self.brush, &self.log);
        self.arm
            .forward(|arm| brush.log(&view::brush_transform(arm)));
        let safety_log = &mut self.safety_log;
        self.safety.forward(|state| {
            if let Some(line) = safety_log.next(state) {
                log.log(&line);
            }
        });
        self.stops
            .forward(|report| log.log(&view::stop_report_log(report)));
        self.reports
            .forward(|report| log.log(&view::stroke_log(report)));
        self.forward_frames();
    }

    /// Keeps the newest frame as a PNG and sends it while a client watches
    /// the camera: at once when it is new, and again every
    /// [`FRAME_AGAIN`], since a camera may measure once per session and a
    /// client that subscribes later would otherwise see no frame.
    fn forward_frames(&mut self) {
        loop {
            let sample = match self.frames.receive() {
                Ok(Some(sample)) => sample,
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(error = ?e, "receiving a frame failed");
                    break;
                }
            };
            let header = *sample.user_header();
            match view::frame_png(&header, sample.payload()) {
                Ok(png) => self.frame = Some((view::camera_image(png, &header), None)),
                Err(e) => tracing::warn!(error = %e, "a frame is not shown"),
            }
        }
        if let Some((image, sent)) = &mut self.frame
            && self.camera.has_sinks()
            && sent.is_none_or(|at: Instant| at.elapsed() >= FRAME_AGAIN)
        {
            self.camera.log(image);
            *sent = Some(Instant::now());
        }
    }
}

/// The server's info: what a client is told about this instance.
fn server_info(ctx: &Context) -> HashMap<String, String> {
    HashMap::from([
        ("detangle".into(), env!("CARGO_PKG_VERSION").into()),
        ("instance".into(), ctx.config.ipc.prefix.clone()),
        (
            "pain_threshold_n".into(),
            ctx.config.session.pain_threshold_n.to_string(),
        ),
    ])
}

/// The host part of `address` as the SDK's `host:port` joins it.
fn host(address: &SocketAddr) -> String {
    match address {
        SocketAddr::V4(a) => a.ip().to_string(),
        SocketAddr::V6(a) => format!("[{}]", a.ip()),
    }
}

/// Puts this process (and every thread it starts afterwards, the server's
/// among them) in the idle scheduling class: it runs only on CPU time
/// nothing else wants, so on a two-core robot PC the sensor, the watchdog
/// and the arm bridge never wait for it, whatever their own priority. A
/// failure (a sandbox that forbids it) is logged, not fatal: the unit asks
/// for the same class itself.
fn yield_the_cpu() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: `param` is a valid `sched_param` that outlives the call; pid 0
    // is this thread, and the call changes nothing but its scheduling class.
    let result = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) };
    if result != 0 {
        tracing::warn!(
            error = %std::io::Error::last_os_error(),
            "the live view could not lower itself to the idle scheduling class"
        );
    }
}

/// Runs the live view until shutdown.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    yield_the_cpu();
    let address = ctx.config.live.address()?;
    let fox = foxglove::Context::new();
    // A viewer: it holds a seat, so that it never takes a port a restarted
    // service needs, and no publisher but its own heartbeat.
    let _seat = ipc::take_seat(&ctx.node, &ipc::VIEWER_SEAT)?;
    let taps = Taps::open(ctx, &fox)?;
    let server = WebSocketServer::new()
        .context(&fox)
        .name(SERVER_NAME)
        .bind(host(&address), address.port())
        .capabilities([])
        .message_backlog_size(ctx.config.live.client_backlog)
        .server_info(server_info(ctx))
        .start_blocking()
        .map_err(|source| LiveError::Bind { address, source })?;
    tracing::info!(
        address = %address,
        port = server.port(),
        backlog = ctx.config.live.client_backlog,
        "serving the bus to Foxglove, read-only"
    );
    serve(ctx, taps);
    let until = Instant::now() + LINGER;
    while server.client_count() > 0 && Instant::now() < until {
        std::thread::sleep(POLL);
    }
    server.stop().wait_blocking();
    Ok(())
}

fn serve(ctx: &mut Context, mut taps: Taps) {
    let limits = Limits {
        pain_threshold_n: ctx.config.session.pain_threshold_n,
    };
    let mut limits_sent: Option<Instant> = None;
    while !ctx.shutdown.requested() {
        ctx.heartbeat.tick();
        taps.forward();
        if limits_sent.is_none_or(|at| at.elapsed() >= LIMITS_EVERY) {
            log_json(&taps.limits, &limits);
            limits_sent = Some(Instant::now());
        }
        std::thread::sleep(POLL);
    }
    // What came since the last look, the session's end among it.
    taps.forward();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_ipv6_address_is_bracketed_for_the_server() {
        assert_eq!(host(&"[::1]:8765".parse().unwrap()), "[::1]");
        assert_eq!(host(&"127.0.0.1:8765".parse().unwrap()), "127.0.0.1");
    }
}
