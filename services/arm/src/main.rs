//! `detangle-arm`: the arm bridge, the only process that talks to the arm:
//! a GRBL board (`detangle_arm`) or a Franka FR3 (`detangle_franka`), as
//! `arm.family` says.
use detangle_shared::config::ArmFamily;
use detangle_shared::messages::Role;
use detangle_shared::process::Context;
use std::error::Error;
use std::process::ExitCode;

fn main() -> ExitCode {
    detangle_shared::process::main(Role::Arm, run)
}

fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    match ctx.config.arm.family {
        ArmFamily::Grbl => detangle_arm::run(ctx),
        ArmFamily::Franka => detangle_franka::run(ctx),
    }
}
