//! `detangle-controller`: runs Algorithm 1, one stroke at a time.
use std::process::ExitCode;

use detangle_shared::messages::Role;

fn main() -> ExitCode {
    detangle_shared::process::main(Role::Controller, detangle_controller::run)
}
