//! The camera's items: a frame from `camera.source`, the hair found in it
//! (`camera.roi`), and the curl the camera would publish, through the
//! camera's own source and [`Estimator`] as `detangle curl` does.

use detangle_camera::{Crop, Estimator, source};
use detangle_shared::Config;
use detangle_shared::config::{CameraConfig, FrameSourceKind};
use detangle_shared::messages::CurlEstimate;

use super::{Device, Item};

/// How the source line names `camera.source`.
pub fn describe(camera: &CameraConfig) -> String {
    match camera.source {
        FrameSourceKind::Synthetic => "the synthetic wig (camera.source = \"synthetic\")".into(),
        FrameSourceKind::File => format!("the image file {}", camera.path),
        FrameSourceKind::Directory => format!("the first image of the directory {}", camera.path),
        FrameSourceKind::Webcam => format!("the webcam {}", camera.path),
    }
}

/// A frame, the hair in it and its curl; each needs the one before.
pub fn items(config: &Config) -> Vec<Item> {
    let frame = source::open(config)
        .and_then(|mut s| s.next_frame()?.ok_or(detangle_camera::CameraError::NoFrame));
    let frame = match frame {
        Ok(frame) => frame,
        Err(e) => {
            return vec![Item::fail(
                Device::Camera,
                "frame",
                e.to_string(),
                "camera.source and camera.path",
                "a webcam, an image or a directory that gives a frame",
                "the curl of the first stroke comes from it",
            )];
        }
    };
    let (width, height) = frame.image.dimensions();
    let mut items = vec![Item::pass(
        Device::Camera,
        "frame",
        format!("{width}x{height} from {}", frame.input),
    )];
    let estimator = Estimator::new(&config.camera);
    match estimator.crop(&frame.image) {
        Ok(Some(crop)) => items.push(Item::pass(
            Device::Camera,
            "hair",
            format!("crop {} (camera.roi = {})", Crop(crop), config.camera.roi),
        )),
        Ok(None) => items.push(Item::pass(
            Device::Camera,
            "hair",
            "the whole frame (camera.roi = full)",
        )),
        Err(e) => {
            items.push(Item::fail(
                Device::Camera,
                "hair",
                e.to_string(),
                "camera.roi",
                "a fixed crop WIDTHxHEIGHT+X+Y around the hair, or the wig lit against a plain backdrop",
                "the curl is measured on the hair alone",
            ));
            return items;
        }
    }
    items.push(match estimator.estimate_frame(&frame) {
        Ok(estimate) => curl(&estimate),
        Err(e) => Item::fail(
            Device::Camera,
            "curl",
            e.to_string(),
            "camera.roi",
            "a crop with hair in it",
            "the gradients of the crop give the curl",
        ),
    });
    items
}

/// The curl item of an estimate.
fn curl(estimate: &CurlEstimate) -> Item {
    Item::pass(
        Device::Camera,
        "curl",
        format!(
            "R/P {:.3} (sum|Gy|/sum|Gx| = {:.3})",
            estimate.curl_ratio,
            estimate.sum_abs_gy / estimate.sum_abs_gx
        ),
    )
}

/// The camera while it runs: its latest estimate on the bus.
pub fn from_bus(estimate: Option<CurlEstimate>) -> Item {
    match estimate {
        Some(estimate) => {
            let mut item = curl(&estimate);
            item.measured = format!(
                "{} of a {}x{} frame, crop {}",
                item.measured,
                estimate.image_width,
                estimate.image_height,
                Crop(estimate.crop)
            );
            item
        }
        None => Item::fail(
            Device::Camera,
            "curl",
            "detangle-camera runs but no estimate came in the window",
            "the camera",
            "what journalctl -u detangle-camera names",
            "the camera publishes its estimate once a second",
        ),
    }
}
