//! `detangle-rig`: the simulated load cell, arm and hair on pseudo-terminals.
use detangle_shared::messages::Role;
use std::process::ExitCode;
fn main() -> ExitCode {
    detangle_shared::process::main(Role::Rig, detangle_rig::run)
}
