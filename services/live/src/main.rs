//! `detangle-live`: serves the bus to Foxglove, read-only.
use std::process::ExitCode;

use detangle_shared::messages::Role;

fn main() -> ExitCode {
    detangle_shared::process::main(Role::Live, detangle_live::run)
}
