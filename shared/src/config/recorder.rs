//! `[recorder]`: where and how the session recorder writes its MCAP files.

use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::{invalid, range};

/// Where and how the session recorder writes its MCAP files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecorderConfig {
    /// Folder of the recordings, one `session-<unix ms>.mcap` per session.
    pub dir: String,
    /// Longest a message waits in memory before its chunk is written out,
    /// milliseconds: what a recorder killed with SIGKILL can lose.
    pub flush_ms: f64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            dir: "/tmp/detangle/sessions".into(),
            flush_ms: 500.0,
        }
    }
}

impl RecorderConfig {
    /// Checks the section's keys: a folder named, and a flush interval
    /// neither busy nor so long that a killed recorder loses much.
    pub(super) fn check(&self) -> Result<(), ConfigError> {
        if self.dir.is_empty() {
            return invalid(
                "recorder.dir".into(),
                "\"\"".into(),
                "must name a folder for the session recordings".into(),
            );
        }
        range("recorder.flush_ms", self.flush_ms, 10.0, 60_000.0)
    }
}

#[cfg(test)]
mod tests {
    use super::super::refused;

    #[test]
    fn a_recorder_needs_a_folder_and_a_sane_flush() {
        assert_eq!(
            refused("[recorder]\ndir = \"\"\n"),
            "recorder.dir = \"\": must name a folder for the session recordings"
        );
        assert_eq!(
            refused("[recorder]\nflush_ms = 5\n"),
            "recorder.flush_ms = 5: must be between 10 and 60000"
        );
    }
}
