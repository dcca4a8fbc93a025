//! Why the rig could not start or had to stop, each error naming the
//! configuration key and the path it was about.

use std::io;
use std::path::PathBuf;

/// Everything that can go wrong in the rig, with the input it concerns.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// A pseudo-terminal could not be opened or set up.
    #[error("{key}: cannot {what} a pseudo-terminal: {source}")]
    Pty {
        /// The configuration key the terminal stands in for (`sensor.port`, `arm.port`).
        key: &'static str,
        /// What was being done (`open`, `set raw mode on`…).
        what: &'static str,
        /// What the OS said.
        source: nix::Error,
    },
    /// Something already sits where a device link should go, and it is not a link.
    #[error("{key} {path}: exists and is not a symlink")]
    NotASymlink {
        /// The configuration key of the path.
        key: &'static str,
        /// The path.
        path: String,
    },
    /// A file operation on a configured path failed.
    #[error("{key} {path}: cannot {what}: {source}")]
    Io {
        /// The configuration key of the path (`arm.port`, `rig.record`…).
        key: &'static str,
        /// The path.
        path: String,
        /// What was being done.
        what: &'static str,
        /// What the OS said.
        source: io::Error,
    },
    /// The GRBL firmware playing the arm (`rig.arm = "grbl-1.1h"`) ended.
    #[error("rig.arm: the GRBL 1.1h firmware exited")]
    FirmwareExited,
    /// The GRBL firmware could not be built or started.
    #[error("rig.arm = \"grbl-1.1h\": {0}")]
    Firmware(#[from] Box<FirmwareError>),
    /// The FR3's simulator (`rig.arm = "franky-sim"`) could not start, or ended.
    #[error("rig.arm = \"franky-sim\": {0}")]
    FrankySim(String),
    /// The real-time loop panicked (its message went to stderr).
    #[error("rig loop panicked")]
    LoopPanicked,
}

/// Why the firmware could not be built or started.
#[derive(Debug, thiserror::Error)]
pub enum FirmwareError {
    /// The source folder is not where it was looked for.
    #[error(
        "GRBL 1.1h source not found at {0}: it belongs in ../shared/peers/grbl-1.1h beside the checkout, or set DETANGLE_GRBL_SOURCE"
    )]
    NoSource(PathBuf),
    /// `make` failed; its output is in the log.
    #[error("building GRBL 1.1h failed ({status}); see {log}")]
    Build {
        /// How make ended.
        status: std::process::ExitStatus,
        /// The build's output.
        log: PathBuf,
    },
    /// A file operation failed.
    #[error("{what} {path}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The path.
        path: PathBuf,
        /// What the OS said.
        source: io::Error,
    },
    /// The firmware's terminal could not be set up.
    #[error(transparent)]
    Pty(#[from] RigError),
    /// The firmware did not say what it should have during setup.
    #[error("GRBL 1.1h firmware: {0}")]
    Dialogue(String),
}
