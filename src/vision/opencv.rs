//! The OpenCV peer of `detangle bench vision`: a Python process running
//! `opencv_peer.py`, which times OpenCV's Sobel sums of the frames it is
//! sent, so that detangle and OpenCV are measured in the same run, on the
//! same frames, one size after the other.

use std::io::{BufRead as _, BufReader, Write as _};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

use image::GrayImage;
use serde::Deserialize;

use super::VisionError;

/// The peer's program, run as `python -c` so that nothing is installed.
const SCRIPT: &str = include_str!("opencv_peer.py");

/// A running peer.
pub struct OpenCv {
    child: Child,
    input: ChildStdin,
    output: BufReader<ChildStdout>,
    /// `cv2.__version__`.
    pub version: String,
    /// The threads OpenCV runs on (`cv2.getNumThreads()`).
    pub threads: u32,
    /// The file each frame is handed over in.
    frame: PathBuf,
}

/// What the peer says first.
#[derive(Deserialize)]
#[serde(untagged)]
enum Hello {
    Ready { opencv: String, threads: u32 },
    Failed { error: String },
}

/// OpenCV's sums of one frame and its time for each run.
#[derive(Debug, Deserialize)]
pub struct PeerTiming {
    /// `Σ|Gx|`.
    pub sum_x: f64,
    /// `Σ|Gy|`.
    pub sum_y: f64,
    /// Each run, milliseconds.
    pub times_ms: Vec<f64>,
}

impl OpenCv {
    /// Starts the peer in `python`; the error says why OpenCV cannot be
    /// measured (no such Python, no cv2 in it), for the bench to print as
    /// the reason it skips the comparison.
    pub fn start(python: &Path) -> Result<OpenCv, String> {
        let mut child = Command::new(python)
            .args(["-c", SCRIPT])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
        let (Some(input), Some(output)) = (child.stdin.take(), child.stdout.take()) else {
            unreachable!("both pipes were asked for");
        };
        let mut output = BufReader::new(output);
        let hello = read_line(&mut output).and_then(|line| {
            serde_json::from_str::<Hello>(&line).map_err(|e| format!("said {line:?}: {e}"))
        });
        match hello {
            Ok(Hello::Ready { opencv, threads }) => Ok(OpenCv {
                child,
                input,
                output,
                version: opencv,
                threads,
                frame: std::env::temp_dir()
                    .join(format!("detangle-bench-vision-{}.raw", std::process::id())),
            }),
            Ok(Hello::Failed { error }) => {
                let _ = child.wait();
                Err(format!("{} has no OpenCV ({error})", python.display()))
            }
            Err(e) => {
                let _ = child.kill();
                let _ = child.wait();
                Err(format!("{}: {e}", python.display()))
            }
        }
    }

    /// OpenCV's sums of `image` and its time for each of `runs` runs.
    pub fn time(&mut self, image: &GrayImage, runs: usize) -> Result<PeerTiming, VisionError> {
        let failed = |why: String| VisionError::OpenCv(why);
        std::fs::write(&self.frame, image.as_raw())
            .map_err(|e| failed(format!("cannot write {}: {e}", self.frame.display())))?;
        let ask = serde_json::json!({
            "path": self.frame,
            "width": image.width(),
            "height": image.height(),
            "runs": runs,
        });
        writeln!(self.input, "{ask}").map_err(|e| failed(format!("cannot ask it: {e}")))?;
        let line = read_line(&mut self.output).map_err(failed)?;
        serde_json::from_str(&line).map_err(|e| failed(format!("said {line:?}: {e}")))
    }
}

impl Drop for OpenCv {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_file(&self.frame);
    }
}

/// One line from the peer; an error when it has exited.
fn read_line(output: &mut BufReader<ChildStdout>) -> Result<String, String> {
    let mut line = String::new();
    match output.read_line(&mut line) {
        Ok(0) => Err("it exited without a word (its error is above)".into()),
        Ok(_) => Ok(line),
        Err(e) => Err(format!("cannot read it: {e}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_python_that_does_not_exist_is_named_as_the_reason_to_skip() {
        let why = OpenCv::start(Path::new("/nonexistent/python3"))
            .err()
            .unwrap();
        assert!(
            why.starts_with("cannot run /nonexistent/python3: "),
            "{why}"
        );
    }
}
