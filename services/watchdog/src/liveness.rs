//! Whether the sensor process is alive, looked at on a thread of its own.
//!
//! Listing iceoryx2's nodes is a walk through the file system, and cleaning
//! up a dead node waits on each of its ports (up to iceoryx2's creation
//! timeout each): a stall of about 3 s was seen after the sensor was killed.
//! On the decision thread that stall would leave every sample unjudged, so
//! the look happens here, and the decision thread reads only its result.

use std::error::Error;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use detangle_shared::config::IpcConfig;
use detangle_shared::ipc::{self, IpcError, Service};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

/// The liveness thread's own iceoryx2 node.
pub const NODE_NAME: &str = "detangle-watchdog-liveness";

/// Not looked at yet.
const UNKNOWN: u8 = 0;
const ALIVE: u8 = 1;
const GONE: u8 = 2;

/// The running liveness thread and its latest finding.
#[derive(Debug)]
pub struct Liveness {
    found: Arc<AtomicU8>,
    quit: Arc<AtomicBool>,
    handle: JoinHandle<()>,
}

impl Liveness {
    /// Whether the sensor was alive at the latest look; `None` before the
    /// first look ended.
    pub fn alive(&self) -> Option<bool> {
        match self.found.load(Ordering::Acquire) {
            ALIVE => Some(true),
            GONE => Some(false),
            _ => None,
        }
    }

    /// Ends the thread and waits for it (at most one look, which may
    /// include a cleanup).
    pub fn stop(self) {
        self.quit.store(true, Ordering::Release);
        if self.handle.join().is_err() {
            tracing::error!("the liveness thread panicked");
        }
    }
}

/// Starts looking every `every` for a node named `sensor_name` in the
/// instance `ipc`; returns once the thread's node is open.
pub fn spawn(
    ipc: &IpcConfig,
    sensor_name: String,
    every: Duration,
) -> Result<Liveness, Box<dyn Error>> {
    let found = Arc::new(AtomicU8::new(UNKNOWN));
    let quit = Arc::new(AtomicBool::new(false));
    let (ready, started) = mpsc::sync_channel(1);
    let (ipc, thread_found, thread_quit) = (ipc.clone(), found.clone(), quit.clone());
    let handle = std::thread::Builder::new()
        .name("sensor-liveness".into())
        .spawn(move || {
            // iceoryx2 nodes are not `Send`: this thread makes its own.
            let node = match ipc::node(&ipc, NODE_NAME) {
                Ok(node) => node,
                Err(e) => {
                    let _ = ready.send(Err(e));
                    return;
                }
            };
            let _ = ready.send(Ok::<(), IpcError>(()));
            let mut last = None;
            while !thread_quit.load(Ordering::Acquire) {
                let alive = look(&node, &sensor_name);
                thread_found.store(if alive { ALIVE } else { GONE }, Ordering::Release);
                if last != Some(alive) {
                    if alive {
                        tracing::info!("sensor process alive");
                    } else {
                        tracing::warn!("sensor process gone");
                    }
                    last = Some(alive);
                }
                std::thread::sleep(every);
            }
        })?;
    match started.recv() {
        Ok(Ok(())) => Ok(Liveness {
            found,
            quit,
            handle,
        }),
        Ok(Err(e)) => {
            let _ = handle.join();
            Err(e.into())
        }
        Err(_) => {
            let _ = handle.join();
            Err("the liveness thread ended before its node was open".into())
        }
    }
}

/// Whether a node named `sensor_name` is alive in this instance. A dead one
/// is cleaned up, so that a restarted sensor starts clean; that may take
/// seconds, which is why this runs on its own thread.
fn look(node: &Node<Service>, sensor_name: &str) -> bool {
    let (mut alive, mut dead) = (false, false);
    let named = |details: &Option<iceoryx2::node::NodeDetails>| {
        details
            .as_ref()
            .is_some_and(|d| d.name().as_str() == sensor_name)
    };
    let listed = Node::<Service>::list(node.config(), |state| {
        match &state {
            NodeState::Alive(view) if named(view.details()) => alive = true,
            NodeState::Dead(view) if named(view.details()) => dead = true,
            _ => {}
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::warn!(error = ?e, "listing the nodes failed; counting the sensor as gone");
    }
    if dead {
        let cleanup = node.try_cleanup_dead_nodes();
        tracing::info!(
            cleaned = cleanup.cleanups,
            "removed a dead sensor's resources"
        );
    }
    alive
}
