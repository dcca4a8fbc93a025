//! `detangle-sensor`: reads the load cell and publishes every sample.
use std::process::ExitCode;

use detangle_shared::messages::Role;

fn main() -> ExitCode {
    detangle_shared::process::main(Role::Sensor, detangle_sensor::run)
}
