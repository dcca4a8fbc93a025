//! The watchdog's loop against real iceoryx2: the watchdog runs in a thread
//! of this test process (as it would in its own), while this thread plays
//! the sensor (a node named `detangle-sensor`) and the controller.
//!
//! Every wait here is bounded by seconds; nothing asserts a latency.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use detangle_shared::clock;
use detangle_shared::config::{Config, IpcConfig, WaitMode};
use detangle_shared::ipc::{self, Service};
use detangle_shared::messages::{
    ClearRefusal, ClearRequest, ForceSample, Role, SafetyState, Stamper, StopCause,
};
use detangle_testkit::{Instance, ServiceThread, wait_until};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

const PATIENCE: Duration = Duration::from_secs(5);

/// Runs the whole scenario against a watchdog in `mode`.
pub fn watchdog_latches_clears_and_sees_the_sensor_go(mode: WaitMode, tag: &str) {
    let instance = Instance::new(&format!("wd{tag}"));
    let ipc = IpcConfig {
        wait_mode: mode,
        ..instance.ipc().clone()
    };
    let mut config = Config {
        ipc: ipc.clone(),
        ..Config::default()
    };
    // Long enough that, on a loaded machine, neither a slow test thread nor
    // the sensor leaving is mistaken for staleness.
    config.watchdog.stale_after_ms = 1000.0;
    config.watchdog.release_dwell_ms = 100.0;
    config.validate().unwrap();

    let watchdog = ServiceThread::spawn(Role::Watchdog, config, detangle_watchdog::run);
    scenario(&ipc);
    assert_eq!(watchdog.stop(), Ok(()));
    // SAFETY: the watchdog's thread has ended and the scenario's nodes are dropped.
    let left = unsafe { instance.remove() };
    assert_eq!(left, Vec::<PathBuf>::new());
}

/// The sensor's side: its node and ports.
struct Sensor {
    _node: Node<Service>,
    forces: Publisher<Service, ForceSample, ()>,
    ring: Notifier<Service>,
    stamper: Stamper,
}

impl Sensor {
    fn start(ipc: &IpcConfig) -> Sensor {
        let node = ipc::node(ipc, "detangle-sensor").unwrap();
        Sensor {
            forces: ipc::publisher(&node, &ipc::FORCE).unwrap(),
            ring: ipc::notifier(&node, &ipc::FORCE_EVENT).unwrap(),
            _node: node,
            stamper: Stamper::default(),
        }
    }

    fn send(&mut self, force_n: f64) -> ForceSample {
        let sample = ForceSample::new(self.stamper.stamp(), force_n);
        ipc::send(&self.forces, sample);
        ipc::notify(&self.ring);
        sample
    }

    /// A calm sample, with a little noise so that it never looks stuck.
    fn calm(&mut self) {
        let noise = 0.01 * (self.stamper.sent() % 3) as f64;
        self.send(1.0 + noise);
    }
}

/// The controller's side.
struct Controller {
    _node: Node<Service>,
    safety: Subscriber<Service, SafetyState, ()>,
    clears: Publisher<Service, ClearRequest, ()>,
    stops: Listener<Service>,
    stamper: Stamper,
    last: Option<SafetyState>,
}

impl Controller {
    fn start(ipc: &IpcConfig) -> Controller {
        let node = ipc::node(ipc, "test-controller").unwrap();
        Controller {
            safety: ipc::subscriber(&node, &ipc::SAFETY).unwrap(),
            clears: ipc::publisher(&node, &ipc::CLEAR_REQUEST).unwrap(),
            stops: ipc::listener(&node, &ipc::STOP_EVENT).unwrap(),
            _node: node,
            stamper: Stamper::default(),
            last: None,
        }
    }

    fn ask_to_clear(&mut self) -> u64 {
        let stamp = self.stamper.stamp();
        let request = ClearRequest {
            stamp,
            requester: Role::Controller,
            withdraw: false,
        };
        ipc::send(&self.clears, request);
        stamp.sequence
    }

    /// Every safety state that arrived since the last call.
    fn states(&mut self) -> Vec<SafetyState> {
        let mut states = vec![];
        ipc::drain(&self.safety, |s| states.push(*s));
        self.last = states.last().copied().or(self.last);
        states
    }

    /// Waits for a safety state that satisfies `want`, feeding `meanwhile`
    /// between looks.
    fn wait_for(
        &mut self,
        what: &str,
        mut meanwhile: impl FnMut(),
        want: impl Fn(&SafetyState) -> bool,
    ) -> SafetyState {
        let mut found = None;
        let arrived = wait_until(PATIENCE, || {
            found = self.states().into_iter().find(|s| want(s));
            if found.is_none() {
                meanwhile();
            }
            found.is_some()
        });
        assert!(arrived, "no safety state {what}; last {:?}", self.last);
        found.unwrap()
    }

    /// Asks every 20 ms while `sensor` sends calm samples every millisecond,
    /// until a request is granted; returns the refusals before it.
    fn clear(&mut self, sensor: &mut Sensor) -> Vec<ClearRefusal> {
        let mut refusals = vec![];
        let start = Instant::now();
        let mut asked = None;
        let cleared = wait_until(PATIENCE, || {
            for state in self.states() {
                if Some(state.clear_request) != asked {
                    continue;
                }
                if state.clear_refusal == ClearRefusal::None {
                    assert!(!state.latched, "{state:?}");
                    return true;
                }
                refusals.push(state.clear_refusal);
                asked = None;
            }
            sensor.calm();
            if asked.is_none() && start.elapsed().as_millis() % 20 < 2 {
                asked = Some(self.ask_to_clear());
            }
            false
        });
        assert!(cleared, "never cleared: {refusals:?}");
        refusals
    }

    /// Waits for the stop event; true if it rang.
    fn stop_rang(&self) -> bool {
        let mut rang = 0;
        self.stops
            .timed_wait(|_| rang += 1, PATIENCE)
            .expect("waiting for the stop event");
        rang > 0
    }

    /// Asks once and waits for the answer.
    fn refusal(&mut self) -> ClearRefusal {
        let request = self.ask_to_clear();
        let answer = self.wait_for("answering the clear", || {}, |s| s.clear_request == request);
        answer.clear_refusal
    }
}

fn scenario(ipc: &IpcConfig) {
    let mut controller = Controller::start(ipc);

    // It starts latched, and a request before any sample is refused.
    controller.wait_for(
        "at startup",
        || {},
        |s| s.latched && s.cause == StopCause::Startup,
    );
    let refusal = controller.refusal();
    assert!(
        matches!(refusal, ClearRefusal::SensorGone | ClearRefusal::NoSamples),
        "{refusal:?}"
    );

    // Calm samples from a live sensor: cleared once the dwell has passed.
    let mut sensor = Sensor::start(ipc);
    let refusals = controller.clear(&mut sensor);
    assert!(
        !refusals.contains(&ClearRefusal::NotLatched),
        "{refusals:?}"
    );

    // A sample at F_T: STOP published and the stop event rung.
    let spike = sensor.send(12.0);
    assert!(controller.stop_rang());
    let stop = controller.wait_for("after the spike", || {}, |s| s.latched);
    assert_eq!(stop.cause, StopCause::ForceThreshold);
    assert_eq!(stop.force_n, 12.0);
    assert_eq!(stop.sample_timestamp_ns, spike.stamp.timestamp_ns);
    assert!(clock::now_ns() >= stop.sample_timestamp_ns);
    assert_eq!(controller.refusal(), ClearRefusal::ForceTooHigh);

    // Calm again: cleared again.
    controller.clear(&mut sensor);

    // Nothing changes while calm samples flow, yet the state keeps coming:
    // the periodic publication is the watchdog's heartbeat.
    controller.states();
    let beat = controller.wait_for("while calm", || sensor.calm(), |_| true);
    assert!(!beat.latched, "{beat:?}");

    // The sensor leaves: STOP, and no clear while it is gone.
    drop(sensor);
    assert!(controller.stop_rang());
    controller.wait_for(
        "after the sensor left",
        || {},
        |s| s.latched && s.cause == StopCause::SensorGone,
    );
    assert_eq!(controller.refusal(), ClearRefusal::SensorGone);
    controller.states();
    let beat = controller.wait_for("while the sensor is gone", || {}, |_| true);
    assert_eq!(beat.cause, StopCause::SensorGone);
}
