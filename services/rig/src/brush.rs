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
    sample_period_s: f64,
}

/// What ends a stroke before its end: the watchdog's STOP at a reading at
/// or above `hard_n` (at once), and the controller's own soft limit.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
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
/// `at_n` it asks the arm to stop, and the arm stops `delay_s` later (the
/// controller's reaction and the arm's). Meanwhile the brush goes on
/// pulling, and the watchdog's STOP still applies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoftLimit {
    /// The force at which the controller ends the stroke, newtons.
    pub at_n: f64,
    /// From that reading to the arm standing still, seconds.
    pub delay_s: f64,
}

/// What one stroke did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stroke {
    /// The largest load-cell reading, newtons.
    pub peak_n: f64,
    /// True when the stroke ended early on a reading at the watchdog's stop force.
    pub stopped: bool,
    /// True when the controller's soft limit ended it early (and the watchdog did not).
    pub soft_stopped: bool,
    /// Where the brush left the hair, as a fraction of the length above the free end.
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
            sample_period_s: 1.0 / config.sensor.rate_hz,
        }
    }

    /// One stroke: up clear of the hair to `fraction` of its length above
    /// the free end, in, down at `speed_mm_s` to the overshoot below the free
    /// end, out; `stops` may end it earlier. Every reading goes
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
        let step_mm = speed_mm_s * self.sample_period_s;
        let (mut z, mut peak_n, mut stopped) = (top, f64::NEG_INFINITY, false);
        let mut soft_until: Option<f64> = None;
        while z > bottom && soft_until.is_none_or(|until| t < until) {
            let dz = step_mm.min(z - bottom);
            z -= dz;
            let dt = dz / speed_mm_s;
            t += dt;
            hair.advance(self.engage_x_mm, z, dt);
            let sample = hair.sample_n();
            reading(t, z, sample);
            peak_n = peak_n.max(sample);
            if stops.hard_n.is_some_and(|limit| sample >= limit) {
                stopped = true;
                break;
            }
            if let Some(soft) = stops.soft
                && soft_until.is_none()
                && sample >= soft.at_n
            {
                soft_until = Some(t + soft.delay_s);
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
