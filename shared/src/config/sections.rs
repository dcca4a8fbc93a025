//! `[[sections]]`: the locks of a head, brushed in turn, each at its own
//! place along the arm's Y axis.

use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::{check_name, invalid, range};

/// One section of a head: a lock of hair the controller brushes on its own,
/// at its own place along the arm's Y axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Section {
    /// What logs and reports call it.
    pub name: String,
    /// Where along the arm's Y axis it hangs, millimetres.
    pub y_mm: f64,
    /// Its length `l_0`, millimetres.
    pub length_mm: f64,
    /// Its curl ratio where known; otherwise the camera's estimate is used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curl_ratio: Option<f64>,
    /// For the simulated rig only: the wig of the library that hangs there
    /// (its length must be `length_mm`); a robot's sections leave it out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wig: Option<String>,
}

/// The Y positions of neighbouring sections are at least this far apart,
/// millimetres, so the brush in one touches no other.
pub const SECTION_SPACING_MM: f64 = 40.0;

/// Checks the sections' keys: each a plain, unique name, a place and a
/// length in range, and far enough from every other that one brush touches
/// one lock (each section's wig is checked against the library by
/// `Config::check_rig`, when the rig runs).
pub(super) fn check(sections: &[Section]) -> Result<(), ConfigError> {
    for (i, section) in sections.iter().enumerate() {
        let key = |field: &str| format!("sections[{i}].{field}");
        check_name(&key("name"), &section.name)?;
        range(&key("y_mm"), section.y_mm, 0.0, 1000.0)?;
        range(&key("length_mm"), section.length_mm, 20.0, 1500.0)?;
        if let Some(curl) = section.curl_ratio {
            range(&key("curl_ratio"), curl, 0.0, 1.0)?;
        }
        if sections[..i].iter().any(|s| s.name == section.name) {
            return invalid(
                key("name"),
                format!("{:?}", section.name),
                "must differ from every other section's".into(),
            );
        }
        if let Some(near) = sections[..i]
            .iter()
            .find(|s| (s.y_mm - section.y_mm).abs() < SECTION_SPACING_MM)
        {
            return invalid(
                key("y_mm"),
                section.y_mm.to_string(),
                format!(
                    "must be at least {SECTION_SPACING_MM} mm from section {:?} at {}",
                    near.name, near.y_mm
                ),
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::wigs::DEFAULT_WIG;
    use super::super::{Config, refused, rig_refused};

    #[test]
    fn sections_are_checked_and_default_to_the_one_hair() {
        let config = Config::default();
        let one = config.sections();
        assert_eq!(one.len(), 1);
        assert_eq!(
            (one[0].length_mm, one[0].wig.as_deref()),
            (200.0, Some(DEFAULT_WIG))
        );
        let text = "[[sections]]\nname = \"left\"\ny_mm = 0.0\nlength_mm = 300.0\nwig = \"straight-300\"\n\
                    [[sections]]\nname = \"right\"\ny_mm = 20.0\nlength_mm = 200.0\ncurl_ratio = 0.4\nwig = \"wavy-200\"\n";
        let err = refused(text);
        assert!(
            err.starts_with("sections[1].y_mm = 20: must be at least 40 mm"),
            "{err}"
        );
        let err = rig_refused(&text.replace("20.0", "90.0").replace("300.0", "310.0"));
        assert!(
            err.starts_with("sections[0].length_mm = 310: must be the length of its wig"),
            "{err}"
        );
        let config = Config::parse(&text.replace("20.0", "90.0"), "test").unwrap();
        assert_eq!(config.sections()[1].curl_ratio, Some(0.4));
    }

    #[test]
    fn in_the_rig_or_the_synthetic_camera_a_section_must_name_a_wig_of_the_library() {
        let bald = "[[sections]]\nname = \"left\"\ny_mm = 0.0\nlength_mm = 200.0\nwig = \"bald\"\n";
        let message = "sections[0].wig = \"bald\": must name a wig of the library: straight-500, ";
        let err = refused(bald);
        assert!(err.starts_with(message), "the camera renders it: {err}");
        let err = rig_refused(&format!("[camera]\nsynthetic_curl = 0.3\n{bald}"));
        assert!(err.starts_with(message), "the rig hangs it: {err}");
    }
}
