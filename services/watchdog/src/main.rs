//! `detangle-watchdog`: the independent F_T stop.
use std::process::ExitCode;

use detangle_shared::messages::Role;

fn main() -> ExitCode {
    detangle_shared::process::main(Role::Watchdog, detangle_watchdog::run)
}
