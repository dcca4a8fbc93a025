//! `detangle-arm`: the arm bridge, the only process that talks to the arm.
use detangle_shared::messages::Role;
use std::process::ExitCode;
fn main() -> ExitCode {
    detangle_shared::process::main(Role::Arm, detangle_arm::run)
}
