//! The motion planner: turns a [`StrokeCommand`] into the absolute GRBL jogs
//! that carry it out, and follows what the arm reports to know which of
//! them have finished and so which [`ArmPhase`] the motion is in.
//!
//! Every motion, not only the stroke, is cut into segments of at most
//! `arm.segment_mm`: the disengage, the travel to the section and the start
//! height, the engage, the stroke and the retreat. With at most
//! [`MAX_PLANNER_BLOCKS`](crate::streamer::MAX_PLANNER_BLOCKS) of them in
//! GRBL's planner, a dead bridge leaves the arm that much motion, and GRBL
//! plans the last block it holds to end at rest, so the arm stops within
//! it whatever the feed.
//!
//! Every move in X, into the hair, out of it or with the brush able to
//! reach it, runs at the hair feed ([`MotionSettings::hair_feed_mm_per_min`]):
//! the fastest whose stop distance on the firmware is within the stroke's
//! own, so that a STOP during the engage or a disengage lets the brush run
//! no further through the hair than a STOP mid-stroke does. Only the travel
//! at X = 0, clear of the hair, runs at the travel feed.
//!
//! A jog is done once the reported position has passed its target along
//! the jog's own direction: collinear segments blend at their junctions, so
//! a moving arm never reports a segment's exact target.

use detangle_shared::Config;
use detangle_shared::braking;
use detangle_shared::messages::{ArmPhase, MotionKind, StrokeCommand};

use crate::grbl::{Position, jog_line};

/// How close the reported position must come to a jog's target for the jog to count as done, millimetres.
pub const REACHED_MM: f64 = 0.05;

/// The parts of the arm's configuration, and of the board's settings, that
/// shape a motion.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionSettings {
    /// Feed for moves clear of the hair (at X = 0), millimetres per minute.
    pub travel_feed_mm_per_min: f64,
    /// The stroke's feed (`controller.feed_mm_per_min`), millimetres per
    /// minute: its stop distance is the bound of every move in the hair.
    pub stroke_feed_mm_per_min: f64,
    /// Feed for every move in X, millimetres per minute: see
    /// [`MotionSettings::on_board`].
    pub hair_feed_mm_per_min: f64,
    /// X at which the brush is in the hair, millimetres.
    pub engage_x_mm: f64,
    /// Longest jog of any motion, millimetres.
    pub segment_mm: f64,
    /// How far a withdrawal backs up along the stroke, millimetres.
    pub withdraw_back_mm: f64,
    /// The withdrawal's slow feed, millimetres per minute.
    pub withdraw_feed_mm_per_min: f64,
}

impl MotionSettings {
    /// The settings `config` asks for, before the board has said how its
    /// axes brake: until [`on_board`](Self::on_board), every move in X runs
    /// at the withdrawal's feed, the one slow feed the configuration holds
    /// safe in the hair. (The bridge takes no motion before the board's
    /// `$$` was read, so this is never the feed of a motion it runs.)
    pub fn new(config: &Config) -> MotionSettings {
        let arm = &config.arm;
        MotionSettings {
            travel_feed_mm_per_min: arm.travel_feed_mm_per_min,
            stroke_feed_mm_per_min: config.controller.feed_mm_per_min,
            hair_feed_mm_per_min: arm.withdraw_feed_mm_per_min,
            engage_x_mm: arm.engage_x_mm,
            segment_mm: arm.segment_mm,
            withdraw_back_mm: arm.withdraw_back_mm,
            withdraw_feed_mm_per_min: arm.withdraw_feed_mm_per_min,
        }
    }

    /// Takes in the board's accelerations (`$120`–`$122`, mm/s², X Y Z) and
    /// derives the hair feed from them: the fastest feed whose stop distance
    /// on X ([`braking::hair_feed_mm_per_min`], `v · 50 ms + v² / 2a` at
    /// `$120`) is within the stroke's on Z (the stroke's feed at `$122`),
    /// and never faster than the travel feed. With X and Z alike that is
    /// the stroke's feed: 6000 mm/min, 7.5 mm of stop at 2000 mm/s², where
    /// the travel feed's 15000 runs 25–28 mm.
    pub fn on_board(&mut self, accel_mm_per_s2: [f64; 3]) {
        self.hair_feed_mm_per_min = braking::hair_feed_mm_per_min(
            self.stroke_feed_mm_per_min,
            accel_mm_per_s2[2],
            accel_mm_per_s2[0],
            self.travel_feed_mm_per_min,
        );
    }
}

/// A machine position as X, Y and Z, millimetres.
pub type Point = [f64; 3];

fn point(position: &Position) -> Point {
    [position.x, position.y, position.z]
}

/// One absolute jog, and the phase the motion is in while it runs.
#[derive(Debug, Clone, PartialEq)]
pub struct Jog {
    /// Where the arm is when the jog starts: the previous jog's target, or
    /// where the arm stood when the motion began.
    pub from: Point,
    /// Where the jog ends.
    pub to: Point,
    /// The axes its line names (X, Y, Z): those its part of the motion moves.
    pub axes: [bool; 3],
    /// How fast, millimetres per minute.
    pub feed_mm_per_min: f64,
    /// The phase reported until this jog has finished.
    pub phase: ArmPhase,
}

impl Jog {
    /// The GRBL line for this jog, without line ending.
    pub fn line(&self) -> String {
        let target = std::array::from_fn(|i| self.axes[i].then_some(self.to[i]));
        jog_line(target, self.feed_mm_per_min)
    }

    /// Its length, millimetres.
    pub fn length_mm(&self) -> f64 {
        distance(&self.from, &self.to)
    }

    /// True when `position` is at this jog's target or past it along the
    /// jog's direction, on every axis it moves. A jog that moves nothing
    /// (to where the arm already stands) is done as soon as the one before it.
    pub fn reached(&self, position: &Position) -> bool {
        let at = point(position);
        (0..3).all(|i| {
            let travel = self.to[i] - self.from[i];
            travel.abs() <= REACHED_MM || (at[i] - self.to[i]) * travel.signum() >= -REACHED_MM
        })
    }

    /// True when `position` is at this jog's target on every axis.
    pub fn ends_at(&self, position: &Position) -> bool {
        let at = point(position);
        (0..3).all(|i| (at[i] - self.to[i]).abs() <= REACHED_MM)
    }
}

fn distance(a: &Point, b: &Point) -> f64 {
    (0..3).map(|i| (b[i] - a[i]).powi(2)).sum::<f64>().sqrt()
}

/// A command that cannot be carried out as given.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("stroke {stroke}: {field} = {value}: {allowed}")]
pub struct PlanError {
    /// The command's stroke number.
    pub stroke: u32,
    /// The offending field of the command.
    pub field: &'static str,
    /// Its value.
    pub value: f64,
    /// What would have been accepted.
    pub allowed: String,
}

/// The points a straight move from `from` to `to` stops at: equal
/// segments no longer than `max_segment`, the last exactly at `to`, and
/// one (at `to`) when the move is shorter than a rounding error.
pub fn segment_targets(from: Point, to: Point, max_segment: f64) -> Vec<Point> {
    let length = distance(&from, &to);
    // The tolerance keeps 115 / 5 at 23 segments despite rounding.
    let count = ((length / max_segment) - 1e-9).ceil().max(1.0) as usize;
    (1..=count)
        .map(|i| {
            if i == count {
                to
            } else {
                let share = i as f64 / count as f64;
                std::array::from_fn(|a| from[a] + (to[a] - from[a]) * share)
            }
        })
        .collect()
}

/// One straight part of a motion: which axes move to where, how fast, in which phase.
struct Leg {
    target: [Option<f64>; 3],
    feed_mm_per_min: f64,
    phase: ArmPhase,
}

/// One motion being carried out: its jogs, how many were sent, how many finished.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionPlan {
    command: StrokeCommand,
    settings: MotionSettings,
    /// Backs a snagged brush out while a STOP is latched.
    withdrawal: bool,
    jogs: Vec<Jog>,
    sent: usize,
    accepted: usize,
    reached: usize,
}

impl MotionPlan {
    /// Checks a command and expands it into its jogs from `from`, all
    /// absolute: a stroke disengages (X0), travels to its section (Y) and
    /// start height, engages, brushes down and disengages; a park
    /// disengages and travels to its section and start height; a retract
    /// disengages. Each part is cut into segments of at most
    /// `settings.segment_mm`.
    pub fn new(
        command: &StrokeCommand,
        settings: &MotionSettings,
        from: &Position,
    ) -> Result<MotionPlan, PlanError> {
        check(command)?;
        let mut plan = MotionPlan {
            command: *command,
            settings: settings.clone(),
            withdrawal: false,
            jogs: Vec::new(),
            sent: 0,
            accepted: 0,
            reached: 0,
        };
        plan.start_from(from);
        Ok(plan)
    }

    /// The withdrawal of a snagged brush from `from`, for the retract
    /// command that asks for it while a STOP is latched: back up `settings.withdraw_back_mm` along the stroke (up,
    /// which slackens the hair it pulled down), then leave the hair, both
    /// at `settings.withdraw_feed_mm_per_min` and in segments.
    pub fn withdrawal(
        command: &StrokeCommand,
        settings: &MotionSettings,
        from: &Position,
    ) -> Result<MotionPlan, PlanError> {
        let mut plan = MotionPlan::new(command, settings, from)?;
        plan.withdrawal = true;
        plan.start_from(from);
        Ok(plan)
    }

    /// True for the withdrawal of a snagged brush.
    pub fn is_withdrawal(&self) -> bool {
        self.withdrawal
    }

    /// Lays the jogs out again from where the arm stands, before any was
    /// sent: the motion begins where the arm came to rest.
    pub fn start_from(&mut self, from: &Position) {
        let mut at = point(from);
        self.jogs.clear();
        let legs = if self.withdrawal {
            withdrawal_legs(at, &self.settings)
        } else {
            legs(&self.command, &self.settings)
        };
        for leg in legs {
            let to: Point = std::array::from_fn(|i| leg.target[i].unwrap_or(at[i]));
            let axes = leg.target.map(|t| t.is_some());
            for target in segment_targets(at, to, self.settings.segment_mm) {
                self.jogs.push(Jog {
                    from: at,
                    to: target,
                    axes,
                    feed_mm_per_min: leg.feed_mm_per_min,
                    phase: leg.phase,
                });
                at = target;
            }
        }
        self.sent = 0;
        self.accepted = 0;
        self.reached = 0;
    }

    /// The controller's number for this motion.
    pub fn stroke(&self) -> u32 {
        self.command.stroke
    }

    /// Every jog of the motion, in order.
    pub fn jogs(&self) -> &[Jog] {
        &self.jogs
    }

    /// The next jog to send, if any is left.
    pub fn next_unsent(&self) -> Option<&Jog> {
        self.jogs.get(self.sent)
    }

    /// Records that the jog [`next_unsent`](Self::next_unsent) returned was written to the arm.
    pub fn mark_sent(&mut self) {
        self.sent = (self.sent + 1).min(self.jogs.len());
    }

    /// True once any jog of the motion was written.
    pub fn started(&self) -> bool {
        self.sent > 0
    }

    /// Jogs sent whose target has not been reached yet.
    pub fn in_flight(&self) -> usize {
        self.sent - self.reached
    }

    /// Records that GRBL answered `ok` to the oldest unanswered jog of this
    /// motion: the jog entered the arm's planner.
    pub fn mark_accepted(&mut self) {
        self.accepted = (self.accepted + 1).min(self.sent);
    }

    /// Advances past every finished jog, in order.
    ///
    /// GRBL answers a jog when it enters the planner; when it reports its
    /// planner (`Bf:`, with `$10` bit 1), `accepted − queued` jogs have
    /// finished. Otherwise a jog is done once the position has passed its
    /// target. `at_rest` says GRBL is idle with every line answered: every
    /// jog sent has then run, and if the arm stands at the last one's
    /// target, all of them are done.
    pub fn observe(&mut self, position: &Position, blocks_queued: Option<usize>, at_rest: bool) {
        if let Some(queued) = blocks_queued {
            self.reached = self.reached.max(self.accepted.saturating_sub(queued));
        }
        while self.reached < self.sent && self.jogs[self.reached].reached(position) {
            self.reached += 1;
        }
        if at_rest && self.sent > 0 && self.jogs[self.sent - 1].ends_at(position) {
            self.reached = self.sent;
        }
    }

    /// True once every jog was sent and its target reached.
    pub fn all_reached(&self) -> bool {
        self.reached == self.jogs.len()
    }

    /// The last jog written, if any.
    pub fn last_sent(&self) -> Option<&Jog> {
        self.sent.checked_sub(1).map(|i| &self.jogs[i])
    }

    /// The oldest sent jog whose target has not been reached.
    pub fn first_unreached(&self) -> Option<&Jog> {
        self.jogs[..self.sent].get(self.reached)
    }

    /// The phase of the jog running now (the last one once all are done).
    pub fn phase(&self) -> ArmPhase {
        let index = self.reached.min(self.jogs.len() - 1);
        self.jogs[index].phase
    }
}

/// Refuses a command that cannot be carried out, naming the field.
fn check(command: &StrokeCommand) -> Result<(), PlanError> {
    let invalid = |field, value, allowed: &str| PlanError {
        stroke: command.stroke,
        field,
        value,
        allowed: allowed.to_string(),
    };
    if !command.start_z_mm.is_finite() {
        return Err(invalid(
            "start_z_mm",
            command.start_z_mm,
            "must be a finite height",
        ));
    }
    if !command.y_mm.is_finite() {
        return Err(invalid("y_mm", command.y_mm, "must be a finite position"));
    }
    if command.kind != MotionKind::Stroke {
        return Ok(());
    }
    let feed = command.feed_mm_per_min;
    if !(feed.is_finite() && feed > 0.0) {
        return Err(invalid(
            "feed_mm_per_min",
            feed,
            "must be a positive number",
        ));
    }
    if !(command.end_z_mm.is_finite() && command.end_z_mm < command.start_z_mm) {
        return Err(invalid(
            "end_z_mm",
            command.end_z_mm,
            &format!(
                "must be a finite height below start_z_mm ({}): a stroke brushes downwards",
                command.start_z_mm
            ),
        ));
    }
    Ok(())
}

/// The straight parts of a withdrawal from `at`: up, then out of the hair.
fn withdrawal_legs(at: Point, settings: &MotionSettings) -> Vec<Leg> {
    let feed_mm_per_min = settings.withdraw_feed_mm_per_min;
    vec![
        Leg {
            target: [None, None, Some(at[2] + settings.withdraw_back_mm)],
            feed_mm_per_min,
            phase: ArmPhase::Retracting,
        },
        Leg {
            target: [Some(0.0), None, None],
            feed_mm_per_min,
            phase: ArmPhase::Retracting,
        },
    ]
}

/// The straight parts of a checked command, in order: every move in X at
/// the hair feed, the travel (at X = 0) at the travel feed.
fn legs(command: &StrokeCommand, settings: &MotionSettings) -> Vec<Leg> {
    let travel = settings.travel_feed_mm_per_min;
    let x = |x, phase| Leg {
        target: [Some(x), None, None],
        feed_mm_per_min: settings.hair_feed_mm_per_min,
        phase,
    };
    if command.kind == MotionKind::Retract {
        return vec![x(0.0, ArmPhase::Retracting)];
    }
    let mut legs = vec![
        x(0.0, ArmPhase::Approaching),
        Leg {
            target: [None, Some(command.y_mm), Some(command.start_z_mm)],
            feed_mm_per_min: travel,
            phase: ArmPhase::Approaching,
        },
    ];
    if command.kind == MotionKind::Stroke {
        legs.push(x(settings.engage_x_mm, ArmPhase::Approaching));
        legs.push(Leg {
            target: [None, None, Some(command.end_z_mm)],
            feed_mm_per_min: command.feed_mm_per_min,
            phase: ArmPhase::Stroking,
        });
        legs.push(x(0.0, ArmPhase::Retracting));
    }
    legs
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::messages::Stamper;

    fn settings() -> MotionSettings {
        MotionSettings {
            travel_feed_mm_per_min: 15000.0,
            stroke_feed_mm_per_min: 6000.0,
            hair_feed_mm_per_min: 6000.0,
            engage_x_mm: 30.0,
            segment_mm: 5.0,
            withdraw_back_mm: 10.0,
            withdraw_feed_mm_per_min: 300.0,
        }
    }

    fn command(kind: MotionKind, start: f64, end: f64) -> StrokeCommand {
        StrokeCommand {
            stamp: Stamper::default().stamp_at(1),
            stroke: 7,
            kind,
            y_mm: 0.0,
            start_z_mm: start,
            end_z_mm: end,
            feed_mm_per_min: 6000.0,
        }
    }

    fn at(x: f64, y: f64, z: f64) -> Position {
        Position { x, y, z }
    }

    fn plan(kind: MotionKind, start: f64, end: f64, from: Position) -> MotionPlan {
        MotionPlan::new(&command(kind, start, end), &settings(), &from).unwrap()
    }

    fn lines(plan: &MotionPlan) -> Vec<String> {
        plan.jogs().iter().map(Jog::line).collect()
    }

    #[test]
    fn a_stroke_from_its_start_expands_into_absolute_segments() {
        // The arm already clear of the hair, at the start height.
        let plan = plan(MotionKind::Stroke, 120.0, 5.0, at(0.0, 0.0, 120.0));
        let mut expected = vec![
            "$J=G90 X0.000 F6000.000".to_string(),
            "$J=G90 Y0.000 Z120.000 F15000.000".into(),
        ];
        for x in [5, 10, 15, 20, 25, 30] {
            expected.push(format!("$J=G90 X{x}.000 F6000.000"));
        }
        for i in 1..=23 {
            expected.push(format!("$J=G90 Z{:.3} F6000.000", 120.0 - 5.0 * i as f64));
        }
        for x in [25, 20, 15, 10, 5, 0] {
            expected.push(format!("$J=G90 X{x}.000 F6000.000"));
        }
        assert_eq!(lines(&plan), expected);
        let phases: Vec<_> = plan.jogs().iter().map(|j| j.phase).collect();
        assert!(phases[..8].iter().all(|p| *p == ArmPhase::Approaching));
        assert!(phases[8..31].iter().all(|p| *p == ArmPhase::Stroking));
        assert!(phases[31..].iter().all(|p| *p == ArmPhase::Retracting));
    }

    #[test]
    fn every_part_of_every_motion_is_cut_into_short_segments() {
        let mut travel = command(MotionKind::Stroke, 150.0, 5.0);
        travel.y_mm = 80.0;
        for (kind, from) in [
            (MotionKind::Stroke, at(30.0, 0.0, 10.0)),
            (MotionKind::Park, at(30.0, 200.0, 300.0)),
            (MotionKind::Retract, at(30.0, 80.0, 60.0)),
        ] {
            let mut command = travel;
            command.kind = kind;
            let plan = MotionPlan::new(&command, &settings(), &from).unwrap();
            for jog in plan.jogs() {
                assert!(jog.length_mm() <= 5.0 + 1e-9, "{kind:?}: {jog:?}");
            }
            for pair in plan.jogs().windows(2) {
                assert_eq!(pair[0].to, pair[1].from, "{kind:?}: one path");
            }
            assert_eq!(plan.jogs()[0].from, point(&from));
            assert_eq!(
                plan.jogs().last().unwrap().to[0],
                0.0,
                "ends clear of the hair"
            );
        }
        // The travel moves Y and Z together along one line, and reaches the section.
        let plan = MotionPlan::new(&travel, &settings(), &at(0.0, 0.0, 10.0)).unwrap();
        let travel_jogs: Vec<&Jog> = plan
            .jogs()
            .iter()
            .filter(|j| j.axes == [false, true, true])
            .collect();
        assert_eq!(travel_jogs.len(), 33, "hypot(80, 140) = 161.2 mm");
        assert_eq!(
            travel_jogs.last().unwrap().line(),
            "$J=G90 Y80.000 Z150.000 F15000.000"
        );
    }

    proptest::proptest! {
        /// What a dead bridge leaves queued is at most two segments, so no
        /// jog of any motion, from anywhere in the arm's travel, is longer.
        #[test]
        fn no_jog_of_any_motion_is_longer_than_a_segment(
            kind in proptest::sample::select(vec![MotionKind::Stroke, MotionKind::Park, MotionKind::Retract]),
            from in (0.0..60.0f64, 0.0..300.0f64, 0.0..300.0f64),
            y_mm in 0.0..300.0f64,
            start_z_mm in 10.0..300.0f64,
            stroke_mm in 0.1..300.0f64,
            segment_mm in 0.5..20.0f64,
        ) {
            let mut command = command(kind, start_z_mm, (start_z_mm - stroke_mm).max(0.0));
            command.y_mm = y_mm;
            let settings = MotionSettings { segment_mm, ..settings() };
            let plan = MotionPlan::new(&command, &settings, &at(from.0, from.1, from.2)).unwrap();
            for jog in plan.jogs() {
                proptest::prop_assert!(jog.length_mm() <= segment_mm + 1e-9, "{:?}: {:?}", kind, jog);
            }
        }
    }

    #[test]
    fn every_move_in_x_runs_at_the_hair_feed_and_only_the_travel_clear_of_it_faster() {
        for (kind, from) in [
            (MotionKind::Stroke, at(0.0, 0.0, 120.0)),
            // A STOP left the brush in the hair: its way out is at the hair feed too.
            (MotionKind::Stroke, at(30.0, 0.0, 80.0)),
            (MotionKind::Park, at(30.0, 0.0, 80.0)),
            (MotionKind::Retract, at(12.0, 40.0, 80.0)),
        ] {
            let mut command = command(kind, 150.0, 5.0);
            command.y_mm = 40.0;
            let plan = MotionPlan::new(&command, &settings(), &from).unwrap();
            for jog in plan.jogs() {
                if jog.axes[0] {
                    assert_eq!(jog.feed_mm_per_min, 6000.0, "{kind:?}: {jog:?}");
                } else if jog.feed_mm_per_min == 15000.0 {
                    assert!(jog.from[0] == 0.0 && jog.to[0] == 0.0, "{kind:?}: {jog:?}");
                }
            }
        }
    }

    #[test]
    fn the_hair_feed_stops_within_the_strokes_braking_on_the_boards_axes() {
        let config = Config::default();
        let stroke = config.controller.feed_mm_per_min;
        let mut settings = MotionSettings::new(&config);
        // Before the board has said how it brakes: the withdrawal's feed.
        assert_eq!(
            settings.hair_feed_mm_per_min,
            config.arm.withdraw_feed_mm_per_min
        );
        let run_on = braking::RUN_ON_S.1;
        for accel in [
            [2000.0; 3],
            [500.0, 2000.0, 2000.0],
            [8000.0, 2000.0, 1000.0],
        ] {
            settings.on_board(accel);
            let feed = settings.hair_feed_mm_per_min;
            let bound = braking::stop_distance_mm(stroke / 60.0, accel[2], run_on);
            let stops = braking::stop_distance_mm(feed / 60.0, accel[0], run_on);
            assert!(stops <= bound + 1e-9, "{accel:?}: {stops} mm > {bound} mm");
            assert!(feed <= config.arm.travel_feed_mm_per_min);
            let plan = MotionPlan::new(
                &command(MotionKind::Stroke, 120.0, 5.0),
                &settings,
                &at(30.0, 0.0, 60.0),
            )
            .unwrap();
            assert!(
                plan.jogs()
                    .iter()
                    .filter(|j| j.axes[0])
                    .all(|j| j.feed_mm_per_min == feed)
            );
        }
        // X and Z alike: the stroke's own feed, where the travel feed's
        // 15000 mm/min would run 28 mm after a stop byte.
        settings.on_board([2000.0; 3]);
        assert!((settings.hair_feed_mm_per_min - stroke).abs() < 1e-6);
        let travel = braking::stop_distance_mm(250.0, 2000.0, run_on);
        assert!((travel - 28.125).abs() < 1e-9);
    }

    #[test]
    fn a_park_disengages_and_travels() {
        let plan = plan(MotionKind::Park, 150.0, 0.0, at(0.0, 0.0, 145.0));
        assert_eq!(
            lines(&plan),
            [
                "$J=G90 X0.000 F6000.000",
                "$J=G90 Y0.000 Z150.000 F15000.000"
            ]
        );
    }

    #[test]
    fn a_withdrawal_backs_up_slowly_then_leaves_the_hair() {
        let command = command(MotionKind::Retract, 80.0, 80.0);
        let plan = MotionPlan::withdrawal(&command, &settings(), &at(30.0, 0.0, 42.0)).unwrap();
        assert!(plan.is_withdrawal());
        assert_eq!(
            lines(&plan),
            [
                "$J=G90 Z47.000 F300.000",
                "$J=G90 Z52.000 F300.000",
                "$J=G90 X25.000 F300.000",
                "$J=G90 X20.000 F300.000",
                "$J=G90 X15.000 F300.000",
                "$J=G90 X10.000 F300.000",
                "$J=G90 X5.000 F300.000",
                "$J=G90 X0.000 F300.000"
            ]
        );
        assert_eq!(plan.phase(), ArmPhase::Retracting);
    }

    #[test]
    fn a_retract_only_disengages() {
        let plan = plan(MotionKind::Retract, 80.0, 80.0, at(4.0, 0.0, 60.0));
        assert_eq!(lines(&plan), ["$J=G90 X0.000 F6000.000"]);
        assert_eq!(plan.phase(), ArmPhase::Retracting);
    }

    #[test]
    fn segments_are_never_longer_than_allowed_and_end_exactly() {
        for (start, end, max) in [
            (120.0, 5.0, 5.0),
            (100.0, 3.3, 5.0),
            (50.0, 49.9, 5.0),
            (200.0, 0.0, 0.7),
            (10.0, -7.0, 50.0),
        ] {
            let targets = segment_targets([0.0, 0.0, start], [0.0, 0.0, end], max);
            assert_eq!(targets.last().unwrap()[2], end);
            let mut previous = start;
            for [_, _, z] in &targets {
                let length = previous - z;
                assert!(
                    length > 0.0 && length <= max + 1e-9,
                    "{start}->{end} by {max}: {length}"
                );
                previous = *z;
            }
            let fewest = ((start - end) / max).ceil() as usize;
            assert_eq!(targets.len(), fewest.max(1), "{start}->{end} by {max}");
        }
        assert_eq!(segment_targets([1.0; 3], [1.0; 3], 5.0), [[1.0; 3]]);
    }

    #[test]
    fn impossible_commands_are_refused_with_the_field_named() {
        let from = Position::default();
        let err = MotionPlan::new(&command(MotionKind::Stroke, 5.0, 120.0), &settings(), &from)
            .unwrap_err();
        assert_eq!(err.field, "end_z_mm");
        assert!(
            err.to_string()
                .starts_with("stroke 7: end_z_mm = 120: must be"),
            "{err}"
        );
        let mut bad_feed = command(MotionKind::Stroke, 120.0, 5.0);
        bad_feed.feed_mm_per_min = 0.0;
        assert_eq!(
            MotionPlan::new(&bad_feed, &settings(), &from)
                .unwrap_err()
                .field,
            "feed_mm_per_min"
        );
        let err = MotionPlan::new(
            &command(MotionKind::Park, f64::NAN, 0.0),
            &settings(),
            &from,
        )
        .unwrap_err();
        assert_eq!(err.field, "start_z_mm");
    }

    #[test]
    fn a_jog_is_done_once_the_arm_has_passed_its_target() {
        // Blended segments: the arm goes through a target without stopping
        // there, and a status report catches it somewhere beyond.
        let mut plan = plan(MotionKind::Stroke, 20.0, 10.0, at(0.0, 0.0, 20.0));
        for _ in 0..plan.jogs().len() {
            plan.mark_sent();
        }
        assert_eq!(plan.phase(), ArmPhase::Approaching);
        // Disengage and travel move nothing: done at once. Engaging, between targets.
        plan.observe(&at(12.3, 0.0, 20.0), None, false);
        assert_eq!(
            plan.first_unreached().unwrap().line(),
            "$J=G90 X15.000 F6000.000"
        );
        plan.observe(&at(30.0, 0.0, 16.2), None, false);
        assert_eq!(plan.phase(), ArmPhase::Stroking);
        assert_eq!(
            plan.first_unreached().unwrap().line(),
            "$J=G90 Z15.000 F6000.000"
        );
        // Stroking down: a report beyond the first target and short of the second.
        plan.observe(&at(30.0, 0.0, 13.7), None, false);
        assert_eq!(
            plan.first_unreached().unwrap().line(),
            "$J=G90 Z10.000 F6000.000"
        );
        plan.observe(&at(27.9, 0.0, 10.0), None, false);
        assert_eq!(plan.phase(), ArmPhase::Retracting);
        // Passing a later target out of order does not count.
        let mut other = plan.clone();
        other.observe(&at(27.9, 0.0, 25.0), None, false);
        assert_eq!(other.first_unreached(), plan.first_unreached());
        plan.observe(&at(0.0, 0.0, 10.0), None, true);
        assert!(plan.all_reached());
        assert_eq!(plan.in_flight(), 0);
    }

    #[test]
    fn blended_segments_finish_by_the_planner_count() {
        let mut plan = plan(MotionKind::Stroke, 20.0, 10.0, at(0.0, 0.0, 20.0));
        for _ in 0..plan.jogs().len() {
            plan.mark_sent();
            plan.mark_accepted();
        }
        // Retracting: two blocks still queued, so all but two are done.
        plan.observe(&at(7.0, 0.0, 10.0), Some(2), false);
        assert_eq!(plan.in_flight(), 2);
        plan.observe(&at(0.0, 0.0, 10.0), Some(0), true);
        assert!(plan.all_reached());
    }

    #[test]
    fn at_rest_at_the_last_target_sent_every_sent_jog_is_done() {
        let mut plan = plan(MotionKind::Stroke, 40.0, 10.0, at(0.0, 0.0, 40.0));
        for _ in 0..10 {
            plan.mark_sent();
        }
        let last_sent = plan.jogs()[9].to;
        plan.observe(&at(last_sent[0], last_sent[1], last_sent[2]), None, true);
        assert_eq!(plan.in_flight(), 0);
        assert!(plan.first_unreached().is_none());
        assert!(!plan.all_reached());
        // Resting anywhere else leaves the jog unreached: something cut it short.
        let mut short = plan.clone();
        short.start_from(&at(0.0, 0.0, 40.0));
        for _ in 0..10 {
            short.mark_sent();
        }
        short.observe(&at(30.0, 0.0, 36.0), None, true);
        assert!(short.first_unreached().is_some());
    }

    #[test]
    fn unsent_jogs_are_never_counted_as_reached() {
        let mut plan = plan(MotionKind::Park, 0.0, 0.0, Position::default());
        plan.observe(&Position::default(), None, true);
        assert_eq!(plan.first_unreached(), None);
        plan.mark_sent();
        plan.observe(&Position::default(), None, true);
        assert!(!plan.all_reached());
        plan.mark_sent();
        plan.observe(&Position::default(), None, true);
        assert!(plan.all_reached());
        assert_eq!(plan.next_unsent(), None);
    }
}
