//! The portable kernel: one pass per row over `i16` lanes any target's
//! autovectoriser handles (SSE2, NEON). It runs where AVX2 is missing and
//! on crops too narrow for the AVX2 strips.
//!
//! Per row, the Sobel kernel splits into a vertical smoothing and a
//! horizontal difference (for `Gx`) and a vertical difference and a
//! horizontal smoothing (for `Gy`), over rows padded by one repeated pixel
//! each side.

use super::CropRows;

/// `(Σ|Gx|, Σ|Gy|)` over every pixel of `crop`.
pub(super) fn gradient_sums(crop: &CropRows) -> (u64, u64) {
    let (w, h) = (crop.width, crop.height);
    let mut padded = [vec![0i16; w + 2], vec![0i16; w + 2], vec![0i16; w + 2]];
    let fill = |dst: &mut Vec<i16>, src: &[u8]| {
        dst[0] = i16::from(src[0]);
        for (d, &s) in dst[1..=w].iter_mut().zip(src) {
            *d = i16::from(s);
        }
        dst[w + 1] = i16::from(src[w - 1]);
    };
    let (mut smooth, mut diff) = (vec![0i16; w + 2], vec![0i16; w + 2]);
    let (mut sum_x, mut sum_y) = (0u64, 0u64);
    fill(&mut padded[0], crop.row(0));
    fill(&mut padded[1], crop.row(0));
    for y in 0..h {
        fill(&mut padded[2], crop.row((y + 1).min(h - 1)));
        let [above, here, below] = &padded;
        for (((s, d), (a, c)), b) in smooth
            .iter_mut()
            .zip(diff.iter_mut())
            .zip(above.iter().zip(here))
            .zip(below)
        {
            *s = a + 2 * c + b;
            *d = b - a;
        }
        sum_x += row_sum(&smooth, &diff, w, |s, _, _, _, _, s2| s2 - s);
        sum_y += row_sum(&smooth, &diff, w, |_, d0, d1, d2, _, _| d0 + 2 * d1 + d2);
        padded.rotate_left(1);
    }
    (sum_x, sum_y)
}

/// Σ over one row of `|g|`, where `g` is computed from the columns
/// `i, i+1, i+2` of the smoothed and differenced rows.
#[inline(always)]
fn row_sum(
    smooth: &[i16],
    diff: &[i16],
    w: usize,
    g: impl Fn(i16, i16, i16, i16, i16, i16) -> i16,
) -> u64 {
    let mut total = 0u32;
    let (s, d) = (&smooth[..w + 2], &diff[..w + 2]);
    for i in 0..w {
        total += u32::from(g(s[i], d[i], d[i + 1], d[i + 2], s[i + 1], s[i + 2]).unsigned_abs());
    }
    u64::from(total)
}
