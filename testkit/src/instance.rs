//! A private iceoryx2 instance for one test: a prefix no other test, test
//! binary or earlier run uses, the instance's files, and their removal
//! even when the test fails.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};

use detangle_shared::config::IpcConfig;
use detangle_shared::ipc;

/// Instances made by this process so far, so that two tests of one binary
/// running at once never share a prefix.
static MADE: AtomicU32 = AtomicU32::new(0);

/// A prefix for an instance of this test process alone: `dt`, up to six
/// letters or digits of `tag` (to tell in `/dev/shm` which test it was),
/// the process id and a count: about 20 bytes, within the 23 that
/// [`IpcConfig::private`] allows.
pub fn unique_prefix(tag: &str) -> String {
    let count = MADE.fetch_add(1, Ordering::Relaxed);
    let tag: String = tag
        .chars()
        .filter(char::is_ascii_alphanumeric)
        .take(6)
        .collect();
    format!("dt{tag}{}n{count}_", std::process::id())
}

/// A private iceoryx2 instance ([`IpcConfig::private`] with a
/// [`unique_prefix`]). A test that passes removes it with
/// [`Instance::remove`] and checks what is left; one that fails, with its
/// nodes perhaps still alive on other threads, has its files deleted when
/// the instance is dropped, so that nothing stays in `/dev/shm`.
#[derive(Debug)]
pub struct Instance {
    ipc: IpcConfig,
}

impl Instance {
    /// A new instance, its prefix made from `tag`.
    pub fn new(tag: &str) -> Instance {
        Instance {
            ipc: IpcConfig::private(&unique_prefix(tag)),
        }
    }

    /// The instance's settings, for a test's `Config::ipc`.
    pub fn ipc(&self) -> &IpcConfig {
        &self.ipc
    }

    /// Removes what iceoryx2 keeps of the instance once its last node is
    /// gone ([`ipc::remove_instance`]) and returns the files still in
    /// `/dev/shm`: none, when every node of it was dropped.
    ///
    /// # Safety
    ///
    /// No node of the instance may be alive, in this process or another
    /// (see [`ipc::remove_instance`]).
    pub unsafe fn remove(self) -> Vec<PathBuf> {
        // SAFETY: the caller guarantees that no node uses the instance.
        unsafe { ipc::remove_instance(&self.ipc) }
            .unwrap_or_else(|e| panic!("removing the test's instance: {e}"));
        ipc::shm_files(&self.ipc)
    }
}

impl Drop for Instance {
    /// Deletes whatever the instance still has, files and root path: after
    /// [`Instance::remove`] nothing, after a failed test what its nodes held.
    fn drop(&mut self) {
        for file in ipc::shm_files(&self.ipc) {
            let _ = std::fs::remove_file(file);
        }
        let _ = std::fs::remove_dir_all(&self.ipc.root_path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefixes_differ_and_fit_a_private_instance() {
        let (a, b) = (unique_prefix("session-grbl"), unique_prefix("session-grbl"));
        assert_ne!(a, b);
        assert!(a.starts_with("dtsessio"), "{a}");
        let config = detangle_shared::Config {
            ipc: IpcConfig::private(&unique_prefix("a-very-long-tag")),
            ..detangle_shared::Config::default()
        };
        config.validate().unwrap();
    }
}
