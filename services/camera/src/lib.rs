//! The camera service: judges how curly the hair is from one image (eq. 5
//! of Hughes et al. 2021) and publishes the curl ratio `R_C` for the
//! controller, which picks the first stroke's length from it (eq. 3).
//!
//! The image is a file named in `camera.image` or, when none is given, a
//! synthetic wig of curl `camera.synthetic_curl` (no build or CI machine has
//! a webcam). Everything but [`run`] is plain code without IPC.
#![deny(missing_docs)]

pub mod curl;
pub mod error;
pub mod file;
pub mod synthetic;

use std::error::Error;
use std::path::Path;
use std::time::{Duration, Instant};

use detangle_shared::config::CameraConfig;
use detangle_shared::ipc;
use detangle_shared::messages::{CurlEstimate, Stamper};
use detangle_shared::process::Context;
use iceoryx2::port::update_connections::UpdateConnections;
use image::GrayImage;

pub use curl::measure;
pub use error::{CameraError, Crop};
pub use file::load;
pub use synthetic::WigImage;

/// How often the same estimate is published again, so that a subscriber
/// that missed the history still gets it and sees the camera is alive.
pub const REPUBLISH_PERIOD: Duration = Duration::from_secs(1);

/// How long the main loop sleeps between heartbeats and connection updates.
const POLL: Duration = Duration::from_millis(10);

/// The frame the configuration points at, with a name for it: the image
/// file in `camera.image`, or the synthetic wig of curl
/// `camera.synthetic_curl` (rendered the same each time, so the session
/// recorder keeps the very frame the estimate came from).
pub fn frame(camera: &CameraConfig) -> Result<(GrayImage, String), CameraError> {
    Ok(if camera.image.is_empty() {
        let wig = WigImage {
            curl: camera.synthetic_curl,
            ..WigImage::default()
        };
        (
            wig.render(),
            format!("synthetic wig of curl {}", camera.synthetic_curl),
        )
    } else {
        (
            load(Path::new(&camera.image))?,
            format!("camera image {}", camera.image),
        )
    })
}

/// Measures the hair the configuration points at: the image file in
/// `camera.image`, or the synthetic wig of curl `camera.synthetic_curl`.
///
/// Returns the measurement and a name for its input, for the log. A failure
/// to measure is wrapped in [`CameraError::Measuring`] so the message says
/// which image it was.
pub fn estimate(camera: &CameraConfig) -> Result<(CurlEstimate, String), CameraError> {
    let (image, input) = frame(camera)?;
    match measure(&image, None) {
        Ok(measurement) => Ok((measurement, input)),
        Err(source) => Err(CameraError::Measuring {
            input,
            source: Box::new(source),
        }),
    }
}

/// The camera process: measures once, publishes the estimate on
/// [`ipc::CURL`] (history 1, so a controller that starts later still gets
/// it), then heartbeats and republishes it every [`REPUBLISH_PERIOD`] until
/// shutdown.
///
/// The heartbeat starts only after the first estimate is out: it is how the
/// demo knows the camera is ready. A bad image fails before anything is
/// published.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    let (measurement, input) = estimate(&ctx.config.camera)?;
    let publisher = ipc::publisher(&ctx.node, &ipc::CURL)?;
    tracing::info!(
        input = %input,
        curl_ratio = measurement.curl_ratio,
        sum_abs_gx = measurement.sum_abs_gx,
        sum_abs_gy = measurement.sum_abs_gy,
        width = measurement.image_width,
        height = measurement.image_height,
        crop = %Crop(measurement.crop),
        "curl estimated"
    );
    let mut stamper = Stamper::default();
    ipc::send(
        &publisher,
        CurlEstimate {
            stamp: stamper.stamp(),
            ..measurement
        },
    );
    let mut last_sent = Instant::now();
    while !ctx.shutdown.requested() {
        ctx.heartbeat.tick();
        if let Err(e) = publisher.update_connections() {
            tracing::warn!(error = ?e, "updating connections failed");
        }
        std::thread::sleep(POLL);
        if last_sent.elapsed() >= REPUBLISH_PERIOD {
            ipc::send(
                &publisher,
                CurlEstimate {
                    stamp: stamper.stamp(),
                    ..measurement
                },
            );
            last_sent = Instant::now();
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::config::{Config, IpcConfig};
    use detangle_shared::messages::Role;
    use detangle_shared::process::{HeartbeatSender, Shutdown};

    #[test]
    fn the_default_configuration_measures_the_synthetic_wig() {
        let camera = CameraConfig::default();
        let (m, input) = estimate(&camera).unwrap();
        assert_eq!((m.image_width, m.image_height), (640, 480));
        assert!(m.curl_ratio > 0.0 && m.curl_ratio <= 1.0, "{m:?}");
        assert!(input.contains("synthetic"), "{input}");
    }

    #[test]
    fn a_configured_image_that_is_missing_is_named() {
        let camera = CameraConfig {
            image: "/nonexistent/wig.png".into(),
            ..CameraConfig::default()
        };
        let err = estimate(&camera).unwrap_err();
        assert_eq!(
            err.to_string(),
            "camera image /nonexistent/wig.png does not exist"
        );
    }

    #[test]
    fn a_flat_image_file_names_the_file() {
        let path =
            std::env::temp_dir().join(format!("detangle-camera-{}-flat.png", std::process::id()));
        image::GrayImage::from_pixel(8, 8, image::Luma([90]))
            .save(&path)
            .unwrap();
        let camera = CameraConfig {
            image: path.display().to_string(),
            ..CameraConfig::default()
        };
        let err = estimate(&camera).unwrap_err();
        std::fs::remove_file(&path).unwrap();
        let text = err.to_string();
        assert!(
            text.starts_with(&format!("camera image {}: ", path.display())),
            "{text}"
        );
        assert!(text.contains("is flat"), "{text}");
    }

    #[test]
    fn run_publishes_then_heartbeats_until_shutdown() {
        let ipc = IpcConfig::private(&format!("dtcam{}_", std::process::id()));
        let instance = ipc.clone();
        let node = ipc::node(&ipc, "camera-under-test").unwrap();
        let heartbeat = HeartbeatSender::new(&node, Role::Camera).unwrap();
        let mut config = Config {
            ipc: ipc.clone(),
            ..Config::default()
        };
        config.camera.image = "/nonexistent/wig.png".into();
        let mut ctx = Context {
            config,
            node,
            shutdown: Shutdown::install().unwrap(),
            heartbeat,
        };

        let err = run(&mut ctx).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/wig.png"), "{err}");
        let probe = ipc::subscriber(&ctx.node, &ipc::CURL).unwrap();
        let mut early = 0;
        ipc::drain(&probe, |_| early += 1);
        assert_eq!(early, 0, "nothing may be published for a bad image");
        drop(probe);

        ctx.config.camera.image.clear();
        ctx.config.camera.synthetic_curl = 0.1;
        let shutdown = ctx.shutdown.clone();
        let listener = std::thread::spawn(move || {
            let node = ipc::node(&ipc, "controller-stand-in").unwrap();
            let curl = ipc::subscriber(&node, &ipc::CURL).unwrap();
            let beats = ipc::subscriber(&node, &ipc::HEARTBEAT).unwrap();
            let (mut estimates, mut camera_beats) = (Vec::new(), 0);
            let deadline = Instant::now() + Duration::from_secs(30);
            while (estimates.len() < 2 || camera_beats == 0) && Instant::now() < deadline {
                ipc::drain(&curl, |e: &CurlEstimate| estimates.push(*e));
                ipc::drain(&beats, |b| {
                    camera_beats += usize::from(b.role == Role::Camera)
                });
                std::thread::sleep(Duration::from_millis(5));
            }
            shutdown.request();
            (estimates, camera_beats)
        });
        run(&mut ctx).unwrap();
        let (estimates, camera_beats) = listener.join().unwrap();
        assert!(camera_beats > 0, "no heartbeat");
        assert!(estimates.len() >= 2, "{estimates:?}");
        let (first, second) = (estimates[0], estimates[1]);
        assert_eq!((first.image_width, first.image_height), (640, 480));
        assert!((first.curl_ratio - 0.4).abs() < 0.05, "{first:?}");
        assert_eq!(second.curl_ratio, first.curl_ratio);
        assert_eq!(second.stamp.sequence, first.stamp.sequence + 1);
        assert!(second.stamp.timestamp_ns > first.stamp.timestamp_ns);
        drop(ctx);
        // SAFETY: both nodes of this test's private instance are gone.
        unsafe { ipc::remove_instance(&instance) }.unwrap();
    }
}
