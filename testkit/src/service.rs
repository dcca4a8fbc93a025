//! A service on a thread of the test: its `run` on the same
//! [`Context`] its own process starts on ([`Context::open`]), stopped as
//! SIGTERM stops the process, so that a test can watch it over iceoryx2
//! without spawning a binary.

use std::error::Error;
use std::thread::JoinHandle;

use detangle_shared::Config;
use detangle_shared::messages::Role;
use detangle_shared::process::{Context, Shutdown};

/// What a service's library exposes as its main loop (`detangle_rig::run`,
/// `detangle_watchdog::run`, …).
pub type Run = fn(&mut Context) -> Result<(), Box<dyn Error>>;

/// A service running on its own thread until [`ServiceThread::stop`]; a
/// test that fails stops it too, when the thread is dropped, so that its
/// instance can be removed.
#[derive(Debug)]
pub struct ServiceThread {
    shutdown: Shutdown,
    thread: Option<JoinHandle<Result<(), String>>>,
}

impl ServiceThread {
    /// Starts `run` as `role` with `config`, its node named as the
    /// service's own process names it, and its shutdown flag its own (no
    /// signal sets it).
    pub fn spawn(role: Role, config: Config, run: Run) -> ServiceThread {
        let shutdown = Shutdown::unhandled();
        let flag = shutdown.clone();
        let thread = std::thread::Builder::new()
            .name(format!("detangle-{}", role.name()))
            .spawn(move || {
                let mut ctx = Context::open(config, role, flag).map_err(|e| e.to_string())?;
                run(&mut ctx).map_err(|e| e.to_string())
            })
            .expect("a thread for the service");
        ServiceThread {
            shutdown,
            thread: Some(thread),
        }
    }

    /// Asks the service to stop, waits until it has, and returns how its
    /// `run` ended (a panic on its thread is raised again here).
    pub fn stop(mut self) -> Result<(), String> {
        self.shutdown.request();
        let thread = self.thread.take().expect("stopped once");
        thread
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
    }
}

impl Drop for ServiceThread {
    /// Stops a service the test did not stop (it failed first): its node
    /// is gone before the test's instance is dropped.
    fn drop(&mut self) {
        if let Some(thread) = self.thread.take() {
            self.shutdown.request();
            let _ = thread.join();
        }
    }
}
