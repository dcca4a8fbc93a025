//! The files a command writes (`--out FILE` of a bench, the fitted
//! calibration, the JSON beside a plot), with one error that names the file.

use std::path::{Path, PathBuf};

use serde::Serialize;

/// Why a requested output file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The figures could not be turned into JSON.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// The file could not be written.
    #[error("writing {}", .path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
}

/// Writes `value` to `path` as indented JSON, so that scripts can read the
/// figures a command printed as a table.
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), OutputError> {
    write_text(path, &serde_json::to_string_pretty(value)?)
}

/// Writes `text` to `path`, replacing what was there.
pub fn write_text(path: &Path, text: &str) -> Result<(), OutputError> {
    std::fs::write(path, text).map_err(|source| OutputError::Write {
        path: path.to_path_buf(),
        source,
    })
}
