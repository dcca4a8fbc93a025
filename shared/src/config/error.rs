//! Why a configuration could not be used.
//!
//! One enum for loading and checking alike, so that a caller can tell a
//! missing file from a typo from a value out of range; every message names
//! the file or the key, and a bad value comes with what was allowed.

use std::path::PathBuf;

/// Why a configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read configuration {}: {source}", .path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The file is not text at all (a photo, a recording, random bytes),
    /// so it cannot be TOML: most often the wrong file given to `--config`.
    #[error("configuration {} is not a TOML text file ({found})", .path.display())]
    NotText {
        /// The file.
        path: PathBuf,
        /// What the file starts with instead.
        found: String,
    },
    /// The file is not valid TOML for this configuration (unknown key, wrong type…).
    #[error("configuration {origin}: {}", .error.to_string().trim_end())]
    Parse {
        /// The file, or whatever [`Config::parse`](super::Config::parse) was
        /// told the text is.
        origin: String,
        /// The parser's error, whose message names the key and line. The
        /// message above already quotes it in full, so it is kept here rather
        /// than returned as the `source()`: a caller that prints the whole
        /// chain (the operator CLI's `{:#}`) would print it twice.
        error: toml::de::Error,
    },
    /// A value lies outside what is allowed.
    #[error(
        "{}{key} = {value}: {allowed}",
        .file.as_ref().map(|file| format!("configuration {file}: ")).unwrap_or_default()
    )]
    Invalid {
        /// `section.key`.
        key: String,
        /// The value as written.
        value: String,
        /// What would have been accepted.
        allowed: String,
        /// The file it was read from (or what the text was said to be);
        /// `None` for a value of the built-in defaults or set in code.
        file: Option<String>,
    },
}
