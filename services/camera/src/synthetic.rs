//! A synthetic wig: a photograph-like image of hair strands hanging down,
//! each a helix of known curl `R/P`, for the curl estimator to be checked
//! against (as the paper's Fig. 4 does with measured wigs).
//!
//! Each strand is a 3-D helix `(x0 + R sin θ, y, z0 + R cos θ)`, `θ = 2π y/P
//! + φ`, seen through a pinhole camera (so nearer strands look larger and
//! their turns wider), shaded by a light that makes a highlight where a
//! fibre's tangent lies across the light (Kajiya–Kay), in one of several
//! hair colours over a blue-grey backdrop, lit evenly, from the side or
//! dimly, then blurred by the lens and given sensor noise. It stands in for
//! the webcam in the demo and the tests, and `detangle wig-image` writes
//! sets of them with their true `R/P`.

use std::f64::consts::TAU;

use image::{GrayImage, Rgb, Rgb32FImage, RgbImage};

/// A hair colour, as linear RGB reflectance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HairColour {
    /// Near black.
    Black,
    /// Mid brown.
    Brown,
    /// Blonde: the least contrast against the backdrop in grey.
    Blonde,
    /// Auburn.
    Red,
    /// Grey-white.
    Grey,
}

impl HairColour {
    /// Every colour, for a set that spans them.
    pub const ALL: [HairColour; 5] = [
        HairColour::Black,
        HairColour::Brown,
        HairColour::Blonde,
        HairColour::Red,
        HairColour::Grey,
    ];

    /// Its name in file names and tables.
    pub fn name(self) -> &'static str {
        match self {
            HairColour::Black => "black",
            HairColour::Brown => "brown",
            HairColour::Blonde => "blonde",
            HairColour::Red => "red",
            HairColour::Grey => "grey",
        }
    }

    /// The colour called `name`.
    pub fn from_name(name: &str) -> Option<HairColour> {
        HairColour::ALL.into_iter().find(|c| c.name() == name)
    }

    fn rgb(self) -> [f64; 3] {
        match self {
            HairColour::Black => [0.05, 0.045, 0.04],
            HairColour::Brown => [0.30, 0.18, 0.10],
            HairColour::Blonde => [0.85, 0.70, 0.45],
            HairColour::Red => [0.55, 0.22, 0.10],
            HairColour::Grey => [0.78, 0.78, 0.75],
        }
    }
}

/// How the wig is lit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lighting {
    /// Even studio light.
    Studio,
    /// A lamp to one side: brighter on the left, with strong highlights.
    Side,
    /// Half the exposure: less contrast, relatively more noise.
    Dim,
}

impl Lighting {
    /// Every lighting, for a set that spans them.
    pub const ALL: [Lighting; 3] = [Lighting::Studio, Lighting::Side, Lighting::Dim];

    /// Its name in file names and tables.
    pub fn name(self) -> &'static str {
        match self {
            Lighting::Studio => "studio",
            Lighting::Side => "side",
            Lighting::Dim => "dim",
        }
    }

    /// The lighting called `name`.
    pub fn from_name(name: &str) -> Option<Lighting> {
        Lighting::ALL.into_iter().find(|l| l.name() == name)
    }

    /// (exposure, left-to-right falloff, highlight strength).
    fn params(self) -> (f64, f64, f64) {
        match self {
            Lighting::Studio => (1.0, 0.0, 0.25),
            Lighting::Side => (1.0, 0.35, 0.6),
            Lighting::Dim => (0.5, 0.0, 0.25),
        }
    }
}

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
    /// Helix pitch `P` at the middle depth: the height of one turn, pixels.
    pub pitch_px: f64,
    /// How many strands hang across the wig.
    pub strands: u32,
    /// Width of one strand at the middle depth, pixels.
    pub strand_width_px: f64,
    /// The wig's share of the image width, centred, and of its height from
    /// the top: the rest is backdrop (the auto crop finds the hair in it).
    pub coverage: (f64, f64),
    /// Depth of the wig over the camera distance: 0 is orthographic, 0.3
    /// makes the nearest strands 35 % larger than the farthest.
    pub perspective: f64,
    /// Hair colour.
    pub colour: HairColour,
    /// Lighting.
    pub lighting: Lighting,
    /// Lens blur, standard deviation in pixels (0: none).
    pub blur_px: f64,
    /// Standard deviation of the sensor noise, grey levels (0–255).
    pub noise: f64,
    /// Seed of the strand positions, depths, phases and tones and of the noise.
    pub seed: u64,
}

impl Default for WigImage {
    /// A 640×480 wig of straight brown hair filling the frame, evenly lit;
    /// set `curl` for a curly one.
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            curl: 0.0,
            pitch_px: 48.0,
            strands: 120,
            strand_width_px: 2.0,
            coverage: (1.0, 1.0),
            perspective: 0.2,
            colour: HairColour::Brown,
            lighting: Lighting::Studio,
            blur_px: 0.7,
            noise: 2.0,
            seed: 1,
        }
    }
}

/// Backdrop reflectance: a blue-grey cloth, mid grey in luma, so that dark
/// and light hair both stand out.
const BACKDROP: [f64; 3] = [0.45, 0.55, 0.70];
/// How much darker the image is in the corners than at the centre, 0–1.
const VIGNETTE: f64 = 0.06;

impl WigImage {
    /// The wig in colour: strands over the backdrop, anti-aliased, lit,
    /// blurred, with noise.
    pub fn render_rgb(&self) -> RgbImage {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut rng = SplitMix64(self.seed);
        let (exposure, falloff, highlight) = self.lighting.params();
        let light = |x: f64| exposure * (1.0 - falloff * (x / w as f64 - 0.5));
        let mut canvas: Vec<[f64; 3]> = background(w, h)
            .into_iter()
            .enumerate()
            .map(|(i, v)| BACKDROP.map(|c| c * v * light((i % w) as f64)))
            .collect();
        let (span_x, span_y) = self.coverage;
        let (left, right) = (
            w as f64 * (1.0 - span_x) / 2.0,
            w as f64 * (1.0 + span_x) / 2.0,
        );
        let bottom = h as f64 * span_y;
        for _ in 0..self.strands {
            let strand = Strand {
                x0: left + rng.uniform() * (right - left),
                depth: self.perspective * (rng.uniform() - 0.5),
                phase: rng.uniform() * TAU,
                shade: 0.8 + 0.4 * rng.uniform(),
                bottom: bottom * (0.9 + 0.1 * rng.uniform()),
            };
            self.draw(&mut canvas, w, h, &strand, highlight, &light);
        }
        let mut image = Rgb32FImage::from_fn(self.width, self.height, |x, y| {
            let c = canvas[y as usize * w + x as usize];
            Rgb([c[0] as f32, c[1] as f32, c[2] as f32])
        });
        if self.blur_px > 0.0 {
            image = image::imageops::blur(&image, self.blur_px as f32);
        }
        RgbImage::from_fn(self.width, self.height, |x, y| {
            let c = image.get_pixel(x, y).0;
            Rgb(c.map(|v| {
                let value = f64::from(v) * 255.0 + self.noise * rng.gaussian();
                value.round().clamp(0.0, 255.0) as u8
            }))
        })
    }

    /// The wig in grey, as the estimator sees it.
    pub fn render(&self) -> GrayImage {
        crate::grey::rec709(&self.render_rgb())
    }

    /// Paints one strand into `canvas` (linear RGB, row-major `w`×`h`).
    ///
    /// The helix is projected point by point (steps of at most half a
    /// pixel); each pixel takes the largest coverage of any segment (so
    /// joints are not painted twice) and the shade of that segment, then is
    /// blended towards the hair's colour.
    fn draw(
        &self,
        canvas: &mut [[f64; 3]],
        w: usize,
        h: usize,
        strand: &Strand,
        highlight: f64,
        light: &dyn Fn(f64) -> f64,
    ) {
        let focal = 1.0;
        let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
        let radius = self.curl * self.pitch_px;
        let k = TAU / self.pitch_px;
        let project = |y: f64| -> (f64, f64) {
            let theta = k * y + strand.phase;
            let z = strand.depth + self.perspective * radius * theta.cos() / self.pitch_px * 0.1;
            let scale = focal / (focal + z);
            let x = strand.x0 + radius * theta.sin();
            (cx + (x - cx) * scale, cy + (y - cy) * scale)
        };
        let scale = focal / (focal + strand.depth);
        let half = self.strand_width_px * scale / 2.0;
        let margin = half + 1.5;
        let max_slope = radius * k;
        let dy = 0.5 / (1.0 + max_slope * max_slope).sqrt() / scale.max(0.5);
        let points: Vec<(f64, f64)> = std::iter::successors(Some(-margin / scale), |y| {
            (*y < strand.bottom).then_some((y + dy).min(strand.bottom))
        })
        .map(project)
        .collect();
        let x_lo = points.iter().map(|p| p.0).fold(f64::INFINITY, f64::min) - margin;
        let x_hi = points.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max) + margin;
        let left = x_lo.floor().max(0.0) as usize;
        let right = (x_hi.ceil().max(0.0) as usize).min(w);
        if left >= right {
            return;
        }
        let cols = right - left;
        let mut coverage = vec![(0.0f64, 0.0f64); cols * h];
        // The light comes from the upper left; a fibre glints where its
        // tangent lies across it.
        let to_light = (-0.6f64, -0.8f64);
        for pair in points.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let (tx, ty) = (b.0 - a.0, b.1 - a.1);
            let length = (tx * tx + ty * ty).sqrt().max(1e-12);
            let along = (tx * to_light.0 + ty * to_light.1) / length;
            let glint = (1.0 - along * along).max(0.0).sqrt().powi(8);
            let shade = strand.shade * (0.75 + highlight * glint);
            stamp_segment(&mut coverage, left, cols, h, a, b, half, shade);
        }
        let colour = self.colour.rgb();
        for row in 0..h {
            for col in 0..cols {
                let (c, shade) = coverage[row * cols + col];
                if c > 0.0 {
                    let x = left + col;
                    let lit = shade * light(x as f64);
                    let pixel = &mut canvas[row * w + x];
                    for (p, hair) in pixel.iter_mut().zip(colour) {
                        *p += ((hair * lit).min(1.0) - *p) * c;
                    }
                }
            }
        }
    }
}

/// One strand's random draw.
struct Strand {
    /// Centre line at the middle depth, pixels from the left edge.
    x0: f64,
    /// Depth relative to the camera distance, about 0.
    depth: f64,
    /// Phase of the helix at `y = 0`, radians.
    phase: f64,
    /// The strand's own brightness factor.
    shade: f64,
    /// Where the strand's free end hangs, pixels from the top.
    bottom: f64,
}

/// The vignette's brightness factor, row-major.
fn background(w: usize, h: usize) -> Vec<f64> {
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let r2 = cx * cx + cy * cy;
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64 + 0.5 - cx, (i / w) as f64 + 0.5 - cy);
            1.0 - VIGNETTE * (x * x + y * y) / r2
        })
        .collect()
}

/// Raises `coverage` (columns from `left`, `cols` wide, `h` tall) to the
/// coverage of a round-capped segment from `a` to `b` of half-width `half`,
/// with a one-pixel linear ramp at its edge for anti-aliasing; a pixel it
/// raises takes its `shade`.
#[allow(clippy::too_many_arguments)]
fn stamp_segment(
    coverage: &mut [(f64, f64)],
    left: usize,
    cols: usize,
    h: usize,
    a: (f64, f64),
    b: (f64, f64),
    half: f64,
    shade: f64,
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
            if c > cell.0 {
                *cell = (c, shade);
            }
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
    fn every_colour_stands_out_from_the_backdrop_in_every_lighting() {
        for colour in HairColour::ALL {
            for lighting in Lighting::ALL {
                let image = WigImage {
                    colour,
                    lighting,
                    noise: 0.0,
                    ..small(0.0)
                }
                .render();
                let (min, max) = image
                    .pixels()
                    .fold((255u8, 0u8), |(lo, hi), p| (lo.min(p[0]), hi.max(p[0])));
                assert!(max - min > 15, "{colour:?} {lighting:?}: {min}..{max}");
            }
        }
    }

    #[test]
    fn outside_its_coverage_the_image_is_backdrop() {
        let image = WigImage {
            coverage: (0.5, 0.6),
            perspective: 0.0,
            noise: 0.0,
            ..small(0.3)
        }
        .render();
        let backdrop = WigImage {
            strands: 0,
            noise: 0.0,
            ..small(0.3)
        }
        .render();
        let (w, h) = image.dimensions();
        let reach = (0.3 * 48.0 + 3.0) as u32;
        for (x, y, p) in image.enumerate_pixels() {
            let outside = x + reach < w / 4 || x > 3 * w / 4 + reach || y > h * 6 / 10 + 3;
            if outside {
                let b = backdrop.get_pixel(x, y)[0];
                assert!(p[0].abs_diff(b) <= 1, "({x}, {y}): {} vs {b}", p[0]);
            }
        }
        assert_ne!(image, backdrop);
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
