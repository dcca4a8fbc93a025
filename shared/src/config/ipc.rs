//! `[ipc]`: where iceoryx2 keeps its files, and how the stop path waits.

use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::{check_absolute, check_name, invalid};

/// Where iceoryx2 keeps its files, so that instances never collide.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IpcConfig {
    /// Prefix of every shared-memory file (`/dev/shm/<prefix>…`).
    pub prefix: String,
    /// Directory for iceoryx2's node and service files.
    pub root_path: String,
    /// How the stop path (watchdog, and the arm bridge's stop thread) waits.
    pub wait_mode: WaitMode,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            prefix: "detangle_".into(),
            root_path: "/tmp/detangle/iceoryx2/".into(),
            wait_mode: WaitMode::Event,
        }
    }
}

/// The longest `root_path` and `prefix` together, in bytes. iceoryx2 binds
/// each event listener to a unix socket named `<root_path><prefix><id>.event`
/// with an id of up to 39 digits, and a socket name holds at most 107 bytes:
/// a longer root path fails only when a listener opens, and only for large ids.
pub const MAX_IPC_PATH_BYTES: usize = 107 - 39 - ".event".len();

impl IpcConfig {
    /// A private instance named `prefix`, its files in `/tmp/detangle/<prefix>/`:
    /// for a demo, a benchmark or a test that must not see any other
    /// instance. The root path is short on purpose, so it does not live in
    /// the run's own (possibly deep) directory: with a prefix of up to 23
    /// bytes it stays within [`MAX_IPC_PATH_BYTES`].
    pub fn private(prefix: &str) -> IpcConfig {
        IpcConfig {
            prefix: prefix.into(),
            root_path: format!("/tmp/detangle/{prefix}/"),
            ..IpcConfig::default()
        }
    }

    /// Checks the section's keys: a plain prefix, an absolute root path, and
    /// the two short enough together for iceoryx2's socket names.
    pub(super) fn check(&self) -> Result<(), ConfigError> {
        check_name("ipc.prefix", &self.prefix)?;
        check_absolute("ipc.root_path", &self.root_path)?;
        let ipc_path_bytes = self.root_path.len() + self.prefix.len();
        if ipc_path_bytes > MAX_IPC_PATH_BYTES {
            return invalid(
                "ipc.root_path".into(),
                format!(
                    "{:?} (with ipc.prefix {:?}: {ipc_path_bytes} bytes)",
                    self.root_path, self.prefix
                ),
                format!(
                    "at most {MAX_IPC_PATH_BYTES} bytes with ipc.prefix: iceoryx2 names unix sockets after them, and a socket name has at most 107 bytes"
                ),
            );
        }
        Ok(())
    }
}

/// How a process on the stop path waits for its next message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitMode {
    /// Sleep until an iceoryx2 event (or a deadline) wakes the process.
    Event,
    /// Poll without sleeping: lowest latency, for a core reserved with
    /// `isolcpus` on the robot PC; it burns that core.
    Spin,
}

#[cfg(test)]
mod tests {
    use super::super::{Config, refused};
    use super::*;

    #[test]
    fn a_root_path_too_long_for_a_socket_name_is_refused() {
        let mut config = Config::default();
        config.ipc.root_path = format!("/{}/", "d".repeat(MAX_IPC_PATH_BYTES));
        let err = config.validate().unwrap_err().to_string();
        assert!(err.starts_with("ipc.root_path = "), "{err}");
        assert!(
            err.contains(&format!("at most {MAX_IPC_PATH_BYTES} bytes")),
            "{err}"
        );

        // A private instance with a prefix of up to 23 bytes fits.
        let config = Config {
            ipc: IpcConfig::private(&format!("{}_", "p".repeat(22))),
            ..Config::default()
        };
        config.validate().unwrap();
    }

    #[test]
    fn a_prefix_and_root_path_name_what_is_allowed() {
        assert_eq!(
            refused("[ipc]\nprefix = \"a b\"\n"),
            "ipc.prefix = \"a b\": must be 1 to 32 characters of A-Z, a-z, 0-9, '_', '-' or '.'"
        );
        assert_eq!(
            refused("[ipc]\nroot_path = \"tmp/\"\n"),
            "ipc.root_path = \"tmp/\": must be an absolute directory path ending in '/'"
        );
    }
}
