//! Strokes in simulated time: the brush carried through a [`Hair`] the way
//! the arm carries it for one of the controller's strokes, read at the load
//! cell's rate, with no clock, serial line or process. The experiments and
//! the hair model's tests brush with it, so a whole wig library takes
//! seconds; the live rig moves the very same [`Hair`] from its GRBL
//! simulator instead.

use detangle_shared::Config;
use detangle_shared::config::Wig;

use crate::hair::Hair;

/// The geometry and speeds of the simulated arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Brush {
    free_end_z_mm: f64,
    length_mm: f64,
    engage_x_mm: f64,
    overshoot_mm: f64,
    travel_mm_s: f64,
    brake_mm_s2: f64,
    sample_period_s: f64,
}

/// What ends a stroke before its end: the watchdog's STOP at a reading at
/// or above `hard_n` (at once), and the controller's own soft limit.
/// Either way the arm then brakes, and the brush pulls until it stands still.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stops {
    /// The stop force of the watchdog, newtons: the stroke ends at the first reading at or above it.
    pub hard_n: Option<f64>,
    /// The controller's limit inside the stroke.
    pub soft: Option<SoftLimit>,
}

impl Stops {
    /// Nothing stops a stroke before its end.
    pub const NONE: Stops = Stops {
        hard_n: None,
        soft: None,
    };

    /// Only the watchdog's STOP at `hard_n`.
    pub fn hard(hard_n: f64) -> Stops {
        Stops {
            hard_n: Some(hard_n),
            soft: None,
        }
    }
}

/// The controller ending a stroke early: at the first reading at or above
/// `at_n` it decides to stop, and the arm is told to `delay_s` later (the
/// controller noticing, the message, the arm bridge acting), where the
/// watchdog's STOP tells it at once. Meanwhile the brush goes on pulling,
/// and the watchdog's STOP still applies; then the arm brakes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoftLimit {
    /// The force at which the controller ends the stroke, newtons.
    pub at_n: f64,
    /// From that reading to the arm being told to stop, seconds (its
    /// braking comes after).
    pub delay_s: f64,
}

/// What one stroke did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stroke {
    /// The largest load-cell reading, newtons.
    pub peak_n: f64,
    /// True when the stroke ended early on a reading at the watchdog's stop force.
    pub stopped: bool,
    /// True when the controller's soft limit ended it before the free end
    /// (and the watchdog did not).
    pub soft_stopped: bool,
    /// Where the brush left the hair, as a fraction of the length above the
    /// free end (0 when it went all the way).
    pub end_fraction: f64,
    /// Time from leaving the previous stroke's end to leaving the hair, seconds.
    pub duration_s: f64,
}

impl Brush {
    /// The arm of `config` brushing `wig`: its free end, engaged X,
    /// overshoot, travel feed and load-cell rate.
    pub fn new(wig: &Wig, config: &Config) -> Brush {
        Brush {
            free_end_z_mm: config.session.free_end_z_mm,
            length_mm: wig.length_mm,
            engage_x_mm: config.arm.engage_x_mm,
            overshoot_mm: config.controller.overshoot_mm,
            travel_mm_s: config.arm.travel_feed_mm_per_min / 60.0,
            brake_mm_s2: config.rig.accel_mm_per_s2,
            sample_period_s: 1.0 / config.sensor.rate_hz,
        }
    }

    /// One stroke: up clear of the hair to `fraction` of its length above
    /// the free end, in, down at `speed_mm_s` to the overshoot below the free
    /// end, out; `stops` may end it earlier, the arm braking at the rig's
    /// acceleration (`rig.accel_mm_per_s2`, as the GRBL simulator brakes)
    /// and the brush pulling until it stands still. Every reading goes
    /// to `reading` as (seconds into the stroke, machine Z, newtons).
    pub fn stroke(
        &self,
        hair: &mut Hair,
        fraction: f64,
        speed_mm_s: f64,
        stops: Stops,
        mut reading: impl FnMut(f64, f64, f64),
    ) -> Stroke {
        let top = self.free_end_z_mm + fraction * self.length_mm;
        let bottom = self.free_end_z_mm - self.overshoot_mm;
        let engage_s = self.engage_x_mm / self.travel_mm_s;
        hair.advance(0.0, bottom, 0.0);
        let mut t = (top - bottom).abs() / self.travel_mm_s;
        hair.advance(0.0, top, t);
        t += engage_s;
        hair.advance(self.engage_x_mm, top, engage_s);
        let period = self.sample_period_s;
        let (mut z, mut peak_n, mut stopped) = (top, f64::NEG_INFINITY, false);
        let mut soft_until: Option<f64> = None;
        // The brush's speed; once told to stop it brakes, pulling on.
        let (mut speed, mut braking) = (speed_mm_s, false);
        while z > bottom && speed > 0.0 {
            let (dz, dt) = if braking {
                let (dt, slower) = if speed <= self.brake_mm_s2 * period {
                    (speed / self.brake_mm_s2, 0.0)
                } else {
                    (period, speed - self.brake_mm_s2 * period)
                };
                let dz = (0.5 * (speed + slower) * dt).min(z - bottom);
                speed = slower;
                (dz, dt)
            } else {
                let dz = (speed * period).min(z - bottom);
                (dz, dz / speed)
            };
            z -= dz;
            t += dt;
            hair.advance(self.engage_x_mm, z, dt);
            let sample = hair.sample_n();
            reading(t, z, sample);
            peak_n = peak_n.max(sample);
            if stops.hard_n.is_some_and(|limit| sample >= limit) {
                // The watchdog latches on this reading even while the arm
                // already brakes for the soft limit; braking goes on alike.
                stopped = true;
                braking = true;
            } else if braking {
                continue;
            } else if let Some(soft) = stops.soft {
                if soft_until.is_none() && sample >= soft.at_n {
                    soft_until = Some(t + soft.delay_s);
                }
                braking = soft_until.is_some_and(|until| t >= until);
            }
        }
        hair.advance(0.0, z, engage_s);
        Stroke {
            peak_n,
            stopped,
            soft_stopped: !stopped && soft_until.is_some() && z > bottom,
            end_fraction: ((z - self.free_end_z_mm) / self.length_mm).max(0.0),
            duration_s: t + engage_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A curly wig (R_C 0.6) without knots, on a load cell without noise.
    fn curly() -> (Hair, Brush) {
        let wig = Wig {
            name: "test".into(),
            pitch_mm: 10.0,
            radius_mm: 6.0,
            length_mm: 200.0,
            knots: vec![],
        };
        let mut config = Config::default();
        config.rig.noise_n = 0.0;
        (Hair::new(&wig, &config), Brush::new(&wig, &config))
    }

    /// Braking from 100 mm/s at the default 2000 mm/s²: 50 ms, 2.5 mm.
    const BRAKING_S: f64 = 0.05;

    /// A full stroke at 100 mm/s with a soft limit at 3 N after `delay_s`
    /// and the watchdog's stop at `hard_n`, and how long after the first
    /// reading at `from_n` the last reading came.
    fn soft(delay_s: f64, hard_n: f64, from_n: f64) -> (Stroke, f64) {
        let (mut hair, brush) = curly();
        let stops = Stops {
            hard_n: Some(hard_n),
            soft: Some(SoftLimit { at_n: 3.0, delay_s }),
        };
        let (mut over_at, mut last_t) = (None, 0.0);
        let stroke = brush.stroke(&mut hair, 1.0, 100.0, stops, |t, _, f| {
            if f >= from_n && over_at.is_none() {
                over_at = Some(t);
            }
            last_t = t;
        });
        (
            stroke,
            last_t - over_at.expect("the stroke reaches the force"),
        )
    }

    #[test]
    fn a_soft_limit_ends_the_stroke_its_delay_and_the_braking_after_the_reading() {
        let (at_once, after) = soft(0.0, 100.0, 3.0);
        assert!(at_once.soft_stopped && !at_once.stopped, "{at_once:?}");
        assert!((after - BRAKING_S).abs() < 1.5e-3, "braking only: {after}");
        assert!(at_once.end_fraction > 0.1, "{at_once:?}");
        assert!(at_once.peak_n > 3.0, "the brush pulls on while it brakes");
        let (late, after) = soft(0.05, 100.0, 3.0);
        assert!(late.soft_stopped, "{late:?}");
        assert!((after - 0.05 - BRAKING_S).abs() < 2.5e-3, "{after}");
        assert!(late.peak_n > at_once.peak_n && late.end_fraction < at_once.end_fraction);
        assert!(late.duration_s > at_once.duration_s);
    }

    #[test]
    fn the_watchdogs_stop_brakes_at_once_and_a_late_limit_is_no_limit() {
        // The stop at 3.5 N comes within the soft limit's delay; the brush
        // stands still a braking time after the reading, and went 2.5 mm.
        let (stopped, after) = soft(0.5, 3.5, 3.5);
        assert!(stopped.stopped && !stopped.soft_stopped, "{stopped:?}");
        assert!((after - BRAKING_S).abs() < 1.5e-3, "{after}");
        let (mut hair, brush) = curly();
        let mut at_stop = None;
        brush.stroke(&mut hair, 1.0, 100.0, Stops::NONE, |_, z, f| {
            if f >= 3.5 && at_stop.is_none() {
                at_stop = Some(z);
            }
        });
        let travelled = at_stop.unwrap() - (20.0 + stopped.end_fraction * 200.0);
        assert!((travelled - 2.5).abs() < 0.11, "{travelled} mm");
        assert!(stopped.peak_n > 3.5, "{stopped:?}");
        // A delay longer than the rest of the stroke: it reaches the free end.
        let (full, _) = soft(10.0, f64::INFINITY, 3.0);
        let (mut hair, brush) = curly();
        let unlimited = brush.stroke(&mut hair, 1.0, 100.0, Stops::NONE, |_, _, _| {});
        assert!(!full.soft_stopped && !full.stopped, "{full:?}");
        assert_eq!(full.end_fraction, 0.0);
        assert_eq!(full.peak_n, unlimited.peak_n);
    }
}
