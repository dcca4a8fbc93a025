//! `detangle check`: the preflight an operator runs before the first
//! session on a robot, and after any change to its boards or its
//! configuration. It judges the load cell, the GRBL board, the camera and
//! the watchdog's bounds against the configuration, one line per item, and
//! names the setting to change for each failure.
//!
//! It runs with the services stopped, and then opens each device itself
//! (`sensor.port`, `arm.port`, `camera.source`), or with them running, and
//! then reads the bus instead for every device whose service is alive:
//! force samples and the sensor's health, the arm bridge's state, the
//! camera's estimate. Which services run is told by their heartbeats, as
//! `detangle status` tells it, and a device whose service runs is never
//! opened.
//!
//! Each item is a small function returning an [`Item`]; the printers,
//! [`render`] for the text and `serde_json` for `--json`, take them all.

pub mod camera;
pub mod franka;
pub mod grbl;
pub mod loadcell;
pub mod watchdog;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use detangle_shared::Config;
use detangle_shared::config::ArmFamily;
use detangle_shared::messages::Role;
use serde::Serialize;

use crate::bus::{BusError, ConfigSource, INSTALLED_CONFIG};
use crate::status::{self, Heard};

/// Exit code: every item passed.
pub const EXIT_PASSED: u8 = 0;
/// Exit code: at least one item failed (each failure names its setting).
pub const EXIT_FAILED: u8 = 3;

/// How long the load cell is read, or the bus listened to: 20 samples of a
/// 10 Hz board, and two of the camera's republished estimates.
pub const WINDOW: Duration = Duration::from_secs(2);
/// How long check first listens for heartbeats (every 100 ms), to tell
/// which services run.
pub const PRESENCE: Duration = Duration::from_millis(300);

/// What an item is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Device {
    /// The load cell on `sensor.port`.
    LoadCell,
    /// The GRBL board on `arm.port`.
    Grbl,
    /// The Franka FR3 at `franka.hostname`.
    Franka,
    /// The camera `camera.source` names.
    Camera,
    /// The watchdog's bounds.
    Watchdog,
}

impl Device {
    /// How the text names it.
    pub fn name(self) -> &'static str {
        match self {
            Device::LoadCell => "load cell",
            Device::Grbl => "grbl",
            Device::Franka => "franka",
            Device::Camera => "camera",
            Device::Watchdog => "watchdog",
        }
    }
}

/// The setting to change for a failed item.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Fix {
    /// The key (`sensor.rate_hz`), the board's setting (`$10`) or what else
    /// to change.
    pub setting: String,
    /// The value suggested.
    pub value: String,
    /// Why that value.
    pub why: String,
}

/// One item of the check: what was measured, and whether it fits.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Item {
    /// The device it is about.
    pub device: Device,
    /// Its short name (`rate`, `$10`, `hair`…).
    pub name: &'static str,
    /// True when it fits the configuration.
    pub pass: bool,
    /// What was measured or read, in words with units.
    pub measured: String,
    /// For a failure, the setting to change.
    pub fix: Option<Fix>,
}

impl Item {
    /// An item that fits.
    pub fn pass(device: Device, name: &'static str, measured: impl Into<String>) -> Item {
        Item {
            device,
            name,
            pass: true,
            measured: measured.into(),
            fix: None,
        }
    }

    /// An item that does not fit, and what to set `setting` to.
    pub fn fail(
        device: Device,
        name: &'static str,
        measured: impl Into<String>,
        setting: impl Into<String>,
        value: impl Into<String>,
        why: impl Into<String>,
    ) -> Item {
        Item {
            device,
            name,
            pass: false,
            measured: measured.into(),
            fix: Some(Fix {
                setting: setting.into(),
                value: value.into(),
                why: why.into(),
            }),
        }
    }
}

/// Where one device was read from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Source {
    /// The device.
    pub device: Device,
    /// True when its service runs and the bus was read instead of the device.
    pub bus: bool,
    /// What was opened or read, in words.
    pub what: String,
}

/// Everything `detangle check` prints, and its `--json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// The configuration file read; null for the built-in defaults.
    pub config: Option<PathBuf>,
    /// Where each device was read from.
    pub sources: Vec<Source>,
    /// Every item, device by device.
    pub items: Vec<Item>,
    /// True when every item passed.
    pub passed: bool,
}

impl Report {
    /// The exit code the help documents.
    pub fn exit_code(&self) -> u8 {
        if self.passed {
            EXIT_PASSED
        } else {
            EXIT_FAILED
        }
    }
}

/// The services heard on the bus, if an instance runs (`None` when none
/// does): a short listen for heartbeats, then, if a service of a device
/// runs, [`WINDOW`] of its messages.
fn listen(config: &Config, source: &ConfigSource) -> Result<Option<Heard>, BusError> {
    let heard = match status::listen(&config.ipc, &source.describe(), PRESENCE) {
        Ok(heard) => Some(heard),
        Err(BusError::NoInstance { .. }) => return Ok(None),
        Err(e) => return Err(e),
    };
    let devices = [Role::Sensor, Role::Arm, Role::Camera];
    if devices.iter().all(|&role| alive(&heard, role).is_none()) {
        return Ok(heard);
    }
    match status::listen(&config.ipc, &source.describe(), WINDOW) {
        Ok(heard) => Ok(Some(heard)),
        Err(BusError::NoInstance { .. }) => Ok(None),
        Err(e) => Err(e),
    }
}

/// The heartbeat of `role`'s process, if it was heard.
fn alive(heard: &Option<Heard>, role: Role) -> Option<u32> {
    heard
        .as_ref()?
        .heartbeats
        .iter()
        .find(|h| h.role == role)
        .map(|h| h.pid)
}

/// The source line of a device opened because its service does not run.
fn opened(device: Device, role: Role, what: String) -> Source {
    Source {
        device,
        bus: false,
        what: format!("opened {what} (detangle-{} is not running)", role.name()),
    }
}

/// The source line of a device read from the bus.
fn from_bus(device: Device, role: Role, pid: u32) -> Source {
    Source {
        device,
        bus: true,
        what: format!(
            "read from the bus: detangle-{} runs (pid {pid}), so its device is not opened",
            role.name()
        ),
    }
}

/// Checks everything `config` names.
pub fn check(config: &Config, source: &ConfigSource) -> Result<Report, BusError> {
    let heard = listen(config, source)?;
    let mut sources = vec![];
    let mut items = vec![];

    let capture = match alive(&heard, Role::Sensor) {
        Some(pid) => {
            sources.push(from_bus(Device::LoadCell, Role::Sensor, pid));
            let heard = heard.as_ref().expect("a heartbeat was heard");
            Ok(loadcell::Capture::from_bus(heard))
        }
        None => {
            sources.push(opened(
                Device::LoadCell,
                Role::Sensor,
                format!("{} for {} s", config.sensor.port, WINDOW.as_secs_f64()),
            ));
            loadcell::Capture::from_port(&config.sensor, WINDOW)
        }
    };
    match capture {
        Ok(capture) => {
            let format = loadcell::format(&capture, config);
            let recognised = format.pass;
            items.push(format);
            if recognised {
                items.extend(loadcell::items(&capture, config));
                items.extend(watchdog::items(&capture, config));
            }
        }
        Err(item) => items.push(item),
    }

    match alive(&heard, Role::Arm) {
        Some(pid) => {
            sources.push(from_bus(Device::Grbl, Role::Arm, pid));
            items.push(grbl::bridge(heard.as_ref().and_then(|h| h.arm)));
        }
        None if config.arm.family == ArmFamily::Franka => {
            sources.push(opened(
                Device::Franka,
                Role::Arm,
                config.franka.hostname.clone(),
            ));
            items.extend(franka::items(config));
        }
        None => {
            sources.push(opened(Device::Grbl, Role::Arm, config.arm.port.clone()));
            items.extend(grbl::items(&config.arm, config));
        }
    }

    match alive(&heard, Role::Camera) {
        Some(pid) => {
            sources.push(from_bus(Device::Camera, Role::Camera, pid));
            items.push(camera::from_bus(heard.as_ref().and_then(|h| h.curl)));
        }
        None => {
            sources.push(opened(
                Device::Camera,
                Role::Camera,
                camera::describe(&config.camera),
            ));
            items.extend(camera::items(config));
        }
    }

    let passed = items.iter().all(|i| i.pass);
    Ok(Report {
        config: source.path().map(Path::to_path_buf),
        sources,
        items,
        passed,
    })
}

/// The text: where each device was read from, then a line per item.
pub fn render(report: &Report, source: &ConfigSource) -> String {
    let mut out = format!("detangle check: {}\n", source.describe());
    for s in &report.sources {
        out += &format!("{}: {}\n", s.device.name(), s.what);
    }
    for item in &report.items {
        let verdict = if item.pass { "PASS" } else { "FAIL" };
        out += &format!(
            "{verdict}  {:<9}  {:<10}  {}",
            item.device.name(),
            item.name,
            item.measured
        );
        if let Some(fix) = &item.fix {
            out += &format!("  -> set {} = {}: {}", fix.setting, fix.value, fix.why);
        }
        out.push('\n');
    }
    let failed = report.items.iter().filter(|i| !i.pass).count();
    out += &if failed == 0 {
        format!("all {} items passed\n", report.items.len())
    } else {
        format!(
            "{failed} of {} items failed: change the settings named above and run detangle check again\n",
            report.items.len()
        )
    };
    out
}

/// `detangle check`: checks, prints, and gives the exit code.
pub fn run(config: Option<&Path>, json: bool) -> Result<ExitCode, BusError> {
    let source = ConfigSource::choose(config, Path::new(INSTALLED_CONFIG));
    let config = source.load()?;
    let report = check(&config, &source)?;
    if json {
        println!(
            "{}",
            serde_json::to_string(&report).expect("the report is plain data")
        );
    } else {
        print!("{}", render(&report, &source));
    }
    Ok(ExitCode::from(report.exit_code()))
}

/// `value` rounded to `digits` significant digits, for a suggested setting.
pub fn significant(value: f64, digits: i32) -> f64 {
    if value == 0.0 || !value.is_finite() {
        return value;
    }
    let scale = 10f64.powi(digits - 1 - value.abs().log10().floor() as i32);
    (value * scale).round() / scale
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suggestions_are_rounded_to_significant_digits() {
        assert_eq!(significant(98.7, 2), 99.0);
        assert_eq!(significant(10.26, 2), 10.0);
        assert_eq!(significant(1003.0, 2), 1000.0);
        assert_eq!(significant(0.0437, 1), 0.04);
    }

    #[test]
    fn a_failure_prints_its_setting_on_its_line() {
        let report = Report {
            config: None,
            sources: vec![],
            items: vec![
                Item::pass(Device::Grbl, "banner", "Grbl 1.1h"),
                Item::fail(
                    Device::LoadCell,
                    "rate",
                    "10.0 Hz measured, sensor.rate_hz = 1000",
                    "sensor.rate_hz",
                    "10",
                    "the board's rate",
                ),
            ],
            passed: false,
        };
        let text = render(&report, &ConfigSource::Defaults);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[1], "PASS  grbl       banner      Grbl 1.1h");
        assert_eq!(
            lines[2],
            "FAIL  load cell  rate        10.0 Hz measured, sensor.rate_hz = 1000  -> set sensor.rate_hz = 10: the board's rate"
        );
        assert!(lines[3].starts_with("1 of 2 items failed"));
        assert_eq!(report.exit_code(), EXIT_FAILED);
    }
}
