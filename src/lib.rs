//! The operator's side of detangle: starting the processes of a session on
//! the simulated rig, following it, and shutting everything down cleanly;
//! calibrating the load cell; the benchmarks.
//!
//! The `detangle` binary and the system tests in `tests/` both use this, so
//! the tests run a session exactly as the demo does.
#![deny(missing_docs)]

pub mod bench;
pub mod calibrate;
pub mod firmware_bench;
pub mod fit_k;
pub mod launch;
pub mod report;
pub mod sensor_bench;
pub mod table;
pub mod vision;
