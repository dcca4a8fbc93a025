//! The camera service: judges how curly the hair is (eq. 5 of Hughes et
//! al. 2021) and publishes the curl for the controller, which picks the
//! first stroke's length from it (eq. 3).
//!
//! Frames come from `camera.source` (a synthetic wig, an image file, a
//! directory replayed in order, or a V4L2 webcam); each is cropped to the
//! hair (`camera.roi`), its Sobel gradients summed, and the ratio mapped to
//! the curl through `camera.calibration`. Every estimate is published with
//! its frame, which the session recorder keeps. Everything but [`run`] is
//! plain code without IPC.

pub mod calibration;
pub mod curl;
pub mod error;
pub mod file;
pub mod grey;
pub mod roi;
pub mod source;
pub mod synthetic;
pub mod webcam;

#[cfg(test)]
mod testing;

use std::error::Error;
use std::time::{Duration, Instant};

use detangle_shared::config::{CameraConfig, Roi};
use detangle_shared::ipc;
use detangle_shared::messages::{CurlEstimate, FrameHeader, PixelRect, Stamper};
use detangle_shared::process::Context;
use iceoryx2::port::update_connections::UpdateConnections;
use image::GrayImage;

pub use calibration::Calibration;
pub use curl::measure;
pub use error::{CameraError, Crop};
pub use file::load;
pub use source::{Frame, FrameSource};
pub use synthetic::WigImage;

/// How often the same estimate is published again, so that a subscriber
/// that missed the history still gets it and sees the camera is alive.
pub const REPUBLISH_PERIOD: Duration = Duration::from_secs(1);

/// How long the main loop sleeps between heartbeats and connection updates.
const POLL: Duration = Duration::from_millis(10);

/// The camera's pipeline after the frame: crop, gradients, calibration.
#[derive(Debug, Clone)]
pub struct Estimator {
    roi: Roi,
    calibration: Option<Calibration>,
}

impl Estimator {
    /// The pipeline `camera` configures.
    pub fn new(camera: &CameraConfig) -> Estimator {
        Estimator {
            roi: camera.roi,
            calibration: Calibration::new(&camera.calibration),
        }
    }

    /// The crop this pipeline measures in `image`: the configured one, the
    /// whole frame, or the hair's box; with `auto`, a frame where no hair
    /// stands out from the backdrop (an empty rig, a lens cap) is an error,
    /// not a curl.
    pub fn crop(&self, image: &GrayImage) -> Result<Option<PixelRect>, CameraError> {
        Ok(match self.roi {
            Roi::Full => None,
            Roi::Auto => Some(roi::find_hair(image).ok_or(CameraError::NoHair {
                width: image.width(),
                height: image.height(),
            })?),
            Roi::Fixed {
                x,
                y,
                width,
                height,
            } => Some(PixelRect {
                x,
                y,
                width,
                height,
            }),
        })
    }

    /// The curl estimate of `image`.
    pub fn estimate(&self, image: &GrayImage) -> Result<CurlEstimate, CameraError> {
        let mut estimate = measure(image, self.crop(image)?)?;
        if let Some(calibration) = &self.calibration {
            estimate.curl_ratio = calibration.apply(estimate.sum_abs_gy / estimate.sum_abs_gx);
        }
        Ok(estimate)
    }

    /// [`Estimator::estimate`] of `frame`, with its input named in the error.
    pub fn estimate_frame(&self, frame: &Frame) -> Result<CurlEstimate, CameraError> {
        self.estimate(&frame.image)
            .map_err(|source| CameraError::Measuring {
                input: frame.input.clone(),
                source: Box::new(source),
            })
    }
}

/// The first frame that loads: a directory's unreadable files and a
/// webcam's failed frames are skipped (and logged), up to
/// [`FIRST_FRAME_TRIES`]; a single image's error is the answer, since its
/// second call has no frame.
fn first_frame(source: &mut dyn FrameSource) -> Result<Frame, CameraError> {
    let mut last_error = CameraError::NoFrame;
    for _ in 0..FIRST_FRAME_TRIES {
        match source.next_frame() {
            Ok(Some(frame)) => return Ok(frame),
            Ok(None) => break,
            Err(e) => {
                tracing::warn!(error = %e, "skipping a frame that does not load");
                last_error = e;
            }
        }
    }
    Err(last_error)
}

/// How many frames the camera tries before it gives up on its first.
pub const FIRST_FRAME_TRIES: usize = 100;

/// The camera process: measures the first frame and publishes the estimate
/// on [`ipc::CURL`] (history 1, so a controller that starts later still gets
/// it) and the frame on [`ipc::CURL_FRAME`]; then heartbeats, measures a new
/// frame each `camera.period_s` while the source has one (a frame that fails
/// is logged and the last estimate kept), and republishes the latest
/// estimate every [`REPUBLISH_PERIOD`], until shutdown.
///
/// The heartbeat starts only after the first estimate is out: it is how the
/// demo knows the camera is ready. A bad first frame fails before anything
/// is published.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    let camera = ctx.config.camera.clone();
    let mut source = source::open(&ctx.config)?;
    let estimator = Estimator::new(&camera);
    let first = first_frame(&mut *source)?;
    let mut latest = estimator.estimate_frame(&first)?;
    let publisher = ipc::publisher(&ctx.node, &ipc::CURL)?;
    let frames = ipc::frame_publisher(&ctx.node)?;
    let mut stamper = Stamper::default();
    let mut publish = |estimate: CurlEstimate, frame: Option<&Frame>| {
        let estimate = CurlEstimate {
            stamp: stamper.stamp(),
            ..estimate
        };
        ipc::send(&publisher, estimate);
        if let Some(frame) = frame {
            tracing::info!(
                input = %frame.input,
                curl_ratio = estimate.curl_ratio,
                sum_abs_gx = estimate.sum_abs_gx,
                sum_abs_gy = estimate.sum_abs_gy,
                width = estimate.image_width,
                height = estimate.image_height,
                crop = %Crop(estimate.crop),
                "curl estimated"
            );
            let (width, height) = frame.image.dimensions();
            let header = FrameHeader {
                estimate: estimate.stamp,
                curl_ratio: estimate.curl_ratio,
                width,
                height,
            };
            ipc::send_frame(&frames, header, frame.image.as_raw());
        }
    };
    publish(latest, Some(&first));
    let period = Duration::from_secs_f64(camera.period_s);
    let (mut last_sent, mut last_frame) = (Instant::now(), Instant::now());
    let mut live = true;
    while !ctx.shutdown.requested() {
        ctx.heartbeat.tick();
        for port in [&publisher as &dyn UpdateConnections, &frames] {
            if let Err(e) = port.update_connections() {
                tracing::warn!(error = ?e, "updating connections failed");
            }
        }
        std::thread::sleep(POLL);
        if live && last_frame.elapsed() >= period {
            last_frame = Instant::now();
            match source.next_frame() {
                Ok(Some(frame)) => match estimator.estimate_frame(&frame) {
                    Ok(estimate) => {
                        latest = estimate;
                        publish(latest, Some(&frame));
                        last_sent = Instant::now();
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "frame not measured; the last estimate stays")
                    }
                },
                Ok(None) => live = false,
                Err(e) => tracing::warn!(error = %e, "no frame; the last estimate stays"),
            }
        }
        if last_sent.elapsed() >= REPUBLISH_PERIOD {
            publish(latest, None);
            last_sent = Instant::now();
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::config::{Config, FrameSourceKind};
    use detangle_shared::messages::Role;
    use detangle_shared::process::Shutdown;
    use detangle_testkit::{Instance, wait_until};

    /// The first estimate of the source `camera` configures, with its
    /// frame, as the camera process makes it.
    fn estimate(camera: &CameraConfig) -> Result<(CurlEstimate, Frame), CameraError> {
        let config = Config {
            camera: camera.clone(),
            ..Config::default()
        };
        let frame = first_frame(&mut *source::open(&config)?)?;
        Ok((Estimator::new(camera).estimate_frame(&frame)?, frame))
    }

    #[test]
    fn the_default_configuration_measures_the_synthetic_wig() {
        let camera = CameraConfig::default();
        let (m, frame) = estimate(&camera).unwrap();
        assert_eq!((m.image_width, m.image_height), (640, 480));
        assert!(m.curl_ratio > 0.0 && m.curl_ratio <= 1.0, "{m:?}");
        assert!(frame.input.contains("synthetic"), "{}", frame.input);
    }

    #[test]
    fn with_the_automatic_crop_a_frame_without_hair_is_an_error() {
        let empty = WigImage {
            strands: 0,
            ..WigImage::default()
        }
        .render();
        let err = Estimator::new(&CameraConfig::default())
            .estimate(&empty)
            .unwrap_err();
        assert_eq!(
            err.to_string(),
            "no hair stands out from the backdrop in the 640x480 frame (camera.roi = \"auto\"): is the wig in view and lit, the lens uncovered?"
        );
    }

    #[test]
    fn a_configured_image_that_is_missing_is_named() {
        let camera = CameraConfig {
            source: FrameSourceKind::File,
            path: "/nonexistent/wig.png".into(),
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
            source: FrameSourceKind::File,
            path: path.display().to_string(),
            roi: Roi::Full,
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
        let instance = Instance::new("camera");
        let ipc = instance.ipc().clone();
        let mut config = Config {
            ipc: ipc.clone(),
            ..Config::default()
        };
        config.camera.source = FrameSourceKind::File;
        config.camera.path = "/nonexistent/wig.png".into();
        let mut ctx = Context::open(config, Role::Camera, Shutdown::unhandled()).unwrap();

        let err = run(&mut ctx).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/wig.png"), "{err}");
        let probe = ipc::subscriber(&ctx.node, &ipc::CURL).unwrap();
        let mut early = 0;
        ipc::drain(&probe, |_| early += 1);
        assert_eq!(early, 0, "nothing may be published for a bad image");
        drop(probe);

        ctx.config.camera.source = FrameSourceKind::Synthetic;
        ctx.config.camera.synthetic_curl = Some(0.1);
        let shutdown = ctx.shutdown.clone();
        let listener = std::thread::spawn(move || {
            let node = ipc::node(&ipc, "controller-stand-in").unwrap();
            let curl = ipc::subscriber(&node, &ipc::CURL).unwrap();
            let beats = ipc::subscriber(&node, &ipc::HEARTBEAT).unwrap();
            let frames = ipc::frame_subscriber(&node).unwrap();
            let (mut estimates, mut camera_beats, mut frame) = (Vec::new(), 0, None);
            wait_until(Duration::from_secs(30), || {
                ipc::drain(&curl, |e: &CurlEstimate| estimates.push(*e));
                if let Ok(Some(sample)) = frames.receive() {
                    frame = Some((*sample.user_header(), sample.payload().to_vec()));
                }
                ipc::drain(&beats, |b| {
                    camera_beats += usize::from(b.role == Role::Camera)
                });
                estimates.len() >= 2 && camera_beats > 0 && frame.is_some()
            });
            shutdown.request();
            (estimates, camera_beats, frame)
        });
        run(&mut ctx).unwrap();
        let (estimates, camera_beats, frame) = listener.join().unwrap();
        assert!(camera_beats > 0, "no heartbeat");
        assert!(estimates.len() >= 2, "{estimates:?}");
        let (first, second) = (estimates[0], estimates[1]);
        assert_eq!((first.image_width, first.image_height), (640, 480));
        // Calibrated: the synthetic wig's R/P comes back.
        assert!((first.curl_ratio - 0.1).abs() < 0.03, "{first:?}");
        // The frame it came from, pixel for pixel.
        let (header, pixels) = frame.expect("the frame was published");
        assert_eq!(header.estimate, first.stamp);
        assert_eq!((header.width, header.height), (640, 480));
        let rendered = WigImage {
            curl: 0.1,
            ..WigImage::default()
        }
        .render();
        assert_eq!(pixels, rendered.into_raw());
        assert_eq!(second.curl_ratio, first.curl_ratio);
        assert_eq!(second.stamp.sequence, first.stamp.sequence + 1);
        assert!(second.stamp.timestamp_ns > first.stamp.timestamp_ns);
        drop(ctx);
        // SAFETY: both nodes of this test's private instance are gone.
        unsafe { instance.remove() };
    }
}
