//! `wigs`: the library of wigs the simulated rig and the experiments can
//! brush, with each wig's true geometry, and the eleven that ship.

use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::{check_name, invalid, range};

/// The wig the live rig brushes unless told otherwise: 200 mm of loose waves.
pub const DEFAULT_WIG: &str = "wavy-200";

/// One wig: a section of hair whose fibres are entwined double helices
/// (section II-A of the paper), with its true geometry, so that experiments
/// can compare what the method does with what the hair is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wig {
    /// What experiments and `rig.wig` call it.
    pub name: String,
    /// Pitch `P` of the helices, millimetres.
    pub pitch_mm: f64,
    /// Curl radius `R` of the helices, millimetres.
    pub radius_mm: f64,
    /// Length `l_0` of the section, millimetres.
    pub length_mm: f64,
    /// Knots: local link that takes several short strokes to work out.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub knots: Vec<Knot>,
}

impl Wig {
    /// The true curl ratio `R_C = R/P`, eq. (1).
    pub fn curl_ratio(&self) -> f64 {
        self.radius_mm / self.pitch_mm
    }

    /// The number of entanglements `q_0 = l_0/P`, eq. (2).
    pub fn entanglements(&self) -> f64 {
        self.length_mm / self.pitch_mm
    }
}

/// A knot in a wig.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Knot {
    /// Height above the free end, as a fraction of the length.
    pub at: f64,
    /// Its extra link, as the length of ordinary hair (a fraction of the
    /// wig) that carries as much.
    pub link: f64,
}

/// The library of wigs, straight to very curly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct WigLibrary(pub Vec<Wig>);

impl WigLibrary {
    /// The wig called `name`.
    pub fn get(&self, name: &str) -> Option<&Wig> {
        self.0.iter().find(|w| w.name == name)
    }

    /// Every wig, in the order the configuration lists them.
    pub fn iter(&self) -> std::slice::Iter<'_, Wig> {
        self.0.iter()
    }

    /// The names, for error messages and listings.
    pub fn names(&self) -> Vec<&str> {
        self.0.iter().map(|w| w.name.as_str()).collect()
    }
}

impl Default for WigLibrary {
    /// Eleven wigs from `R_C` 0.05 to 0.95 and 150 to 600 mm, four with knots.
    fn default() -> Self {
        let wig = |name: &str, pitch_mm, radius_mm, length_mm, knots: &[(f64, f64)]| Wig {
            name: name.to_string(),
            pitch_mm,
            radius_mm,
            length_mm,
            knots: knots.iter().map(|&(at, link)| Knot { at, link }).collect(),
        };
        WigLibrary(vec![
            wig("straight-500", 40.0, 2.0, 500.0, &[]),
            wig("straight-300", 30.0, 3.0, 300.0, &[]),
            wig(DEFAULT_WIG, 25.0, 3.0, 200.0, &[]),
            wig("wavy-knotted-350", 20.0, 4.0, 350.0, &[(0.55, 0.05)]),
            wig("loose-curl-450", 20.0, 6.0, 450.0, &[]),
            wig("curl-bob-150", 12.0, 4.8, 150.0, &[]),
            wig("curly-knotted-300", 14.0, 7.0, 300.0, &[(0.65, 0.03)]),
            wig("curly-600", 12.0, 7.2, 600.0, &[]),
            wig("tight-curl-250", 8.0, 5.6, 250.0, &[(0.2, 0.02)]),
            wig("coily-200", 6.0, 4.8, 200.0, &[]),
            wig("kinky-knotted-150", 5.0, 4.75, 150.0, &[(0.05, 0.01)]),
        ])
    }
}

impl WigLibrary {
    /// Checks the library (for the rig, the experiments and the synthetic
    /// camera, which use it): at least one wig, each with a unique plain name
    /// (names go into CSV files and plots unquoted) and a geometry in range.
    pub(super) fn check(&self) -> Result<(), ConfigError> {
        if self.0.is_empty() {
            return invalid(
                "wigs".into(),
                "[]".into(),
                "must list at least one wig".into(),
            );
        }
        for (i, wig) in self.iter().enumerate() {
            let key = |field: &str| format!("wigs[{i}] ({}).{field}", wig.name);
            check_name(&format!("wigs[{i}].name"), &wig.name)?;
            if self.iter().filter(|w| w.name == wig.name).count() > 1 {
                return invalid(
                    format!("wigs[{i}].name"),
                    format!("{:?}", wig.name),
                    "must be a name no other wig has".into(),
                );
            }
            range(&key("pitch_mm"), wig.pitch_mm, 1.0, 200.0)?;
            range(&key("radius_mm"), wig.radius_mm, 0.0, wig.pitch_mm)?;
            range(&key("length_mm"), wig.length_mm, 50.0, 1000.0)?;
            for (j, knot) in wig.knots.iter().enumerate() {
                range(&key(&format!("knots[{j}].at")), knot.at, 0.0, 1.0)?;
                range(&key(&format!("knots[{j}].link")), knot.link, 0.0, 1.0)?;
            }
        }
        Ok(())
    }
}

/// Why `--wig NAME` (of `detangle demo` or `detangle session start`) was
/// refused.
#[derive(Debug, thiserror::Error)]
pub enum WigError {
    /// The name is not a wig of the configuration's library.
    #[error("--wig {wig}: no such wig; the library has {library}")]
    Unknown {
        /// The name given.
        wig: String,
        /// The library's wigs, comma-separated.
        library: String,
    },
    /// The configuration brushes sections, each hung with its own wig.
    #[error(
        "--wig {wig}: the configuration brushes {count} [[sections]], each with its own wig; \
         leave out --wig or the sections"
    )]
    Sections {
        /// The name given.
        wig: String,
        /// How many sections the configuration has.
        count: usize,
    },
}

impl super::Config {
    /// Hangs the library's wig `name` in the rig: `rig.wig` and the hair's
    /// length `session.hair_length_mm` in one step, since the rig refuses
    /// one without the other (the camera renders that wig too, unless
    /// `camera.synthetic_curl` is set). Nothing changes when it is refused.
    pub fn hang_wig(&mut self, name: &str) -> Result<(), WigError> {
        if !self.sections.is_empty() {
            return Err(WigError::Sections {
                wig: name.to_string(),
                count: self.sections.len(),
            });
        }
        let Some(wig) = self.wigs.get(name) else {
            return Err(WigError::Unknown {
                wig: name.to_string(),
                library: self.wigs.names().join(", "),
            });
        };
        self.session.hair_length_mm = wig.length_mm;
        self.rig.wig = wig.name.clone();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Config, rig_refused};

    #[test]
    fn a_wig_is_hung_with_its_length_and_an_unknown_one_is_named() {
        let mut config = Config::default();
        config.hang_wig("curly-knotted-300").unwrap();
        assert_eq!(
            (config.rig.wig.as_str(), config.session.hair_length_mm),
            ("curly-knotted-300", 300.0)
        );
        config.check_rig().unwrap();
        assert_eq!(config.synthetic_curl(), 0.5);
        let err = config.hang_wig("bald").unwrap_err().to_string();
        assert!(
            err.starts_with(
                "--wig bald: no such wig; the library has straight-500, straight-300, wavy-200,"
            ),
            "{err}"
        );
        assert_eq!(config.rig.wig, "curly-knotted-300", "left as it was");
        config.sections = Config::default().sections();
        let err = config.hang_wig("wavy-200").unwrap_err().to_string();
        assert!(err.contains("brushes 1 [[sections]]"), "{err}");
    }

    #[test]
    fn wig_errors_name_the_wig_and_what_is_allowed() {
        let with = |change: fn(&mut Config)| {
            let mut config = Config::default();
            // A camera that renders no wig of the library: only the rig checks it.
            config.camera.synthetic_curl = Some(0.3);
            change(&mut config);
            config.validate().unwrap();
            config.check_rig().unwrap_err().to_string()
        };
        assert_eq!(
            with(|c| c.wigs.0[2].radius_mm = 30.0),
            "wigs[2] (wavy-200).radius_mm = 30: must be between 0 and 25"
        );
        assert!(
            with(|c| c.wigs.0[1].name = "a,b".into())
                .starts_with("wigs[1].name = \"a,b\": must be")
        );
        assert!(
            with(|c| c.wigs.0[1].name = "wavy-200".into())
                .starts_with("wigs[1].name = \"wavy-200\": must be a name no other wig has")
        );
        assert!(
            with(|c| c.rig.wig = "bald".into())
                .starts_with("rig.wig = \"bald\": must name a wig of the library: straight-500, ")
        );
        assert_eq!(
            with(|c| c.rig.wig = "straight-300".into())
                .split(" (")
                .next()
                .unwrap(),
            "session.hair_length_mm = 200: must be the length of the wig in the rig"
        );
        assert!(
            with(|c| c.wigs.0[3].knots[0].at = 1.5)
                .starts_with("wigs[3] (wavy-knotted-350).knots[0].at = 1.5")
        );
    }

    #[test]
    fn an_empty_library_is_refused() {
        assert_eq!(
            rig_refused("wigs = []\n[camera]\nsynthetic_curl = 0.3\n"),
            "wigs = []: must list at least one wig"
        );
    }
}
