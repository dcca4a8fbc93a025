//! The simulated wig: the force a brush tine feels as it combs down through
//! tangled hair, after the entwined-helix model of Hughes et al. (2021),
//! section II-A. Plain data, no IO: the rig feeds it the brush position and
//! reads the load cell from it.
//!
//! Heights are fractions `u` of the hair length above the free end
//! (0 = free end, 1 = root). The hair carries a tangle (link) density
//! `τ(u)` in [`BINS`] bins, initially `tangle · a(curl) · (1 + b·u)`: curlier
//! hair is more entwined, and many-body entanglement grows with the distance
//! from the free end. A tine moving down gathers the link it passes into a
//! load `L` ahead of it (over-winding), while link escapes through the free
//! end at a rate `λ(u)` that grows as the tine nears it (link current):
//! `dL/d|u| = τ(u) − λ(u)·L`. The pull is friction plus `g(curl)·L·(1 + L/L_j)`:
//! tighter helices pull harder, and a large load jams. Each pass removes the
//! share `removal` of the removable tangle in every bin it crosses; a share
//! of the initial tangle is curl that no brushing removes, which sets the
//! force of a detangled wig.

use detangle_shared::Config;

use crate::noise::Noise;

/// Bins along the hair's length.
pub const BINS: usize = 200;
/// Growth of the tangle density from the free end to the root (`b`).
const MANY_BODY_GROWTH: f64 = 0.5;
/// Growth of the tangle density with curl: `a(curl) = 1 + 4·curl`.
const CURL_DENSITY: f64 = 4.0;
/// Link current far from the free end, per hair length.
const LINK_CURRENT_BASE: f64 = 4.0;
/// Extra link current near the free end: `λ(u) = base + near / (u + NEAR_END_SCALE)`.
const LINK_CURRENT_NEAR_END: f64 = 0.8;
/// How close to the free end the extra link current acts, as a fraction.
const NEAR_END_SCALE: f64 = 0.08;
/// Newtons per unit load at zero curl.
const FORCE_GAIN_N: f64 = 19.0;
/// Steepening of the gain with curl: `g(curl) = gain · (1 + 6·curl²)`.
const CURL_STIFFENING: f64 = 6.0;
/// Load at which jamming doubles the pull.
const JAM_LOAD: f64 = 0.3;
/// Share of the initial tangle that brushing never removes.
const PERMANENT_SHARE: f64 = 0.1;
/// Friction of the tine sliding through the hair while stroking, newtons.
const FRICTION_N: f64 = 0.3;
/// How far short of the engaged X the brush already touches the hair, millimetres.
const ENGAGE_TOLERANCE_MM: f64 = 1.0;

/// The wig's state: tangle along its length, the load ahead of the tine and
/// the load cell's noise.
#[derive(Debug, Clone)]
pub struct Hair {
    free_end_z_mm: f64,
    length_mm: f64,
    in_hair_x_mm: f64,
    gain_n: f64,
    /// Decay rate of the removable tangle per unit of `u` passed.
    removal_rate: f64,
    tangle: Vec<f64>,
    permanent: Vec<f64>,
    /// Link current `λ` at each bin's centre.
    link_current: Vec<f64>,
    load: f64,
    stroking: bool,
    brush: Option<(f64, f64)>,
    noise: Noise,
    noise_n: f64,
}

impl Hair {
    /// A freshly tangled wig as `config` describes it: geometry from
    /// `session` and `arm.engage_x_mm`, hair and noise from `rig`.
    pub fn new(config: &Config) -> Hair {
        let rig = &config.rig;
        let density = rig.tangle * (1.0 + CURL_DENSITY * rig.curl);
        let centre = |i: usize| (i as f64 + 0.5) / BINS as f64;
        let initial: Vec<f64> = (0..BINS)
            .map(|i| density * (1.0 + MANY_BODY_GROWTH * centre(i)))
            .collect();
        let kept = (1.0 - rig.removal).max(1e-12);
        Hair {
            free_end_z_mm: config.session.free_end_z_mm,
            length_mm: config.session.hair_length_mm,
            in_hair_x_mm: config.arm.engage_x_mm - ENGAGE_TOLERANCE_MM,
            gain_n: FORCE_GAIN_N * (1.0 + CURL_STIFFENING * rig.curl * rig.curl),
            removal_rate: -kept.ln() * BINS as f64,
            permanent: initial.iter().map(|t| t * PERMANENT_SHARE).collect(),
            tangle: initial,
            link_current: (0..BINS)
                .map(|i| LINK_CURRENT_BASE + LINK_CURRENT_NEAR_END / (centre(i) + NEAR_END_SCALE))
                .collect(),
            load: 0.0,
            stroking: false,
            brush: None,
            noise: Noise::new(rig.seed),
            noise_n: rig.noise_n,
        }
    }

    /// Moves the brush to machine (`x_mm`, `z_mm`) from wherever it was:
    /// combing down through the hair gathers and removes tangle; moving up
    /// or clear of the hair releases the load and removes nothing.
    pub fn advance(&mut self, x_mm: f64, z_mm: f64) {
        let Some((_, last_z)) = self.brush.replace((x_mm, z_mm)) else {
            return;
        };
        let from = self.fraction(last_z);
        let to = self.fraction(z_mm);
        if x_mm < self.in_hair_x_mm || z_mm > last_z || to <= 0.0 {
            // Clear of the hair, backing up, or past the free end: the link
            // ahead of the tine is gone.
            self.load = 0.0;
            self.stroking = false;
        } else if z_mm == last_z || to >= 1.0 {
            // At rest (or above the root): the tine pulls nothing.
            self.stroking = false;
        } else {
            self.comb(from.min(1.0), to);
            self.stroking = true;
        }
    }

    /// The pull on the brush now, newtons, without noise.
    pub fn force_n(&self) -> f64 {
        if self.stroking {
            FRICTION_N + self.gain_n * self.load * (1.0 + self.load / JAM_LOAD)
        } else {
            0.0
        }
    }

    /// One load-cell reading: the pull plus the cell's noise, newtons.
    pub fn sample_n(&mut self) -> f64 {
        self.force_n() + self.noise_n * self.noise.gaussian()
    }

    /// Height of machine Z above the free end as a fraction of the length.
    fn fraction(&self, z_mm: f64) -> f64 {
        (z_mm - self.free_end_z_mm) / self.length_mm
    }

    /// Moves the tine down from `top` to `bottom` (fractions, top > bottom > 0),
    /// bin by bin. Within a bin `λ` is constant, the removable tangle decays
    /// as `e^{−k s}` and the load follows `dL/ds = τ(s) − λ L`, solved
    /// exactly, so the result does not depend on the step size.
    fn comb(&mut self, top: f64, bottom: f64) {
        let bins = BINS as f64;
        let top_bin = ((top * bins).ceil() as usize).clamp(1, BINS) - 1;
        let bottom_bin = ((bottom * bins).floor() as usize).min(top_bin);
        for bin in (bottom_bin..=top_bin).rev() {
            let d = top.min((bin + 1) as f64 / bins) - bottom.max(bin as f64 / bins);
            if d <= 0.0 {
                continue;
            }
            let lambda = self.link_current[bin];
            let k = self.removal_rate;
            let fixed = self.permanent[bin];
            let removable = self.tangle[bin] - fixed;
            let decay = (-lambda * d).exp();
            let removed = (-k * d).exp();
            self.load = self.load * decay
                + fixed * (1.0 - decay) / lambda
                + removable * overlap(k, lambda, d);
            self.tangle[bin] = fixed + removable * removed;
        }
    }
}

/// `(e^{−k d} − e^{−λ d}) / (λ − k)`, written so that it stays exact as
/// `k` approaches `λ` (where it tends to `d · e^{−λ d}`).
fn overlap(k: f64, lambda: f64, d: f64) -> f64 {
    let gap = lambda - k;
    if gap == 0.0 {
        d * (-lambda * d).exp()
    } else {
        (-lambda * d).exp() * (gap * d).exp_m1() / gap
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brushing speed of the calibration strokes, millimetres per second.
    const SPEED_MM_S: f64 = 100.0;
    /// Simulation step, seconds.
    const DT_S: f64 = 0.001;

    fn hair_with_curl(curl: f64) -> (Hair, Config) {
        let mut config = Config::default();
        config.rig.curl = curl;
        (Hair::new(&config), config)
    }

    /// One stroke the way the controller makes it: up clear of the hair,
    /// in, down at 100 mm/s from `fraction` to 15 mm below the free end,
    /// out. Returns the peak load-cell reading.
    fn stroke(hair: &mut Hair, config: &Config, fraction: f64) -> f64 {
        let free_end = config.session.free_end_z_mm;
        let top = free_end + fraction * config.session.hair_length_mm;
        let bottom = free_end - 15.0;
        let engaged = config.arm.engage_x_mm;
        hair.advance(0.0, bottom);
        hair.advance(0.0, top);
        hair.advance(engaged, top);
        let mut peak = f64::NEG_INFINITY;
        let mut z = top;
        while z > bottom {
            z = (z - SPEED_MM_S * DT_S).max(bottom);
            hair.advance(engaged, z);
            peak = peak.max(hair.sample_n());
        }
        hair.advance(0.0, bottom);
        peak
    }

    fn first_peak(curl: f64, fraction: f64) -> f64 {
        let (mut hair, config) = hair_with_curl(curl);
        stroke(&mut hair, &config, fraction)
    }

    fn peaks(fractions: &[f64]) -> Vec<f64> {
        let (mut hair, config) = hair_with_curl(Config::default().rig.curl);
        fractions
            .iter()
            .map(|&f| stroke(&mut hair, &config, f))
            .collect()
    }

    #[test]
    fn first_strokes_hit_the_calibration_targets() {
        let curl = Config::default().rig.curl;
        let (p3, p6, p10) = (
            first_peak(curl, 0.3),
            first_peak(curl, 0.6),
            first_peak(curl, 1.0),
        );
        println!("first-stroke peaks: 0.3 -> {p3:.2} N, 0.6 -> {p6:.2} N, 1.0 -> {p10:.2} N");
        assert!((3.0..=6.0).contains(&p3), "0.3: {p3}");
        assert!((6.0..=9.0).contains(&p6), "0.6: {p6}");
        // Starting at full length, as a naive brush would, hurts.
        assert!(p10 > 10.0, "1.0: {p10}");
    }

    #[test]
    fn longer_strokes_and_curlier_hair_pull_harder() {
        for curl in [0.05, 0.12, 0.3] {
            let peaks: Vec<f64> = (1..=10)
                .map(|i| first_peak(curl, i as f64 / 10.0))
                .collect();
            println!("curl {curl}: {peaks:.2?}");
            assert!(
                peaks.windows(2).all(|w| w[1] > w[0]),
                "curl {curl}: {peaks:?}"
            );
        }
        for fraction in [0.3, 0.6, 1.0] {
            let by_curl: Vec<f64> = [0.05, 0.12, 0.3]
                .iter()
                .map(|&c| first_peak(c, fraction))
                .collect();
            assert!(
                by_curl.windows(2).all(|w| w[1] > w[0]),
                "fraction {fraction}: {by_curl:?}"
            );
        }
    }

    #[test]
    fn repeated_strokes_fall_and_level_off() {
        for fraction in [0.3, 0.6] {
            let p = peaks(&[fraction; 5]);
            println!("repeated at {fraction}: {p:.2?}");
            assert!(p.windows(2).all(|w| w[1] < w[0]), "{fraction}: {p:?}");
            assert!((p[3] - p[4]).abs() < 0.4, "{fraction}: {p:?}");
        }
    }

    #[test]
    fn a_brushed_wig_finishes_at_one_to_two_newtons() {
        let p = peaks(&[0.3, 0.6, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        println!("session: {p:.2?}");
        let (last, before) = (p[p.len() - 1], p[p.len() - 2]);
        assert!((1.0..=2.0).contains(&last), "{p:?}");
        assert!((last - before).abs() < 0.4, "{p:?}");
    }

    /// Algorithm 1 from the sigmoid start the camera gives the default wig
    /// (R_C ≈ 0.485), in simulated time. Returns (fraction, peak) per stroke
    /// and whether the finish test held.
    fn algorithm_1(curl: f64, curl_ratio: f64) -> (Vec<(f64, f64)>, bool) {
        use detangle_shared::model::{self, StrokeResult, StrokeRule};
        let (mut hair, config) = hair_with_curl(curl);
        let initial = model::start_fraction(curl_ratio, 8.5, 0.5);
        let rule = StrokeRule {
            initial_fraction: initial,
            pain_threshold_n: 10.0,
            min_fraction: 0.05,
        };
        let mut fraction = initial;
        let mut strokes: Vec<(f64, f64)> = vec![];
        for _ in 0..60 {
            let peak = stroke(&mut hair, &config, fraction);
            strokes.push((fraction, peak));
            if let [.., (f0, p0), (f1, p1)] = strokes[..] {
                let previous = StrokeResult {
                    fraction: f0,
                    peak_n: p0,
                };
                let last = StrokeResult {
                    fraction: f1,
                    peak_n: p1,
                };
                if model::is_finished(previous, last, 0.4) {
                    return (strokes, true);
                }
            }
            fraction = rule.next_fraction(fraction, peak);
        }
        (strokes, false)
    }

    #[test]
    fn algorithm_1_brushes_the_default_wig_below_the_threshold() {
        let (strokes, finished) = algorithm_1(Config::default().rig.curl, 0.485);
        println!("algorithm 1: {strokes:.2?}");
        assert!(finished, "{strokes:?}");
        assert!(strokes.iter().all(|&(_, peak)| peak < 10.0), "{strokes:?}");
    }

    #[test]
    fn overlap_is_continuous_where_removal_and_link_current_meet() {
        let direct = |k: f64, l: f64, d: f64| ((-k * d).exp() - (-l * d).exp()) / (l - k);
        assert!((overlap(3.0, 7.0, 0.01) - direct(3.0, 7.0, 0.01)).abs() < 1e-15);
        assert!((overlap(5000.0, 7.0, 0.004) - direct(5000.0, 7.0, 0.004)).abs() < 1e-15);
        let at = overlap(7.0, 7.0, 0.005);
        assert!((overlap(7.0 + 1e-13, 7.0, 0.005) - at).abs() < 1e-15);
        assert!((at - 0.005 * (-0.035f64).exp()).abs() < 1e-18);
    }

    #[test]
    fn same_seed_same_readings() {
        let readings = |seed| {
            let mut config = Config::default();
            config.rig.seed = seed;
            let mut hair = Hair::new(&config);
            let engaged = config.arm.engage_x_mm;
            hair.advance(engaged, 120.0);
            (0..500)
                .map(|i| {
                    hair.advance(engaged, 120.0 - 0.1 * i as f64);
                    hair.sample_n()
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(readings(3), readings(3));
        assert_ne!(readings(3), readings(4));
    }

    #[test]
    fn no_pull_unless_combing_down_through_the_hair() {
        let mut config = Config::default();
        config.rig.noise_n = 0.0;
        let mut hair = Hair::new(&config);
        let engaged = config.arm.engage_x_mm;
        // Down, but clear of the hair.
        hair.advance(0.0, 150.0);
        hair.advance(0.0, 100.0);
        assert_eq!(hair.force_n(), 0.0);
        // Up through the hair.
        hair.advance(engaged, 100.0);
        hair.advance(engaged, 140.0);
        assert_eq!(hair.force_n(), 0.0);
        // Down through it pulls; stopping pulls nothing; going on pulls again.
        hair.advance(engaged, 130.0);
        let pulling = hair.force_n();
        assert!(pulling > FRICTION_N, "{pulling}");
        hair.advance(engaged, 130.0);
        assert_eq!(hair.force_n(), 0.0);
        hair.advance(engaged, 129.9);
        assert!(hair.force_n() > pulling);
        // Past the free end the link has escaped.
        hair.advance(engaged, config.session.free_end_z_mm - 1.0);
        assert_eq!(hair.force_n(), 0.0);
    }

    #[test]
    fn the_step_size_does_not_change_the_force() {
        let mut config = Config::default();
        config.rig.noise_n = 0.0;
        let engaged = config.arm.engage_x_mm;
        let force_after = |step: f64| {
            let mut hair = Hair::new(&config);
            hair.advance(engaged, 220.0);
            let mut z = 220.0;
            while z > 120.0 + 1e-9 {
                z -= step;
                hair.advance(engaged, z);
            }
            hair.force_n()
        };
        let (fine, coarse) = (force_after(0.01), force_after(2.5));
        assert!((fine - coarse).abs() < 1e-6 * fine, "{fine} vs {coarse}");
    }
}
