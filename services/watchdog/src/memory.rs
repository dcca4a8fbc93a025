//! What the watchdog keeps across its own restart: that a withdrawal was
//! stopped by a rising pull and the STOP is held for the operator. Without
//! it, a restarted watchdog would give the snagged brush a fresh leave, its
//! ceiling set from the pull of the moment, and each restart would let the
//! pull ratchet about `watchdog.withdraw_rise_n` higher.
//!
//! It is a file in the instance's root path (`/run/detangle` on the robot,
//! a tmpfs kept until reboot), written when the hold begins and removed
//! when the operator's clear ends it. Its contents are for a person; only
//! its presence counts.

use std::path::{Path, PathBuf};

/// The file's name in the root path.
const FILE: &str = "watchdog-withdrawal-stopped";

/// The hold as kept on disk, and the file that keeps it.
#[derive(Debug)]
pub struct Memory {
    path: PathBuf,
    held: bool,
}

impl Memory {
    /// Looks in `root_path` for a hold a predecessor kept.
    pub fn open(root_path: &Path) -> Memory {
        let path = root_path.join(FILE);
        let held = path.exists();
        Memory { path, held }
    }

    /// True when a predecessor left a hold.
    pub fn held(&self) -> bool {
        self.held
    }

    /// Keeps `held` on disk if it changed. A failure is logged, not fatal:
    /// this process still holds the STOP itself; only a restart would forget.
    pub fn keep(&mut self, held: bool) {
        if held == self.held {
            return;
        }
        let result = if held {
            std::fs::write(
                &self.path,
                "A withdrawal was stopped by a rising pull: the STOP is held until a person frees \
                 the brush and the operator clears it (`detangle clear`).\n",
            )
        } else {
            std::fs::remove_file(&self.path)
        };
        match result {
            Ok(()) => self.held = held,
            Err(e) => tracing::error!(
                path = %self.path.display(),
                error = %e,
                "cannot keep the stopped withdrawal on disk: a restart would forget it"
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hold_kept_is_found_by_the_next_watchdog_and_gone_once_ended() {
        let root = std::env::temp_dir().join(format!("dtmemory{}", std::process::id()));
        std::fs::create_dir_all(&root).unwrap();
        let mut memory = Memory::open(&root);
        assert!(!memory.held());
        memory.keep(true);
        assert!(Memory::open(&root).held());
        memory.keep(false);
        assert!(!Memory::open(&root).held());
        std::fs::remove_dir(&root).unwrap();
    }
}
