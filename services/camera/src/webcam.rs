//! A V4L2 webcam through `linuxvideo`, with its frames decoded to RGB.
//!
//! Motion-JPEG is asked for first (every UVC webcam offers it, and at high
//! resolutions it is the only format fast enough over USB 2), then packed
//! YUYV 4:2:2. The decoders are plain functions, tested without a device.

use std::path::{Path, PathBuf};

use image::{ImageFormat, RgbImage};
use linuxvideo::format::{PixFormat, PixelFormat};
use linuxvideo::stream::ReadStream;
use linuxvideo::{BufType, Device};

use crate::error::CameraError;

/// An open webcam, streaming.
pub struct Webcam {
    path: PathBuf,
    stream: ReadStream,
    format: Negotiated,
}

/// The format the driver settled on.
#[derive(Debug, Clone, Copy)]
struct Negotiated {
    pixel_format: PixelFormat,
    width: u32,
    height: u32,
    bytes_per_line: u32,
}

impl std::fmt::Debug for Webcam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Webcam")
            .field("path", &self.path)
            .field("format", &self.format)
            .finish_non_exhaustive()
    }
}

impl Webcam {
    /// Opens the V4L2 device at `path` and starts it streaming at about
    /// `width`×`height` (the driver picks the nearest size it has) in
    /// Motion-JPEG or YUYV. Fails, naming the device, when it does not exist,
    /// cannot be opened, or offers neither format.
    pub fn open(path: &Path, width: u32, height: u32) -> Result<Webcam, CameraError> {
        let failed = |reason: String| CameraError::Webcam {
            path: path.to_path_buf(),
            reason,
        };
        if !path.exists() {
            return Err(CameraError::NoWebcam {
                path: path.to_path_buf(),
            });
        }
        let device = Device::open(path).map_err(|e| failed(format!("cannot open it: {e}")))?;
        let offered = device
            .formats(BufType::VIDEO_CAPTURE)
            .map(|f| f.map(|f| f.pixel_format()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| failed(format!("cannot list its formats (is it a camera?): {e}")))?;
        let wanted = [PixelFormat::MJPG, PixelFormat::JPEG, PixelFormat::YUYV];
        let Some(pixel_format) = wanted.into_iter().find(|f| offered.contains(f)) else {
            return Err(failed(format!(
                "it offers {offered:?}, and detangle decodes only MJPG, JPEG and YUYV"
            )));
        };
        let capture = device
            .video_capture(PixFormat::new(width, height, pixel_format))
            .map_err(|e| failed(format!("cannot set the format: {e}")))?;
        let f = capture.format();
        if !wanted.contains(&f.pixel_format()) {
            return Err(failed(format!(
                "asked for {pixel_format:?}, the driver gave {:?}, which detangle does not decode",
                f.pixel_format()
            )));
        }
        let format = Negotiated {
            pixel_format: f.pixel_format(),
            width: f.width(),
            height: f.height(),
            bytes_per_line: f.bytes_per_line(),
        };
        let stream = capture
            .into_stream()
            .map_err(|e| failed(format!("cannot start streaming: {e}")))?;
        Ok(Webcam {
            path: path.to_path_buf(),
            stream,
            format,
        })
    }

    /// The device's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Decodes the newest frame: the driver keeps filling its buffers
    /// between calls, so those already full (older frames) are handed back
    /// unread first, then the next is waited for.
    pub fn capture(&mut self) -> Result<RgbImage, CameraError> {
        let format = self.format;
        let path = self.path.clone();
        let failed = |e: std::io::Error| CameraError::Webcam {
            path: path.clone(),
            reason: format!("reading a frame failed (unplugged?): {e}"),
        };
        while !self.stream.will_block().map_err(failed)? {
            self.stream.dequeue(|_| Ok(())).map_err(failed)?;
        }
        let decoded = self
            .stream
            .dequeue(|buffer| Ok(decode(&buffer, &format)))
            .map_err(failed)?;
        decoded.map_err(|reason| CameraError::Webcam { path, reason })
    }
}

/// Decodes one buffer of `format`.
fn decode(data: &[u8], format: &Negotiated) -> Result<RgbImage, String> {
    let (width, height) = (format.width, format.height);
    match format.pixel_format {
        PixelFormat::YUYV => decode_yuyv(data, width, height, format.bytes_per_line),
        _ => decode_mjpeg(data, width, height),
    }
}

/// Decodes a Motion-JPEG frame (a JPEG image) of `width`×`height`.
pub fn decode_mjpeg(data: &[u8], width: u32, height: u32) -> Result<RgbImage, String> {
    let image = image::load_from_memory_with_format(data, ImageFormat::Jpeg)
        .map_err(|e| format!("a {}-byte MJPEG frame does not decode: {e}", data.len()))?
        .into_rgb8();
    if image.dimensions() != (width, height) {
        return Err(format!(
            "an MJPEG frame is {}x{}, the stream said {width}x{height}",
            image.width(),
            image.height()
        ));
    }
    Ok(image)
}

/// Decodes packed YUYV 4:2:2 (`Y0 U Y1 V` for each pair of pixels, rows
/// `bytes_per_line` apart) to RGB with the BT.601 limited-range matrix
/// webcams use.
pub fn decode_yuyv(
    data: &[u8],
    width: u32,
    height: u32,
    bytes_per_line: u32,
) -> Result<RgbImage, String> {
    let (w, h) = (width as usize, height as usize);
    let stride = (bytes_per_line as usize).max(2 * w);
    if w % 2 != 0 {
        return Err(format!("a YUYV frame must be an even width, not {width}"));
    }
    let needed = stride * (h.max(1) - 1) + 2 * w;
    if data.len() < needed {
        return Err(format!(
            "a YUYV frame of {width}x{height} needs {needed} bytes, the buffer has {}",
            data.len()
        ));
    }
    let mut image = RgbImage::new(width, height);
    for (y, row) in image.rows_mut().enumerate() {
        let line = &data[y * stride..][..2 * w];
        let mut pixels = row;
        for quad in line.chunks_exact(4) {
            let (u, v) = (f32::from(quad[1]) - 128.0, f32::from(quad[3]) - 128.0);
            for luma in [quad[0], quad[2]] {
                let c = 1.164 * (f32::from(luma) - 16.0);
                let rgb = [c + 1.596 * v, c - 0.392 * u - 0.813 * v, c + 2.017 * u];
                let pixel = pixels.next().expect("two pixels per quad");
                pixel.0 = rgb.map(|x| x.round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    Ok(image)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yuyv_greys_and_colours_decode_to_their_rgb() {
        // Two pixels of black and white with no chroma, then two of pure red.
        let data = [16, 128, 235, 128, 81, 90, 81, 240];
        let image = decode_yuyv(&data, 4, 1, 8).unwrap();
        let px = |x| image.get_pixel(x, 0).0;
        assert_eq!(px(0), [0, 0, 0]);
        assert_eq!(px(1), [255, 255, 255]);
        for x in [2, 3] {
            let [r, g, b] = px(x);
            assert!(r > 250 && g < 5 && b < 5, "{:?}", px(x));
        }
    }

    #[test]
    fn yuyv_rows_follow_the_stride_and_a_short_buffer_is_named() {
        // Two rows of two pixels, each row padded to 8 bytes.
        let data = [235, 128, 235, 128, 0, 0, 0, 0, 16, 128, 16, 128];
        let image = decode_yuyv(&data, 2, 2, 8).unwrap();
        assert_eq!(image.get_pixel(1, 0).0, [255, 255, 255]);
        assert_eq!(image.get_pixel(0, 1).0, [0, 0, 0]);
        let err = decode_yuyv(&data[..10], 2, 2, 8).unwrap_err();
        assert_eq!(err, "a YUYV frame of 2x2 needs 12 bytes, the buffer has 10");
        assert!(decode_yuyv(&data, 3, 1, 8).is_err());
    }

    #[test]
    fn an_mjpeg_frame_decodes_and_a_cut_one_is_an_error() {
        let original = image::RgbImage::from_fn(64, 48, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 5) as u8, 128])
        });
        let mut jpeg = std::io::Cursor::new(Vec::new());
        original.write_to(&mut jpeg, ImageFormat::Jpeg).unwrap();
        let jpeg = jpeg.into_inner();
        let decoded = decode_mjpeg(&jpeg, 64, 48).unwrap();
        let error: i64 = decoded
            .pixels()
            .zip(original.pixels())
            .flat_map(|(a, b)| {
                a.0.into_iter()
                    .zip(b.0)
                    .map(|(a, b)| (a as i64 - b as i64).abs())
            })
            .max()
            .unwrap();
        assert!(error < 24, "largest JPEG error {error}");
        assert!(decode_mjpeg(&jpeg[..jpeg.len() / 3], 64, 48).is_err());
        let wrong = decode_mjpeg(&jpeg, 640, 480).unwrap_err();
        assert!(wrong.contains("64x48"), "{wrong}");
    }

    #[test]
    fn a_missing_device_is_named() {
        let err = Webcam::open(Path::new("/dev/video-detangle-none"), 640, 480).unwrap_err();
        assert_eq!(
            err.to_string(),
            "no webcam at /dev/video-detangle-none: check camera.path and that the camera is plugged in (ls /dev/video*)"
        );
    }

    #[test]
    fn a_device_that_is_not_a_camera_is_named() {
        let err = Webcam::open(Path::new("/dev/null"), 640, 480).unwrap_err();
        let text = err.to_string();
        assert!(text.starts_with("webcam /dev/null: "), "{text}");
    }
}
