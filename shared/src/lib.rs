//! The contract every detangle process shares: message types, service names,
//! configuration, the monotonic clock, the iceoryx2 plumbing and the paper's
//! model as plain functions.
//!
//! A service depends on this crate and on its own libraries, never on another
//! service, so that what crosses a process boundary is defined exactly once.

pub mod braking;
pub mod clock;
pub mod config;
pub mod file_start;
pub mod grbl;
pub mod ipc;
pub mod log;
pub mod messages;
pub mod model;
pub mod process;
pub mod wire;

pub use config::Config;
