//! A synthetic wig: an image of hair strands hanging down, each a helix seen
//! from the side, with a known curl `R/P`.
//!
//! It stands in for the webcam in the demo and the tests (no build or CI
//! machine has a camera), and gives the curl estimator a ground truth to be
//! checked against, as the paper's Fig. 4 does with measured wigs. The
//! operator's CLI can write one to a file to look at.

use std::f64::consts::TAU;

use image::{GrayImage, Luma};

/// Everything that decides how a synthetic wig looks; the same value always
/// renders the same image.
#[derive(Debug, Clone, PartialEq)]
pub struct WigImage {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Curl `R/P`: the helix radius over its pitch. 0 is straight hair.
    pub curl: f64,
    /// Helix pitch `P`: the height of one turn, pixels; must be positive.
    pub pitch_px: f64,
    /// How many strands hang across the image.
    pub strands: u32,
    /// Width of one strand, pixels.
    pub strand_width_px: f64,
    /// Standard deviation of the sensor noise, grey levels (0–255).
    pub noise: f64,
    /// Seed of the strand positions, phases and tones and of the noise.
    pub seed: u64,
}

impl Default for WigImage {
    /// A 640×480 wig of straight hair; set `curl` for a curly one.
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            curl: 0.0,
            pitch_px: 48.0,
            strands: 120,
            strand_width_px: 2.0,
            noise: 2.0,
            seed: 1,
        }
    }
}

/// Background brightness at the centre, 0–1: light, like a studio backdrop.
const BACKGROUND: f64 = 0.80;
/// How much darker the image is in the corners than at the centre, 0–1.
const VIGNETTE: f64 = 0.06;

impl WigImage {
    /// Draws the wig: dark strands over a light, slightly vignetted
    /// background, anti-aliased, with a little noise.
    ///
    /// Strand `i` follows `x(y) = x0 + R sin(2π y / P + φ)` with `R = curl·P`,
    /// and `x0`, `φ` and its tone drawn from `seed`.
    pub fn render(&self) -> GrayImage {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut rng = SplitMix64(self.seed);
        let mut canvas = background(w, h);
        let radius = self.curl * self.pitch_px;
        let reach = radius + self.strand_width_px;
        for _ in 0..self.strands {
            let strand = Strand {
                x0: -reach + rng.uniform() * (w as f64 + 2.0 * reach),
                phase: rng.uniform() * TAU,
                tone: 0.12 + 0.20 * rng.uniform(),
            };
            self.draw(&mut canvas, w, h, radius, &strand);
        }
        GrayImage::from_fn(self.width, self.height, |x, y| {
            let value = canvas[y as usize * w + x as usize] * 255.0 + self.noise * rng.gaussian();
            Luma([value.round().clamp(0.0, 255.0) as u8])
        })
    }

    /// Paints one strand into `canvas` (brightness 0–1, row-major `w`×`h`).
    ///
    /// The strand is a polyline of steps no longer than half a pixel; its
    /// coverage of each pixel is the largest over its segments (so joints are
    /// not painted twice), then blended towards the strand's tone.
    fn draw(&self, canvas: &mut [f64], w: usize, h: usize, radius: f64, strand: &Strand) {
        let half = self.strand_width_px / 2.0;
        let margin = half + 1.5;
        let left = (strand.x0 - radius - margin).floor().max(0.0) as usize;
        let right = ((strand.x0 + radius + margin).ceil().max(0.0) as usize).min(w);
        if left >= right {
            return;
        }
        let cols = right - left;
        let mut coverage = vec![0.0f64; cols * h];
        let k = TAU / self.pitch_px;
        let x_at = |y: f64| strand.x0 + radius * (k * y + strand.phase).sin();
        let max_slope = radius * k;
        let dy = 0.5 / (1.0 + max_slope * max_slope).sqrt();
        let (y_start, y_end) = (-margin, h as f64 + margin);
        let mut a = (x_at(y_start), y_start);
        let mut y = y_start;
        while y < y_end {
            y = (y + dy).min(y_end);
            let b = (x_at(y), y);
            stamp_segment(&mut coverage, left, cols, h, a, b, half);
            a = b;
        }
        for row in 0..h {
            for col in 0..cols {
                let c = coverage[row * cols + col];
                if c > 0.0 {
                    let pixel = &mut canvas[row * w + left + col];
                    *pixel += (strand.tone - *pixel) * c;
                }
            }
        }
    }
}

/// One strand's random draw.
struct Strand {
    /// Centre line, pixels from the left edge.
    x0: f64,
    /// Phase of the helix at `y = 0`, radians.
    phase: f64,
    /// Brightness of the hair, 0–1.
    tone: f64,
}

/// The light background with a mild vignette, brightness 0–1.
fn background(w: usize, h: usize) -> Vec<f64> {
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let r2 = cx * cx + cy * cy;
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64 + 0.5 - cx, (i / w) as f64 + 0.5 - cy);
            BACKGROUND * (1.0 - VIGNETTE * (x * x + y * y) / r2)
        })
        .collect()
}

/// Raises `coverage` (columns from `left`, `cols` wide, `h` tall) to the
/// coverage of a round-capped segment from `a` to `b` of half-width `half`,
/// with a one-pixel linear ramp at its edge for anti-aliasing.
fn stamp_segment(
    coverage: &mut [f64],
    left: usize,
    cols: usize,
    h: usize,
    a: (f64, f64),
    b: (f64, f64),
    half: f64,
) {
    let reach = half + 0.5;
    let x_lo = (a.0.min(b.0) - reach).floor().max(left as f64) as usize;
    let x_hi = ((a.0.max(b.0) + reach).ceil().max(0.0) as usize).min(left + cols);
    let y_lo = (a.1.min(b.1) - reach).floor().max(0.0) as usize;
    let y_hi = ((a.1.max(b.1) + reach).ceil().max(0.0) as usize).min(h);
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    for py in y_lo..y_hi {
        for px in x_lo..x_hi {
            let (qx, qy) = (px as f64 + 0.5 - a.0, py as f64 + 0.5 - a.1);
            let t = if len2 > 0.0 {
                ((qx * dx + qy * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (ex, ey) = (qx - t * dx, qy - t * dy);
            let c = (reach - (ex * ex + ey * ey).sqrt()).clamp(0.0, 1.0);
            let cell = &mut coverage[py * cols + px - left];
            *cell = cell.max(c);
        }
    }
}

/// SplitMix64 (Steele, Lea and Flood 2014): a tiny, fast, seedable
/// generator, plenty for placing strands and adding noise reproducibly.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform on [0, 1).
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Approximately standard normal: the Irwin–Hall sum of four uniforms,
    /// centred and scaled to unit variance.
    fn gaussian(&mut self) -> f64 {
        let sum: f64 = (0..4).map(|_| self.uniform()).sum();
        (sum - 2.0) * 3f64.sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(curl: f64) -> WigImage {
        WigImage {
            width: 160,
            height: 120,
            strands: 30,
            curl,
            ..WigImage::default()
        }
    }

    #[test]
    fn same_seed_same_image_and_another_seed_another() {
        let a = small(0.2).render();
        assert_eq!(a, small(0.2).render());
        let other = WigImage {
            seed: 2,
            ..small(0.2)
        }
        .render();
        assert_ne!(a, other);
        assert_eq!(a.dimensions(), (160, 120));
    }

    #[test]
    fn strands_are_darker_than_the_background() {
        let image = small(0.0).render();
        let (min, max) = image
            .pixels()
            .fold((255u8, 0u8), |(lo, hi), p| (lo.min(p[0]), hi.max(p[0])));
        assert!(min < 100, "darkest {min}");
        assert!(max > 190, "lightest {max}");
    }

    #[test]
    fn straight_hair_is_the_same_in_every_row_but_for_noise() {
        let image = WigImage {
            noise: 0.0,
            ..small(0.0)
        }
        .render();
        let (w, h) = image.dimensions();
        // The vignette changes slowly down the image; strands do not move.
        for x in 0..w {
            let top = image.get_pixel(x, h / 2 - 5)[0] as i32;
            let bottom = image.get_pixel(x, h / 2 + 5)[0] as i32;
            assert!((top - bottom).abs() <= 2, "column {x}: {top} vs {bottom}");
        }
    }
}
