//! The arm's motion as GRBL 1.1h makes it: a planner of straight blocks
//! (`planner.c`) and a stepper that runs short step segments prepared
//! ahead of it (`stepper.c`).
//!
//! The planner holds up to [`PLANNER_BLOCKS`] blocks, each planned in
//! whole steps from the end of the one before. Blocks blend: the speed at
//! a junction is limited by GRBL's junction deviation (`$11`), so
//! collinear blocks run through at full feed, a turn slows the arm and a
//! reversal stops it; the arm decelerates to rest at the end of the last
//! block. Speeds follow the optimal plan GRBL's forward and reverse passes
//! compute, with each block's acceleration.
//!
//! The step preparation cuts the plan into segments of [`SEGMENT_S`]
//! (10 ms, shorter at the end of a block) and keeps [`SEGMENTS`] of them
//! queued for the stepper, counting the one running. Whatever changes
//! the plan (a new block, a feed hold) reaches the arm only after the
//! segments already queued: a hold decelerates at full acceleration from
//! the speed the queued segments end at, 40–50 ms after it is asked for.
//! A block leaves the planner once it is fully prepared, before the arm
//! has run it.

use std::collections::VecDeque;

/// A point or a direction in machine X, Y, Z, millimetres.
pub type Vec3 = [f64; 3];

/// Blocks the planner holds at once (`BLOCK_BUFFER_SIZE` 16, one slot kept free).
pub const PLANNER_BLOCKS: usize = 15;
/// The duration of a step segment, seconds (`ACCELERATION_TICKS_PER_SECOND` = 100).
pub const SEGMENT_S: f64 = 0.01;
/// Step segments queued for the stepper, counting the one running
/// (`SEGMENT_BUFFER_SIZE` 6, one slot kept free).
pub const SEGMENTS: usize = 5;
/// The slowest nominal speed GRBL plans (`MINIMUM_FEED_RATE`), millimetres per minute.
const MINIMUM_FEED_RATE_MM_PER_MIN: f64 = 1.0;
/// Remaining lengths below this count as arrived, millimetres.
const EPSILON_MM: f64 = 1e-9;

/// What the planner needs from GRBL's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Machine {
    /// Steps per millimetre of each axis (`$100`–`$102`).
    pub steps_per_mm: Vec3,
    /// Fastest feed of each axis, millimetres per minute (`$110`–`$112`).
    pub max_rate_mm_per_min: Vec3,
    /// Acceleration of each axis, millimetres per second squared (`$120`–`$122`).
    pub accel_mm_per_s2: Vec3,
    /// Junction deviation, millimetres (`$11`).
    pub junction_deviation_mm: f64,
}

/// One straight move in the planner.
#[derive(Debug, Clone, PartialEq)]
struct Block {
    target: Vec3,
    unit: Vec3,
    length: f64,
    /// Nominal speed, millimetres per second.
    nominal: f64,
    /// Acceleration along the move, millimetres per second squared.
    accel: f64,
    /// The highest speed it may be entered at, millimetres per second.
    max_entry: f64,
}

/// A step segment: a straight piece run at constant speed.
#[derive(Debug, Clone, PartialEq)]
struct Segment {
    from: Vec3,
    to: Vec3,
    duration: f64,
}

impl Segment {
    fn speed(&self) -> f64 {
        if self.duration > 0.0 {
            distance(self.from, self.to) / self.duration
        } else {
            0.0
        }
    }
}

/// GRBL's planner, step preparation and stepper, and where the arm is.
#[derive(Debug, Clone)]
pub struct Motion {
    blocks: VecDeque<Block>,
    /// Where the last planned block ends: the start of the next one.
    planned_end: Vec3,
    /// Distance prepared along the first block.
    prepared: f64,
    /// Speed at the end of the last prepared segment, millimetres per second.
    prepared_speed: f64,
    /// A feed hold: the preparation decelerates to rest.
    holding: bool,
    segments: VecDeque<Segment>,
    /// Time run of the first segment, seconds.
    elapsed: f64,
    position: Vec3,
    speed: f64,
}

impl Motion {
    /// An arm at rest at `position` with nothing planned.
    pub fn new(position: Vec3) -> Motion {
        Motion {
            blocks: VecDeque::new(),
            planned_end: position,
            prepared: 0.0,
            prepared_speed: 0.0,
            holding: false,
            segments: VecDeque::new(),
            elapsed: 0.0,
            position,
            speed: 0.0,
        }
    }

    /// Where the arm is.
    pub fn position(&self) -> Vec3 {
        self.position
    }

    /// How fast the arm moves along its path, millimetres per second.
    pub fn speed_mm_per_s(&self) -> f64 {
        self.speed
    }

    /// The speed the step preparation has reached, up to 50 ms ahead of
    /// the arm: what GRBL reports as the feed in `FS:`, millimetres per second.
    pub fn prepared_speed_mm_per_s(&self) -> f64 {
        self.prepared_speed
    }

    /// Blocks in the planner (not yet fully prepared).
    pub fn queued(&self) -> usize {
        self.blocks.len()
    }

    /// True while the arm moves or has moves planned.
    pub fn busy(&self) -> bool {
        !self.segments.is_empty() || !self.blocks.is_empty()
    }

    /// True once a feed hold has brought the arm to rest.
    pub fn held(&self) -> bool {
        self.holding && self.segments.is_empty()
    }

    /// Plans a move from the end of the last block to `target` at
    /// `feed_mm_per_min`, as `plan_buffer_line` does: in whole steps, at a
    /// feed capped so that no axis exceeds its rate, with the acceleration
    /// no axis exceeds, entered at the junction speed GRBL allows. False
    /// for a move of no whole step, which GRBL does not plan. The caller
    /// checks that the planner has room.
    pub fn plan(&mut self, target: Vec3, feed_mm_per_min: f64, machine: &Machine) -> bool {
        let steps = |p: Vec3| -> [f64; 3] {
            std::array::from_fn(|i| (p[i] * machine.steps_per_mm[i]).round())
        };
        let (from, to) = (steps(self.planned_end), steps(target));
        if from == to {
            return false;
        }
        let delta: Vec3 = std::array::from_fn(|i| (to[i] - from[i]) / machine.steps_per_mm[i]);
        let length = norm(delta);
        let unit = delta.map(|d| d / length);
        let rapid = limit_by_axis(machine.max_rate_mm_per_min, unit);
        let nominal = feed_mm_per_min.min(rapid).max(MINIMUM_FEED_RATE_MM_PER_MIN) / 60.0;
        let accel = limit_by_axis(machine.accel_mm_per_s2, unit);
        let max_entry = match self.blocks.back() {
            // From rest: the planner was empty.
            None => 0.0,
            Some(previous) => junction_speed(previous.unit, unit, machine)
                .min(nominal)
                .min(previous.nominal),
        };
        let target: Vec3 = std::array::from_fn(|i| to[i] / machine.steps_per_mm[i]);
        self.blocks.push_back(Block {
            target,
            unit,
            length,
            nominal,
            accel,
            max_entry,
        });
        self.planned_end = target;
        self.prepare();
        true
    }

    /// A feed hold: the segments already queued run, then the arm
    /// decelerates at full acceleration to rest along its path. The
    /// planner keeps its blocks.
    pub fn hold(&mut self) {
        self.holding = true;
    }

    /// Empties the planner and the stepper and stands still where the arm
    /// is, on a whole step, which the next block starts from: the end of a
    /// jog cancel, or a reset (which kills the steppers mid-move).
    pub fn stop(&mut self, machine: &Machine) {
        let on_step = std::array::from_fn(|i| {
            let spm = machine.steps_per_mm[i];
            // + 0.0: no negative zero.
            (self.position[i] * spm).round() / spm + 0.0
        });
        *self = Motion::new(on_step);
    }

    /// Advances time by `dt_s`: the stepper runs its segments, and each
    /// one it finishes is replaced by a new one prepared from the plan.
    pub fn step(&mut self, dt_s: f64) {
        let mut t = dt_s;
        while let Some(segment) = self.segments.front() {
            let left = segment.duration - self.elapsed;
            self.speed = segment.speed();
            if t < left {
                self.elapsed += t;
                let f = self.elapsed / segment.duration;
                self.position = std::array::from_fn(|i| {
                    segment.from[i] + (segment.to[i] - segment.from[i]) * f
                });
                return;
            }
            t -= left;
            self.position = segment.to;
            self.segments.pop_front();
            self.elapsed = 0.0;
            self.prepare();
        }
        self.speed = 0.0;
    }

    /// Fills the segment queue from the plan.
    fn prepare(&mut self) {
        while self.segments.len() < SEGMENTS {
            match self.next_segment() {
                Some(segment) => self.segments.push_back(segment),
                None => return,
            }
        }
    }

    /// The next step segment: [`SEGMENT_S`] of the plan (or of a hold's
    /// deceleration), cut short where the first block ends.
    fn next_segment(&mut self) -> Option<Segment> {
        let front = self.blocks.front()?;
        let v = self.prepared_speed;
        let a = front.accel;
        let (w, dt) = if self.holding {
            if v <= 0.0 {
                // The hold has come to rest.
                return None;
            }
            if v <= a * SEGMENT_S {
                (0.0, v / a)
            } else {
                (v - a * SEGMENT_S, SEGMENT_S)
            }
        } else {
            let w = self.planned_speed();
            if v <= 0.0 && w <= 0.0 {
                return None;
            }
            (w, SEGMENT_S)
        };
        let run = (v + w) / 2.0 * dt;
        let left = front.length - self.prepared;
        let from = along(front, self.prepared);
        if run < left - EPSILON_MM {
            self.prepared += run;
            self.prepared_speed = w;
            return Some(Segment {
                from,
                to: along(front, self.prepared),
                duration: dt,
            });
        }
        // The block ends within the segment: the speed changes linearly
        // over the segment, s(t) = v t + k t² / 2; find where s(t) = left.
        let k = (w - v) / dt;
        let t = if k.abs() < 1e-12 {
            left / v
        } else {
            ((v * v + 2.0 * k * left).max(0.0).sqrt() - v) / k
        };
        let to = front.target;
        self.blocks.pop_front();
        self.prepared = 0.0;
        self.prepared_speed = if self.blocks.is_empty() {
            0.0
        } else {
            (v + k * t).max(0.0)
        };
        Some(Segment {
            from,
            to,
            duration: t.clamp(0.0, dt),
        })
    }

    /// The speed at the end of the next segment: as fast as acceleration
    /// and the first block's feed allow, but never so fast that the arm
    /// could not slow to what each junction ahead allows and to rest at
    /// the end of the last block.
    fn planned_speed(&self) -> f64 {
        let front = &self.blocks[0];
        let (v, a) = (self.prepared_speed, front.accel);
        // GRBL's reverse pass: the fastest exit from the first block.
        let exit = self.blocks.iter().skip(1).rev().fold(0.0, |exit: f64, b| {
            b.max_entry
                .min((exit * exit + 2.0 * b.accel * b.length).sqrt())
        });
        let left = front.length - self.prepared;
        let free = (v + a * SEGMENT_S).min(front.nominal);
        // A segment that reaches the end of the block is cut there: only
        // the speed it has there must respect the exit.
        let k = (free - v) / SEGMENT_S;
        if (v + free) / 2.0 * SEGMENT_S >= left && (v * v + 2.0 * k * left).max(0.0).sqrt() <= exit
        {
            return free;
        }
        free.min(reachable(v, a, SEGMENT_S, left, exit))
            .max(v - a * SEGMENT_S)
            .max(0.0)
    }
}

/// The point `done` millimetres into `block`.
fn along(block: &Block, done: f64) -> Vec3 {
    let back = block.length - done;
    std::array::from_fn(|i| block.target[i] - block.unit[i] * back)
}

/// The highest speed `v'` at the end of a step of `dt` from speed `v`
/// that still lets the arm slow to `w` within `ahead`, the step itself
/// covering `(v + v')·dt/2`: the largest root of
/// `v'² ≤ w² + 2a(ahead − (v + v')dt/2)`.
fn reachable(v: f64, a: f64, dt: f64, ahead: f64, w: f64) -> f64 {
    let b = a * dt;
    let c = b * v - w * w - 2.0 * a * ahead;
    let discriminant = b * b - 4.0 * c;
    if discriminant < 0.0 {
        0.0
    } else {
        (discriminant.sqrt() - b) / 2.0
    }
}

/// GRBL's `limit_value_by_axis_maximum`: the largest value along `unit`
/// for which no axis exceeds its own maximum.
fn limit_by_axis(maximum: Vec3, unit: Vec3) -> f64 {
    (0..3)
        .filter(|&i| unit[i] != 0.0)
        .map(|i| (maximum[i] / unit[i]).abs())
        .fold(f64::INFINITY, f64::min)
}

/// The fastest speed through the junction from direction `previous` to
/// `next` (`plan_buffer_line`): the centripetal acceleration of a circle
/// that deviates `$11` from the corner stays within the axes' acceleration.
fn junction_speed(previous: Vec3, next: Vec3, machine: &Machine) -> f64 {
    let cos_theta = -dot(previous, next);
    if cos_theta > 0.999_999 {
        // A reversal.
        return 0.0;
    }
    if cos_theta < -0.999_999 {
        // Straight on.
        return f64::INFINITY;
    }
    let corner: Vec3 = std::array::from_fn(|i| next[i] - previous[i]);
    let length = norm(corner);
    let accel = limit_by_axis(machine.accel_mm_per_s2, corner.map(|c| c / length));
    let sin_half = (0.5 * (1.0 - cos_theta)).sqrt();
    (accel * machine.junction_deviation_mm * sin_half / (1.0 - sin_half))
        .max(0.0)
        .sqrt()
}

fn dot(p: Vec3, q: Vec3) -> f64 {
    p[0] * q[0] + p[1] * q[1] + p[2] * q[2]
}

fn norm(p: Vec3) -> f64 {
    dot(p, p).sqrt()
}

fn distance(p: Vec3, q: Vec3) -> f64 {
    norm(std::array::from_fn(|i| q[i] - p[i]))
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;
    const ACCEL: f64 = 2000.0;
    const MACHINE: Machine = Machine {
        steps_per_mm: [250.0; 3],
        max_rate_mm_per_min: [20_000.0; 3],
        accel_mm_per_s2: [ACCEL; 3],
        junction_deviation_mm: 0.01,
    };

    /// Steps until the arm has run everything; returns the speed after each step.
    fn run_out(motion: &mut Motion) -> Vec<f64> {
        let mut speeds = vec![motion.speed_mm_per_s()];
        for _ in 0..1_000_000 {
            if !motion.busy() {
                return speeds;
            }
            motion.step(DT);
            speeds.push(motion.speed_mm_per_s());
        }
        panic!("never finished");
    }

    /// Segment speeds change by at most a·dt per segment (plus the step of
    /// a segment's average when it starts).
    fn assert_accel_bounded(speeds: &[f64]) {
        for w in speeds.windows(2) {
            assert!(
                (w[1] - w[0]).abs() <= ACCEL * SEGMENT_S * (1.0 + 1e-9),
                "{} -> {}",
                w[0],
                w[1]
            );
        }
    }

    fn jog(motion: &mut Motion, target: Vec3, feed: f64) {
        assert!(motion.plan(target, feed, &MACHINE));
    }

    #[test]
    fn a_move_reaches_its_target_at_rest_in_trapezoid_time() {
        let mut motion = Motion::new([0.0; 3]);
        jog(&mut motion, [0.0, 0.0, 100.0], 6000.0);
        let speeds = run_out(&mut motion);
        assert_eq!(motion.position(), [0.0, 0.0, 100.0]);
        assert_eq!(motion.speed_mm_per_s(), 0.0);
        // 100 mm at 100 mm/s with 2000 mm/s²: L/v + v/a = 1.05 s.
        let seconds = (speeds.len() - 1) as f64 * DT;
        assert!((seconds - 1.05).abs() < 0.012, "{seconds}");
        assert!(speeds.iter().all(|&v| v <= 100.0 + 1e-9));
        assert_accel_bounded(&speeds);
    }

    #[test]
    fn moves_are_planned_in_whole_steps() {
        let mut motion = Motion::new([0.0; 3]);
        // Less than half a step: nothing to plan.
        assert!(!motion.plan([0.001, 0.0, 0.0], 600.0, &MACHINE));
        jog(&mut motion, [1.001, 0.0, 0.0], 600.0);
        run_out(&mut motion);
        assert_eq!(motion.position(), [1.0, 0.0, 0.0]);
    }

    #[test]
    fn feed_is_capped_by_the_axis_rate() {
        let mut motion = Motion::new([0.0; 3]);
        jog(&mut motion, [100.0, 0.0, 0.0], 90_000.0);
        assert!((motion.blocks[0].nominal - 20_000.0 / 60.0).abs() < 1e-9);
        // A diagonal may go faster than one axis allows, by √2 at most.
        jog(&mut motion, [200.0, 0.0, 100.0], 90_000.0);
        assert!((motion.blocks[1].nominal - 20_000.0 / 60.0 * 2f64.sqrt()).abs() < 1e-6);
        // Nominal speeds never go below GRBL's minimum feed.
        jog(&mut motion, [201.0, 0.0, 100.0], 0.0);
        assert!((motion.blocks[2].nominal - 1.0 / 60.0).abs() < 1e-12);
    }

    #[test]
    fn junction_speeds_follow_the_junction_deviation() {
        let at = |next: Vec3| junction_speed([1.0, 0.0, 0.0], next, &MACHINE);
        assert_eq!(at([1.0, 0.0, 0.0]), f64::INFINITY);
        assert_eq!(at([-1.0, 0.0, 0.0]), 0.0);
        // A right angle: a = 2000·√2 along the corner (both axes share
        // it), δ = 0.01, sin 45°: v² = a δ s / (1 − s).
        let s = 0.5f64.sqrt();
        let expected = (2000.0 * 2f64.sqrt() * 0.01 * s / (1.0 - s)).sqrt();
        assert!(
            (at([0.0, 1.0, 0.0]) - expected).abs() < 1e-9,
            "{}",
            at([0.0, 1.0, 0.0])
        );
    }

    #[test]
    fn collinear_blocks_run_through_and_a_reversal_stops() {
        let mut motion = Motion::new([0.0, 0.0, 100.0]);
        let mut z = 100.0;
        for _ in 0..10 {
            z -= 5.0;
            jog(&mut motion, [0.0, 0.0, z], 6000.0);
        }
        jog(&mut motion, [0.0, 0.0, 60.0], 6000.0);
        let mut speeds = Vec::new();
        let mut lowest_going_down = f64::INFINITY;
        while motion.busy() {
            motion.step(DT);
            speeds.push(motion.speed_mm_per_s());
            let z = motion.position()[2];
            if (55.0..95.0).contains(&z)
                && motion.segments.front().is_some_and(|s| s.to[2] < s.from[2])
            {
                lowest_going_down = lowest_going_down.min(motion.speed_mm_per_s());
            }
        }
        assert!(
            (lowest_going_down - 100.0).abs() < 1e-9,
            "slowed between collinear blocks: {lowest_going_down}"
        );
        assert_eq!(motion.position(), [0.0, 0.0, 60.0]);
        assert_accel_bounded(&speeds);
    }

    #[test]
    fn a_slower_block_ahead_is_entered_at_its_feed() {
        let mut motion = Motion::new([0.0; 3]);
        jog(&mut motion, [0.0, 0.0, 50.0], 6000.0);
        jog(&mut motion, [0.0, 0.0, 60.0], 600.0);
        let mut entry = None;
        while motion.busy() {
            motion.step(DT);
            if entry.is_none() && motion.position()[2] > 50.0 {
                entry = Some(motion.speed_mm_per_s());
            }
        }
        let entry = entry.unwrap();
        assert!((entry - 10.0).abs() < 1e-9, "{entry}");
    }

    /// From cruise at `v` mm/s, a hold runs the 4 to 5 queued segments
    /// (40–50 ms) and then brakes over v²/2a, as the firmware does.
    fn braking_distance(v: f64, phase_s: f64) -> f64 {
        let mut motion = Motion::new([0.0; 3]);
        jog(&mut motion, [0.0, 0.0, 900.0], v * 60.0);
        let mut t = 0.0;
        while t < 0.4 + phase_s - 1e-9 {
            motion.step(DT);
            t += DT;
        }
        assert!((motion.speed_mm_per_s() - v).abs() < 1e-9);
        let z0 = motion.position()[2];
        motion.hold();
        let mut speeds = vec![motion.speed_mm_per_s()];
        while !motion.held() {
            motion.step(DT);
            speeds.push(motion.speed_mm_per_s());
        }
        assert_accel_bounded(&speeds);
        // The block is still planned: holding is not cancelling.
        assert_eq!(motion.queued(), 1);
        motion.stop(&MACHINE);
        assert_eq!(motion.planned_end, motion.position());
        motion.position()[2] - z0
    }

    #[test]
    fn a_hold_runs_the_queued_segments_then_brakes_at_full_acceleration() {
        for v in [100.0, 250.0] {
            let brake = v * v / (2.0 * ACCEL);
            for phase in [0.0, 0.003, 0.006, 0.009] {
                let d = braking_distance(v, phase);
                let (low, high) = (brake + v * 0.040, brake + v * 0.050);
                assert!(
                    low - 0.01 <= d && d <= high + 0.01,
                    "{v} mm/s, phase {phase}: {d} not in {low}..{high}"
                );
            }
        }
    }

    #[test]
    fn the_reported_feed_runs_ahead_of_the_arm() {
        let mut motion = Motion::new([0.0; 3]);
        jog(&mut motion, [0.0, 0.0, 900.0], 6000.0);
        // Five segments are prepared at once: 10 mm/s per segment at 2000 mm/s².
        assert!((motion.prepared_speed_mm_per_s() - 100.0).abs() < 1e-9);
        motion.step(DT);
        assert!((motion.speed_mm_per_s() - 10.0).abs() < 1e-9);
    }
}
