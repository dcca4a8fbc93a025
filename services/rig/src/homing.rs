//! GRBL 1.1h's homing cycle (`limits_go_home` in limits.c, run by
//! `mc_homing_cycle`) on the model's arm, with the limit switches the
//! model has: one at the low end of each axis, closed at
//! [`SWITCH_MM`] and below (grbl-sim has none: it reads every input pin as
//! active, so its `$H` fails).
//!
//! As the firmware does it, per cycle of axes (Z first, then X and Y
//! together, `HOMING_CYCLE_0` and `_1` of config.h): an approach at the
//! seek rate `$25` towards each axis's switch (the negative direction
//! when its bit is set in `$23`), up to 1.5 × the cycle's largest travel,
//! each axis stopping dead when its switch closes; a pull-off of `$27`
//! at `$25`; a locate approach at the feed `$24`, up to 5 × `$27`; a last
//! pull-off; `$26` of debounce after each move. An approach that ends
//! with a switch still open is `ALARM:9`, a pull-off that ends with one
//! still closed `ALARM:8`. Then each axis is set to its home: 0 with
//! `HOMING_FORCE_SET_ORIGIN`, else `-$27` (homed towards +) or
//! `-$13x + $27` (towards −). Each axis moves at the rate given, without
//! the planner's acceleration (a few milliseconds at these rates).

use crate::motion::Vec3;

/// Where each axis's limit switch closes, machine millimetres: 1 mm below
/// the rig's origin, so that GRBL's default pull-off (`$27=1`) brings the
/// home to the rig's origin.
pub const SWITCH_MM: f64 = -1.0;
/// `HOMING_AXIS_SEARCH_SCALAR`.
const SEARCH_SCALAR: f64 = 1.5;
/// `HOMING_AXIS_LOCATE_SCALAR`.
const LOCATE_SCALAR: f64 = 5.0;
/// The axes of each homing cycle, in order.
const CYCLES: [&[usize]; 2] = [&[2], &[0, 1]];
/// `ALARM:8`: the pull-off left a switch closed.
pub const ALARM_PULLOFF: u8 = 8;
/// `ALARM:9`: an approach found no switch.
pub const ALARM_APPROACH: u8 = 9;

/// The settings a homing cycle reads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomingSetup {
    /// `$23`: axes homed in the negative direction.
    pub direction_invert: u8,
    /// `$24`, mm/min.
    pub feed_mm_per_min: f64,
    /// `$25`, mm/min.
    pub seek_mm_per_min: f64,
    /// `$26`, seconds.
    pub debounce_s: f64,
    /// `$27`, millimetres.
    pub pulloff_mm: f64,
    /// `$130`–`$132`, positive.
    pub travel_mm: Vec3,
    /// The build sets the origin at home (`HOMING_FORCE_SET_ORIGIN`).
    pub force_origin: bool,
}

/// How a step of the cycle ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Progress {
    /// Still homing.
    Running,
    /// Homed: the machine position is now this.
    Homed(Vec3),
    /// Failed with this alarm, the arm stopped where it is.
    Failed(u8),
}

/// One move of a cycle: towards the switch or away, how far, how fast.
#[derive(Debug, Clone, Copy)]
struct Move {
    approach: bool,
    distance_mm: f64,
    rate_mm_per_min: f64,
}

/// A homing cycle under way.
#[derive(Debug, Clone)]
pub struct Homing {
    setup: HomingSetup,
    position: Vec3,
    cycle: usize,
    /// 0 approach, 1 pull-off, 2 locate, 3 pull-off.
    pass: usize,
    /// Distance moved in this pass, per axis.
    moved_mm: f64,
    /// Axes of this cycle still moving in this pass.
    moving: [bool; 3],
    /// Debounce left after the last move, seconds.
    debounce_s: Option<f64>,
}

impl Homing {
    /// Starts `$H` with the arm at `position`.
    pub fn start(setup: HomingSetup, position: Vec3) -> Homing {
        let mut homing = Homing {
            setup,
            position,
            cycle: 0,
            pass: 0,
            moved_mm: 0.0,
            moving: [false; 3],
            debounce_s: None,
        };
        homing.begin_pass();
        homing
    }

    /// Where the arm is.
    pub fn position(&self) -> Vec3 {
        self.position
    }

    fn axes(&self) -> &'static [usize] {
        CYCLES[self.cycle]
    }

    fn closed(&self, axis: usize) -> bool {
        self.position[axis] <= SWITCH_MM
    }

    /// The direction an axis approaches its switch in, +1 or −1.
    fn towards(&self, axis: usize) -> f64 {
        if self.setup.direction_invert & (1 << axis) != 0 {
            -1.0
        } else {
            1.0
        }
    }

    fn current(&self) -> Move {
        let s = &self.setup;
        let travel = self
            .axes()
            .iter()
            .map(|&a| s.travel_mm[a])
            .fold(0.0, f64::max);
        match self.pass {
            0 => Move {
                approach: true,
                distance_mm: SEARCH_SCALAR * travel,
                rate_mm_per_min: s.seek_mm_per_min,
            },
            2 => Move {
                approach: true,
                distance_mm: LOCATE_SCALAR * s.pulloff_mm,
                rate_mm_per_min: s.feed_mm_per_min,
            },
            _ => Move {
                approach: false,
                distance_mm: s.pulloff_mm,
                rate_mm_per_min: s.seek_mm_per_min,
            },
        }
    }

    fn begin_pass(&mut self) {
        self.moved_mm = 0.0;
        self.moving = [false; 3];
        for &axis in self.axes() {
            self.moving[axis] = true;
        }
    }

    /// Advances the cycle by `dt_s` seconds.
    pub fn step(&mut self, dt_s: f64) -> Progress {
        if let Some(left) = self.debounce_s {
            if left > dt_s {
                self.debounce_s = Some(left - dt_s);
                return Progress::Running;
            }
            self.debounce_s = None;
            return self.next_pass();
        }
        let m = self.current();
        let mut step = m.rate_mm_per_min / 60.0 * dt_s;
        let end = m.distance_mm - self.moved_mm <= step;
        step = step.min(m.distance_mm - self.moved_mm);
        self.moved_mm += step;
        for &axis in self.axes() {
            if m.approach && self.closed(axis) {
                // limits_get_state locks the axis out at once.
                self.moving[axis] = false;
            }
            if !self.moving[axis] {
                continue;
            }
            let direction = if m.approach { 1.0 } else { -1.0 } * self.towards(axis);
            let mut next = self.position[axis] + direction * step;
            if m.approach && direction < 0.0 && next <= SWITCH_MM {
                next = SWITCH_MM;
                self.moving[axis] = false;
            }
            self.position[axis] = next;
        }
        let all_locked = self.axes().iter().all(|&a| !self.moving[a]);
        if m.approach && all_locked {
            self.debounce_s = Some(self.setup.debounce_s);
        } else if end {
            if m.approach {
                return Progress::Failed(ALARM_APPROACH);
            }
            if self.axes().iter().any(|&a| self.closed(a)) {
                return Progress::Failed(ALARM_PULLOFF);
            }
            self.debounce_s = Some(self.setup.debounce_s);
        }
        Progress::Running
    }

    fn next_pass(&mut self) -> Progress {
        if self.pass < 3 {
            self.pass += 1;
            self.begin_pass();
            return Progress::Running;
        }
        for &axis in self.axes() {
            let s = &self.setup;
            self.position[axis] = if s.force_origin {
                0.0
            } else if s.direction_invert & (1 << axis) != 0 {
                -s.travel_mm[axis] + s.pulloff_mm
            } else {
                -s.pulloff_mm
            };
        }
        if self.cycle + 1 < CYCLES.len() {
            self.cycle += 1;
            self.pass = 0;
            self.begin_pass();
            return Progress::Running;
        }
        Progress::Homed(self.position)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup(direction_invert: u8, force_origin: bool) -> HomingSetup {
        HomingSetup {
            direction_invert,
            feed_mm_per_min: 25.0,
            seek_mm_per_min: 500.0,
            debounce_s: 0.25,
            pulloff_mm: 1.0,
            travel_mm: [200.0, 1000.0, 1000.0],
            force_origin,
        }
    }

    fn run(mut homing: Homing) -> (Progress, f64, Vec<Vec3>) {
        let dt = 0.001;
        let mut t = 0.0;
        let mut path = Vec::new();
        loop {
            let progress = homing.step(dt);
            t += dt;
            path.push(homing.position());
            if progress != Progress::Running {
                return (progress, t, path);
            }
            assert!(t < 1000.0, "hung");
        }
    }

    #[test]
    fn homing_towards_the_switches_sets_the_origin() {
        let (progress, t, path) = run(Homing::start(setup(7, true), [30.0, 0.0, 100.0]));
        assert_eq!(progress, Progress::Homed([0.0; 3]));
        // Z first: X stands still until Z has homed.
        let z_done = path.iter().position(|p| p[2] == 0.0).unwrap();
        assert!(path[..z_done].iter().all(|p| p[0] == 30.0));
        assert!(path.iter().all(|p| p.iter().all(|&v| v >= SWITCH_MM)));
        // Z: 101 mm at 500 mm/min, 1 at 500, 1 at 25 (locate), 1 at 500, 1 s of debounce.
        let z = (101.0 + 2.0) / 500.0 * 60.0 + 1.0 / 25.0 * 60.0 + 1.0;
        let xy = (31.0 + 2.0) / 500.0 * 60.0 + 1.0 / 25.0 * 60.0 + 1.0;
        assert!((t - (z + xy)).abs() < 0.05, "{t} s");
    }

    #[test]
    fn a_stock_build_puts_the_home_below_zero() {
        let (progress, ..) = run(Homing::start(setup(7, false), [0.0; 3]));
        assert_eq!(progress, Progress::Homed([-199.0, -999.0, -999.0]));
    }

    #[test]
    fn homing_away_from_the_switches_finds_none() {
        let (progress, _, path) = run(Homing::start(setup(0, true), [0.0; 3]));
        assert_eq!(progress, Progress::Failed(ALARM_APPROACH));
        // Z searched 1.5 × 1000 mm upwards.
        assert!((path.last().unwrap()[2] - 1500.0).abs() < 1e-6);
    }

    #[test]
    fn a_pulloff_shorter_than_the_switch_travel_fails() {
        let mut s = setup(7, true);
        s.pulloff_mm = 0.0;
        let (progress, ..) = run(Homing::start(s, [0.0; 3]));
        assert_eq!(progress, Progress::Failed(ALARM_PULLOFF));
    }
}
