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
    /// How many processes may publish at once: 1 where a single process
    /// owns the topic and any other publisher would be an impostor on the
    /// stop path (a restarted owner first removes its dead predecessor's
    /// port, see [`publisher`]).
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
/// Franka's external force estimate, arm bridge → watchdog: a second force
/// source beside the load cell, at the robot's 1 kHz (`arm.family =
/// "franka"` only).
pub const ARM_FORCE: Topic<ForceSample> = Topic::new("detangle/v1/arm-force", 1024, 0, 2);
/// The sensor's line: link state, rejected inputs by kind, lost samples, tare;
/// a late subscriber gets the latest.
pub const SENSOR_HEALTH: Topic<SensorHealth> = Topic::new("detangle/v1/sensor-health", 16, 1, 2);
/// Tare requests, the controller's alone → sensor, which takes one only
/// with the arm at rest clear of the hair.
pub const TARE_REQUEST: Topic<TareRequest> = Topic::new("detangle/v1/tare-request", 4, 0, 1);
/// The curl ratio, camera → controller; a late controller still gets the last one.
pub const CURL: Topic<CurlEstimate> = Topic::new("detangle/v1/curl", 4, 1, 2);
/// Motions, controller → arm bridge.
pub const STROKE_COMMAND: Topic<StrokeCommand> = Topic::new("detangle/v2/stroke-command", 8, 0, 1);
/// The arm's state, arm bridge → controller.
pub const ARM_STATE: Topic<ArmState> = Topic::new("detangle/v1/arm-state", 64, 1, 2);
/// The latched STOP, watchdog → arm bridge and controller.
pub const SAFETY: Topic<SafetyState> = Topic::new("detangle/v2/safety", 64, 1, 1);
/// Liveness of every process, for the demo, the tests and (later) the recorder.
pub const HEARTBEAT: Topic<Heartbeat> = Topic::new("detangle/v1/heartbeat", 256, 0, 16);
/// One line per stroke, controller → whoever shows the session; a late
/// subscriber (`detangle status`) gets the latest, which says the session's
/// section and stroke. v3: history 1, where v2 had none; the payload is v2's.
pub const STROKE_REPORT: Topic<StrokeReport> = Topic::new("detangle/v3/stroke-report", 256, 1, 2);

/// Requests to clear a latched STOP, controller (or operator) → watchdog.
pub const CLEAR_REQUEST: Topic<ClearRequest> =
    Topic::new("detangle/v2/clear-request", 16, 0, REQUESTERS);
/// Requests to latch a STOP, operator (`detangle stop`) or arm bridge (a
/// firmware alarm) → watchdog; the sender rings [`REQUEST_EVENT`] after.
pub const STOP_REQUEST: Topic<StopRequest> =
    Topic::new("detangle/v1/stop-request", 16, 0, REQUESTERS);
/// Requests to start or end a session, operator → controller.
pub const SESSION_REQUEST: Topic<SessionRequest> =
    Topic::new("detangle/v1/session-request", 16, 0, REQUESTERS);
/// The sessions' state and the answer to the last request, controller →
/// operator and recorder; a late subscriber gets the latest.
pub const SESSION: Topic<SessionState> = Topic::new("detangle/v1/session", 64, 1, 2);
/// Leases on the running motion, controller → arm bridge.
pub const LEASE: Topic<Lease> = Topic::new("detangle/v1/lease", 16, 1, 1);
/// Every STOP the arm bridge carried out, with its timing.
pub const STOP_REPORT: Topic<StopReport> = Topic::new("detangle/v1/stop-report", 256, 0, 2);
/// Faults for the simulated rig to inject (tests and benchmarks only).
pub const RIG_COMMAND: Topic<RigCommand> = Topic::new("detangle/v3/rig-command", 16, 0, REQUESTERS);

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
    /// How many processes may ring it at once: 1 where a single process
    /// owns it, as with [`Topic::max_publishers`].
    pub max_notifiers: usize,
    /// How many processes may listen at once.
    pub max_listeners: usize,
}

/// Rung by the sensor after every sample it publishes; the watchdog sleeps on it.
pub const FORCE_EVENT: Event = Event {
    name: "detangle/v1/force-event",
    max_notifiers: SERVICE_PORTS,
    max_listeners: SERVICE_PORTS,
};
/// Rung by the watchdog the instant it latches a STOP; the arm bridge's stop thread sleeps on it.
/// Only the watchdog may ring it: a second notifier is refused.
pub const STOP_EVENT: Event = Event {
    name: "detangle/v1/stop-event",
    max_notifiers: 1,
    max_listeners: SERVICE_PORTS,
};
/// Rung after a request to the watchdog ([`STOP_REQUEST`], [`CLEAR_REQUEST`]),
/// so that it answers at once and not only at its next sample (a 10 Hz
/// load cell would leave an operator's stop waiting up to 100 ms).
pub const REQUEST_EVENT: Event = Event {
    name: "detangle/v1/watchdog-request-event",
    max_notifiers: REQUESTERS,
    max_listeners: SERVICE_PORTS,
};
/// The viewers' seats: every process that only looks at the bus
/// (`detangle status`, `check`, the live view) holds one of these listeners
/// while it runs, and none gets on the bus without one. So viewers take at
/// most [`VIEWER_SEATS`] ports of a topic, and however many run at once,
/// the ports beside theirs stay free for the services (a restarted
/// watchdog or arm bridge always finds its own) and for the operator.
pub const VIEWER_SEAT: Event = Event {
    name: "detangle/v1/viewer-seat",
    max_notifiers: 1,
    max_listeners: VIEWER_SEATS,
};
/// The operator's seats, as [`VIEWER_SEAT`], for the commands that send a
/// request (`detangle session`, `stop`, `clear`): viewers filling their
/// own seats never keep an emergency stop off the bus.
pub const OPERATOR_SEAT: Event = Event {
    name: "detangle/v1/operator-seat",
    max_notifiers: 1,
    max_listeners: OPERATOR_SEATS,
};

/// How many viewers may be on the bus at once (see [`VIEWER_SEAT`]).
pub const VIEWER_SEATS: usize = 8;
/// How many operator's commands may be on the bus at once (see [`OPERATOR_SEAT`]).
pub const OPERATOR_SEATS: usize = 4;
/// The ports of one kind the instance's own processes may open on a topic
/// or event, beyond the seats: its services, and a launcher's or a test's
/// observer. The most any topic has is four (the safety state: the arm
/// bridge's stop thread, the controller, the recorder, an observer).
const SERVICE_PORTS: usize = 8;
/// Senders of requests: the services that send them and the operator's seats.
const REQUESTERS: usize = SERVICE_PORTS + OPERATOR_SEATS;
const MAX_SUBSCRIBERS: usize = SERVICE_PORTS + VIEWER_SEATS + OPERATOR_SEATS;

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
        .max_notifiers(event.max_notifiers)
        .max_listeners(event.max_listeners)
        .disable_notifier_created_event()
        .disable_notifier_dropped_event()
        .disable_notifier_dead_event()
        .open_or_create()
        .map_err(failed(format!("event {}", event.name)))
}

/// A notifier on `event`; a single-owner event refuses a second one.
pub fn notifier(node: &Node<Service>, event: &Event) -> Result<Notifier<Service>, IpcError> {
    use iceoryx2::port::notifier::NotifierCreateError;
    let service = open_event(node, event)?;
    create_port(
        node,
        || {
            format!(
                "notifier of {}: all {} notifiers it allows are taken",
                event.name, event.max_notifiers
            )
        },
        |e| *e == NotifierCreateError::ExceedsMaxSupportedNotifiers,
        || service.notifier_builder().create(),
    )
}

/// A seat on the bus, a viewer's or the operator's (see [`VIEWER_SEAT`]):
/// held for as long as its process runs, given back when it is dropped or
/// its process dies.
pub type Seat = Listener<Service>;

/// Why a process found no seat.
#[derive(Debug, thiserror::Error)]
pub enum SeatError {
    /// Every seat of its kind is taken.
    #[error(
        "all {allowed} seats of {seats} are taken (every process of that kind holds one while \
         it runs, so that none takes the ports a restarted service needs): end one and try again"
    )]
    Full {
        /// The seats' event, which names their kind.
        seats: &'static str,
        /// How many there are.
        allowed: usize,
    },
    /// iceoryx2 refused for another reason.
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// Takes one of `seats` ([`VIEWER_SEAT`] or [`OPERATOR_SEAT`]); a dead
/// process's seat is freed first.
pub fn take_seat(node: &Node<Service>, seats: &Event) -> Result<Seat, SeatError> {
    use iceoryx2::port::listener::ListenerCreateError;
    listener(node, seats).map_err(|e| {
        let full = ListenerCreateError::ExceedsMaxSupportedListeners;
        if e.error.downcast_ref::<ListenerCreateError>() == Some(&full) {
            SeatError::Full {
                seats: seats.name,
                allowed: seats.max_listeners,
            }
        } else {
            SeatError::Ipc(e)
        }
    })
}

/// A listener on `event`.
pub fn listener(node: &Node<Service>, event: &Event) -> Result<Listener<Service>, IpcError> {
    use iceoryx2::port::listener::ListenerCreateError;
    let service = open_event(node, event)?;
    create_port(
        node,
        || format!("listener of {}", event.name),
        |e| *e == ListenerCreateError::ExceedsMaxSupportedListeners,
        || service.listener_builder().create(),
    )
}

/// Rings `notifier`, logging instead of failing, as [`send`] does.
pub fn notify(notifier: &Notifier<Service>) {
    if let Err(e) = notifier.notify() {
        tracing::warn!(error = ?e, "notify failed");
    }
}

/// How long a process waits for a dead predecessor's ports to be removed
/// before it calls a full topic taken: removal runs in whichever process
/// first sees the death, and takes it a moment.
const PREDECESSOR_CLEANUP: std::time::Duration = std::time::Duration::from_secs(1);

/// Creates a port with `create`. Where every slot is taken (`full`), as
/// when a killed owner of a single-owner topic is being restarted, dead
/// nodes are removed and the port asked again for up to
/// [`PREDECESSOR_CLEANUP`]; after that the slots are live processes', and
/// the error (`what`) says how many the topic allows.
fn create_port<P, E>(
    node: &Node<Service>,
    what: impl FnOnce() -> String,
    full: impl Fn(&E) -> bool,
    mut create: impl FnMut() -> Result<P, E>,
) -> Result<P, IpcError>
where
    E: std::error::Error + Send + Sync + 'static,
{
    let deadline = std::time::Instant::now() + PREDECESSOR_CLEANUP;
    loop {
        match create() {
            Err(e) if full(&e) && std::time::Instant::now() < deadline => {
                node.try_cleanup_dead_nodes();
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            result => return result.map_err(failed(what())),
        }
    }
}

/// A publisher on `topic`. A single-owner topic refuses a second
/// publisher, and the error says so.
pub fn publisher<T>(
    node: &Node<Service>,
    topic: &Topic<T>,
) -> Result<Publisher<Service, T, ()>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    use iceoryx2::port::publisher::PublisherCreateError;
    let service = open(node, topic)?;
    let what = || match topic.max_publishers {
        1 => format!(
            "publisher of {}: only one process may publish there, and one does",
            topic.name
        ),
        n => format!(
            "publisher of {}: all {n} publishers it allows are taken",
            topic.name
        ),
    };
    create_port(
        node,
        what,
        |e| *e == PublisherCreateError::ExceedsMaxSupportedPublishers,
        || service.publisher_builder().create(),
    )
}

/// A subscriber on `topic` with the topic's full buffer.
pub fn subscriber<T>(
    node: &Node<Service>,
    topic: &Topic<T>,
) -> Result<Subscriber<Service, T, ()>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    use iceoryx2::port::subscriber::SubscriberCreateError;
    let service = open(node, topic)?;
    create_port(
        node,
        || format!("subscriber of {}", topic.name),
        |e| *e == SubscriberCreateError::ExceedsMaxSupportedSubscribers,
        || {
            service
                .subscriber_builder()
                .buffer_size(topic.buffer)
                .create()
        },
    )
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

    #[test]
    fn a_single_owner_topic_refuses_a_second_publisher_and_takes_the_next_owner() {
        let ipc = test_ipc("o");
        let node = node(&ipc, "unit-test").unwrap();
        let owner = publisher(&node, &SAFETY).unwrap();
        let impostor = publisher(&node, &SAFETY).unwrap_err();
        assert!(
            impostor
                .to_string()
                .contains("only one process may publish there"),
            "{impostor}"
        );
        let ringer = notifier(&node, &STOP_EVENT).unwrap();
        assert!(notifier(&node, &STOP_EVENT).is_err());
        drop((owner, ringer));
        let next = publisher(&node, &SAFETY).unwrap();
        drop(next);
        close(&ipc, node);
    }

    #[test]
    fn seats_run_out_at_their_number_and_a_freed_seat_is_taken_again() {
        let ipc = test_ipc("s");
        let node = node(&ipc, "unit-test").unwrap();
        let mut seats: Vec<Seat> = (0..VIEWER_SEATS)
            .map(|_| take_seat(&node, &VIEWER_SEAT).unwrap())
            .collect();
        let full = take_seat(&node, &VIEWER_SEAT).unwrap_err();
        assert!(
            matches!(
                full,
                SeatError::Full {
                    allowed: VIEWER_SEATS,
                    ..
                }
            ),
            "{full}"
        );
        // The operator's seats are apart from the viewers'.
        let operator = take_seat(&node, &OPERATOR_SEAT).unwrap();
        seats.pop();
        seats.push(take_seat(&node, &VIEWER_SEAT).unwrap());
        drop((seats, operator));
        close(&ipc, node);
    }
}
