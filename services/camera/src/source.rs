//! Where frames come from, behind one trait: a synthetic wig, an image
//! file, a directory replayed in name order, or a V4L2 webcam.

use std::path::{Path, PathBuf};

use detangle_shared::Config;
use detangle_shared::config::FrameSourceKind;
use image::GrayImage;

use crate::error::CameraError;
use crate::file::load;
use crate::synthetic::WigImage;
use crate::webcam::Webcam;

/// One greyscale frame and a name for where it came from, for the log.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The frame, greyscale (the pipeline's first step).
    pub image: GrayImage,
    /// `camera image PATH`, `webcam /dev/video0`, `synthetic wig of curl C`.
    pub input: String,
}

/// A source of frames.
pub trait FrameSource {
    /// The next frame, `None` when the source has no new one (a single
    /// image was given already, a directory has been played to its end):
    /// the last estimate then stays in use.
    fn next_frame(&mut self) -> Result<Option<Frame>, CameraError>;
}

/// The source `camera.source` of `config` names, opened: the webcam is
/// started, the directory listed; a missing device or an empty directory
/// fails here, by name. The synthetic source renders the wig of curl
/// [`Config::synthetic_curl`]: the rig's, unless `camera.synthetic_curl` says another.
pub fn open(config: &Config) -> Result<Box<dyn FrameSource>, CameraError> {
    let camera = &config.camera;
    let path = PathBuf::from(&camera.path);
    Ok(match camera.source {
        FrameSourceKind::Synthetic => Box::new(Once(Some(Synthetic(WigImage {
            curl: config.synthetic_curl(),
            ..WigImage::default()
        })))),
        FrameSourceKind::File => Box::new(Once(Some(ImageFile(path)))),
        FrameSourceKind::Directory => Box::new(Directory::open(&path)?),
        FrameSourceKind::Webcam => Box::new(WebcamSource {
            device: Some(Webcam::open(&path, camera.width, camera.height)?),
            path,
            size: (camera.width, camera.height),
        }),
    })
}

/// A source that gives one frame and then no new one.
struct Once<S>(Option<S>);

/// Something that makes one frame.
trait Still {
    fn frame(&self) -> Result<Frame, CameraError>;
}

impl<S: Still> FrameSource for Once<S> {
    fn next_frame(&mut self) -> Result<Option<Frame>, CameraError> {
        self.0.take().map(|s| s.frame()).transpose()
    }
}

struct Synthetic(WigImage);

impl Still for Synthetic {
    fn frame(&self) -> Result<Frame, CameraError> {
        Ok(Frame {
            image: self.0.render(),
            input: format!("synthetic wig of curl {}", self.0.curl),
        })
    }
}

struct ImageFile(PathBuf);

impl Still for ImageFile {
    fn frame(&self) -> Result<Frame, CameraError> {
        Ok(Frame {
            image: load(&self.0)?,
            input: format!("camera image {}", self.0.display()),
        })
    }
}

/// The image files of a directory in name order, one per call.
#[derive(Debug)]
pub struct Directory {
    files: std::vec::IntoIter<PathBuf>,
}

impl Directory {
    /// Lists the PNG and JPEG files (by extension) of `path`; fails when it
    /// cannot be listed or has none.
    pub fn open(path: &Path) -> Result<Directory, CameraError> {
        let failed = |reason: String| CameraError::Directory {
            path: path.to_path_buf(),
            reason,
        };
        let entries =
            std::fs::read_dir(path).map_err(|e| failed(format!("cannot list it: {e}")))?;
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    ["png", "jpg", "jpeg"].contains(&e.to_ascii_lowercase().as_str())
                })
            })
            .collect();
        if files.is_empty() {
            return Err(failed("it holds no .png, .jpg or .jpeg file".into()));
        }
        files.sort();
        Ok(Directory {
            files: files.into_iter(),
        })
    }
}

impl FrameSource for Directory {
    /// The next file's frame; a file that does not load is an error for
    /// that call only, and the next call goes on with the file after it.
    fn next_frame(&mut self) -> Result<Option<Frame>, CameraError> {
        self.files
            .next()
            .map(|path| ImageFile(path).frame())
            .transpose()
    }
}

/// A webcam that is opened again after it failed (unplugged, reset by
/// USB): each call after an error tries once, so the camera's frame period
/// is the retry period.
struct WebcamSource {
    device: Option<Webcam>,
    path: PathBuf,
    size: (u32, u32),
}

impl FrameSource for WebcamSource {
    fn next_frame(&mut self) -> Result<Option<Frame>, CameraError> {
        let device = match &mut self.device {
            Some(device) => device,
            None => self
                .device
                .insert(Webcam::open(&self.path, self.size.0, self.size.1)?),
        };
        let captured = device.capture();
        let rgb = captured.inspect_err(|_| self.device = None)?;
        Ok(Some(Frame {
            image: crate::grey::rec709(&rgb),
            input: format!("webcam {}", self.path.display()),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::TempDir;
    use detangle_shared::config::CameraConfig;

    /// The default configuration with the camera `camera`.
    fn with(camera: CameraConfig) -> Config {
        Config {
            camera,
            ..Config::default()
        }
    }

    #[test]
    fn a_directory_is_replayed_in_name_order_past_a_bad_file_then_runs_dry() {
        let temp = TempDir::new("order");
        let d = &temp.0;
        for (name, shade) in [("b.png", 20u8), ("a.png", 10), ("c.jpg", 0)] {
            if name.ends_with("jpg") {
                std::fs::write(d.join(name), b"not a jpeg").unwrap();
            } else {
                GrayImage::from_pixel(4, 4, image::Luma([shade]))
                    .save(d.join(name))
                    .unwrap();
            }
        }
        std::fs::write(d.join("notes.txt"), "ignored").unwrap();
        let camera = CameraConfig {
            source: FrameSourceKind::Directory,
            path: d.display().to_string(),
            ..CameraConfig::default()
        };
        let mut source = open(&with(camera)).unwrap();
        let first = source.next_frame().unwrap().unwrap();
        assert_eq!(first.image.get_pixel(0, 0)[0], 10);
        assert!(first.input.ends_with("a.png"), "{}", first.input);
        assert_eq!(
            source.next_frame().unwrap().unwrap().image.get_pixel(0, 0)[0],
            20
        );
        let bad = source.next_frame().unwrap_err();
        assert!(bad.to_string().contains("c.jpg"), "{bad}");
        assert_eq!(source.next_frame().unwrap(), None);
    }

    #[test]
    fn an_empty_or_missing_directory_is_named() {
        let temp = TempDir::new("empty");
        let d = temp.0.clone();
        let camera = |path: &Path| CameraConfig {
            source: FrameSourceKind::Directory,
            path: path.display().to_string(),
            ..CameraConfig::default()
        };
        let err = open(&with(camera(&d))).err().unwrap().to_string();
        assert_eq!(
            err,
            format!(
                "camera directory {}: it holds no .png, .jpg or .jpeg file",
                d.display()
            )
        );
        drop(temp);
        let err = open(&with(camera(&d))).err().unwrap().to_string();
        assert!(err.contains("cannot list it"), "{err}");
    }

    #[test]
    fn a_still_gives_one_frame() {
        let mut source = open(&Config::default()).unwrap();
        let frame = source.next_frame().unwrap().unwrap();
        assert_eq!(frame.image.dimensions(), (640, 480));
        assert!(frame.input.starts_with("synthetic wig of curl"));
        assert_eq!(source.next_frame().unwrap(), None);
    }

    #[test]
    fn the_synthetic_source_renders_the_rig_wig_unless_told_another_curl() {
        let frame = |config: &Config| open(config).unwrap().next_frame().unwrap().unwrap();
        let rendered = |curl: f64| {
            WigImage {
                curl,
                ..WigImage::default()
            }
            .render()
        };
        let mut config = Config::default();
        config.rig.wig = "curly-knotted-300".into();
        config.session.hair_length_mm = 300.0;
        config.validate().unwrap();
        let curly = frame(&config);
        assert_eq!(curly.input, "synthetic wig of curl 0.5");
        assert_eq!(curly.image, rendered(0.5), "the rig wig's R/P = 7/14");
        config.camera.synthetic_curl = Some(0.12);
        let told = frame(&config);
        assert_eq!(told.input, "synthetic wig of curl 0.12");
        assert_eq!(told.image, rendered(0.12), "the explicit curl wins");
    }

    #[test]
    fn a_missing_webcam_fails_at_open() {
        let camera = CameraConfig {
            source: FrameSourceKind::Webcam,
            path: "/dev/video-detangle-none".into(),
            ..CameraConfig::default()
        };
        assert!(matches!(
            open(&with(camera)),
            Err(CameraError::NoWebcam { .. })
        ));
    }
}
