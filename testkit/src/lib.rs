//! What detangle's tests share, so that each test says only what it checks:
//! a private iceoryx2 instance that never meets another test's and leaves
//! nothing behind ([`Instance`]), a wait bounded by a deadline
//! ([`wait_until`]), and a service run on a thread of the test on the
//! same [`Context`](detangle_shared::process::Context) its own process
//! starts on ([`ServiceThread`]).
//!
//! A dev-dependency only: no service links it.

mod instance;
mod service;
mod wait;

pub use instance::{Instance, unique_prefix};
pub use service::{Run, ServiceThread};
pub use wait::wait_until;
