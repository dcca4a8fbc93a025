//! The one TOML configuration file, a section per service.
//!
//! Every value has a default for the simulated rig, so an empty file (or no
//! file) runs the demo. Every value is checked when it is loaded, and an error
//! names the key, the value and what was allowed, for example
//! `arm.segment_mm = 0: must be between 0.5 and 50`.
//!
//! Each section has a file of its own with its defaults and the check of its
//! own keys; this one holds [`Config`], its loading, and the rules that tie
//! one section to another.

mod arm;
mod camera;
mod check;
mod controller;
mod error;
mod franka;
mod ipc;
mod live;
mod recorder;
mod rig;
mod sections;
mod sensor;
mod session;
mod watchdog;
mod wigs;

use std::path::Path;

use serde::{Deserialize, Serialize};

pub use arm::{ArmConfig, ArmFamily, StopAction};
pub use camera::{CameraConfig, DEFAULT_CALIBRATION, FrameSourceKind, Roi};
pub use controller::{ControllerConfig, Strategy};
pub use error::ConfigError;
pub use franka::FrankaConfig;
pub use ipc::{IpcConfig, MAX_IPC_PATH_BYTES, WaitMode};
pub use live::LiveConfig;
pub use recorder::RecorderConfig;
pub use rig::{LineEnding, RigArm, RigConfig};
pub use sections::{SECTION_SPACING_MM, Section};
pub use sensor::{ForceUnit, SensorConfig, SensorFormat};
pub use session::SessionConfig;
pub use watchdog::{MIN_AUTO_STALE_MS, MIN_RELEASE_DWELL_MS, WatchdogConfig};
pub use wigs::{DEFAULT_WIG, Knot, Wig, WigError, WigLibrary};

use check::{invalid, range};

/// Everything a detangle process can be told, one section per service,
/// and the simulated rig's library of wigs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Where the shared memory lives.
    pub ipc: IpcConfig,
    /// The person and the hair: pain threshold and geometry.
    pub session: SessionConfig,
    /// The load cell.
    pub sensor: SensorConfig,
    /// The curl estimator.
    pub camera: CameraConfig,
    /// Algorithm 1.
    pub controller: ControllerConfig,
    /// The arm bridge.
    pub arm: ArmConfig,
    /// A Franka FR3, for `arm.family = "franka"`.
    pub franka: FrankaConfig,
    /// The independent stop.
    pub watchdog: WatchdogConfig,
    /// The simulated rig.
    pub rig: RigConfig,
    /// The wigs the simulated rig and the experiments can brush.
    pub wigs: WigLibrary,
    /// The session recorder.
    pub recorder: RecorderConfig,
    /// The live view for Foxglove.
    pub live: LiveConfig,
    /// The sections of the head, brushed in turn; empty for one section
    /// of `session.hair_length_mm` at Y 0 with the wig `rig.wig`.
    pub sections: Vec<Section>,
    /// The file it was read from, which every error of its checks names;
    /// not a setting (never read from nor written to TOML).
    #[serde(skip)]
    pub origin: Origin,
}

/// Where a configuration was read from: the file (or what
/// [`Config::parse`] was told the text is), or nothing for the built-in
/// defaults. It is not one of the values: two configurations of the same
/// values are equal whatever they were read from.
#[derive(Debug, Clone, Default)]
pub struct Origin(Option<String>);

impl PartialEq for Origin {
    fn eq(&self, _: &Origin) -> bool {
        true
    }
}

impl Config {
    /// Reads and checks a configuration file; `None` gives the built-in defaults.
    pub fn load(path: Option<&Path>) -> Result<Config, ConfigError> {
        let Some(path) = path else {
            return Ok(Config::default());
        };
        let bytes = std::fs::read(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let text = String::from_utf8(bytes).map_err(|e| ConfigError::NotText {
            path: path.to_path_buf(),
            found: crate::file_start::describe(e.as_bytes()),
        })?;
        Config::parse(&text, &path.display().to_string())
    }

    /// Parses and checks configuration text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let mut config: Config = toml::from_str(text).map_err(|error| ConfigError::Parse {
            origin: origin.to_string(),
            error,
        })?;
        config.origin = Origin(Some(origin.to_string()));
        config.validate()?;
        Ok(config)
    }

    /// The configuration as TOML, as a process started with it would read it.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("every configuration value has a TOML form")
    }

    /// The staleness bound the watchdog enforces, nanoseconds.
    pub fn stale_after_ns(&self) -> u64 {
        let ms = if self.watchdog.stale_after_ms > 0.0 {
            self.watchdog.stale_after_ms
        } else {
            (3000.0 / self.sensor.rate_hz).max(MIN_AUTO_STALE_MS)
        };
        (ms * 1e6) as u64
    }

    /// The wig hanging in the live rig (`rig.wig`), which
    /// [`Config::check_rig`] guarantees is in the library: for the rig and
    /// the experiments only.
    pub fn wig(&self) -> &Wig {
        self.wigs
            .get(&self.rig.wig)
            .expect("check_rig checks that rig.wig names a wig of the library")
    }

    /// The curl `R/P` the synthetic camera renders: `camera.synthetic_curl`
    /// when set, else that of the wig brushed first (the first section's,
    /// which without sections is `rig.wig`), so the first stroke is judged
    /// on the hair the brush will meet. One frame shows one wig: the other
    /// sections take the same estimate unless their `curl_ratio` is set.
    pub fn synthetic_curl(&self) -> f64 {
        self.camera.synthetic_curl.unwrap_or_else(|| {
            let (_, name) = self.rendered_wig();
            name.and_then(|name| self.wigs.get(name))
                .expect("validation checks the synthetic camera's wig is in the library")
                .curl_ratio()
        })
    }

    /// The key and the name of the wig the synthetic camera renders without
    /// `camera.synthetic_curl`: the first section's, else `rig.wig`.
    fn rendered_wig(&self) -> (String, Option<&str>) {
        match self.sections.first() {
            Some(first) => ("sections[0].wig".into(), first.wig.as_deref()),
            None => ("rig.wig".into(), Some(&self.rig.wig)),
        }
    }

    /// The library's wig `name`, which `key` names; an error that lists the
    /// library's names if it is not there or not given.
    fn library_wig(&self, key: String, name: Option<&str>) -> Result<&Wig, ConfigError> {
        name.and_then(|name| self.wigs.get(name))
            .ok_or_else(|| ConfigError::Invalid {
                key,
                value: name.map_or("unset".into(), |name| format!("{name:?}")),
                allowed: format!(
                    "must name a wig of the library: {}",
                    self.wigs.names().join(", ")
                ),
                file: None,
            })
    }

    /// The sections the controller brushes, in order: those configured, or
    /// the one that `session.hair_length_mm` (and, in the rig, `rig.wig`)
    /// describes.
    pub fn sections(&self) -> Vec<Section> {
        if !self.sections.is_empty() {
            return self.sections.clone();
        }
        vec![Section {
            name: "hair".into(),
            y_mm: 0.0,
            length_mm: self.session.hair_length_mm,
            curl_ratio: None,
            wig: Some(self.rig.wig.clone()),
        }]
    }

    /// Checks every value a robot's processes use against its allowed
    /// range: each section's own keys first, then the rules that tie one
    /// section to another. The simulated rig's own rules (its wig, its ADC,
    /// its arm's fastest feed) are [`Config::check_rig`]'s, checked only
    /// where the rig runs; the wig library is checked here only when the
    /// synthetic camera renders one of its wigs.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_values().map_err(|e| self.in_file(e))
    }

    /// `error`, naming the file this configuration was read from, if any.
    fn in_file(&self, mut error: ConfigError) -> ConfigError {
        if let (
            ConfigError::Invalid {
                file: file @ None, ..
            },
            Some(origin),
        ) = (&mut error, &self.origin.0)
        {
            *file = Some(origin.clone());
        }
        error
    }

    /// [`Config::validate`]'s checks, before the error is given the file.
    fn check_values(&self) -> Result<(), ConfigError> {
        self.ipc.check()?;
        self.session.check()?;
        self.recorder.check()?;
        self.live.check()?;
        self.sensor.check()?;
        self.camera.check()?;
        self.controller.check()?;
        self.arm.check()?;
        self.franka.check()?;
        self.watchdog.check()?;
        sections::check(&self.sections)?;

        let (session, sensor) = (&self.session, &self.sensor);
        range(
            "sensor.tare_limit_n",
            sensor.tare_limit_n,
            0.0,
            session.pain_threshold_n / 2.0,
        )?;
        if sensor.range_n <= session.pain_threshold_n {
            return invalid(
                "sensor.range_n".into(),
                sensor.range_n.to_string(),
                format!(
                    "must exceed session.pain_threshold_n ({}), or a painful pull could not be measured",
                    session.pain_threshold_n
                ),
            );
        }
        if self.controller.overshoot_mm > session.free_end_z_mm {
            return invalid(
                "controller.overshoot_mm".into(),
                self.controller.overshoot_mm.to_string(),
                format!(
                    "must not exceed session.free_end_z_mm ({}), or strokes would end below machine zero",
                    session.free_end_z_mm
                ),
            );
        }
        if self.arm.family == ArmFamily::Franka
            && self.franka.collision_force_n >= session.pain_threshold_n
        {
            return invalid(
                "franka.collision_force_n".into(),
                self.franka.collision_force_n.to_string(),
                format!(
                    "must stay below session.pain_threshold_n ({}), or Franka's reflex would not be a second layer under the watchdog",
                    session.pain_threshold_n
                ),
            );
        }
        let period_ms = 1000.0 / self.watchdog.publish_hz;
        if self.arm.watchdog_timeout_ms < 2.0 * period_ms {
            return invalid(
                "arm.watchdog_timeout_ms".into(),
                self.arm.watchdog_timeout_ms.to_string(),
                format!(
                    "must be at least two periods of watchdog.publish_hz ({} ms), or a live watchdog would look dead",
                    2.0 * period_ms
                ),
            );
        }

        if self.camera.source == FrameSourceKind::Synthetic && self.camera.synthetic_curl.is_none()
        {
            self.wigs.check()?;
            let (key, name) = self.rendered_wig();
            self.library_wig(key, name)?;
        }
        Ok(())
    }
}

/// What `text` is refused with, for the tests of each section's messages:
/// after the file's name, which every message starts with.
#[cfg(test)]
fn refused(text: &str) -> String {
    after_the_file(Config::parse(text, "test").unwrap_err())
}

/// What the rig refuses `text` with, a configuration a robot accepts.
#[cfg(test)]
fn rig_refused(text: &str) -> String {
    let config = Config::parse(text, "test").expect("a robot accepts it");
    after_the_file(config.check_rig().unwrap_err())
}

/// `error`'s message after `configuration test: `, which it must start with.
#[cfg(test)]
fn after_the_file(error: ConfigError) -> String {
    let message = error.to_string();
    match message.strip_prefix("configuration test: ") {
        Some(rest) => rest.to_string(),
        None => panic!("{message:?} does not name the file"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_value_out_of_range_names_the_file_it_was_read_from() {
        let path = std::env::temp_dir().join(format!("detangle-range-{}.toml", std::process::id()));
        std::fs::write(&path, "[arm]\nsegment_mm = 0\n").unwrap();
        let err = Config::load(Some(&path)).unwrap_err().to_string();
        assert_eq!(
            err,
            format!(
                "configuration {}: arm.segment_mm = 0: must be between 0.5 and 50",
                path.display()
            )
        );
        // The rig's own rules name it too (a robot accepts this length).
        std::fs::write(&path, "[session]\nhair_length_mm = 250\n").unwrap();
        let config = Config::load(Some(&path)).unwrap();
        let err = config.check_rig().unwrap_err().to_string();
        std::fs::remove_file(&path).unwrap();
        let file = format!(
            "configuration {}: session.hair_length_mm = 250",
            path.display()
        );
        assert!(err.starts_with(&file), "{err}");
        // The built-in defaults come from no file.
        let mut defaults = Config::default();
        defaults.arm.segment_mm = 0.0;
        let err = defaults.validate().unwrap_err().to_string();
        assert!(err.starts_with("arm.segment_mm = 0: "), "{err}");
    }
    use std::collections::BTreeSet;

    #[test]
    fn empty_file_gives_the_defaults() {
        let config = Config::parse("", "test").unwrap();
        assert_eq!(config, Config::default());
    }

    /// Every key a TOML text sets, dotted (`session.hair_length_mm`), with
    /// an array of tables (`wigs`, `sections`) as one key and an empty one
    /// (no sections) as none.
    fn keys(text: &str) -> BTreeSet<String> {
        fn walk(prefix: &str, table: &toml::Table, keys: &mut BTreeSet<String>) {
            for (name, value) in table {
                let key = format!("{prefix}{name}");
                match value {
                    toml::Value::Table(inner) => walk(&format!("{key}."), inner, keys),
                    toml::Value::Array(items) if items.is_empty() => {}
                    _ => {
                        keys.insert(key);
                    }
                }
            }
        }
        let mut keys = BTreeSet::new();
        walk("", &text.parse().unwrap(), &mut keys);
        keys
    }

    /// The keys only the simulated rig reads.
    fn is_the_rigs(key: &str) -> bool {
        key.starts_with("rig.") || key == "wigs"
    }

    #[test]
    fn the_robots_file_is_the_defaults_without_the_rig() {
        let text = include_str!("../../../deploy/detangle.toml");
        let robot = Config::parse(text, "deploy/detangle.toml").unwrap();
        assert_eq!(
            robot,
            Config::default(),
            "a robot's values are the defaults"
        );
        let every = keys(&Config::default().to_toml());
        let robots: BTreeSet<_> = every.iter().filter(|k| !is_the_rigs(k)).cloned().collect();
        assert_eq!(keys(text), robots, "every key but the rig's, and no other");
    }

    #[test]
    fn the_rigs_file_sets_every_key_of_the_rig_to_its_default() {
        let text = include_str!("../../../deploy/rig-model.toml");
        let rig = Config::parse(text, "deploy/rig-model.toml").unwrap();
        rig.check_rig().unwrap();
        assert_eq!(rig, Config::default());
        let rigs: BTreeSet<_> = keys(&Config::default().to_toml())
            .into_iter()
            .filter(|k| is_the_rigs(k))
            .collect();
        assert_eq!(keys(text), rigs, "every key of [rig] and the whole library");
    }

    #[test]
    fn a_robot_brushes_hair_of_any_valid_length_and_the_rig_only_its_wigs() {
        let text = "[session]\nhair_length_mm = 230\n";
        let robot = Config::parse(text, "test").unwrap();
        assert_eq!(robot.sections()[0].length_mm, 230.0);
        assert_eq!(
            rig_refused(text),
            "session.hair_length_mm = 230: must be the length of the wig in the rig (rig.wig = \"wavy-200\" is 200 mm long)"
        );
        assert_eq!(
            refused("[session]\nhair_length_mm = 10\n"),
            "session.hair_length_mm = 10: must be between 20 and 1500"
        );
        // A robot's sections have no wig, and a webcam renders none.
        let head = "[camera]\nsource = \"webcam\"\npath = \"/dev/video0\"\n\
                    [[sections]]\nname = \"left\"\ny_mm = 0.0\nlength_mm = 230.0\n";
        assert_eq!(Config::parse(head, "test").unwrap().sections[0].wig, None);
        assert_eq!(
            rig_refused(head),
            format!(
                "sections[0].wig = unset: must name a wig of the library: {}",
                WigLibrary::default().names().join(", ")
            )
        );
        // The synthetic camera, on a robot as in the rig, needs the wig it renders.
        assert!(
            refused(&head.replace("webcam", "synthetic"))
                .starts_with("sections[0].wig = unset: must name a wig of the library: "),
        );
        let told = head.replace("source = \"webcam\"", "synthetic_curl = 0.3");
        assert_eq!(Config::parse(&told, "test").unwrap().synthetic_curl(), 0.3);
    }

    #[test]
    fn defaults_survive_a_round_trip() {
        let text = Config::default().to_toml();
        assert_eq!(Config::parse(&text, "test").unwrap(), Config::default());
    }

    #[test]
    fn the_synthetic_camera_sees_the_rig_wig_unless_told_another_curl() {
        let mut config = Config::default();
        assert_eq!(config.synthetic_curl(), 3.0 / 25.0, "wavy-200");
        config.rig.wig = "curly-knotted-300".into();
        config.session.hair_length_mm = 300.0;
        assert_eq!(config.synthetic_curl(), 0.5);
        config.sections = vec![Section {
            name: "left".into(),
            y_mm: 0.0,
            length_mm: 250.0,
            curl_ratio: None,
            wig: Some("tight-curl-250".into()),
        }];
        let first = config.synthetic_curl();
        assert!(
            (first - 0.7).abs() < 1e-12,
            "the first section's wig: {first}"
        );
        // An older file that sets the curl keeps it.
        let config = Config::parse("[camera]\nsynthetic_curl = 0.12\n", "test").unwrap();
        assert_eq!(config.camera.synthetic_curl, Some(0.12));
        assert_eq!(config.synthetic_curl(), 0.12);
        assert!(
            refused("[camera]\nsynthetic_curl = 1.5\n")
                .starts_with("camera.synthetic_curl = 1.5: must be between 0 and 1")
        );
    }

    #[test]
    fn unknown_key_is_named() {
        let err = Config::parse("[arm]\nsegmnt_mm = 3\n", "test").unwrap_err();
        assert!(err.to_string().contains("segmnt_mm"), "{err}");
    }

    #[test]
    fn staleness_defaults_to_three_periods_but_at_least_the_floor() {
        let mut config = Config::default();
        config.sensor.rate_hz = 10.0;
        assert_eq!(config.stale_after_ns(), 300_000_000);
        config.sensor.rate_hz = 2000.0;
        assert_eq!(config.stale_after_ns(), 20_000_000);
        config.watchdog.stale_after_ms = 50.0;
        assert_eq!(config.stale_after_ns(), 50_000_000);
    }

    #[test]
    fn missing_file_is_named() {
        let err = Config::load(Some(Path::new("/nonexistent/detangle.toml"))).unwrap_err();
        assert!(
            err.to_string().contains("/nonexistent/detangle.toml"),
            "{err}"
        );
    }

    #[test]
    fn a_file_that_cannot_be_read_or_parsed_is_named_with_the_reason() {
        let err = Config::load(Some(Path::new("/nonexistent/detangle.toml"))).unwrap_err();
        assert_eq!(
            err.to_string(),
            "cannot read configuration /nonexistent/detangle.toml: No such file or directory (os error 2)"
        );
        assert!(std::error::Error::source(&err).is_some());
        let err = Config::parse("[arm]\nsegment_mm = \"far\"\n", "test").unwrap_err();
        let text = err.to_string();
        assert!(
            text.starts_with("configuration test: TOML parse error at line 2"),
            "{text}"
        );
        assert_eq!(text.trim_end(), text);
    }

    #[test]
    fn a_file_that_is_not_text_is_named_with_what_it_starts_with() {
        let path =
            std::env::temp_dir().join(format!("detangle-not-text-{}.toml", std::process::id()));
        std::fs::write(&path, b"\x89MCAP0\r\n\x01\x02").unwrap();
        let err = Config::load(Some(&path)).unwrap_err();
        let _ = std::fs::remove_file(&path);
        assert!(matches!(err, ConfigError::NotText { .. }), "{err:?}");
        assert_eq!(
            err.to_string(),
            format!(
                "configuration {} is not a TOML text file (it starts with the bytes 89 4d 43 41 50 30 0d 0a)",
                path.display()
            )
        );
    }
}
