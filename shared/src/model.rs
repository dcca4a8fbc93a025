//! The paper's method as plain functions: the curl ratio (eq. 5), the start
//! length (eq. 3), the stroke update (Algorithm 1) and the finish test (eq. 4).
//!
//! Lengths are fractions of the hair length `l_0`, measured up from the free
//! end: 0 is the free end, 1 the root.

/// The curl ratio of eq. (5), `R_C = min(1, Σ|Gy| / Σ|Gx|)`.
///
/// The paper writes signed sums, but a signed sum of a derivative telescopes
/// to the image border, so magnitudes are summed. Straight hair hanging down
/// has mostly vertical edges (large `Gx`) and gives a ratio near 0. Returns
/// `None` when there is no horizontal gradient at all (a flat image), where
/// the ratio means nothing.
pub fn curl_ratio(sum_abs_gx: f64, sum_abs_gy: f64) -> Option<f64> {
    let valid = |s: f64| s.is_finite() && s >= 0.0;
    if !valid(sum_abs_gx) || !valid(sum_abs_gy) || sum_abs_gx == 0.0 {
        return None;
    }
    Some((sum_abs_gy / sum_abs_gx).min(1.0))
}

/// The first stroke's start height, eq. (3): `l_b0 = 1 / (1 + exp(k (R_C − c)))`.
///
/// The paper prints `R_C + 0.5`; with that sign every hair would start below
/// 1.5 % of its length, so detangle uses `R_C − c` (with `c = 0.5`), which
/// gives long strokes for straight hair and short ones for curls.
pub fn start_fraction(curl_ratio: f64, k: f64, c: f64) -> f64 {
    1.0 / (1.0 + (k * (curl_ratio - c)).exp())
}

/// Algorithm 1's parameters that do not change during a session.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StrokeRule {
    /// The first stroke's fraction `b_i = l_b0`, also the step size.
    pub initial_fraction: f64,
    /// The pain threshold F_T, newtons.
    pub pain_threshold_n: f64,
    /// The shortest stroke allowed, as a fraction.
    pub min_fraction: f64,
}

impl StrokeRule {
    /// The next stroke's start fraction after a stroke from `fraction` whose
    /// largest force was `peak_n` (Algorithm 1).
    ///
    /// At or over F_T the stroke shrinks in proportion, `b_l · F_T / f_max`;
    /// below it grows by `b_i (1 − f_max / (0.5 F_T))`, which shrinks the
    /// stroke when the peak lay between half of F_T and F_T. The result is
    /// clamped to `[min_fraction, 1]`.
    pub fn next_fraction(&self, fraction: f64, peak_n: f64) -> f64 {
        let f_t = self.pain_threshold_n;
        let next = if peak_n >= f_t {
            fraction * f_t / peak_n
        } else {
            fraction + self.initial_fraction * (1.0 - peak_n / (0.5 * f_t))
        };
        next.clamp(self.min_fraction, 1.0)
    }
}

/// One completed stroke, as the finish test needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StrokeResult {
    /// Start height as a fraction of the hair length.
    pub fraction: f64,
    /// Largest force during the stroke, newtons.
    pub peak_n: f64,
}

/// The finish test of eq. (4): the last two strokes were both full length
/// (`b_l ≥ 1`) and their peak forces differ by less than `delta_n` (0.4 N in
/// the paper).
///
/// Eq. (4) checks `b_l` once; requiring both strokes to be full length keeps
/// a shorter stroke followed by a first full one from ending the session
/// before a full-length stroke has been repeated.
pub fn is_finished(previous: StrokeResult, last: StrokeResult, delta_n: f64) -> bool {
    previous.fraction >= 1.0
        && last.fraction >= 1.0
        && (last.peak_n - previous.peak_n).abs() < delta_n
}

/// One wig's point for fitting `k` (Fig. 9): its curl ratio and the longest
/// normalised stroke whose peak force stayed below F_T.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafeLength {
    /// The wig's curl ratio `R_C`.
    pub curl_ratio: f64,
    /// The longest safe first stroke, as a fraction of the hair length.
    pub fraction: f64,
}

/// Fits the sigmoid's steepness `k` (with centre `c`) the way the paper
/// chose 8.5: the sigmoid must lie at or below every point, and among the
/// `k` that allow it, the one whose squared distance to the points is
/// least. Returns `None` when no `k` in `(0, K_MAX]` keeps it below them all.
///
/// Each point bounds `k` on one side: for `R_C > c` the sigmoid falls as
/// `k` grows, so `k ≥ ln(1/f − 1)/(R_C − c)`; for `R_C < c` it rises, so
/// `k ≤ ln(f/(1 − f))/(c − R_C)`. Within those bounds the distance is
/// minimised on a fine grid (it is smooth and one-dimensional).
pub fn fit_k(points: &[SafeLength], c: f64) -> Option<f64> {
    const K_MAX: f64 = 50.0;
    const STEPS: usize = 20_000;
    let (mut low, mut high) = (0.0_f64, K_MAX);
    for p in points {
        let f = p.fraction;
        if f <= 0.0 {
            return None;
        }
        let gap = p.curl_ratio - c;
        if f >= 1.0 || gap == 0.0 {
            // At or above 1 nothing binds; at the centre the sigmoid is ½.
            if gap == 0.0 && f < 0.5 {
                return None;
            }
            continue;
        }
        let bound = (1.0 / f - 1.0).ln() / gap;
        if gap > 0.0 {
            low = low.max(bound);
        } else {
            high = high.min(bound);
        }
    }
    if low > high || high <= 0.0 {
        return None;
    }
    let distance = |k: f64| -> f64 {
        points
            .iter()
            .map(|p| (p.fraction.min(1.0) - start_fraction(p.curl_ratio, k, c)).powi(2))
            .sum()
    };
    let low = low.max(1e-6);
    (0..=STEPS)
        .map(|i| low + (high - low) * i as f64 / STEPS as f64)
        .min_by(|a, b| distance(*a).total_cmp(&distance(*b)))
}

#[cfg(test)]
mod tests {
    use super::*;

    const RULE: StrokeRule = StrokeRule {
        initial_fraction: 0.25,
        pain_threshold_n: 10.0,
        min_fraction: 0.05,
    };

    #[test]
    fn curl_ratio_is_gradient_ratio_capped_at_one() {
        assert_eq!(curl_ratio(200.0, 50.0), Some(0.25));
        assert_eq!(curl_ratio(10.0, 30.0), Some(1.0));
        assert_eq!(curl_ratio(0.0, 30.0), None);
        assert_eq!(curl_ratio(f64::NAN, 1.0), None);
        assert_eq!(curl_ratio(1.0, -1.0), None);
    }

    #[test]
    fn sigmoid_is_one_half_at_its_centre_and_falls_with_curl() {
        assert!((start_fraction(0.5, 8.5, 0.5) - 0.5).abs() < 1e-12);
        let straight = start_fraction(0.0, 8.5, 0.5);
        let curly = start_fraction(1.0, 8.5, 0.5);
        // 1 / (1 + e^(−4.25)) and 1 / (1 + e^(4.25)).
        assert!((straight - 0.985_936).abs() < 1e-6, "{straight}");
        assert!((curly - 0.014_064).abs() < 1e-6, "{curly}");
        assert!(start_fraction(0.3, 8.5, 0.5) > start_fraction(0.7, 8.5, 0.5));
    }

    #[test]
    fn a_light_stroke_grows_by_the_initial_step() {
        // f_max = 0: b_l + b_i.
        assert!((RULE.next_fraction(0.4, 0.0) - 0.65).abs() < 1e-12);
        // f_max = 2.5 N = F_T / 4: b_l + b_i · (1 − 0.5).
        assert!((RULE.next_fraction(0.4, 2.5) - 0.525).abs() < 1e-12);
    }

    #[test]
    fn half_the_threshold_keeps_the_length() {
        assert!((RULE.next_fraction(0.4, 5.0) - 0.4).abs() < 1e-12);
    }

    #[test]
    fn a_heavy_stroke_below_the_threshold_shrinks() {
        // f_max = 8 N: 0.4 + 0.25 · (1 − 1.6) = 0.25.
        assert!((RULE.next_fraction(0.4, 8.0) - 0.25).abs() < 1e-12);
    }

    #[test]
    fn over_the_threshold_shrinks_in_proportion() {
        // f_max = 12.5 N: 0.4 · 10 / 12.5.
        assert!((RULE.next_fraction(0.4, 12.5) - 0.32).abs() < 1e-12);
        assert!((RULE.next_fraction(0.4, 10.0) - 0.4).abs() < 1e-12);
    }

    #[test]
    fn next_fraction_is_clamped() {
        assert_eq!(RULE.next_fraction(0.9, 0.0), 1.0);
        assert_eq!(RULE.next_fraction(0.06, 9.9), 0.05);
    }

    #[test]
    fn finished_needs_two_full_strokes_with_a_small_change() {
        let full = |peak_n| StrokeResult {
            fraction: 1.0,
            peak_n,
        };
        assert!(is_finished(full(3.0), full(3.3), 0.4));
        assert!(!is_finished(full(3.0), full(3.45), 0.4));
        assert!(!is_finished(full(3.0), full(2.5), 0.4));
        let short = StrokeResult {
            fraction: 0.9,
            peak_n: 3.0,
        };
        assert!(!is_finished(short, full(3.1), 0.4));
        assert!(!is_finished(full(3.1), short, 0.4));
    }

    #[test]
    fn fitted_k_keeps_the_sigmoid_below_every_point_and_as_close_as_it_can() {
        // Points a little above the k = 8.5 sigmoid: the fit finds a k that
        // keeps below all of them and lies against at least one.
        let points: Vec<SafeLength> = [0.05, 0.2, 0.4, 0.55, 0.7, 0.85, 0.95]
            .iter()
            .map(|&r| SafeLength {
                curl_ratio: r,
                fraction: (start_fraction(r, 8.5, 0.5) * 1.05).min(1.0),
            })
            .collect();
        let k = fit_k(&points, 0.5).unwrap();
        let gaps: Vec<f64> = points
            .iter()
            .map(|p| p.fraction - start_fraction(p.curl_ratio, k, 0.5))
            .collect();
        assert!(gaps.iter().all(|g| *g >= -1e-12), "k = {k}: {gaps:?}");
        assert!((7.5..9.5).contains(&k), "{k}");
        // No nearby k that still stays below every point lies closer to them.
        let distance = |k: f64| -> f64 {
            points
                .iter()
                .map(|p| (p.fraction - start_fraction(p.curl_ratio, k, 0.5)).powi(2))
                .sum()
        };
        let below_all = |k: f64| {
            points
                .iter()
                .all(|p| start_fraction(p.curl_ratio, k, 0.5) <= p.fraction)
        };
        for nudged in [k - 0.05, k + 0.05] {
            assert!(
                !below_all(nudged) || distance(nudged) >= distance(k),
                "{k} vs {nudged}"
            );
        }
    }

    #[test]
    fn points_no_sigmoid_can_stay_below_give_no_fit() {
        // Straight hair that cannot take a third of its length, curly hair
        // that takes all of it: no monotone falling sigmoid fits under both.
        let points = [
            SafeLength {
                curl_ratio: 0.1,
                fraction: 0.3,
            },
            SafeLength {
                curl_ratio: 0.9,
                fraction: 0.9,
            },
        ];
        assert_eq!(fit_k(&points, 0.5), None);
        let at_centre = [SafeLength {
            curl_ratio: 0.5,
            fraction: 0.4,
        }];
        assert_eq!(fit_k(&at_centre, 0.5), None);
    }
}
