//! `[camera]`: where the curl estimator's frames come from, the part of
//! each it measures, and the calibration from its raw ratio to the curl.

use std::fmt;

use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::{invalid, range};

/// Where the camera's frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FrameSourceKind {
    /// A synthetic wig (no build or CI machine has a webcam): the wig that
    /// hangs in the simulated rig, or of curl `camera.synthetic_curl`.
    Synthetic,
    /// One image file, `camera.path`, measured once.
    File,
    /// Every image of the directory `camera.path`, in name order, one each
    /// `camera.period_s`; the last stays in use.
    Directory,
    /// A V4L2 webcam, `camera.path` (say `/dev/video0`), one frame each `camera.period_s`.
    Webcam,
}

/// Which part of the frame is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Roi {
    /// The whole frame.
    Full,
    /// The bounding box of the hair, found in each frame from where its
    /// gradients are.
    Auto,
    /// A fixed rectangle: `x`, `y`, `width`, `height` in pixels.
    Fixed {
        /// Left edge, pixels.
        x: u32,
        /// Top edge, pixels.
        y: u32,
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
    },
}

impl Roi {
    /// Reads `full`, `auto` or X11 geometry `WIDTHxHEIGHT+X+Y`.
    pub fn parse(text: &str) -> Option<Roi> {
        match text {
            "full" => return Some(Roi::Full),
            "auto" => return Some(Roi::Auto),
            _ => {}
        }
        let (size, offset) = text.split_once('+')?;
        let (width, height) = size.split_once('x')?;
        let (x, y) = offset.split_once('+')?;
        Some(Roi::Fixed {
            x: x.parse().ok()?,
            y: y.parse().ok()?,
            width: width.parse().ok()?,
            height: height.parse().ok()?,
        })
    }
}

impl fmt::Display for Roi {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Roi::Full => f.write_str("full"),
            Roi::Auto => f.write_str("auto"),
            Roi::Fixed {
                x,
                y,
                width,
                height,
            } => write!(f, "{width}x{height}+{x}+{y}"),
        }
    }
}

impl Serialize for Roi {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Roi {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Roi, D::Error> {
        let text = String::deserialize(deserializer)?;
        Roi::parse(&text).ok_or_else(|| {
            serde::de::Error::custom(format!(
                "camera.roi {text:?} is not \"full\", \"auto\" or WIDTHxHEIGHT+X+Y"
            ))
        })
    }
}

/// The camera: where its frames come from, what part it measures, and the
/// calibration from the raw gradient ratio to the curl `R/P`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Where frames come from.
    pub source: FrameSourceKind,
    /// The image file, the directory or the V4L2 device, as `source` says.
    pub path: String,
    /// Curl `R/P` of the synthetic wig rendered when `source` is
    /// `synthetic`, to show the camera another wig than the rig's; unset
    /// (the default), the camera renders the wig that hangs in the rig
    /// ([`crate::Config::synthetic_curl`]), so that what it sees and what
    /// the brush meets agree.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub synthetic_curl: Option<f64>,
    /// Frame size asked of a webcam, pixels (it may give the nearest it has).
    pub width: u32,
    /// Frame height asked of a webcam, pixels.
    pub height: u32,
    /// Time between frames from a directory or a webcam, seconds.
    pub period_s: f64,
    /// The part of each frame measured.
    pub roi: Roi,
    /// Points (raw ratio `Σ|Gy|/Σ|Gx|`, curl `R/P`) of a monotone
    /// calibration, rising in both; between them it is linear, beyond them
    /// flat. Empty: the paper's `min(1, ratio)` is published as it is.
    pub calibration: Vec<[f64; 2]>,
}

/// The calibration `detangle vision-eval` fitted over its 165 synthetic
/// wigs (isotonic, then thinned): the raw ratio of an ideal helix seen from
/// the side is `4 R/P`; blur, noise, perspective and the crop bend it.
pub const DEFAULT_CALIBRATION: [[f64; 2]; 16] = [
    [0.1118, 0.0000],
    [0.4665, 0.1000],
    [0.8653, 0.2000],
    [1.2260, 0.3000],
    [1.5417, 0.4000],
    [1.7829, 0.5000],
    [1.9279, 0.5500],
    [1.9943, 0.6000],
    [2.1787, 0.7000],
    [2.2230, 0.7250],
    [2.3098, 0.7636],
    [2.3665, 0.8000],
    [2.4587, 0.8583],
    [2.5619, 0.9333],
    [2.5833, 0.9500],
    [2.8679, 1.0000],
];

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            source: FrameSourceKind::Synthetic,
            path: String::new(),
            synthetic_curl: None,
            width: 640,
            height: 480,
            period_s: 1.0,
            roi: Roi::Auto,
            calibration: DEFAULT_CALIBRATION.to_vec(),
        }
    }
}

impl CameraConfig {
    /// Checks the camera's keys: a path where the source needs one, a frame
    /// size and period a webcam can give, a non-empty fixed crop, and a
    /// calibration that rises.
    pub(super) fn check(&self) -> Result<(), ConfigError> {
        if let Some(curl) = self.synthetic_curl {
            range("camera.synthetic_curl", curl, 0.0, 1.0)?;
        }
        if self.source != FrameSourceKind::Synthetic && self.path.is_empty() {
            return invalid(
                "camera.path".into(),
                "\"\"".into(),
                format!(
                    "must name the {} to read when camera.source is {:?}",
                    match self.source {
                        FrameSourceKind::File => "image file",
                        FrameSourceKind::Directory => "directory of images",
                        _ => "V4L2 device, such as /dev/video0,",
                    },
                    self.source
                ),
            );
        }
        range("camera.width", f64::from(self.width), 16.0, 7680.0)?;
        range("camera.height", f64::from(self.height), 16.0, 4320.0)?;
        range("camera.period_s", self.period_s, 0.01, 3600.0)?;
        if let Roi::Fixed { width, height, .. } = self.roi
            && (width == 0 || height == 0)
        {
            return invalid(
                "camera.roi".into(),
                self.roi.to_string(),
                "must be at least 1x1 pixels, or \"full\" or \"auto\"".into(),
            );
        }
        if self.calibration.len() == 1 {
            return invalid(
                "camera.calibration".into(),
                format!("{:?}", self.calibration),
                "must have at least two points (or none): one point maps every frame to the same curl".into(),
            );
        }
        for (i, pair) in self.calibration.windows(2).enumerate() {
            let rises = pair[1][0] > pair[0][0] && pair[1][1] >= pair[0][1];
            if !rises {
                return invalid(
                    format!("camera.calibration[{}]", i + 1),
                    format!("{:?}", pair[1]),
                    format!(
                        "must lie above and right of the point before it, {:?}: the calibration is monotone",
                        pair[0]
                    ),
                );
            }
        }
        for (i, [ratio, curl]) in self.calibration.iter().enumerate() {
            range(&format!("camera.calibration[{i}][0]"), *ratio, 0.0, 100.0)?;
            range(&format!("camera.calibration[{i}][1]"), *curl, 0.0, 1.0)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Config, after_the_file};
    use super::*;

    #[test]
    fn camera_errors_name_the_key_and_what_is_allowed() {
        let parse = |text: &str| Config::parse(text, "test").map_err(after_the_file);
        assert_eq!(
            parse("[camera]\nsource = \"webcam\"\n").unwrap_err(),
            "camera.path = \"\": must name the V4L2 device, such as /dev/video0, to read when camera.source is Webcam"
        );
        assert_eq!(
            parse("[camera]\nroi = \"0x10+5+5\"\n").unwrap_err(),
            "camera.roi = 0x10+5+5: must be at least 1x1 pixels, or \"full\" or \"auto\""
        );
        let bad_roi = parse("[camera]\nroi = \"middle\"\n").unwrap_err();
        assert!(
            bad_roi.contains("\"full\", \"auto\" or WIDTHxHEIGHT+X+Y"),
            "{bad_roi}"
        );
        assert_eq!(
            parse("[camera]\ncalibration = [[0.5, 0.1], [0.4, 0.2]]\n").unwrap_err(),
            "camera.calibration[1] = [0.4, 0.2]: must lie above and right of the point before it, [0.5, 0.1]: the calibration is monotone"
        );
        assert!(
            parse("[camera]\ncalibration = [[0.5, 0.1], [0.6, 1.5]]\n")
                .unwrap_err()
                .starts_with("camera.calibration[1][1] = 1.5: must be between 0 and 1")
        );
        assert!(
            parse("[camera]\ncalibration = [[0.5, 0.1]]\n")
                .unwrap_err()
                .starts_with("camera.calibration = [[0.5, 0.1]]: must have at least two points")
        );
        assert!(
            parse("[camera]\nperiod_s = 0\n")
                .unwrap_err()
                .starts_with("camera.period_s = 0")
        );
    }

    #[test]
    fn a_roi_reads_back_as_it_prints() {
        for text in ["full", "auto", "320x200+10+20"] {
            assert_eq!(Roi::parse(text).unwrap().to_string(), text);
        }
        assert_eq!(
            Roi::parse("320x200+10+20"),
            Some(Roi::Fixed {
                x: 10,
                y: 20,
                width: 320,
                height: 200
            })
        );
        for bad in ["", "320x200", "320x200+10", "ax2+1+1", "3x2+1+-1"] {
            assert_eq!(Roi::parse(bad), None, "{bad}");
        }
    }
}
