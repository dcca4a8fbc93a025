//! The STOP thread: its own iceoryx2 node, listening to the watchdog and to
//! nothing else, writing the stop byte through the [`StopLink`] the moment a
//! STOP latches or the watchdog falls silent, so that a STOP never waits for
//! the main loop's serial I/O.
//!
//! [`Stopper`] is what the thread does with each safety state and each tick,
//! without iceoryx2; [`spawn`] runs it on its own thread with its own ports.

use std::error::Error;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use detangle_shared::clock;
use detangle_shared::config::{Config, IpcConfig, WaitMode};
use detangle_shared::ipc::{self, IpcError};
use detangle_shared::messages::{SafetyState, Stamper, StopReport};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::FileDescriptorBased;
use nix::errno::Errno;
use nix::poll::{PollFd, PollFlags, ppoll};
use nix::sys::time::TimeSpec;
use std::os::fd::BorrowedFd;
use tracing::{error, info, warn};

use crate::stop::{Change, StopDecider, StopState, Trip, stop_byte};
use crate::stop_link::{StopLink, StopWrite};

/// The stop thread's iceoryx2 node.
pub const NODE_NAME: &str = "detangle-arm-stop";
/// Longest the thread sleeps between looks at the safety state in event
/// mode, and so between two of its heartbeats.
const LONGEST_WAIT: Duration = Duration::from_millis(10);
/// The least time the main loop waits for the stop thread's heartbeat
/// before it counts it as hung: ten of its longest waits, so that a busy
/// machine's scheduling does not end a working bridge.
pub const SHORTEST_STALL: Duration = Duration::from_millis(100);

/// What the stop thread needs from the configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct StopSettings {
    /// The iceoryx2 instance, and whether to sleep on the STOP event or spin.
    pub ipc: IpcConfig,
    /// How long the watchdog may be silent, nanoseconds.
    pub timeout_ns: u64,
    /// The byte that stops the arm.
    pub stop_byte: u8,
}

impl From<&Config> for StopSettings {
    fn from(config: &Config) -> Self {
        StopSettings {
            ipc: config.ipc.clone(),
            timeout_ns: (config.arm.watchdog_timeout_ms * 1e6) as u64,
            stop_byte: stop_byte(config.arm.stop_action),
        }
    }
}

impl StopSettings {
    /// How long the stop thread may make no pass through its loop before
    /// the main loop counts it as hung: twice the watchdog's timeout, and
    /// never less than [`SHORTEST_STALL`].
    pub fn stall_ns(&self) -> u64 {
        (2 * self.timeout_ns).max(SHORTEST_STALL.as_nanos() as u64)
    }
}

/// Acts on the stop decision: writes the stop byte, shares the decision with
/// the main loop, reports and logs each STOP.
pub struct Stopper<'a, R: FnMut(StopReport)> {
    decider: StopDecider,
    link: &'a StopLink,
    stop_byte: u8,
    state: StopState,
    stamper: Stamper,
    report: R,
}

impl<'a, R: FnMut(StopReport)> Stopper<'a, R> {
    /// A stopper writing to `link` and handing each [`StopReport`] to `report`.
    pub fn new(settings: &StopSettings, link: &'a StopLink, report: R) -> Self {
        Stopper {
            decider: StopDecider::new(settings.timeout_ns),
            link,
            stop_byte: settings.stop_byte,
            state: StopState::INITIAL,
            stamper: Stamper::default(),
            report,
        }
    }

    /// A safety state arrived at `now_ns`.
    pub fn on_safety(&mut self, safety: &SafetyState, now_ns: u64) {
        let change = self.decider.on_safety(safety, now_ns);
        self.apply(change);
    }

    /// Time passed; checks the watchdog's heartbeat.
    pub fn on_tick(&mut self, now_ns: u64) {
        let change = self.decider.on_time(now_ns);
        self.apply(change);
    }

    /// How long to wait for the STOP event from `now_ns`: until exactly
    /// the moment the watchdog would count as silent, so that its silence
    /// is noticed when it begins, not up to a wait later; and no longer
    /// than 10 ms, to read its states and beat.
    pub fn wait(&self, now_ns: u64) -> Duration {
        match self.decider.silent_from_ns() {
            Some(silent_ns) if silent_ns > now_ns => {
                Duration::from_nanos(silent_ns - now_ns).min(LONGEST_WAIT)
            }
            _ => LONGEST_WAIT,
        }
    }

    fn apply(&mut self, change: Change) {
        match change {
            Change::Same => {}
            Change::Trip(trip) => self.trip(trip),
            Change::Cause => {
                self.state.cause = self.decider.cause();
                self.state.withdraw = self.decider.withdraw();
                self.link.publish(self.state);
                match self.state.cause {
                    None => info!("STOP released: the watchdog is heard and not latched"),
                    Some(cause) if self.state.withdraw => {
                        info!(
                            cause = cause.describe(),
                            "still stopped; withdrawal allowed"
                        )
                    }
                    Some(cause) => info!(cause = cause.describe(), "still stopped"),
                }
            }
        }
    }

    /// The stop path: the byte first, then everything else.
    fn trip(&mut self, trip: Trip) {
        let written = self.link.write_stop(self.stop_byte);
        self.state = StopState {
            cause: Some(trip.cause),
            count: self.state.count + 1,
            written: matches!(written, StopWrite::Written { .. }),
            tripped: trip.cause,
            withdraw: false,
        };
        self.link.publish(self.state);
        let cause = trip.cause.describe();
        let byte = self.stop_byte;
        match written {
            StopWrite::Written { at_ns } => {
                (self.report)(StopReport {
                    stamp: self.stamper.stamp(),
                    cause: trip.cause,
                    trigger_ns: trip.trigger_ns,
                    latched_ns: trip.latched_ns,
                    received_ns: trip.received_ns,
                    written_ns: at_ns,
                    stop_byte: self.stop_byte,
                });
                // A STOP without a triggering sample (such as the watchdog's start) counts from its latch.
                let from_ns = if trip.trigger_ns > 0 {
                    trip.trigger_ns
                } else {
                    trip.latched_ns
                };
                warn!(
                    cause,
                    stop_byte = format_args!("{byte:#04x}"),
                    latency_us = micros(at_ns.saturating_sub(from_ns)),
                    after_latch_us = micros(at_ns.saturating_sub(trip.latched_ns)),
                    "STOP written to the arm"
                );
            }
            StopWrite::NoLine => {
                warn!(
                    cause,
                    stop_byte = format_args!("{byte:#04x}"),
                    "STOP with no serial line open: nothing to write"
                )
            }
            StopWrite::Failed(e) => {
                error!(cause, stop_byte = format_args!("{byte:#04x}"), error = %e, "cannot write the stop byte")
            }
        }
    }
}

fn micros(ns: u64) -> f64 {
    ns as f64 / 1e3
}

/// The running stop thread.
#[derive(Debug)]
pub struct StopThread {
    handle: JoinHandle<()>,
    quit: Arc<AtomicBool>,
}

impl StopThread {
    /// True once the thread has ended; before [`stop`](Self::stop) that means it failed.
    pub fn is_finished(&self) -> bool {
        self.handle.is_finished()
    }

    /// Ends the thread and waits for it.
    pub fn stop(self) {
        self.quit.store(true, Ordering::SeqCst);
        if self.handle.join().is_err() {
            error!("the stop thread panicked");
        }
    }
}

/// Starts the stop thread and returns once its ports are open, or with the
/// reason they could not be opened.
pub fn spawn(settings: StopSettings, link: Arc<StopLink>) -> Result<StopThread, Box<dyn Error>> {
    let quit = Arc::new(AtomicBool::new(false));
    let thread_quit = quit.clone();
    let (ready, started) = mpsc::sync_channel(1);
    let handle = std::thread::Builder::new()
        .name("arm-stop".into())
        .spawn(move || {
            if let Err(e) = serve(&settings, &link, &thread_quit, &ready) {
                error!(error = %e, "the stop thread failed");
                let _ = ready.send(Err(e));
            }
        })?;
    match started.recv() {
        Ok(Ok(())) => Ok(StopThread { handle, quit }),
        Ok(Err(e)) => {
            let _ = handle.join();
            Err(e.into())
        }
        Err(_) => {
            let _ = handle.join();
            Err("the stop thread ended before its ports were open".into())
        }
    }
}

/// The thread's body: opens its node and ports (iceoryx2 ports are not
/// `Send`, so they are made here), then waits on the watchdog until told to quit.
fn serve(
    settings: &StopSettings,
    link: &StopLink,
    quit: &AtomicBool,
    ready: &mpsc::SyncSender<Result<(), IpcError>>,
) -> Result<(), IpcError> {
    let node = ipc::node(&settings.ipc, NODE_NAME)?;
    let safety = ipc::subscriber(&node, &ipc::SAFETY)?;
    let reports = ipc::publisher(&node, &ipc::STOP_REPORT)?;
    let wakeups = match settings.ipc.wait_mode {
        WaitMode::Event => Some(ipc::listener(&node, &ipc::STOP_EVENT)?),
        WaitMode::Spin => None,
    };
    // Timers fire when asked, not up to the default 50 µs of slack later.
    if let Err(e) = nix::sys::prctl::set_timerslack(1) {
        warn!(error = %e, "cannot tighten the stop thread's timer slack");
    }
    let _ = ready.send(Ok(()));
    info!(wait_mode = ?settings.ipc.wait_mode, timeout_ms = settings.timeout_ns as f64 / 1e6, "stop thread ready");
    let mut stopper = Stopper::new(settings, link, |report| ipc::send(&reports, report));
    while !quit.load(Ordering::SeqCst) {
        link.beat();
        let wait = stopper.wait(clock::now_ns());
        if let Some(listener) = &wakeups
            && let Err(e) = wait_for_event(listener, wait)
        {
            warn!(error = %e, "waiting for the STOP event failed");
            std::thread::sleep(wait);
        }
        let mut arrived = false;
        ipc::drain(&safety, |state| {
            arrived = true;
            stopper.on_safety(state, clock::now_ns());
        });
        stopper.on_tick(clock::now_ns());
        if wakeups.is_none() && !arrived {
            std::hint::spin_loop();
            std::thread::yield_now();
        }
    }
    Ok(())
}

/// Waits on `listener` for the STOP event, for `timeout` to the
/// microsecond, then takes its notifications. iceoryx2's own timed wait
/// (a socket receive timeout) rounds up to the kernel's tick and woke up
/// to 10 ms late; `ppoll` on the listener's descriptor keeps to a
/// high-resolution timer.
fn wait_for_event(listener: &Listener<ipc::Service>, timeout: Duration) -> Result<(), String> {
    // SAFETY: the descriptor is the listener's own, open for as long as
    // `listener`, which outlives this borrow.
    let fd = unsafe { BorrowedFd::borrow_raw(listener.file_descriptor().native_handle()) };
    let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
    match ppoll(&mut fds, Some(TimeSpec::from_duration(timeout)), None) {
        Ok(_) | Err(Errno::EINTR) => {}
        Err(e) => return Err(format!("ppoll on the STOP event's listener: {e}")),
    }
    listener
        .try_wait(|_| {})
        .map(|_| ())
        .map_err(|e| format!("taking the STOP event's notifications: {e:?}"))
}

/// The main loop's watch on the stop thread: the thread's heartbeat
/// ([`StopLink::beats`]) must advance within [`StopSettings::stall_ns`]
/// while the main loop itself keeps running. A main loop that was not
/// running (the whole process frozen, say) starts the count afresh, so
/// that it does not take its own absence for the stop thread's.
#[derive(Debug, Clone)]
pub struct Watch {
    stall_ns: u64,
    beats: u64,
    since_ns: u64,
    last_look_ns: u64,
}

impl Watch {
    /// A watch started at `now_ns` on a thread that has made `beats` passes.
    pub fn new(stall_ns: u64, beats: u64, now_ns: u64) -> Watch {
        Watch {
            stall_ns,
            beats,
            since_ns: now_ns,
            last_look_ns: now_ns,
        }
    }

    /// How long the stop thread may make no pass, nanoseconds.
    pub fn stall_ns(&self) -> u64 {
        self.stall_ns
    }

    /// The main loop looks at `now_ns` and sees `beats`: the nanoseconds
    /// the stop thread has made no pass for, when that exceeds the stall
    /// bound; `None` while it is alive.
    pub fn hung_for(&mut self, beats: u64, now_ns: u64) -> Option<u64> {
        let away = now_ns.saturating_sub(self.last_look_ns) > self.stall_ns / 2;
        self.last_look_ns = now_ns;
        if beats != self.beats || away {
            self.beats = beats;
            self.since_ns = now_ns;
            return None;
        }
        let quiet = now_ns.saturating_sub(self.since_ns);
        (quiet > self.stall_ns).then_some(quiet)
    }
}

#[cfg(test)]
mod tests {
    use std::fs::File;
    use std::io::{self, Read};
    use std::os::fd::OwnedFd;

    use detangle_shared::messages::{ClearRefusal, Stamp, StopCause};

    use super::*;

    const MS: u64 = 1_000_000;

    fn settings() -> StopSettings {
        StopSettings::from(&Config::default())
    }

    fn safety(latched: bool, published_ns: u64) -> SafetyState {
        SafetyState {
            stamp: Stamp {
                timestamp_ns: published_ns,
                sequence: 1,
            },
            latched,
            cause: if latched {
                StopCause::ForceThreshold
            } else {
                StopCause::None
            },
            force_n: 10.1,
            sample_timestamp_ns: published_ns - 300_000,
            clear_request: 0,
            clear_refusal: ClearRefusal::None,
            withdraw_allowed: false,
        }
    }

    #[test]
    fn settings_come_from_the_configuration() {
        let s = settings();
        // Feed hold by default: it cancels a jog as 0x85 does, and holds a board at rest.
        assert_eq!((s.timeout_ns, s.stop_byte), (50 * MS, b'!'));
        assert_eq!(s.stall_ns(), 100 * MS);
    }

    #[test]
    fn the_thread_sleeps_until_exactly_the_watchdogs_silence_begins() {
        let link = StopLink::default();
        let mut stopper = Stopper::new(&settings(), &link, |_| {});
        assert_eq!(
            stopper.wait(0),
            LONGEST_WAIT,
            "never heard: already stopped"
        );
        stopper.on_safety(&safety(false, 1000 * MS), 1002 * MS);
        assert_eq!(stopper.wait(1002 * MS), LONGEST_WAIT);
        // 5 ms and a nanosecond before the silence: not a tenth of the timeout later.
        assert_eq!(stopper.wait(1045 * MS), Duration::from_nanos(5 * MS + 1));
        let at = 1045 * MS + stopper.wait(1045 * MS).as_nanos() as u64;
        stopper.on_tick(at);
        assert_eq!(link.state().cause, Some(StopCause::WatchdogSilent));
        assert_eq!(stopper.wait(at), LONGEST_WAIT);
    }

    #[test]
    fn a_stop_thread_that_makes_no_pass_is_hung_but_a_frozen_main_loop_is_not() {
        let stall = settings().stall_ns();
        let mut watch = Watch::new(stall, 0, 0);
        let mut beats = 0;
        for t in 1..100 {
            beats += 1;
            assert_eq!(watch.hung_for(beats, t * MS), None);
        }
        // The thread stops beating; the main loop looks every millisecond.
        let stuck_at = 99 * MS;
        let mut hung = None;
        for t in 100..400 {
            hung = hung.or(watch.hung_for(beats, t * MS).map(|q| (t * MS, q)));
        }
        let (when, quiet) = hung.expect("hung");
        assert_eq!(when, stuck_at + stall + MS);
        assert_eq!(quiet, stall + MS);
        // The whole process was frozen for a second: the main loop's first
        // look after it does not blame the stop thread.
        let mut watch = Watch::new(stall, 5, 0);
        assert_eq!(watch.hung_for(5, 1000 * MS), None);
        assert_eq!(watch.hung_for(6, 1001 * MS), None);
    }

    #[test]
    fn each_stop_writes_one_byte_shares_the_decision_and_reports_it() {
        let (reader, writer) = io::pipe().unwrap();
        let link = StopLink::default();
        link.attach(File::from(OwnedFd::from(writer)));
        let mut reports = Vec::new();
        let mut stopper = Stopper::new(&settings(), &link, |r| reports.push(r));

        stopper.on_safety(&safety(false, 1000 * MS), 1000 * MS);
        assert_eq!(link.state().cause, None);
        stopper.on_safety(&safety(true, 1010 * MS), 1010 * MS);
        stopper.on_safety(&safety(true, 1020 * MS), 1020 * MS);
        let stopped = link.state();
        assert_eq!(
            stopped,
            StopState {
                cause: Some(StopCause::ForceThreshold),
                count: 1,
                written: true,
                tripped: StopCause::ForceThreshold,
                withdraw: false,
            }
        );
        stopper.on_safety(&safety(false, 1030 * MS), 1030 * MS);
        assert_eq!(link.state().cause, None);
        // The watchdog falls silent.
        stopper.on_tick(1079 * MS);
        assert_eq!(link.state().cause, None);
        stopper.on_tick(1081 * MS);
        assert_eq!(
            link.state(),
            StopState {
                cause: Some(StopCause::WatchdogSilent),
                count: 2,
                written: true,
                tripped: StopCause::WatchdogSilent,
                withdraw: false,
            }
        );
        stopper.on_tick(2000 * MS);

        link.detach();
        let mut bytes = Vec::new();
        (&reader).read_to_end(&mut bytes).unwrap();
        assert_eq!(bytes, [b'!', b'!'], "one byte per STOP");
        assert_eq!(reports.len(), 2);
        let (force, silence) = (reports[0], reports[1]);
        assert_eq!(
            (
                force.cause,
                force.trigger_ns,
                force.latched_ns,
                force.stop_byte
            ),
            (
                StopCause::ForceThreshold,
                1010 * MS - 300_000,
                1010 * MS,
                b'!'
            )
        );
        assert!(force.written_ns > 0);
        assert_eq!(
            (silence.cause, silence.trigger_ns, silence.latched_ns),
            (StopCause::WatchdogSilent, 1080 * MS, 1081 * MS)
        );
        assert_eq!((force.stamp.sequence, silence.stamp.sequence), (1, 2));
    }

    #[test]
    fn a_stop_with_no_line_is_shared_but_not_reported() {
        let link = StopLink::default();
        let mut reports = Vec::new();
        let mut stopper = Stopper::new(&settings(), &link, |r| reports.push(r));
        stopper.on_safety(&safety(false, 1000 * MS), 1000 * MS);
        stopper.on_safety(&safety(true, 1001 * MS), 1001 * MS);
        assert_eq!(
            link.state(),
            StopState {
                cause: Some(StopCause::ForceThreshold),
                count: 1,
                written: false,
                tripped: StopCause::ForceThreshold,
                withdraw: false,
            }
        );
        assert!(reports.is_empty());
    }
}
