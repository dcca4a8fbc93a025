//! `detangle-recorder`: writes every session to an MCAP file.
use std::process::ExitCode;

use detangle_shared::messages::Role;

fn main() -> ExitCode {
    detangle_shared::process::main(Role::Recorder, detangle_recorder::run)
}
