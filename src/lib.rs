//! The operator's side of detangle: starting the processes of a session on
//! the simulated rig, following it, and shutting everything down cleanly;
//! calibrating the load cell; the experiments, reports and benchmarks.
//! Each command of the `detangle` binary is one function here, so the
//! binary only parses its arguments and calls it.
//!
//! The `detangle` binary and the system tests in `tests/` both use this, so
//! the tests run a session exactly as the demo does.

pub mod bench;
pub mod bus;
pub mod calibrate;
pub mod check;
pub mod curl;
pub mod demo;
pub mod experiment;
pub mod fit_k;
pub mod launch;
pub mod operate;
pub mod output;
pub mod report;
pub mod status;
pub mod table;
pub mod vision;
