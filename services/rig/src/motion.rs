//! The arm's motion: GRBL's planner queue of straight-line blocks, run by a
//! fixed-step integrator with bounded acceleration and a simple look-ahead.
//!
//! The arm decelerates so as to stop exactly at the end of the last queued
//! block. Consecutive blocks in the same direction are one run: the arm
//! keeps moving across their junctions (slowing only to a lower feed ahead),
//! and it comes to rest wherever the direction changes.

use std::collections::VecDeque;

/// A point or a direction in machine X, Y, Z, millimetres.
pub type Vec3 = [f64; 3];

/// Remaining lengths below this count as arrived, millimetres.
const EPSILON_MM: f64 = 1e-9;
/// Unit directions whose dot product reaches this continue one run.
const COLLINEAR: f64 = 1.0 - 1e-9;

/// What each axis can do, from GRBL's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisLimits {
    /// Fastest feed of each axis, millimetres per minute (`$110`–`$112`).
    pub max_rate_mm_per_min: Vec3,
    /// Acceleration of each axis, millimetres per second squared (`$120`–`$122`).
    pub accel_mm_per_s2: Vec3,
}

/// One straight move in the planner.
#[derive(Debug, Clone, PartialEq)]
pub struct Block {
    target: Vec3,
    unit: Vec3,
    length: f64,
    /// Cruise speed, millimetres per second.
    speed: f64,
    /// Acceleration along the move, millimetres per second squared.
    accel: f64,
}

impl Block {
    /// A move from `start` to `target` at `feed_mm_per_min`, limited as
    /// GRBL limits it so that no axis exceeds its own rate or acceleration.
    /// `None` for a move of zero length, which GRBL does not plan.
    pub fn new(
        start: Vec3,
        target: Vec3,
        feed_mm_per_min: f64,
        limits: &AxisLimits,
    ) -> Option<Block> {
        let delta = [
            target[0] - start[0],
            target[1] - start[1],
            target[2] - start[2],
        ];
        let length = delta.iter().map(|d| d * d).sum::<f64>().sqrt();
        if length < EPSILON_MM {
            return None;
        }
        let unit = delta.map(|d| d / length);
        let mut rate = feed_mm_per_min;
        let mut accel = f64::INFINITY;
        for (axis, share) in unit.iter().map(|u| u.abs()).enumerate() {
            if share > 0.0 {
                rate = rate.min(limits.max_rate_mm_per_min[axis] / share);
                accel = accel.min(limits.accel_mm_per_s2[axis] / share);
            }
        }
        Some(Block {
            target,
            unit,
            length,
            speed: rate / 60.0,
            accel,
        })
    }
}

/// The planner's blocks and where the arm is along them.
#[derive(Debug, Clone)]
pub struct Motion {
    position: Vec3,
    blocks: VecDeque<Block>,
    /// Distance already travelled along the first block.
    done: f64,
    /// Speed along the path, millimetres per second.
    speed: f64,
}

impl Motion {
    /// An arm at rest at `position` with nothing planned.
    pub fn new(position: Vec3) -> Motion {
        Motion {
            position,
            blocks: VecDeque::new(),
            done: 0.0,
            speed: 0.0,
        }
    }

    /// Where the arm is.
    pub fn position(&self) -> Vec3 {
        self.position
    }

    /// How fast it moves along its path, millimetres per second.
    pub fn speed_mm_per_s(&self) -> f64 {
        self.speed
    }

    /// Blocks in the planner, counting the one being executed.
    pub fn queued(&self) -> usize {
        self.blocks.len()
    }

    /// Where the arm will be once every queued block has run: the start of
    /// the next block, and the reference of incremental jogs.
    pub fn planned_end(&self) -> Vec3 {
        self.blocks.back().map_or(self.position, |b| b.target)
    }

    /// Queues a block after the others.
    pub fn push(&mut self, block: Block) {
        self.blocks.push_back(block);
    }

    /// Drops every block and stands still where the arm is.
    pub fn clear(&mut self) {
        self.blocks.clear();
        self.done = 0.0;
        self.speed = 0.0;
    }

    /// Advances time by `dt_s`. With `brake` the arm decelerates at full
    /// acceleration to a stop along its path (feed hold, jog cancel);
    /// otherwise it follows the plan.
    pub fn step(&mut self, dt_s: f64, brake: bool) {
        let Some(front) = self.blocks.front() else {
            self.speed = 0.0;
            return;
        };
        let a = front.accel;
        let v = self.speed;
        let (v_next, distance) = if !brake {
            let v_next = self.planned_speed(dt_s);
            (v_next, (v + v_next) / 2.0 * dt_s)
        } else if v <= a * dt_s {
            // Comes to rest within this step, after v²/2a.
            (0.0, v * v / (2.0 * a))
        } else {
            (v - a * dt_s, (v - a * dt_s / 2.0) * dt_s)
        };
        self.speed = v_next;
        self.advance(distance);
    }

    /// The speed at the end of the next step: as fast as acceleration and
    /// feed allow, but never so fast that the arm could not slow to the
    /// feed of a slower block ahead, or stop at the end of the run.
    fn planned_speed(&self, dt_s: f64) -> f64 {
        let front = &self.blocks[0];
        let (v, a) = (self.speed, front.accel);
        let mut bound = (v + a * dt_s).min(front.speed);
        let mut ahead = front.length - self.done;
        let mut previous = front;
        for block in self.blocks.iter().skip(1) {
            if dot(previous.unit, block.unit) < COLLINEAR {
                break;
            }
            bound = bound.min(reachable(v, a, dt_s, ahead, block.speed));
            ahead += block.length;
            previous = block;
        }
        bound = bound.min(reachable(v, a, dt_s, ahead, 0.0));
        bound.max(v - a * dt_s).max(0.0)
    }

    /// Moves `distance` along the queued blocks, retiring each one reached.
    fn advance(&mut self, mut distance: f64) {
        while let Some(front) = self.blocks.front() {
            let left = front.length - self.done;
            if distance < left - EPSILON_MM {
                self.done += distance;
                let back = front.length - self.done;
                self.position = [0, 1, 2].map(|i| front.target[i] - front.unit[i] * back);
                return;
            }
            distance -= left;
            self.position = front.target;
            let unit = front.unit;
            self.blocks.pop_front();
            self.done = 0.0;
            let run_continues = self
                .blocks
                .front()
                .is_some_and(|next| dot(unit, next.unit) >= COLLINEAR);
            if !run_continues {
                // The plan brought the arm to rest here.
                self.speed = 0.0;
                return;
            }
        }
    }
}

/// The highest speed `v'` at the end of a step from speed `v` that still
/// lets the arm slow to `w` within `ahead`, the step itself covering
/// `(v + v')·dt/2`: the largest root of `v'² ≤ w² + 2a(ahead − (v + v')dt/2)`.
fn reachable(v: f64, a: f64, dt_s: f64, ahead: f64, w: f64) -> f64 {
    let b = a * dt_s;
    let c = b * v - w * w - 2.0 * a * ahead;
    let discriminant = b * b - 4.0 * c;
    if discriminant < 0.0 {
        0.0
    } else {
        (discriminant.sqrt() - b) / 2.0
    }
}

fn dot(p: Vec3, q: Vec3) -> f64 {
    p[0] * q[0] + p[1] * q[1] + p[2] * q[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;
    const ACCEL: f64 = 2000.0;
    const LIMITS: AxisLimits = AxisLimits {
        max_rate_mm_per_min: [20_000.0; 3],
        accel_mm_per_s2: [ACCEL; 3],
    };

    fn block(start: Vec3, target: Vec3, feed: f64) -> Block {
        Block::new(start, target, feed, &LIMITS).unwrap()
    }

    /// Steps until the planner is empty; returns the speed after each step.
    fn run_out(motion: &mut Motion) -> Vec<f64> {
        let mut speeds = vec![motion.speed_mm_per_s()];
        for _ in 0..100_000 {
            if motion.queued() == 0 {
                return speeds;
            }
            motion.step(DT, false);
            speeds.push(motion.speed_mm_per_s());
        }
        panic!("never finished");
    }

    fn assert_accel_bounded(speeds: &[f64]) {
        for w in speeds.windows(2) {
            assert!(
                (w[1] - w[0]).abs() <= ACCEL * DT * (1.0 + 1e-9),
                "{} -> {}",
                w[0],
                w[1]
            );
        }
    }

    #[test]
    fn a_move_reaches_its_target_at_rest_in_trapezoid_time() {
        let mut motion = Motion::new([0.0; 3]);
        motion.push(block([0.0; 3], [0.0, 0.0, 100.0], 6000.0));
        let speeds = run_out(&mut motion);
        assert_eq!(motion.position(), [0.0, 0.0, 100.0]);
        assert_eq!(motion.speed_mm_per_s(), 0.0);
        // 100 mm at 100 mm/s with 2000 mm/s²: L/v + v/a = 1.05 s.
        let seconds = (speeds.len() - 1) as f64 * DT;
        assert!((seconds - 1.05).abs() < 0.003, "{seconds}");
        assert!(speeds.iter().all(|&v| v <= 100.0 + 1e-9));
        assert_accel_bounded(&speeds);
    }

    #[test]
    fn feed_is_capped_by_the_axis_rate() {
        let b = block([0.0; 3], [100.0, 0.0, 0.0], 90_000.0);
        assert!((b.speed - 20_000.0 / 60.0).abs() < 1e-9);
        // A diagonal may go faster than one axis allows, by √2 at most.
        let d = block([0.0; 3], [100.0, 0.0, 100.0], 90_000.0);
        assert!((d.speed - 20_000.0 / 60.0 * 2f64.sqrt()).abs() < 1e-6);
        assert!(Block::new([1.0; 3], [1.0; 3], 100.0, &LIMITS).is_none());
    }

    #[test]
    fn collinear_blocks_run_through_and_a_turn_stops() {
        let mut motion = Motion::new([0.0, 0.0, 100.0]);
        let mut start = [0.0, 0.0, 100.0];
        for _ in 0..10 {
            let end = [0.0, 0.0, start[2] - 5.0];
            motion.push(block(start, end, 6000.0));
            start = end;
        }
        motion.push(block(start, [10.0, 0.0, 50.0], 6000.0));
        let mut speeds = Vec::new();
        let mut speed_at_turn = None;
        while motion.queued() > 0 {
            let before = motion.queued();
            motion.step(DT, false);
            speeds.push(motion.speed_mm_per_s());
            if before == 2 && motion.queued() == 1 {
                speed_at_turn = Some(motion.speed_mm_per_s());
            }
            let going_down = motion.queued() > 1;
            if going_down {
                assert!(
                    motion.speed_mm_per_s() > 0.0,
                    "stopped between collinear blocks"
                );
            }
        }
        assert_eq!(speed_at_turn, Some(0.0));
        assert!(
            speeds.iter().any(|&v| (v - 100.0).abs() < 1e-9),
            "never reached the feed"
        );
        assert_eq!(motion.position(), [10.0, 0.0, 50.0]);
        assert_accel_bounded(&speeds);
    }

    #[test]
    fn a_slower_block_ahead_is_entered_at_its_feed() {
        let mut motion = Motion::new([0.0; 3]);
        motion.push(block([0.0; 3], [0.0, 0.0, 50.0], 6000.0));
        motion.push(block([0.0, 0.0, 50.0], [0.0, 0.0, 60.0], 600.0));
        let mut entry = None;
        let mut speeds = Vec::new();
        while motion.queued() > 0 {
            let before = motion.queued();
            motion.step(DT, false);
            speeds.push(motion.speed_mm_per_s());
            if before == 2 && motion.queued() == 1 {
                entry = Some(motion.speed_mm_per_s());
            }
        }
        let entry = entry.unwrap();
        assert!(entry <= 10.0 + ACCEL * DT && entry > 5.0, "{entry}");
        assert_accel_bounded(&speeds);
    }

    #[test]
    fn braking_stops_within_v_squared_over_2a() {
        let mut motion = Motion::new([0.0; 3]);
        motion.push(block([0.0; 3], [0.0, 0.0, 500.0], 12_000.0));
        for _ in 0..300 {
            motion.step(DT, false);
        }
        let v = motion.speed_mm_per_s();
        assert!((v - 200.0).abs() < 1e-9, "{v}");
        let z0 = motion.position()[2];
        let mut speeds = vec![v];
        while motion.speed_mm_per_s() > 0.0 {
            motion.step(DT, true);
            speeds.push(motion.speed_mm_per_s());
        }
        let travelled = motion.position()[2] - z0;
        let bound = v * v / (2.0 * ACCEL);
        assert!(
            travelled <= bound + 1e-9 && travelled > bound - 0.01,
            "{travelled} vs {bound}"
        );
        assert!((speeds.len() - 1) as f64 * DT <= v / ACCEL + DT);
        assert_accel_bounded(&speeds);
        // The block is still there: braking is not cancelling.
        assert_eq!(motion.queued(), 1);
        motion.clear();
        assert_eq!(motion.planned_end(), motion.position());
    }
}
