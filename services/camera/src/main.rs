//! `detangle-camera`: estimates how curly the hair is and publishes R_C.
use detangle_shared::messages::Role;
use std::process::ExitCode;
fn main() -> ExitCode {
    detangle_shared::process::main(Role::Camera, detangle_camera::run)
}
