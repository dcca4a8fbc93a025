//! RGB to grey, the camera's first step, bit for bit as `image`'s
//! `into_luma8` converts it, in a fraction of its time.
//!
//! `image` 0.25 converts through its colour management: each channel
//! scaled to `[0, 1]` in `f32`, the Rec. 709 luma summed with the
//! coefficients it derives from the sRGB primaries and D65 (fused
//! multiply-adds where the build targets FMA or NEON, a multiply and an
//! add otherwise), then rounded back to 8 bits, through buffers of 256
//! pixels: 9–17 ms of a 1080p frame here, thirty to sixty times the Sobel
//! sums. This module does the same arithmetic in one loop the compiler
//! vectorises. A grey of its own (say an integer Rec. 709) would differ
//! from `image`'s by a level at one colour in 280, and `detangle curl`'s
//! photos would no longer be judged exactly as a webcam's frames are.

use std::sync::OnceLock;

use image::{GrayImage, RgbImage};

/// The grey image of `rgb`, pixel for pixel what `image`'s `into_luma8`
/// gives.
pub fn rec709(rgb: &RgbImage) -> GrayImage {
    let (width, height) = rgb.dimensions();
    let mut grey = vec![0u8; width as usize * height as usize];
    convert_fastest(rgb.as_raw(), &mut grey, coefficients());
    GrayImage::from_raw(width, height, grey).expect("one byte per pixel")
}

/// [`convert`] on the widest vectors this CPU has.
fn convert_fastest(rgb: &[u8], grey: &mut [u8], coefficients: [f32; 3]) {
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked above.
        return unsafe { convert_avx2(rgb, grey, coefficients) };
    }
    convert(rgb, grey, coefficients);
}

/// Pixels converted per block: the channels are gathered into arrays
/// first, so that the arithmetic runs on whole vectors.
const BLOCK: usize = 16;

/// [`convert`] compiled for AVX2: the same operations, twice as wide.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn convert_avx2(rgb: &[u8], grey: &mut [u8], coefficients: [f32; 3]) {
    convert(rgb, grey, coefficients);
}

/// `image`'s arithmetic, block by block, then the pixels a block leaves.
#[inline(always)]
fn convert(rgb: &[u8], grey: &mut [u8], [kr, kg, kb]: [f32; 3]) {
    const SCALE: f32 = 1.0 / u8::MAX as f32;
    let luma = |r: f32, g: f32, b: f32| {
        let sum = add_product(
            add_product(add_product(0.0, r * SCALE, kr), g * SCALE, kg),
            b * SCALE,
            kb,
        );
        round(sum * f32::from(u8::MAX))
    };
    let blocks = grey
        .chunks_exact_mut(BLOCK)
        .zip(rgb.chunks_exact(3 * BLOCK));
    for (out, pixels) in blocks {
        let (mut r, mut g, mut b) = ([0.0; BLOCK], [0.0; BLOCK], [0.0; BLOCK]);
        for (i, pixel) in pixels.chunks_exact(3).enumerate() {
            (r[i], g[i], b[i]) = (
                f32::from(pixel[0]),
                f32::from(pixel[1]),
                f32::from(pixel[2]),
            );
        }
        for i in 0..BLOCK {
            out[i] = luma(r[i], g[i], b[i]);
        }
    }
    let done = grey.len() / BLOCK * BLOCK;
    for (out, pixel) in grey[done..].iter_mut().zip(rgb[3 * done..].chunks_exact(3)) {
        *out = luma(
            f32::from(pixel[0]),
            f32::from(pixel[1]),
            f32::from(pixel[2]),
        );
    }
}

/// `value.round() as u8` for `0 ≤ value < 2²²` (half away from zero), in
/// operations that vectorise: `f32::round` and `floor` are library calls
/// where SSE4.1 is not compiled in, and a saturating `as` keeps the loop
/// scalar. Adding 2²³ rounds to the nearest integer, and subtracting it
/// again is exact; `value − ⌊value⌋` is exact; and below 2²³ an integer's
/// value sits in the low bits of `f32` `2²³ + n`.
#[inline(always)]
fn round(value: f32) -> u8 {
    const TWO_TO_23: f32 = 8_388_608.0;
    let nearest = (value + TWO_TO_23) - TWO_TO_23;
    let floor = if nearest > value {
        nearest - 1.0
    } else {
        nearest
    };
    let rounded = if value - floor >= 0.5 {
        floor + 1.0
    } else {
        floor
    };
    (rounded.min(f32::from(u8::MAX)) + TWO_TO_23).to_bits() as u8
}

/// `sum + a × b`, fused exactly where `image` fuses it.
#[inline(always)]
fn add_product(sum: f32, a: f32, b: f32) -> f32 {
    if cfg!(any(
        all(
            any(target_arch = "x86", target_arch = "x86_64"),
            target_feature = "fma"
        ),
        all(target_arch = "aarch64", target_feature = "neon")
    )) {
        a.mul_add(b, sum)
    } else {
        sum + a * b
    }
}

/// The luma coefficients `image` uses for sRGB: the Y row of the RGB to
/// XYZ matrix of the BT.709 primaries under D65, as `moxcms` (its colour
/// library) derives it.
fn coefficients() -> [f32; 3] {
    static COEFFICIENTS: OnceLock<[f32; 3]> = OnceLock::new();
    *COEFFICIENTS.get_or_init(|| {
        moxcms::ColorPrimaries::BT_709
            .transform_to_xyz(moxcms::Chromaticity::D65)
            .v[1]
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{DynamicImage, Rgb};

    /// Every one of the 16.7 million colours, on every path this CPU runs
    /// (4096 × 4096 pixels are whole blocks; 37 × 3 leave 15 to the tail).
    #[test]
    fn every_colour_greys_as_image_greys_it() {
        let every = RgbImage::from_fn(4096, 4096, |x, y| {
            let i = y * 4096 + x;
            Rgb([(i >> 16) as u8, (i >> 8) as u8, i as u8])
        });
        let theirs = DynamicImage::ImageRgb8(every.clone()).into_luma8();
        let mut portable = vec![0; theirs.len()];
        convert(every.as_raw(), &mut portable, coefficients());
        for (path, ours) in [
            ("dispatched", rec709(&every).into_raw()),
            ("portable", portable),
        ] {
            let differ = every
                .pixels()
                .zip(ours.iter().zip(theirs.as_raw()))
                .find(|(_, (a, b))| a != b);
            assert_eq!(differ, None, "{path}: a colour, then our grey and image's");
        }
        let odd = RgbImage::from_fn(37, 3, |x, y| {
            Rgb([(x * 7) as u8, (y * 90) as u8, (x * y) as u8])
        });
        assert_eq!(rec709(&odd), DynamicImage::ImageRgb8(odd).into_luma8());
    }

    #[test]
    fn the_coefficients_are_rec_709s() {
        let [kr, kg, kb] = coefficients();
        for (k, rec709) in [(kr, 0.2126), (kg, 0.7152), (kb, 0.0722)] {
            assert!((k - rec709).abs() < 1e-4, "{k}");
        }
    }
}
