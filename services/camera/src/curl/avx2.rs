//! The AVX2 kernel: the crop walked down in strips 32 columns wide, each
//! row's filters kept in registers, nothing stored.
//!
//! For every row `r`, a strip takes the horizontal difference
//! `H = r[x+1] − r[x−1]` and the horizontal smoothing
//! `T = r[x−1] + 2 r[x] + r[x+1]`, in two vectors of 16 `i16` lanes; row
//! `y`'s gradients are then `Gx = H(y−1) + 2 H(y) + H(y+1)` and
//! `Gy = T(y+1) − T(y−1)`. Walking down the rows keeps the last two rows'
//! `H` and `T` in registers, so each pixel is loaded three times (at
//! `x−1`, `x`, `x+1`) and widened once per load, and nothing is written
//! back. `|G| ≤ 1020` adds up in `u16` lanes for [`FLUSH_ROWS`] rows
//! before it is widened to `u32`.
//!
//! The crop's first and last columns, whose neighbours repeat the edge,
//! are summed in scalar code; the columns a whole strip does not cover
//! are taken by one last strip that ends at the edge, with the lanes
//! already counted masked out.

use std::arch::x86_64::{
    __m128i, __m256i, _mm_loadu_si128, _mm256_abs_epi16, _mm256_add_epi16, _mm256_add_epi32,
    _mm256_and_si256, _mm256_cmpgt_epi16, _mm256_cvtepu8_epi16, _mm256_set1_epi16,
    _mm256_setr_epi16, _mm256_setzero_si256, _mm256_sub_epi16, _mm256_unpackhi_epi16,
    _mm256_unpacklo_epi16,
};

use super::CropRows;

/// `i16` lanes in one AVX2 vector.
const LANES: usize = 16;

/// Columns one strip covers: two vectors, for two independent chains.
const STRIP: usize = 2 * LANES;

/// The narrowest crop the strips take: its two edge columns and one strip.
pub(super) const MIN_WIDTH: usize = STRIP + 2;

/// Rows a `u16` lane adds up before it could wrap: `64 × 1020 ≤ 65535`.
const FLUSH_ROWS: usize = 64;

/// Whether this CPU runs the kernel (the answer is cached by `std`).
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx2")
}

/// `(Σ|Gx|, Σ|Gy|)` over every pixel of `crop`.
///
/// # Panics
///
/// When the CPU has no AVX2 or `crop` is narrower than [`MIN_WIDTH`].
pub(super) fn gradient_sums(crop: &CropRows) -> (u64, u64) {
    assert!(available(), "the AVX2 kernel needs a CPU with AVX2");
    assert!(crop.width >= MIN_WIDTH, "a crop this narrow has no strip");
    // SAFETY: the CPU has AVX2, checked above.
    let inside = unsafe { interior_sums(crop) };
    let left = edge_column(crop, 0);
    let right = edge_column(crop, crop.width - 1);
    (inside.0 + left.0 + right.0, inside.1 + left.1 + right.1)
}

/// The sums over the columns `1..width−1`, strip by strip.
#[target_feature(enable = "avx2")]
fn interior_sums(crop: &CropRows) -> (u64, u64) {
    let end = crop.width - 1;
    let (mut sum_x, mut sum_y) = (0, 0);
    let mut add = |(x, y): (u64, u64)| {
        sum_x += x;
        sum_y += y;
    };
    let mut x = 1;
    while x + STRIP <= end {
        add(strip(crop, x, 0));
        x += STRIP;
    }
    if x < end {
        let start = end - STRIP;
        add(strip(crop, start, x - start));
    }
    (sum_x, sum_y)
}

/// The sums over the columns `x..x+32` of every row, but for the first
/// `skip` of them.
#[target_feature(enable = "avx2")]
fn strip(crop: &CropRows, x: usize, skip: usize) -> (u64, u64) {
    let h = crop.height;
    let zero = _mm256_setzero_si256();
    let skip = _mm256_set1_epi16(skip as i16 - 1);
    let lanes = _mm256_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let keep = [
        _mm256_cmpgt_epi16(lanes, skip),
        _mm256_cmpgt_epi16(
            _mm256_add_epi16(lanes, _mm256_set1_epi16(LANES as i16)),
            skip,
        ),
    ];
    let first = crop.row(0);
    let mut above = [filters(first, x), filters(first, x + LANES)];
    let mut here = above;
    let (mut wide_x, mut wide_y) = (zero, zero);
    let mut y = 0;
    while y < h {
        let (mut abs_x, mut abs_y) = ([zero; 2], [zero; 2]);
        let end = (y + FLUSH_ROWS).min(h);
        while y < end {
            let row = crop.row((y + 1).min(h - 1));
            for k in 0..2 {
                let below = filters(row, x + k * LANES);
                let gx = _mm256_add_epi16(
                    _mm256_add_epi16(above[k].0, below.0),
                    _mm256_add_epi16(here[k].0, here[k].0),
                );
                let gy = _mm256_sub_epi16(below.1, above[k].1);
                abs_x[k] = _mm256_add_epi16(abs_x[k], _mm256_abs_epi16(gx));
                abs_y[k] = _mm256_add_epi16(abs_y[k], _mm256_abs_epi16(gy));
                (above[k], here[k]) = (here[k], below);
            }
            y += 1;
        }
        for k in 0..2 {
            wide_x = _mm256_add_epi32(wide_x, widened(_mm256_and_si256(abs_x[k], keep[k])));
            wide_y = _mm256_add_epi32(wide_y, widened(_mm256_and_si256(abs_y[k], keep[k])));
        }
    }
    (lane_sum(wide_x), lane_sum(wide_y))
}

/// One row's `(H, T)` over the 16 columns from `x`.
#[target_feature(enable = "avx2")]
#[inline]
fn filters(row: &[u8], x: usize) -> (__m256i, __m256i) {
    let (left, middle, right) = (widen(row, x - 1), widen(row, x), widen(row, x + 1));
    let difference = _mm256_sub_epi16(right, left);
    let smoothing = _mm256_add_epi16(
        _mm256_add_epi16(left, right),
        _mm256_add_epi16(middle, middle),
    );
    (difference, smoothing)
}

/// The 16 pixels from `x`, as `i16` lanes.
#[target_feature(enable = "avx2")]
#[inline]
fn widen(row: &[u8], x: usize) -> __m256i {
    let bytes: &[u8; LANES] = row[x..x + LANES].try_into().expect("16 bytes");
    // SAFETY: `bytes` is 16 readable bytes, and the load has no alignment
    // requirement.
    _mm256_cvtepu8_epi16(unsafe { _mm_loadu_si128(bytes.as_ptr().cast::<__m128i>()) })
}

/// `u16` lanes added pairwise into `u32` lanes.
#[target_feature(enable = "avx2")]
#[inline]
fn widened(v: __m256i) -> __m256i {
    let zero = _mm256_setzero_si256();
    _mm256_add_epi32(
        _mm256_unpacklo_epi16(v, zero),
        _mm256_unpackhi_epi16(v, zero),
    )
}

/// The sum of the eight `u32` lanes.
#[target_feature(enable = "avx2")]
#[inline]
fn lane_sum(v: __m256i) -> u64 {
    // SAFETY: a vector of 256 bits is eight `u32`s, any bits allowed.
    let lanes: [u32; 8] = unsafe { std::mem::transmute(v) };
    lanes.iter().map(|&lane| u64::from(lane)).sum()
}

/// The sums over column `x` alone, its missing neighbour the edge repeated.
fn edge_column(crop: &CropRows, x: usize) -> (u64, u64) {
    let (left, right) = (x.saturating_sub(1), (x + 1).min(crop.width - 1));
    let h = crop.height;
    let pixel = |y: usize, x: usize| i32::from(crop.row(y)[x]);
    let (mut sum_x, mut sum_y) = (0u64, 0u64);
    for y in 0..h {
        let (a, b) = (y.saturating_sub(1), (y + 1).min(h - 1));
        let smoothed = |x| pixel(a, x) + 2 * pixel(y, x) + pixel(b, x);
        let across = |y| pixel(y, left) + 2 * pixel(y, x) + pixel(y, right);
        sum_x += u64::from((smoothed(right) - smoothed(left)).unsigned_abs());
        sum_y += u64::from((across(b) - across(a)).unsigned_abs());
    }
    (sum_x, sum_y)
}
