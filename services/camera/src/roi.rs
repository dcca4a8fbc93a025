//! Finding the hair in a frame, for `camera.roi = "auto"`.
//!
//! The backdrop behind the wig is smooth (a cloth, a wall); hair is edges
//! everywhere. So the hair's box is where the gradient energy is: the
//! energy `|∂x| + |∂y|` (central differences, every second pixel) is summed
//! per column, the profile smoothed over a fortieth of the width, and the
//! box spans the columns above a quarter of the way from the profile's low
//! tenth percentile to its high one; then the same for the rows inside
//! those columns. Sensor noise and a vignette lift the floor evenly and do
//! not move the box.

use detangle_shared::messages::PixelRect;
use image::GrayImage;

/// Step between the pixels sampled, in each direction.
const STEP: usize = 2;
/// Where, between the profile's floor and its top, the threshold lies.
const THRESHOLD: f64 = 0.25;
/// The smallest box worth measuring, pixels on a side.
const MIN_SIDE: u32 = 8;
/// Mean energy per sampled pixel below which an even profile is backdrop
/// (sensor noise of a few grey levels gives about 5) and above which it is
/// hair filling the frame.
const EVEN_HAIR: f64 = 12.0;

/// The box around the hair in `image` (columns first, then rows within
/// them; where the columns are all alike, the rows over the whole width),
/// or `None` where nothing stands out from the backdrop (a flat frame, or one of weak noise alone): then there
/// is no hair to crop to. Noise strong enough to look like hair everywhere
/// gives the whole frame.
pub fn find_hair(image: &GrayImage) -> Option<PixelRect> {
    let (w, h) = (image.width() as usize, image.height() as usize);
    if w < 3 || h < 3 {
        return None;
    }
    let pixel = |x: usize, y: usize| i32::from(image.as_raw()[y * w + x]);
    let energy = |x: usize, y: usize| {
        ((pixel(x + 1, y) - pixel(x - 1, y)).abs() + (pixel(x, y + 1) - pixel(x, y - 1)).abs())
            as f64
    };
    let xs: Vec<usize> = (1..w - 1).step_by(STEP).collect();
    let ys: Vec<usize> = (1..h - 1).step_by(STEP).collect();
    let columns: Vec<f64> = xs
        .iter()
        .map(|&x| ys.iter().map(|&y| energy(x, y)).sum())
        .collect();
    let rows_within = |left: usize, right: usize| -> Vec<f64> {
        ys.iter()
            .map(|&y| xs[left..=right].iter().map(|&x| energy(x, y)).sum())
            .collect()
    };
    let ((left, right), (top, bottom)) = match span(&columns, ys.len(), false) {
        // The columns showed hair is there: rows all alike are hair from
        // top to bottom (a wig hanging past the frame), whatever their energy.
        Some((left, right)) => {
            let rows = rows_within(left, right);
            ((left, right), span(&rows, right - left + 1, true)?)
        }
        // Columns all alike and weak: faint hair across the whole width
        // (then the rows show where it ends), or none at all.
        None => {
            let rows = rows_within(0, xs.len() - 1);
            ((0, xs.len() - 1), span(&rows, xs.len(), false)?)
        }
    };
    let (x0, x1) = ((xs[left] - 1) as u32, (xs[right] + 1).min(w - 1) as u32);
    let (y0, y1) = ((ys[top] - 1) as u32, (ys[bottom] + 1).min(h - 1) as u32);
    let rect = PixelRect {
        x: x0,
        y: y0,
        width: x1 - x0 + 1,
        height: y1 - y0 + 1,
    };
    (rect.width >= MIN_SIDE && rect.height >= MIN_SIDE).then_some(rect)
}

/// The first and last index of `profile` (each entry a sum over
/// `samples` pixels), smoothed, above the threshold. An even profile is
/// all hair when `even_is_hair` or its energy is high, and `None` (no hair)
/// otherwise.
fn span(profile: &[f64], samples: usize, even_is_hair: bool) -> Option<(usize, usize)> {
    let n = profile.len();
    let radius = (n / 80).max(1);
    let smoothed: Vec<f64> = (0..n)
        .map(|i| {
            let window = &profile[i.saturating_sub(radius)..(i + radius + 1).min(n)];
            window.iter().sum::<f64>() / window.len() as f64
        })
        .collect();
    let mut sorted = smoothed.clone();
    sorted.sort_by(f64::total_cmp);
    let (floor, top) = (sorted[n / 10], sorted[n - 1 - n / 10]);
    if top <= floor * 1.5 {
        let even_hair = even_is_hair || floor / samples as f64 > EVEN_HAIR;
        return even_hair.then_some((0, n - 1));
    }
    let threshold = floor + THRESHOLD * (top - floor);
    let first = smoothed.iter().position(|&e| e > threshold)?;
    let last = smoothed.iter().rposition(|&e| e > threshold)?;
    Some((first, last))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{HairColour, Lighting, WigImage};

    /// A wig covering the middle half of the width and the top 60 % of the height.
    fn framed(curl: f64, colour: HairColour, lighting: Lighting) -> WigImage {
        WigImage {
            width: 320,
            height: 240,
            strands: 60,
            curl,
            coverage: (0.5, 0.6),
            colour,
            lighting,
            ..WigImage::default()
        }
    }

    #[test]
    fn the_box_is_found_around_the_hair_whatever_its_curl_colour_or_light() {
        for (curl, colour, lighting) in [
            (0.0, HairColour::Black, Lighting::Studio),
            (0.3, HairColour::Blonde, Lighting::Side),
            (0.8, HairColour::Red, Lighting::Dim),
            (0.1, HairColour::Grey, Lighting::Studio),
        ] {
            let wig = framed(curl, colour, lighting);
            let found = find_hair(&wig.render()).unwrap();
            // The strands' centre lines span x 80..240; the curl's radius
            // and the perspective (nearer strands up to 1/(1 − 0.1) larger,
            // about the centre x = 160) widen that.
            let radius = curl * wig.pitch_px;
            let widest = 160.0 + (80.0 + radius) / (1.0 - wig.perspective / 2.0);
            let case = format!("{curl} {colour:?} {lighting:?}: {found:?}");
            let (left, right) = (f64::from(found.x), f64::from(found.x + found.width));
            assert!(left >= 320.0 - widest - 8.0 && left <= 88.0, "{case}");
            assert!(right <= widest + 8.0 && right >= 232.0, "{case}");
            assert!(found.y <= 4, "{case}");
            assert!(
                ((found.y + found.height) as i64 - 140).abs() <= 16,
                "{case}"
            );
        }
    }

    #[test]
    fn hair_hanging_past_the_bottom_keeps_its_columns_in_any_light() {
        let wig = WigImage {
            coverage: (0.5, 1.2),
            ..framed(0.2, HairColour::Blonde, Lighting::Dim)
        };
        let found = find_hair(&wig.render()).unwrap();
        assert!(found.width < 220 && found.x > 40, "{found:?}");
        assert!(found.y <= 4 && found.y + found.height >= 236, "{found:?}");
    }

    #[test]
    fn a_frame_without_hair_has_no_box() {
        let empty = WigImage {
            strands: 0,
            ..framed(0.3, HairColour::Brown, Lighting::Studio)
        };
        assert_eq!(find_hair(&empty.render()), None);
        assert_eq!(find_hair(&GrayImage::new(64, 48)), None);
        assert_eq!(find_hair(&GrayImage::new(2, 2)), None);
    }

    #[test]
    fn a_frame_full_of_hair_is_its_own_box() {
        let full = WigImage {
            width: 320,
            height: 240,
            strands: 80,
            curl: 0.2,
            ..WigImage::default()
        };
        let found = find_hair(&full.render()).unwrap();
        assert!(found.width >= 300 && found.height >= 200, "{found:?}");
    }
}
