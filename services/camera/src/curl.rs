//! The curl ratio of eq. (5): Sobel gradients of the greyscale crop,
//! `R_C = min(1, Σ|Gy| / Σ|Gx|)`.
//!
//! Straight hair hanging down is all vertical edges, which the horizontal
//! derivative `Gx` sees; curls turn the edges, and `Gy` grows with them.

use detangle_shared::messages::{CurlEstimate, PixelRect, Stamp};
use detangle_shared::model;
use image::GrayImage;
use imageproc::gradients::{horizontal_sobel, vertical_sobel};

use crate::error::{CameraError, Crop};

/// Measures the curl ratio of `image` inside `crop` (the whole image when
/// `None`), as the paper does: crop to the hair first, then take gradients.
/// The estimate carries the sums, the image size and the crop so that a log
/// line or a recording can be checked afterwards; its stamp is left for the
/// publisher to set.
///
/// Fails when the crop is empty or reaches past the image, and when the crop
/// has no horizontal gradient at all, so that no NaN or infinity ever leaves
/// the camera.
pub fn measure(image: &GrayImage, crop: Option<PixelRect>) -> Result<CurlEstimate, CameraError> {
    let (width, height) = image.dimensions();
    let crop = crop.unwrap_or(PixelRect {
        x: 0,
        y: 0,
        width,
        height,
    });
    if crop.width == 0 || crop.height == 0 {
        return Err(CameraError::EmptyCrop { crop: Crop(crop) });
    }
    let fits =
        |start: u32, size: u32, limit: u32| start.checked_add(size).is_some_and(|end| end <= limit);
    if !fits(crop.x, crop.width, width) || !fits(crop.y, crop.height, height) {
        return Err(CameraError::CropOutside {
            crop: Crop(crop),
            width,
            height,
        });
    }
    let part = image::imageops::crop_imm(image, crop.x, crop.y, crop.width, crop.height).to_image();
    let sum_abs = |gradient: image::ImageBuffer<image::Luma<i16>, Vec<i16>>| {
        gradient
            .pixels()
            .map(|p| u64::from(p[0].unsigned_abs()))
            .sum::<u64>() as f64
    };
    let sum_abs_gx = sum_abs(horizontal_sobel(&part));
    let sum_abs_gy = sum_abs(vertical_sobel(&part));
    let curl_ratio = model::curl_ratio(sum_abs_gx, sum_abs_gy).ok_or(CameraError::Flat {
        crop: Crop(crop),
        width,
        height,
    })?;
    Ok(CurlEstimate {
        stamp: Stamp::default(),
        curl_ratio,
        sum_abs_gx,
        sum_abs_gy,
        image_width: width,
        image_height: height,
        crop,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::WigImage;

    /// A wig small enough for a debug build, large enough to hold a few turns.
    fn wig(curl: f64) -> WigImage {
        WigImage {
            width: 200,
            height: 150,
            strands: 40,
            curl,
            ..WigImage::default()
        }
    }

    fn ratio(curl: f64) -> f64 {
        measure(&wig(curl).render(), None).unwrap().curl_ratio
    }

    /// The side view of a helix, `x = R sin(2π y / P)`, has mean slope
    /// `|dx/dy| = 4 R / P`, and an edge's `|Gy| / |Gx|` is its slope, so
    /// `R_C ≈ min(1, 4 · curl)`: it rises until curl 0.25 and stays at 1.
    #[test]
    fn curl_ratio_rises_with_the_wig_curl_until_it_saturates() {
        let curls = [0.0, 0.05, 0.1, 0.2, 0.3, 0.5];
        let ratios: Vec<f64> = curls.iter().map(|&c| ratio(c)).collect();
        for pair in ratios.windows(2) {
            let rises = pair[1] > pair[0] || (pair[0] == 1.0 && pair[1] == 1.0);
            assert!(rises, "R_C {ratios:?} for curl {curls:?}");
        }
        assert!(ratios[5] >= 0.6, "R_C {ratios:?} for curl {curls:?}");
        for (&curl, &r) in curls
            .iter()
            .zip(&ratios)
            .filter(|&(&c, _)| (0.05..=0.2).contains(&c))
        {
            assert!((r / (4.0 * curl) - 1.0).abs() < 0.1, "curl {curl}: R_C {r}");
        }
    }

    #[test]
    fn straight_hair_is_near_zero() {
        let r = ratio(0.0);
        assert!(r < 0.15, "R_C {r}");
    }

    #[test]
    fn the_whole_image_is_the_default_crop() {
        let m = measure(&wig(0.2).render(), None).unwrap();
        let whole = PixelRect {
            x: 0,
            y: 0,
            width: 200,
            height: 150,
        };
        assert_eq!(m.crop, whole);
        assert_eq!((m.image_width, m.image_height), (200, 150));
        assert_eq!(m, measure(&wig(0.2).render(), Some(whole)).unwrap());
        assert!((m.curl_ratio - (m.sum_abs_gy / m.sum_abs_gx).min(1.0)).abs() < 1e-12);
    }

    #[test]
    fn a_flat_image_is_an_error_not_nan() {
        let flat = GrayImage::from_pixel(64, 48, image::Luma([128]));
        let err = measure(&flat, None).unwrap_err();
        assert!(matches!(err, CameraError::Flat { .. }), "{err:?}");
        assert_eq!(
            err.to_string(),
            "camera crop 64x48+0+0 of the 64x48 image is flat: it has no horizontal gradient, so the curl ratio is undefined"
        );
    }

    #[test]
    fn horizontal_stripes_alone_are_flat_too() {
        let stripes = GrayImage::from_fn(64, 48, |_, y| {
            image::Luma([if y % 8 < 4 { 40 } else { 200 }])
        });
        assert!(matches!(
            measure(&stripes, None),
            Err(CameraError::Flat { .. })
        ));
    }

    #[test]
    fn a_crop_outside_the_image_is_named() {
        let image = GrayImage::new(640, 480);
        let crop = PixelRect {
            x: 100,
            y: 0,
            width: 600,
            height: 10,
        };
        let err = measure(&image, Some(crop)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "camera crop 600x10+100+0 lies outside the 640x480 image"
        );
        let far = PixelRect {
            x: u32::MAX,
            y: 0,
            width: 2,
            height: 2,
        };
        assert!(matches!(
            measure(&image, Some(far)),
            Err(CameraError::CropOutside { .. })
        ));
    }

    #[test]
    fn an_empty_crop_is_named() {
        let image = GrayImage::new(64, 48);
        let crop = PixelRect {
            x: 5,
            y: 6,
            width: 0,
            height: 10,
        };
        let err = measure(&image, Some(crop)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "camera crop 0x10+5+6 is empty: it must be at least 1x1 pixels"
        );
    }

    #[test]
    fn a_crop_measures_only_its_own_part() {
        // Left half straight, right half curly.
        let straight = wig(0.0).render();
        let curly = wig(0.5).render();
        let (w, h) = straight.dimensions();
        let both = GrayImage::from_fn(w, h, |x, y| {
            if x < w / 2 {
                *straight.get_pixel(x, y)
            } else {
                *curly.get_pixel(x, y)
            }
        });
        let half = |x| PixelRect {
            x,
            y: 0,
            width: w / 2,
            height: h,
        };
        let left = measure(&both, Some(half(0))).unwrap();
        let right = measure(&both, Some(half(w / 2))).unwrap();
        let whole = measure(&both, None).unwrap();
        assert!(left.curl_ratio < 0.15, "left {left:?}");
        assert!(right.curl_ratio > 0.6, "right {right:?}");
        assert!(left.curl_ratio < whole.curl_ratio && whole.curl_ratio < right.curl_ratio);
        assert_eq!(left.crop, half(0));
        assert_eq!((left.image_width, left.image_height), (w, h));
    }
}

/// The table of `R_C` against the synthetic wig's curl, at the default
/// 640×480: `cargo test -p detangle-camera curl_table -- --ignored --nocapture`.
#[cfg(test)]
mod table {
    use super::*;
    use crate::synthetic::WigImage;

    #[test]
    #[ignore = "prints a table; slow in a debug build"]
    fn curl_table() {
        println!("curl  R_C    Σ|Gy|/Σ|Gx|");
        for curl in [0.0, 0.05, 0.08, 0.1, 0.12, 0.15, 0.2, 0.3, 0.5, 0.75, 1.0] {
            let m = measure(
                &WigImage {
                    curl,
                    ..WigImage::default()
                }
                .render(),
                None,
            )
            .unwrap();
            println!(
                "{curl:<5} {:.3}  {:.3}",
                m.curl_ratio,
                m.sum_abs_gy / m.sum_abs_gx
            );
        }
    }
}
