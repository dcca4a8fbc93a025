//! The iceoryx2 plumbing every process uses: one node per process, and the
//! topics with the settings every process must open them with.
//!
//! Settings live here, once, because iceoryx2 refuses to open a service whose
//! settings differ from its creator's: whichever process starts first creates
//! each service, and every other process must ask for exactly the same.

use std::marker::PhantomData;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::config::IpcConfig;
use crate::messages::{
    ArmState, ClearRequest, CurlEstimate, ForceSample, FrameHeader, Heartbeat, Lease, RigCommand,
    SafetyState, SensorHealth, SessionRequest, SessionState, StopReport, StopRequest,
    StrokeCommand, StrokeReport, TareRequest,
};

/// The iceoryx2 service flavour detangle uses: shared memory between processes.
pub type Service = iceoryx2::service::ipc::Service;

/// A publish-subscribe topic: its versioned name and the settings every
/// process opens it with.
#[derive(Debug)]
pub struct Topic<T> {
    /// Versioned service name; bump the version when the payload changes.
    pub name: &'static str,
    /// How many samples a subscriber holds before the oldest is overwritten.
    pub buffer: usize,
    /// How many past samples a late subscriber receives (1 for state topics).
    pub history: usize,
    /// How many processes may publish at once (a restarted publisher may
    /// briefly overlap its dead predecessor).
    pub max_publishers: usize,
    payload: PhantomData<fn() -> T>,
}

impl<T> Topic<T> {
    const fn new(name: &'static str, buffer: usize, history: usize, max_publishers: usize) -> Self {
        Self {
            name,
            buffer,
            history,
            max_publishers,
            payload: PhantomData,
        }
    }
}

/// Every load-cell sample, sensor → watchdog and controller. One second of
/// samples at 1 kHz is buffered so a busy controller loses none.
pub const FORCE: Topic<ForceSample> = Topic::new("detangle/v2/force", 1024, 0, 2);
/// The sensor's line: link state, rejected inputs by kind, lost samples, tare;
/// a late subscriber gets the latest.
pub const SENSOR_HEALTH: Topic<SensorHealth> = Topic::new("detangle/v1/sensor-health", 16, 1, 2);
/// Tare requests, controller (or operator) → sensor.
pub const TARE_REQUEST: Topic<TareRequest> = Topic::new("detangle/v1/tare-request", 4, 0, 4);
/// The curl ratio, camera → controller; a late controller still gets the last one.
pub const CURL: Topic<CurlEstimate> = Topic::new("detangle/v1/curl", 4, 1, 2);
/// Motions, controller → arm bridge.
pub const STROKE_COMMAND: Topic<StrokeCommand> = Topic::new("detangle/v2/stroke-command", 8, 0, 2);
/// The arm's state, arm bridge → controller.
pub const ARM_STATE: Topic<ArmState> = Topic::new("detangle/v1/arm-state", 64, 1, 2);
/// The latched STOP, watchdog → arm bridge and controller.
pub const SAFETY: Topic<SafetyState> = Topic::new("detangle/v2/safety", 64, 1, 2);
/// Liveness of every process, for the demo, the tests and (later) the recorder.
pub const HEARTBEAT: Topic<Heartbeat> = Topic::new("detangle/v1/heartbeat", 256, 0, 16);
/// One line per stroke, controller → whoever shows the session; a late
/// subscriber (`detangle status`) gets the latest, which says the session's
/// section and stroke. v3: history 1, where v2 had none; the payload is v2's.
pub const STROKE_REPORT: Topic<StrokeReport> = Topic::new("detangle/v3/stroke-report", 256, 1, 2);

/// Requests to clear a latched STOP, controller (or operator) → watchdog.
pub const CLEAR_REQUEST: Topic<ClearRequest> = Topic::new("detangle/v2/clear-request", 16, 0, 4);
/// Requests to latch a STOP, operator (`detangle stop`) or arm bridge (a
/// firmware alarm) → watchdog; the sender rings [`REQUEST_EVENT`] after.
pub const STOP_REQUEST: Topic<StopRequest> = Topic::new("detangle/v1/stop-request", 16, 0, 4);
/// Requests to start or end a session, operator → controller.
pub const SESSION_REQUEST: Topic<SessionRequest> =
    Topic::new("detangle/v1/session-request", 16, 0, 4);
/// The sessions' state and the answer to the last request, controller →
/// operator and recorder; a late subscriber gets the latest.
pub const SESSION: Topic<SessionState> = Topic::new("detangle/v1/session", 64, 1, 2);
/// Leases on the running motion, controller → arm bridge.
pub const LEASE: Topic<Lease> = Topic::new("detangle/v1/lease", 16, 1, 2);
/// Every STOP the arm bridge carried out, with its timing.
pub const STOP_REPORT: Topic<StopReport> = Topic::new("detangle/v1/stop-report", 256, 0, 2);
/// Faults for the simulated rig to inject (tests and benchmarks only).
pub const RIG_COMMAND: Topic<RigCommand> = Topic::new("detangle/v3/rig-command", 16, 0, 4);

/// The frame each curl estimate came from, camera → recorder: grey pixels
/// row by row, a [`FrameHeader`] saying whose and how large; a late
/// recorder gets the last one.
pub const CURL_FRAME: &str = "detangle/v1/curl-frame";
/// The largest frame the first allocation holds (1920×1080 grey); a larger
/// one makes the publisher allocate more.
const FRAME_BYTES: usize = 1920 * 1080;

/// The camera's publisher of frames.
pub type FramePublisher = Publisher<Service, [u8], FrameHeader>;
/// The recorder's subscriber of frames.
pub type FrameSubscriber = Subscriber<Service, [u8], FrameHeader>;

fn open_frames(node: &Node<Service>) -> Result<PortFactory<Service, [u8], FrameHeader>, IpcError> {
    let name = ServiceName::new(CURL_FRAME).map_err(failed(CURL_FRAME))?;
    node.service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(2)
        .history_size(1)
        .max_publishers(2)
        // The recorder, and room for a viewer and a restarted recorder:
        // each subscriber reserves its buffer of frames of up to 2 MB.
        .max_subscribers(4)
        .open_or_create()
        .map_err(failed(format!("service {CURL_FRAME}")))
}

/// A publisher of frames on [`CURL_FRAME`].
pub fn frame_publisher(node: &Node<Service>) -> Result<FramePublisher, IpcError> {
    open_frames(node)?
        .publisher_builder()
        .initial_max_slice_len(FRAME_BYTES)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(failed(format!("publisher of {CURL_FRAME}")))
}

/// A subscriber of frames on [`CURL_FRAME`].
pub fn frame_subscriber(node: &Node<Service>) -> Result<FrameSubscriber, IpcError> {
    open_frames(node)?
        .subscriber_builder()
        .buffer_size(2)
        .create()
        .map_err(failed(format!("subscriber of {CURL_FRAME}")))
}

/// Publishes `pixels` (`header.width · header.height` grey bytes), logging
/// instead of failing, as [`send`] does: a frame the recorder misses is not
/// worth stopping the camera for.
pub fn send_frame(publisher: &FramePublisher, header: FrameHeader, pixels: &[u8]) {
    let sent = publisher
        .loan_slice_uninit(pixels.len())
        .map_err(|e| format!("{e:?}"))
        .and_then(|mut sample| {
            *sample.user_header_mut() = header;
            sample
                .write_from_slice(pixels)
                .send()
                .map_err(|e| format!("{e:?}"))
        });
    if let Err(e) = sent {
        tracing::warn!(error = e, "sending a frame failed");
    }
}

/// An event service: a wake-up without data, for a process that sleeps
/// until something happens.
#[derive(Debug)]
pub struct Event {
    /// Versioned service name.
    pub name: &'static str,
}

/// Rung by the sensor after every sample it publishes; the watchdog sleeps on it.
pub const FORCE_EVENT: Event = Event {
    name: "detangle/v1/force-event",
};
/// Rung by the watchdog the instant it latches a STOP; the arm bridge's stop thread sleeps on it.
pub const STOP_EVENT: Event = Event {
    name: "detangle/v1/stop-event",
};
/// Rung after a request to the watchdog ([`STOP_REQUEST`], [`CLEAR_REQUEST`]),
/// so that it answers at once and not only at its next sample (a 10 Hz
/// load cell would leave an operator's stop waiting up to 100 ms).
pub const REQUEST_EVENT: Event = Event {
    name: "detangle/v1/watchdog-request-event",
};

const MAX_SUBSCRIBERS: usize = 8;
const MAX_EVENT_PORTS: usize = 8;

/// Why an iceoryx2 node, service or port could not be made: what was
/// being opened, with iceoryx2's own error kept as it came, so that a
/// caller can tell one failure from another.
#[derive(Debug, thiserror::Error)]
#[error("cannot open the {what}: {error}")]
pub struct IpcError {
    /// What was being opened, e.g. `publisher of detangle/v1/force`.
    pub what: String,
    /// What iceoryx2 said. The message above already quotes it, so it is
    /// kept here rather than returned as the `source()`: a caller that
    /// prints the whole chain (the operator CLI's `{:#}`) would print it
    /// twice, and a service's log line (`%e`) would lose it otherwise.
    pub error: Box<dyn std::error::Error + Send + Sync>,
}

/// Turns iceoryx2's error on opening `what` into an [`IpcError`].
fn failed<E>(what: impl Into<String>) -> impl FnOnce(E) -> IpcError
where
    E: std::error::Error + Send + Sync + 'static,
{
    let what = what.into();
    move |error| IpcError {
        what,
        error: Box::new(error),
    }
}

/// The iceoryx2 configuration for this instance: the prefix and root path
/// from the detangle configuration, so that instances (and tests) never see
/// each other's files.
pub fn iceoryx_config(ipc: &IpcConfig) -> Result<iceoryx2::config::Config, IpcError> {
    let mut config = iceoryx2::config::Config::default();
    config.global.prefix = FileName::new(ipc.prefix.as_bytes()).map_err(failed("ipc.prefix"))?;
    let root = Path::new(ipc.root_path.as_bytes()).map_err(failed("ipc.root_path"))?;
    config.global.set_root_path(&root);
    Ok(config)
}

/// Creates this process's node, with iceoryx2's own signal handling off
/// (each process handles SIGINT/SIGTERM itself through [`crate::process`]),
/// then removes whatever dead processes of this instance left behind so that
/// a restart is never blocked by stale shared memory.
pub fn node(ipc: &IpcConfig, name: &str) -> Result<Node<Service>, IpcError> {
    set_log_level(LogLevel::Warn);
    let config = iceoryx_config(ipc)?;
    let node_name = NodeName::new(name).map_err(failed("node name"))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Service>()
        .map_err(failed(format!("node {name}")))?;
    node.try_cleanup_dead_nodes();
    Ok(node)
}

/// Removes what iceoryx2 keeps for an instance after its last node is gone:
/// the persistent node counter (`…node.<version>.global_mgmt` in `/dev/shm`)
/// and the root path's directories, where empty. Neither blocks anything,
/// but a private instance such as a demo's or a test's should leave nothing
/// behind.
///
/// # Safety
///
/// No process may still be using the instance: iceoryx2 draws node ids from
/// this counter, so removing it under a live process could repeat an id.
pub unsafe fn remove_instance(ipc: &IpcConfig) -> Result<(), IpcError> {
    let config = iceoryx_config(ipc)?;
    // SAFETY: the caller guarantees that no process uses the instance.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Service>(&config) }
        .map_err(failed("instance's node counter"))?;
    remove_empty_dirs(std::path::Path::new(&ipc.root_path));
    Ok(())
}

/// Removes `root`'s empty subdirectories, then `root` if it is empty too;
/// anything holding a file stays, so a shared or mistaken root loses nothing.
fn remove_empty_dirs(root: &std::path::Path) {
    if let Ok(entries) = std::fs::read_dir(root) {
        for entry in entries.flatten() {
            let _ = std::fs::remove_dir(entry.path());
        }
    }
    let _ = std::fs::remove_dir(root);
}

/// Opens (or creates) a topic with its fixed settings.
///
/// Safe overflow stays on: a subscriber that stops reading or is killed loses
/// its oldest samples instead of blocking the publisher.
pub fn open<T>(
    node: &Node<Service>,
    topic: &Topic<T>,
) -> Result<PortFactory<Service, T, ()>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let name = ServiceName::new(topic.name).map_err(failed(topic.name))?;
    node.service_builder(&name)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(topic.buffer)
        .history_size(topic.history)
        .max_publishers(topic.max_publishers)
        .max_subscribers(MAX_SUBSCRIBERS)
        .open_or_create()
        .map_err(failed(format!("service {}", topic.name)))
}

fn open_event(
    node: &Node<Service>,
    event: &Event,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Service>, IpcError> {
    let name = ServiceName::new(event.name).map_err(failed(event.name))?;
    node.service_builder(&name)
        .event()
        .max_notifiers(MAX_EVENT_PORTS)
        .max_listeners(MAX_EVENT_PORTS)
        .disable_notifier_created_event()
        .disable_notifier_dropped_event()
        .disable_notifier_dead_event()
        .open_or_create()
        .map_err(failed(format!("event {}", event.name)))
}

/// A notifier on `event`.
pub fn notifier(node: &Node<Service>, event: &Event) -> Result<Notifier<Service>, IpcError> {
    open_event(node, event)?
        .notifier_builder()
        .create()
        .map_err(failed(format!("notifier of {}", event.name)))
}

/// A listener on `event`.
pub fn listener(node: &Node<Service>, event: &Event) -> Result<Listener<Service>, IpcError> {
    open_event(node, event)?
        .listener_builder()
        .create()
        .map_err(failed(format!("listener of {}", event.name)))
}

/// Rings `notifier`, logging instead of failing, as [`send`] does.
pub fn notify(notifier: &Notifier<Service>) {
    if let Err(e) = notifier.notify() {
        tracing::warn!(error = ?e, "notify failed");
    }
}

/// A publisher on `topic`.
pub fn publisher<T>(
    node: &Node<Service>,
    topic: &Topic<T>,
) -> Result<Publisher<Service, T, ()>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    open(node, topic)?
        .publisher_builder()
        .create()
        .map_err(failed(format!("publisher of {}", topic.name)))
}

/// A subscriber on `topic` with the topic's full buffer.
pub fn subscriber<T>(
    node: &Node<Service>,
    topic: &Topic<T>,
) -> Result<Subscriber<Service, T, ()>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    open(node, topic)?
        .subscriber_builder()
        .buffer_size(topic.buffer)
        .create()
        .map_err(failed(format!("subscriber of {}", topic.name)))
}

/// Sends one message, logging instead of failing: a message that cannot be
/// delivered must not take its publisher down.
pub fn send<T>(publisher: &Publisher<Service, T, ()>, message: T)
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    if let Err(e) = publisher.send_copy(message) {
        tracing::warn!(error = ?e, "send failed");
    }
}

/// Takes every waiting sample from `subscriber`, oldest first.
pub fn drain<T>(subscriber: &Subscriber<Service, T, ()>, mut each: impl FnMut(&T))
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    loop {
        match subscriber.receive() {
            Ok(Some(sample)) => each(sample.payload()),
            Ok(None) => break,
            Err(e) => {
                tracing::warn!(error = ?e, "receive failed");
                break;
            }
        }
    }
}

/// The instance's files in `/dev/shm`: what a process that ended without
/// cleaning up left, for the launcher's report of leftovers and for tests
/// that check their instance left nothing; none if `/dev/shm` cannot be read.
pub fn shm_files(ipc: &IpcConfig) -> Vec<std::path::PathBuf> {
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return vec![];
    };
    entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(&ipc.prefix))
        .map(|e| e.path())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::Stamper;
    use iceoryx2::port::update_connections::UpdateConnections;

    fn test_ipc(tag: &str) -> IpcConfig {
        IpcConfig::private(&format!("dtu{}{tag}_", std::process::id()))
    }

    /// Drops the node and checks that the instance leaves no file.
    fn close(ipc: &IpcConfig, node: Node<Service>) {
        drop(node);
        // SAFETY: this test's instance has no other process.
        unsafe { remove_instance(ipc) }.unwrap();
        assert_eq!(shm_files(ipc), Vec::<std::path::PathBuf>::new());
        let root = std::path::Path::new(&ipc.root_path);
        assert!(!root.exists(), "{} is left behind", root.display());
    }

    #[test]
    fn a_sample_crosses_a_topic() {
        let ipc = test_ipc("a");
        let node = node(&ipc, "unit-test").unwrap();
        let subscriber = subscriber(&node, &FORCE).unwrap();
        let publisher = publisher(&node, &FORCE).unwrap();
        let sample = ForceSample::new(Stamper::default().stamp(), 4.5);
        send(&publisher, sample);
        let mut got = vec![];
        drain(&subscriber, |s| got.push(*s));
        assert_eq!(got, vec![sample]);
        drop((subscriber, publisher));
        close(&ipc, node);
    }

    #[test]
    fn a_late_subscriber_gets_the_last_state() {
        let ipc = test_ipc("b");
        let node = node(&ipc, "unit-test").unwrap();
        let publisher = publisher(&node, &CURL).unwrap();
        let estimate = CurlEstimate {
            stamp: Stamper::default().stamp(),
            curl_ratio: 0.3,
            sum_abs_gx: 10.0,
            sum_abs_gy: 3.0,
            image_width: 4,
            image_height: 4,
            crop: Default::default(),
        };
        send(&publisher, estimate);
        let subscriber = subscriber(&node, &CURL).unwrap();
        publisher.update_connections().unwrap();
        let mut got = vec![];
        drain(&subscriber, |s| got.push(*s));
        assert_eq!(got, vec![estimate]);
        drop((subscriber, publisher));
        close(&ipc, node);
    }

    #[test]
    fn an_event_wakes_its_listener() {
        let ipc = test_ipc("c");
        let node = node(&ipc, "unit-test").unwrap();
        let listener = listener(&node, &STOP_EVENT).unwrap();
        let notifier = notifier(&node, &STOP_EVENT).unwrap();
        let mut woken = 0;
        listener.try_wait(|_| woken += 1).unwrap();
        assert_eq!(woken, 0);
        notify(&notifier);
        listener
            .timed_wait(|_| woken += 1, std::time::Duration::from_secs(1))
            .unwrap();
        assert_eq!(woken, 1);
        drop((listener, notifier));
        close(&ipc, node);
    }

    #[test]
    fn a_bad_prefix_is_reported() {
        let ipc = IpcConfig {
            prefix: "bad/prefix".into(),
            root_path: "/tmp/x/".into(),
            ..IpcConfig::default()
        };
        let err = node(&ipc, "unit-test").unwrap_err();
        assert!(err.to_string().contains("ipc.prefix"), "{err}");
    }
}
