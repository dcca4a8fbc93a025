//! Why the camera could not produce a curl ratio.
//!
//! One enum for the whole crate, so that `run` and the operator's CLI can
//! match on a cause; every message names the file or the crop it is about.

use std::fmt;
use std::path::PathBuf;

use detangle_shared::messages::PixelRect;

/// Why an image could not be loaded or measured.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The image file does not exist: usually a typo in `camera.path`.
    #[error("camera image {} does not exist", .path.display())]
    Missing {
        /// The file that was asked for.
        path: PathBuf,
    },
    /// The image file exists but could not be read (permissions, a directory…).
    #[error("cannot read camera image {}: {source}", .path.display())]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The file's contents are not an image format this build decodes
    /// (PNG and JPEG are built in), whatever its name says.
    #[error("camera image {} is not a PNG or JPEG image ({found})", .path.display())]
    UnknownFormat {
        /// The file.
        path: PathBuf,
        /// What the file's first bytes look like instead.
        found: String,
    },
    /// The file starts like an image but cannot be decoded: cut short by an
    /// interrupted copy, or damaged.
    #[error("camera image {} is truncated or corrupt: {reason}", .path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What the decoder said.
        reason: String,
    },
    /// No device file at the webcam's path.
    #[error(
        "no webcam at {}: check camera.path and that the camera is plugged in (ls /dev/video*)",
        .path.display()
    )]
    NoWebcam {
        /// The device asked for.
        path: PathBuf,
    },
    /// The webcam exists but cannot be used, or stopped giving frames.
    #[error("webcam {}: {reason}", .path.display())]
    Webcam {
        /// The device.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// The directory to replay has no image in it, or cannot be listed.
    #[error("camera directory {}: {reason}", .path.display())]
    Directory {
        /// The directory.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// The automatic crop found no hair: nothing in the frame stands out
    /// from the backdrop.
    #[error(
        "no hair stands out from the backdrop in the {width}x{height} frame (camera.roi = \"auto\"): is the wig in view and lit, the lens uncovered?"
    )]
    NoHair {
        /// Frame width, pixels.
        width: u32,
        /// Frame height, pixels.
        height: u32,
    },
    /// The source had no frame at all.
    #[error("the camera source gave no frame")]
    NoFrame,
    /// The crop has no pixels, so there is nothing to measure.
    #[error("camera crop {crop} is empty: it must be at least 1x1 pixels")]
    EmptyCrop {
        /// The crop asked for.
        crop: Crop,
    },
    /// The crop reaches past the image's edge.
    #[error("camera crop {crop} lies outside the {width}x{height} image")]
    CropOutside {
        /// The crop asked for.
        crop: Crop,
        /// Image width, pixels.
        width: u32,
        /// Image height, pixels.
        height: u32,
    },
    /// Measuring a named image failed; `source` says why.
    #[error("{input}: {source}")]
    Measuring {
        /// Which image: `camera image PATH` or `synthetic wig of curl C`.
        input: String,
        /// The measurement's own error.
        source: Box<CameraError>,
    },
    /// The crop has no horizontal gradient at all (a flat image, a lens
    /// cap, a blown-out frame), where `Σ|Gy| / Σ|Gx|` means nothing.
    #[error(
        "camera crop {crop} of the {width}x{height} image is flat: it has no horizontal gradient, so the curl ratio is undefined"
    )]
    Flat {
        /// The crop measured.
        crop: Crop,
        /// Image width, pixels.
        width: u32,
        /// Image height, pixels.
        height: u32,
    },
}

/// A [`PixelRect`] that prints as X11 geometry, `WIDTHxHEIGHT+X+Y`, the way
/// an operator would write a crop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Crop(pub PixelRect);

impl fmt::Display for Crop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = self.0;
        write!(f, "{}x{}+{}+{}", r.width, r.height, r.x, r.y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_prints_as_geometry() {
        let crop = Crop(PixelRect {
            x: 100,
            y: 0,
            width: 600,
            height: 10,
        });
        let err = CameraError::CropOutside {
            crop,
            width: 640,
            height: 480,
        };
        assert_eq!(
            err.to_string(),
            "camera crop 600x10+100+0 lies outside the 640x480 image"
        );
    }
}
