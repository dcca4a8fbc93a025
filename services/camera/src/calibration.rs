//! From the raw gradient ratio to the curl `R/P`.
//!
//! The paper's `R_C = min(1, Σ|Gy|/Σ|Gx|)` saturates early: the side view of
//! an ideal helix has `Σ|Gy|/Σ|Gx| = 4 R/P`, so every curl above `R/P =
//! 0.25` reads 1, and blur, noise and lighting bend the line below it. A
//! monotone calibration, fitted over synthetic wigs of known `R/P` by
//! `detangle vision-eval` (isotonic regression, the pool-adjacent-violators
//! algorithm), maps the unsaturated ratio back to `R/P`, which is what the
//! sigmoid's `k` was fitted against.

/// A monotone, piecewise-linear map from the raw ratio to `R/P`, flat
/// beyond its first and last points.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    points: Vec<[f64; 2]>,
}

/// How many points a fitted calibration keeps at most.
pub const MAX_POINTS: usize = 16;

impl Calibration {
    /// The calibration through `points` (raw ratio, `R/P`), which must rise
    /// in the ratio and not fall in `R/P` (the configuration checks it);
    /// `None` when there are none.
    pub fn new(points: &[[f64; 2]]) -> Option<Calibration> {
        (!points.is_empty()).then(|| Calibration {
            points: points.to_vec(),
        })
    }

    /// Its points, for the configuration.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    /// The curl `R/P` for the raw ratio `ratio`, in `[0, 1]`.
    pub fn apply(&self, ratio: f64) -> f64 {
        let p = &self.points;
        let curl = match p.iter().position(|q| q[0] >= ratio) {
            Some(0) => p[0][1],
            None => p[p.len() - 1][1],
            Some(i) => {
                let ([x0, y0], [x1, y1]) = (p[i - 1], p[i]);
                y0 + (y1 - y0) * (ratio - x0) / (x1 - x0)
            }
        };
        curl.clamp(0.0, 1.0)
    }

    /// Fits the monotone calibration to `samples` of (raw ratio, true `R/P`):
    /// isotonic regression of `R/P` on the ratio, whose blocks become points
    /// at their mean ratio and mean `R/P`, thinned to [`MAX_POINTS`] evenly
    /// in rank. `None` unless the samples give at least two points (two
    /// distinct ratios with distinct curls).
    pub fn fit(samples: &[(f64, f64)]) -> Option<Calibration> {
        let mut sorted: Vec<(f64, f64)> = samples
            .iter()
            .copied()
            .filter(|(r, c)| r.is_finite() && c.is_finite())
            .collect();
        sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
        // Blocks of (sum of ratios, sum of curls, count), pooled while a
        // block's mean curl falls below the one before it.
        let mut blocks: Vec<(f64, f64, f64)> = vec![];
        for (r, c) in sorted {
            blocks.push((r, c, 1.0));
            while blocks.len() > 1 {
                let (last, before) = (blocks[blocks.len() - 1], blocks[blocks.len() - 2]);
                if last.1 / last.2 >= before.1 / before.2 {
                    break;
                }
                blocks.pop();
                let merged = blocks.last_mut().expect("two blocks or more");
                *merged = (merged.0 + last.0, merged.1 + last.1, merged.2 + last.2);
            }
        }
        // Blocks of the same curl (a set of discrete true values gives
        // many) become one point at their mean ratio, so the map has no
        // flat steps between them.
        let mut merged: Vec<(f64, f64, f64)> = vec![];
        for block in blocks {
            match merged.last_mut() {
                Some(last) if (last.1 / last.2 - block.1 / block.2).abs() < 1e-9 => {
                    *last = (last.0 + block.0, last.1 + block.1, last.2 + block.2);
                }
                _ => merged.push(block),
            }
        }
        let mut points: Vec<[f64; 2]> = merged.iter().map(|b| [b.0 / b.2, b.1 / b.2]).collect();
        points.dedup_by(|b, a| b[0] <= a[0]);
        if points.len() < 2 {
            return None;
        }
        if points.len() > MAX_POINTS {
            let last = points.len() - 1;
            points = (0..MAX_POINTS)
                .map(|i| points[i * last / (MAX_POINTS - 1)])
                .collect();
        }
        Some(Calibration { points })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn it_interpolates_between_points_and_is_flat_beyond_them() {
        let c = Calibration::new(&[[0.1, 0.0], [0.5, 0.2], [2.5, 0.8]]).unwrap();
        assert_eq!(c.apply(0.0), 0.0);
        assert!((c.apply(0.3) - 0.1).abs() < 1e-12);
        assert!((c.apply(1.5) - 0.5).abs() < 1e-12);
        assert_eq!(c.apply(9.0), 0.8);
        assert!(Calibration::new(&[]).is_none());
    }

    #[test]
    fn the_fit_recovers_a_monotone_curve_through_noise_and_never_falls() {
        // ratio = 4·curl bent by saturation, with alternating noise.
        let samples: Vec<(f64, f64)> = (0..=100)
            .map(|i| {
                let curl = f64::from(i) / 100.0;
                let noise = if i % 2 == 0 { 0.05 } else { -0.05 };
                (4.0 * curl / (1.0 + curl) + noise, curl)
            })
            .collect();
        let c = Calibration::fit(&samples).unwrap();
        assert!(c.points().len() <= MAX_POINTS);
        for pair in c.points().windows(2) {
            assert!(
                pair[1][0] > pair[0][0] && pair[1][1] >= pair[0][1],
                "{pair:?}"
            );
        }
        for curl in [0.1, 0.3, 0.5, 0.7, 0.9] {
            let got = c.apply(4.0 * curl / (1.0 + curl));
            assert!((got - curl).abs() < 0.06, "{curl}: {got}");
        }
    }

    #[test]
    fn pooling_averages_a_violation_and_equal_curls_share_a_point() {
        let c = Calibration::fit(&[(1.0, 0.0), (2.0, 0.6), (3.0, 0.4), (4.0, 1.0)]).unwrap();
        assert_eq!(c.points(), &[[1.0, 0.0], [2.5, 0.5], [4.0, 1.0]]);
        let c = Calibration::fit(&[(1.0, 0.0), (1.2, 0.0), (2.0, 0.5), (2.4, 0.5)]).unwrap();
        assert_eq!(c.points(), &[[1.1, 0.0], [2.2, 0.5]]);
        assert!(Calibration::fit(&[(1.0, 0.5)]).is_none());
    }
}
