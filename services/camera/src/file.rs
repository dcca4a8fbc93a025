//! Loading the hair image from a file, with errors that tell a missing file
//! from one that is not an image and from one that was cut short.

use std::io::Cursor;
use std::path::Path;

use detangle_shared::file_start;
use image::{GrayImage, ImageError, ImageReader};

use crate::error::CameraError;

/// Reads an image file and converts it to greyscale, the first two steps of
/// the paper's pipeline (Fig. 4) after the photograph itself.
///
/// The format is judged from the file's contents, not its name.
pub fn load(path: &Path) -> Result<GrayImage, CameraError> {
    let bytes = std::fs::read(path).map_err(|source| match source.kind() {
        std::io::ErrorKind::NotFound => CameraError::Missing {
            path: path.to_path_buf(),
        },
        _ => CameraError::Unreadable {
            path: path.to_path_buf(),
            source,
        },
    })?;
    let reader = ImageReader::new(Cursor::new(&bytes))
        .with_guessed_format()
        .expect("reading from memory cannot fail");
    if reader.format().is_none() {
        return Err(CameraError::UnknownFormat {
            path: path.to_path_buf(),
            found: file_start::describe(&bytes),
        });
    }
    match reader.decode() {
        Ok(image::DynamicImage::ImageRgb8(rgb)) => Ok(crate::grey::rec709(&rgb)),
        Ok(image) => Ok(image.into_luma8()),
        Err(ImageError::Unsupported(e)) => Err(CameraError::UnknownFormat {
            path: path.to_path_buf(),
            found: e.to_string(),
        }),
        Err(e) => Err(CameraError::Corrupt {
            path: path.to_path_buf(),
            reason: e.to_string(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::TempDir;

    fn gradient(w: u32, h: u32) -> GrayImage {
        GrayImage::from_fn(w, h, |x, y| image::Luma([(x * 7 + y * 3) as u8]))
    }

    #[test]
    fn a_png_loads_as_the_same_grey_image() {
        let dir = TempDir::new("ok");
        let path = dir.0.join("wig.png");
        let original = gradient(40, 30);
        original.save(&path).unwrap();
        assert_eq!(load(&path).unwrap(), original);
    }

    #[test]
    fn a_colour_png_is_converted_to_grey() {
        let dir = TempDir::new("rgb");
        let path = dir.0.join("wig.png");
        image::RgbImage::from_pixel(4, 3, image::Rgb([200, 200, 200]))
            .save(&path)
            .unwrap();
        let grey = load(&path).unwrap();
        assert_eq!(grey.dimensions(), (4, 3));
        assert!(grey.pixels().all(|p| p[0] == 200));
    }

    #[test]
    fn a_missing_file_is_named() {
        let path = Path::new("/nonexistent/detangle/wig.png");
        let err = load(path).unwrap_err();
        assert!(matches!(err, CameraError::Missing { .. }), "{err:?}");
        assert_eq!(
            err.to_string(),
            "camera image /nonexistent/detangle/wig.png does not exist"
        );
    }

    #[test]
    fn a_directory_is_unreadable() {
        let dir = TempDir::new("dir");
        let err = load(&dir.0).unwrap_err();
        assert!(matches!(err, CameraError::Unreadable { .. }), "{err:?}");
        assert!(
            err.to_string().contains(&dir.0.display().to_string()),
            "{err}"
        );
    }

    #[test]
    fn a_text_file_named_png_is_not_an_image() {
        let dir = TempDir::new("text");
        let path = dir.0.join("wig.png");
        std::fs::write(&path, "hello, this is not a picture\n").unwrap();
        let err = load(&path).unwrap_err();
        assert!(matches!(err, CameraError::UnknownFormat { .. }), "{err:?}");
        let text = err.to_string();
        assert!(text.contains(&path.display().to_string()), "{text}");
        assert!(
            text.contains("not a PNG") && text.contains("\"hello, t\""),
            "{text}"
        );
    }

    #[test]
    fn an_empty_file_is_not_an_image() {
        let dir = TempDir::new("empty");
        let path = dir.0.join("wig.png");
        std::fs::write(&path, b"").unwrap();
        let err = load(&path).unwrap_err();
        assert!(err.to_string().contains("the file is empty"), "{err}");
    }

    #[test]
    fn a_truncated_png_is_named_as_corrupt() {
        let dir = TempDir::new("cut");
        let path = dir.0.join("wig.png");
        gradient(64, 48).save(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let err = load(&path).unwrap_err();
        assert!(matches!(err, CameraError::Corrupt { .. }), "{err:?}");
        let text = err.to_string();
        assert!(
            text.contains(&path.display().to_string()) && text.contains("truncated"),
            "{text}"
        );
    }
}
