//! What the crate's tests share.

use std::path::PathBuf;

/// A fresh directory for one test, removed when dropped.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// `detangle-camera-<pid>-<name>` in the temporary directory, empty.
    pub fn new(name: &str) -> TempDir {
        let dir =
            std::env::temp_dir().join(format!("detangle-camera-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
