//! The rig's Franka FR3 (`rig.arm = "franky-sim"`): franky-sim's MuJoCo
//! simulator, run with `rig.python` as a child of the rig by
//! `franky_sim.py`, which serves libfranka's protocol at `franka.hostname`
//! to the real arm bridge. The child reports the TCP's position each
//! simulated millisecond; the rig sends back the hair's pull, which the
//! simulator applies at the brush, so that the same pull shows in the
//! load cell and in Franka's wrench estimate.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use detangle_shared::Config;
use nix::fcntl::{FcntlArg, OFlag, fcntl};

use crate::error::RigError;
use crate::motion::Vec3;

/// What `rig.arm = "franky-sim"` runs on, from PyPI: the versions
/// docs/franka.md was measured with.
pub const PACKAGES: &[&str] = &[
    "franky-sim==1.0.4",
    "mujoco==4.2.0",
    "pin==4.1.0",
    "numpy==2.4.6",
];

/// The Python of a virtual environment in `dir` holding [`PACKAGES`],
/// made (with `python3 -m venv` and pip, a minute on a fresh machine) if
/// it does not hold them yet.
pub fn install_python(dir: &Path) -> Result<PathBuf, RigError> {
    let python = dir.join("bin/python");
    let stamp = dir.join("detangle-installed");
    let wanted = PACKAGES.join("\n");
    if std::fs::read_to_string(&stamp).is_ok_and(|s| s == wanted) {
        return Ok(python);
    }
    let failed = |what: &str, output: std::io::Result<std::process::Output>| {
        let why = match output {
            Ok(out) => String::from_utf8_lossy(&out.stderr)
                .lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .unwrap_or("no output")
                .to_string(),
            Err(e) => e.to_string(),
        };
        RigError::FrankySim(format!("{what} in {} failed: {why}", dir.display()))
    };
    let venv = Command::new("python3")
        .arg("-m")
        .arg("venv")
        .arg(dir)
        .output();
    if !venv.as_ref().is_ok_and(|o| o.status.success()) {
        return Err(failed("python3 -m venv", venv));
    }
    let pip = Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
        ])
        .args(PACKAGES)
        .output();
    if !pip.as_ref().is_ok_and(|o| o.status.success()) {
        return Err(failed("pip install franky-sim", pip));
    }
    std::fs::write(&stamp, wanted)
        .map_err(|e| RigError::FrankySim(format!("{}: {e}", stamp.display())))?;
    Ok(python)
}

/// The simulator's source, run as `python -c`.
const SCRIPT: &str = include_str!("franky_sim.py");
/// Longest wait for the simulator to bind the robot's port.
const START_TIMEOUT: Duration = Duration::from_secs(120);
/// Below this speed the brush counts as at rest, millimetres per second.
const REST_MM_PER_S: f64 = 0.5;

/// The running simulator.
#[derive(Debug)]
pub struct FrankySim {
    child: Child,
    stdin: ChildStdin,
    stdout: ChildStdout,
    pending: Vec<u8>,
    origin_m: [f64; 3],
    /// The TCP's newest position, machine millimetres, and its simulated time.
    position: Vec3,
    time_s: f64,
    speed_mm_per_s: f64,
}

impl FrankySim {
    /// Starts the simulator and waits until the robot's port is bound.
    pub fn start(config: &Config) -> Result<FrankySim, RigError> {
        let python = &config.rig.python;
        let failed = |why: String| RigError::FrankySim(why);
        let mut child = Command::new(python)
            .arg("-c")
            .arg(SCRIPT)
            .arg(&config.franka.hostname)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| failed(format!("rig.python {python}: cannot start it: {e}")))?;
        let mut stdout = child.stdout.take().expect("piped");
        let stdin = child.stdin.take().expect("piped");
        let stderr = child.stderr.take().expect("piped");
        fcntl(&stdout, FcntlArg::F_SETFL(OFlag::O_NONBLOCK))
            .map_err(|e| failed(format!("cannot read it without blocking: {e}")))?;
        // The first line comes once the robot's port is bound; an error,
        // an exit or a hang first is a simulator that cannot serve.
        let started = Instant::now();
        let mut pending = Vec::new();
        let mut chunk = [0u8; 4096];
        let first = loop {
            match stdout.read(&mut chunk) {
                Ok(0) => break None,
                Ok(n) => pending.extend_from_slice(&chunk[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(_) => break None,
            }
            if let Some(end) = pending.iter().position(|b| *b == b'\n') {
                let line: Vec<u8> = pending.drain(..=end).collect();
                break Some(String::from_utf8_lossy(&line).trim().to_string());
            }
            if started.elapsed() > START_TIMEOUT || !matches!(child.try_wait(), Ok(None)) {
                break None;
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let Some(first) = first.filter(|l| l.starts_with("ready ")) else {
            let _ = child.kill();
            let _ = child.wait();
            let mut why = String::new();
            let _ = BufReader::new(stderr).read_to_string(&mut why);
            let last = why.lines().rev().find(|l| !l.trim().is_empty()).map_or(
                format!("no word within {} s", START_TIMEOUT.as_secs()),
                str::to_string,
            );
            return Err(failed(format!(
                "rig.python {python} could not run franky-sim ({last}); install it with `pip install franky-sim==1.0.4` (docs/franka.md)"
            )));
        };
        std::thread::Builder::new()
            .name("franky-sim-log".into())
            .spawn(move || {
                for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                    tracing::info!(line, "franky-sim");
                }
            })
            .map_err(|e| failed(format!("cannot start its log thread: {e}")))?;
        tracing::info!(
            hostname = first.trim_start_matches("ready ").trim(),
            "franky-sim ready"
        );
        let mut sim = FrankySim {
            child,
            stdin,
            stdout,
            pending,
            origin_m: config.franka.origin_m,
            position: [0.0; 3],
            time_s: 0.0,
            speed_mm_per_s: 0.0,
        };
        sim.poll();
        Ok(sim)
    }

    /// Reads the positions the simulator sent since the last call.
    pub fn poll(&mut self) {
        let mut chunk = [0u8; 65536];
        while let Ok(n) = self.stdout.read(&mut chunk) {
            if n == 0 {
                break;
            }
            self.pending.extend_from_slice(&chunk[..n]);
        }
        let Some(end) = self.pending.iter().rposition(|b| *b == b'\n') else {
            return;
        };
        let lines: Vec<u8> = self.pending.drain(..=end).collect();
        for line in String::from_utf8_lossy(&lines).lines() {
            let fields: Vec<f64> = line
                .split_whitespace()
                .skip(1)
                .filter_map(|f| f.parse().ok())
                .collect();
            if let ("p", [t, x, y, z]) = (&line[..1.min(line.len())], fields.as_slice()) {
                let position = [
                    (x - self.origin_m[0]) * 1000.0,
                    (y - self.origin_m[1]) * 1000.0,
                    (z - self.origin_m[2]) * 1000.0,
                ];
                let dt = t - self.time_s;
                if dt > 0.0 && self.time_s > 0.0 {
                    self.speed_mm_per_s = distance(position, self.position) / dt;
                }
                self.position = position;
                self.time_s = *t;
            }
        }
    }

    /// The hair's pull on the brush, newtons: it holds the brush back
    /// along the hair, towards the root (up, machine +Z).
    pub fn pull(&mut self, force_n: f64) {
        // A simulator that ended is seen by `is_alive`; a failed write here says nothing more.
        let _ = writeln!(self.stdin, "f 0 0 {force_n:.4}");
    }

    /// The TCP's position, machine millimetres.
    pub fn position(&self) -> Vec3 {
        self.position
    }

    /// The TCP's speed, millimetres per second.
    pub fn speed_mm_per_s(&self) -> f64 {
        self.speed_mm_per_s
    }

    /// True while the brush is at rest.
    pub fn at_rest(&self) -> bool {
        self.speed_mm_per_s < REST_MM_PER_S
    }

    /// True while the simulator runs.
    pub fn is_alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for FrankySim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn distance(a: Vec3, b: Vec3) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn started_with(python: &str) -> String {
        let mut config = Config::default();
        config.rig.python = python.into();
        config.franka.hostname = "127.0.0.253".into();
        FrankySim::start(&config).unwrap_err().to_string()
    }

    #[test]
    fn a_python_without_franky_sim_is_named_with_its_own_error_and_the_fix() {
        let error = started_with("python3");
        assert!(
            error.contains("rig.python python3 could not run franky-sim (ModuleNotFoundError"),
            "{error}"
        );
        assert!(error.contains("pip install franky-sim==1.0.4"), "{error}");
    }

    #[test]
    fn a_python_that_is_not_there_is_named() {
        let error = started_with("/nonexistent/python");
        assert!(
            error.starts_with(
                "rig.arm = \"franky-sim\": rig.python /nonexistent/python: cannot start it"
            ),
            "{error}"
        );
    }
}
