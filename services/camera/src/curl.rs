//! The curl ratio of eq. (5): Sobel gradients of the greyscale crop,
//! `R_C = min(1, Σ|Gy| / Σ|Gx|)`.
//!
//! Straight hair hanging down is all vertical edges, which the horizontal
//! derivative `Gx` sees; curls turn the edges, and `Gy` grows with them.
//!
//! The sums are taken in integers without gradient images, reading only
//! the crop: on a CPU with AVX2 by `avx2`'s strips, which keep every
//! row's filters in registers, and elsewhere (or on a crop narrower than
//! 34 pixels) by `rows`' one pass per row. Borders repeat the edge
//! pixel, as imageproc's `filter_clamped` and OpenCV's `BORDER_REPLICATE`
//! do, so both kernels' sums equal imageproc's exactly
//! ([`gradient_sums_baseline`] is the straightforward path the tests and
//! `detangle bench vision` compare with).

use detangle_shared::messages::{CurlEstimate, PixelRect, Stamp};
use detangle_shared::model;
use image::GrayImage;
use imageproc::gradients::{horizontal_sobel, vertical_sobel};

use crate::error::{CameraError, Crop};

#[cfg(target_arch = "x86_64")]
mod avx2;
mod rows;

/// `(Σ|Gx|, Σ|Gy|)` of the Sobel gradients over `crop` of `image`, the crop
/// treated as an image of its own (its edge pixels repeat outwards); `(0,
/// 0)` for an empty crop.
///
/// # Panics
///
/// When the crop reaches past the image; [`checked_crop`] says so as an error.
pub fn gradient_sums(image: &GrayImage, crop: PixelRect) -> (u64, u64) {
    let Some(rows) = CropRows::new(image, crop) else {
        return (0, 0);
    };
    match Kernel::for_width(crop.width) {
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2Strips => avx2::gradient_sums(&rows),
        Kernel::Rows => rows::gradient_sums(&rows),
    }
}

/// Which kernel takes the sums, so that a benchmark can say what it timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// The AVX2 strips, on a CPU with AVX2 and a crop at least 34 wide.
    #[cfg(target_arch = "x86_64")]
    Avx2Strips,
    /// The portable row pass.
    Rows,
}

impl Kernel {
    /// The kernel for a crop `width` pixels wide on this CPU.
    #[cfg_attr(not(target_arch = "x86_64"), allow(unused_variables))]
    pub fn for_width(width: u32) -> Kernel {
        #[cfg(target_arch = "x86_64")]
        if width as usize >= avx2::MIN_WIDTH && avx2::available() {
            return Kernel::Avx2Strips;
        }
        Kernel::Rows
    }

    /// A short name for a table.
    pub fn name(self) -> &'static str {
        match self {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Strips => "AVX2 strips",
            Kernel::Rows => "portable rows",
        }
    }
}

/// A non-empty crop's rows, as slices of the image's buffer, for the kernels.
struct CropRows<'a> {
    pixels: &'a [u8],
    stride: usize,
    x: usize,
    y: usize,
    width: usize,
    height: usize,
}

impl<'a> CropRows<'a> {
    /// `None` for an empty crop.
    fn new(image: &'a GrayImage, crop: PixelRect) -> Option<CropRows<'a>> {
        (crop.width > 0 && crop.height > 0).then(|| CropRows {
            pixels: image.as_raw(),
            stride: image.width() as usize,
            x: crop.x as usize,
            y: crop.y as usize,
            width: crop.width as usize,
            height: crop.height as usize,
        })
    }

    /// Row `y` of the crop (0 is its top), `width` pixels.
    fn row(&self, y: usize) -> &'a [u8] {
        &self.pixels[(self.y + y) * self.stride + self.x..][..self.width]
    }
}

/// The same sums the straightforward way: imageproc's two Sobel images of
/// the cropped copy, then a sum over each. The baseline of `detangle bench
/// vision` and the reference the fast path is tested against.
pub fn gradient_sums_baseline(image: &GrayImage, crop: PixelRect) -> (u64, u64) {
    let part = image::imageops::crop_imm(image, crop.x, crop.y, crop.width, crop.height).to_image();
    let sum_abs = |gradient: image::ImageBuffer<image::Luma<i16>, Vec<i16>>| {
        gradient
            .pixels()
            .map(|p| u64::from(p[0].unsigned_abs()))
            .sum::<u64>()
    };
    (
        sum_abs(horizontal_sobel(&part)),
        sum_abs(vertical_sobel(&part)),
    )
}

/// Checks that `crop` (the whole image when `None`) is a non-empty
/// rectangle inside `image`, and returns it.
pub fn checked_crop(image: &GrayImage, crop: Option<PixelRect>) -> Result<PixelRect, CameraError> {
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
    Ok(crop)
}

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
    let crop = checked_crop(image, crop)?;
    let (width, height) = image.dimensions();
    let (sum_x, sum_y) = gradient_sums(image, crop);
    let (sum_abs_gx, sum_abs_gy) = (sum_x as f64, sum_y as f64);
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

    fn raw(curl: f64) -> f64 {
        let m = measure(&wig(curl).render(), None).unwrap();
        m.sum_abs_gy / m.sum_abs_gx
    }

    /// The side view of a helix, `x = R sin(2π y / P)`, has mean slope
    /// `|dx/dy| = 4 R / P`, and an edge's `|Gy| / |Gx|` is its slope, so the
    /// raw ratio rises with the curl (about `4 R/P` while turns are gentle),
    /// and the paper's `R_C` saturates at 1.
    #[test]
    fn the_raw_ratio_rises_with_the_wig_curl_and_r_c_saturates() {
        let curls = [0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.8, 1.0];
        let raws: Vec<f64> = curls.iter().map(|&c| raw(c)).collect();
        for pair in raws.windows(2) {
            assert!(pair[1] > pair[0], "raw {raws:?} for curl {curls:?}");
        }
        for (&curl, &r) in curls
            .iter()
            .zip(&raws)
            .filter(|&(&c, _)| (0.05..=0.2).contains(&c))
        {
            assert!(
                (r / (4.0 * curl) - 1.0).abs() < 0.25,
                "curl {curl}: raw {r}"
            );
        }
        assert_eq!(ratio(0.5), 1.0);
    }

    /// Every kernel this CPU can run, by name, with its sums over `crop`.
    fn kernels(image: &GrayImage, crop: PixelRect) -> Vec<(&'static str, (u64, u64))> {
        let rows = CropRows::new(image, crop).unwrap();
        let mut sums = vec![
            ("dispatched", gradient_sums(image, crop)),
            ("rows", rows::gradient_sums(&rows)),
        ];
        #[cfg(target_arch = "x86_64")]
        if Kernel::for_width(crop.width) == Kernel::Avx2Strips {
            sums.push(("avx2", avx2::gradient_sums(&rows)));
        }
        sums
    }

    fn assert_kernels_agree(image: &GrayImage, crop: PixelRect) {
        let expected = gradient_sums_baseline(image, crop);
        for (kernel, sums) in kernels(image, crop) {
            let (w, h) = image.dimensions();
            assert_eq!(sums, expected, "{kernel} on {crop:?} of {w}x{h}");
        }
    }

    #[test]
    fn every_kernels_sums_equal_imageprocs_on_any_image_and_crop() {
        let noise = WigImage {
            noise: 40.0,
            ..wig(0.3)
        }
        .render();
        let extremes = GrayImage::from_fn(37, 23, |x, y| {
            image::Luma([if (x * 7 + y * 3) % 5 < 2 { 0 } else { 255 }])
        });
        for image in [wig(0.0).render(), wig(0.7).render(), noise, extremes] {
            let (w, h) = image.dimensions();
            let crop = |x, y, width, height| PixelRect {
                x,
                y,
                width,
                height,
            };
            for c in [
                crop(0, 0, w, h),
                crop(3, 5, w - 10, h - 7),
                crop(w - 1, 0, 1, h),
                crop(0, h - 1, w, 1),
                crop(2, 2, 2, 2),
                crop(w - 35, h - 3, 35, 3),
            ] {
                assert_kernels_agree(&image, c);
            }
        }
    }

    /// Widths around the AVX2 strips' edges (a last strip that overlaps
    /// the one before it by 1 to 31 columns) and heights around the rows a
    /// `u16` lane adds up before it is widened.
    #[test]
    fn the_kernels_agree_at_every_width_and_height_around_their_blocks() {
        let image = WigImage {
            width: 140,
            height: 140,
            noise: 30.0,
            ..wig(0.4)
        }
        .render();
        for width in (1..=70).chain([95, 96, 97, 98, 99, 130, 131]) {
            for height in [1, 2, 3, 63, 64, 65, 129] {
                let crop = PixelRect {
                    x: 5,
                    y: 7,
                    width,
                    height,
                };
                assert_kernels_agree(&image, crop);
            }
        }
    }

    /// The largest gradient, 4 × 255 = 1020, at every pixel over more rows
    /// than a `u16` lane holds without widening: no sum wraps.
    #[test]
    fn the_largest_gradients_everywhere_do_not_wrap() {
        let (w, h) = (100u32, 300u32);
        let columns =
            GrayImage::from_fn(w, h, |x, _| image::Luma([[0, 0, 255, 255][x as usize % 4]]));
        let rows = GrayImage::from_fn(w, h, |_, y| image::Luma([[0, 0, 255, 255][y as usize % 4]]));
        let whole = PixelRect {
            x: 0,
            y: 0,
            width: w,
            height: h,
        };
        // Inside the edges, every |Gx| (columns) or |Gy| (rows) is 1020.
        let inner = u64::from((w - 2) * h) * 1020;
        for (kernel, (sum_x, _)) in kernels(&columns, whole) {
            assert!(sum_x >= inner, "{kernel}: {sum_x} < {inner}");
        }
        let inner = u64::from(w * (h - 2)) * 1020;
        for (kernel, (_, sum_y)) in kernels(&rows, whole) {
            assert!(sum_y >= inner, "{kernel}: {sum_y} < {inner}");
        }
        assert_kernels_agree(&columns, whole);
        assert_kernels_agree(&rows, whole);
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
