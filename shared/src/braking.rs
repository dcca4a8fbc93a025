//! How far GRBL 1.1h runs after a stop byte, and the fastest feed that
//! stops within a given distance: the one derivation that the arm bridge's
//! feeds in the hair, `detangle check`'s braking item and the system
//! tests' bounds all use (docs/safety.md, "Motions in the hair").
//!
//! After `!` or `0x85` the firmware first runs out its step segment buffer
//! at full speed (five segments of 10 ms queued: 40–50 ms, measured on the
//! firmware, docs/firmware.md) and only then decelerates at the axis's
//! `$12x`: from `v` it runs `v · t_run_on + v² / 2a`. That is 6.5–7.5 mm
//! from the stroke's 100 mm/s at 2000 mm/s², and 25.6–28.1 mm from the
//! travel feed's 250 mm/s.

/// The time GRBL runs on at full speed after a stop byte (its step segment
/// buffer), shortest and longest, seconds: docs/firmware.md.
pub const RUN_ON_S: (f64, f64) = (0.040, 0.050);

/// How far GRBL runs after a stop byte from `speed_mm_per_s` on an axis
/// accelerating at `accel_mm_per_s2`, when it runs on for `run_on_s`
/// before braking: `v · run_on_s + v² / 2a`, millimetres. With
/// [`RUN_ON_S`]`.1` it is the longest the firmware was seen to run, the
/// distance every bound on the arm's travel after a STOP is built from.
pub fn stop_distance_mm(speed_mm_per_s: f64, accel_mm_per_s2: f64, run_on_s: f64) -> f64 {
    speed_mm_per_s * run_on_s + speed_mm_per_s * speed_mm_per_s / (2.0 * accel_mm_per_s2)
}

/// The fastest speed from which GRBL, running on for `run_on_s` and then
/// braking at `accel_mm_per_s2`, stops within `bound_mm`, millimetres per
/// second: the positive root of `v² / 2a + v · t = d`,
/// `v = a · (√(t² + 2d / a) − t)`. The inverse of [`stop_distance_mm`]; 0
/// for a bound of 0 or less.
pub fn fastest_speed_within(bound_mm: f64, accel_mm_per_s2: f64, run_on_s: f64) -> f64 {
    if bound_mm <= 0.0 {
        return 0.0;
    }
    let a = accel_mm_per_s2;
    a * ((run_on_s * run_on_s + 2.0 * bound_mm / a).sqrt() - run_on_s)
}

/// The feed for a move with the brush in the hair, or able to reach it,
/// millimetres per minute: the fastest whose longest stop distance on an
/// axis accelerating at `axis_accel_mm_per_s2` is within the stroke's own
/// (the stroke's feed `stroke_feed_mm_per_min` braking at
/// `stroke_accel_mm_per_s2`, the bound the stroke's STOP is held to), and
/// never faster than `travel_feed_mm_per_min`. So a STOP during any such
/// move lets the brush run no further through the hair than a STOP
/// mid-stroke: with the axes alike, that is the stroke's feed itself;
/// an axis that brakes harder may go faster, one that brakes softer slower.
pub fn hair_feed_mm_per_min(
    stroke_feed_mm_per_min: f64,
    stroke_accel_mm_per_s2: f64,
    axis_accel_mm_per_s2: f64,
    travel_feed_mm_per_min: f64,
) -> f64 {
    let run_on_s = RUN_ON_S.1;
    let bound_mm = stop_distance_mm(
        stroke_feed_mm_per_min / 60.0,
        stroke_accel_mm_per_s2,
        run_on_s,
    );
    let speed = fastest_speed_within(bound_mm, axis_accel_mm_per_s2, run_on_s);
    (60.0 * speed).min(travel_feed_mm_per_min)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stop_distances_are_the_ones_measured_on_the_firmware() {
        // docs/firmware.md: 6.56–7.50 mm from 100 mm/s, 25.26–27.40 mm
        // from 250 mm/s, at 2000 mm/s².
        let (short, long) = RUN_ON_S;
        assert!((stop_distance_mm(100.0, 2000.0, short) - 6.5).abs() < 1e-9);
        assert!((stop_distance_mm(100.0, 2000.0, long) - 7.5).abs() < 1e-9);
        assert!((stop_distance_mm(250.0, 2000.0, long) - 28.125).abs() < 1e-9);
    }

    #[test]
    fn the_fastest_speed_within_a_bound_inverts_the_stop_distance() {
        for (speed, accel, run_on) in [
            (100.0, 2000.0, 0.05),
            (250.0, 500.0, 0.04),
            (3.0, 10.0, 0.0),
        ] {
            let bound = stop_distance_mm(speed, accel, run_on);
            let back = fastest_speed_within(bound, accel, run_on);
            assert!((back - speed).abs() < 1e-9, "{speed} -> {bound} -> {back}");
        }
        assert_eq!(fastest_speed_within(0.0, 2000.0, 0.05), 0.0);
    }

    #[test]
    fn the_hair_feed_stops_within_the_strokes_braking_and_never_exceeds_travel() {
        // Axes alike: the stroke's own feed.
        let same = hair_feed_mm_per_min(6000.0, 2000.0, 2000.0, 15000.0);
        assert!((same - 6000.0).abs() < 1e-6, "{same}");
        // An X axis that brakes at a quarter of Z's goes slower, and stops
        // exactly within the stroke's distance.
        let soft = hair_feed_mm_per_min(6000.0, 2000.0, 500.0, 15000.0);
        assert!(soft < 6000.0);
        let stroke = stop_distance_mm(100.0, 2000.0, RUN_ON_S.1);
        assert!((stop_distance_mm(soft / 60.0, 500.0, RUN_ON_S.1) - stroke).abs() < 1e-9);
        // One that brakes harder may go faster, up to the travel feed.
        let hard = hair_feed_mm_per_min(6000.0, 2000.0, 8000.0, 15000.0);
        assert!(hard > 6000.0 && hard < 15000.0, "{hard}");
        assert_eq!(hair_feed_mm_per_min(6000.0, 2000.0, 8000.0, 7000.0), 7000.0);
        // However hard it brakes, the run-on alone may not pass the bound:
        // 7.5 mm in 50 ms is 150 mm/s.
        let instant = hair_feed_mm_per_min(6000.0, 2000.0, 1e9, 15000.0);
        assert!((instant - 9000.0).abs() < 1.0, "{instant}");
    }
}
