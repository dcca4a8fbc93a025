//! The Cartesian velocity generator: follows a motion's jogs (the same
//! [`MotionPlan`](detangle_arm::plan::MotionPlan) the GRBL bridge streams, with its phases and feeds) one
//! millisecond at a time, as the FR3's external motion generator must.
//!
//! The path is integrated from the commanded velocity, not from the
//! measured pose, so the command is smooth whatever the robot's tracking
//! error. Along each straight run (collinear jogs at one feed) the speed
//! rises by at most `accel · dt` per step and never exceeds what can still
//! brake to rest at the run's end (`√(2·a·d)`, in whole steps), so every corner and the
//! end are passed at rest and the velocity never jumps: the FR3 refuses a
//! discontinuous command.

use detangle_arm::plan::Jog;
use detangle_shared::messages::ArmPhase;

/// Machine zero in the robot's base frame, and the map between the two:
/// machine X, Y and Z (millimetres) run along the base's x, y and z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Machine zero in the base frame, metres.
    pub origin_m: [f64; 3],
}

impl Frame {
    /// A machine point (millimetres) in the base frame (metres).
    pub fn to_base(&self, machine_mm: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|i| self.origin_m[i] + machine_mm[i] / 1000.0)
    }

    /// A base-frame point (metres) in machine coordinates (millimetres).
    pub fn to_machine(&self, base_m: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|i| (base_m[i] - self.origin_m[i]) * 1000.0)
    }
}

/// One straight piece of the path in the base frame.
#[derive(Debug, Clone, PartialEq)]
struct Leg {
    to: [f64; 3],
    speed_m_per_s: f64,
    phase: ArmPhase,
}

/// Follows a motion's legs with a velocity command each period.
#[derive(Debug, Clone, PartialEq)]
pub struct Follower {
    legs: Vec<Leg>,
    next: usize,
    at: [f64; 3],
    speed: f64,
    accel: f64,
}

/// One period's command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The TCP's velocity in the base frame, metres per second.
    pub velocity: [f64; 3],
    /// The path's end was reached: the motion generator has finished.
    pub finished: bool,
}

impl Follower {
    /// A follower of `jogs` (machine millimetres, feeds in millimetres per
    /// minute) from `start_m`, where the robot stands, braking and
    /// accelerating at `accel_m_per_s2`.
    pub fn new(jogs: &[Jog], frame: &Frame, start_m: [f64; 3], accel_m_per_s2: f64) -> Follower {
        let legs = jogs
            .iter()
            .map(|jog| Leg {
                to: frame.to_base(jog.to),
                speed_m_per_s: jog.feed_mm_per_min / 60_000.0,
                phase: jog.phase,
            })
            .collect();
        Follower {
            legs,
            next: 0,
            at: start_m,
            speed: 0.0,
            accel: accel_m_per_s2,
        }
    }

    /// The phase of the leg under way (the last one's once all are done).
    pub fn phase(&self) -> ArmPhase {
        let index = self.next.min(self.legs.len().saturating_sub(1));
        self.legs.get(index).map_or(ArmPhase::Idle, |leg| leg.phase)
    }

    /// Where the commanded path stands, base frame, metres.
    pub fn commanded(&self) -> [f64; 3] {
        self.at
    }

    /// The path's last point, base frame, metres.
    pub fn end(&self) -> [f64; 3] {
        self.legs.last().map_or(self.at, |leg| leg.to)
    }

    /// The command for the next `dt_s` seconds.
    pub fn step(&mut self, dt_s: f64) -> Step {
        // Legs the path already stands on are passed.
        while self.next < self.legs.len() && distance(self.at, self.legs[self.next].to) < 1e-9 {
            self.next += 1;
        }
        let Some(leg) = self.legs.get(self.next) else {
            self.speed = 0.0;
            return Step {
                velocity: [0.0; 3],
                finished: true,
            };
        };
        let to_target = distance(self.at, leg.to);
        let direction: [f64; 3] = std::array::from_fn(|i| (leg.to[i] - self.at[i]) / to_target);
        let remaining = to_target + self.run_after(self.next, direction, leg.speed_m_per_s);
        // The fastest speed from which braking by `accel · dt` a step
        // stops within `remaining`: the speed m·a·dt whose steps
        // (m, m − 1, …) add up to it, which is exactly m − 1 steps later.
        let quantum = self.accel * dt_s;
        let steps = (0.25 + 2.0 * remaining / (quantum * dt_s)).sqrt() - 0.5;
        let brake = quantum * steps;
        self.speed = (self.speed + self.accel * dt_s)
            .min(leg.speed_m_per_s)
            .min(brake);
        let travel = self.speed * dt_s;
        let velocity = direction.map(|d| d * self.speed);
        // Within rounding of the target counts as on it.
        if travel >= to_target - 1e-9 {
            self.at = leg.to;
            self.next += 1;
            if remaining <= to_target {
                // A corner or the end: the next leg starts from rest.
                self.speed = 0.0;
            }
        } else {
            self.at = std::array::from_fn(|i| self.at[i] + direction[i] * travel);
        }
        Step {
            velocity,
            finished: false,
        }
    }

    /// The length of the legs after leg `index` that go on straight at the
    /// same speed: the path runs on through their junctions without braking.
    fn run_after(&self, index: usize, direction: [f64; 3], speed: f64) -> f64 {
        let mut length = 0.0;
        let mut from = self.legs[index].to;
        for leg in &self.legs[index + 1..] {
            let span = distance(from, leg.to);
            if span < 1e-9 {
                continue;
            }
            let straight = (0..3)
                .map(|i| (leg.to[i] - from[i]) / span * direction[i])
                .sum::<f64>()
                > 1.0 - 1e-9;
            if !straight || leg.speed_m_per_s != speed {
                break;
            }
            length += span;
            from = leg.to;
        }
        length
    }
}

/// Straight-line distance between two points.
pub fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAME: Frame = Frame {
        origin_m: [0.5, 0.0, 0.3],
    };

    fn jog(to: [f64; 3], feed: f64, phase: ArmPhase) -> Jog {
        Jog {
            from: [0.0; 3],
            to,
            axes: [true; 3],
            feed_mm_per_min: feed,
            phase,
        }
    }

    /// Runs the follower to its end: every velocity, and where it stopped.
    fn run(follower: &mut Follower) -> (Vec<[f64; 3]>, [f64; 3]) {
        let mut velocities = Vec::new();
        for _ in 0..100_000 {
            let step = follower.step(0.001);
            if step.finished {
                return (velocities, follower.commanded());
            }
            velocities.push(step.velocity);
        }
        panic!("never finished");
    }

    #[test]
    fn the_frame_maps_millimetres_to_metres_and_back() {
        let base = FRAME.to_base([30.0, -10.0, 120.0]);
        assert!(distance(base, [0.53, -0.01, 0.42]) < 1e-12);
        let back = FRAME.to_machine(base);
        assert!(distance(back, [30.0, -10.0, 120.0]) < 1e-9);
    }

    #[test]
    fn a_path_ends_at_its_last_point_at_rest_within_its_speed_and_acceleration() {
        let jogs = [
            jog([30.0, 0.0, 200.0], 6000.0, ArmPhase::Approaching),
            jog([30.0, 0.0, 100.0], 6000.0, ArmPhase::Stroking),
            jog([30.0, 0.0, 5.0], 6000.0, ArmPhase::Stroking),
            jog([0.0, 0.0, 5.0], 3000.0, ArmPhase::Retracting),
        ];
        let start = FRAME.to_base([0.0, 0.0, 200.0]);
        let mut follower = Follower::new(&jogs, &FRAME, start, 2.0);
        let (velocities, end) = run(&mut follower);
        assert!(distance(end, FRAME.to_base([0.0, 0.0, 5.0])) < 1e-9);
        let speeds: Vec<f64> = velocities.iter().map(|v| distance(*v, [0.0; 3])).collect();
        assert!(
            speeds.iter().all(|s| *s <= 0.1 + 1e-12),
            "at most 6000 mm/min"
        );
        // No axis's velocity changes by more than a·dt a step, corners included.
        let mut last = [0.0; 3];
        for v in velocities.iter().chain([&[0.0; 3]]) {
            let change = (0..3).map(|i| (v[i] - last[i]).abs()).fold(0.0, f64::max);
            assert!(change <= 2.0 * 0.001 + 1e-9, "{v:?} after {last:?}");
            last = *v;
        }
        // The collinear stroke legs run through their junction at speed.
        let top_speed = speeds.iter().cloned().fold(0.0, f64::max);
        assert!((top_speed - 0.1).abs() < 1e-9);
    }

    #[test]
    fn the_phase_follows_the_leg_under_way() {
        let jogs = [
            jog([10.0, 0.0, 0.0], 6000.0, ArmPhase::Approaching),
            jog([10.0, 0.0, -10.0], 6000.0, ArmPhase::Stroking),
        ];
        let mut follower = Follower::new(&jogs, &FRAME, FRAME.to_base([0.0; 3]), 2.0);
        assert_eq!(follower.phase(), ArmPhase::Approaching);
        while follower.phase() == ArmPhase::Approaching {
            follower.step(0.001);
        }
        assert!(distance(follower.commanded(), FRAME.to_base([10.0, 0.0, 0.0])) < 1e-9);
        let (_, end) = run(&mut follower);
        assert_eq!(follower.phase(), ArmPhase::Stroking);
        assert!(distance(end, follower.end()) < 1e-12);
    }

    #[test]
    fn a_motion_to_where_the_arm_stands_finishes_at_once() {
        let jogs = [jog([0.0; 3], 6000.0, ArmPhase::Retracting)];
        let mut follower = Follower::new(&jogs, &FRAME, FRAME.to_base([0.0; 3]), 2.0);
        assert!(follower.step(0.001).finished);
    }
}
