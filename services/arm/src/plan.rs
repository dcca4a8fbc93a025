//! The motion planner: turns a [`StrokeCommand`] into the absolute GRBL jogs
//! that carry it out, and follows the arm's reported position to know which
//! of them have finished and so which [`ArmPhase`] the motion is in.
//!
//! A stroke is cut into short segments so that the arm never has much motion
//! queued: if the bridge dies, the arm runs at most what is in its planner.

use detangle_shared::config::ArmConfig;
use detangle_shared::messages::{ArmPhase, MotionKind, StrokeCommand};

use crate::grbl::{Axis, Position, jog_line, section_jog_line};

/// How close the reported position must come to a jog's target for the jog to count as done, millimetres.
pub const REACHED_MM: f64 = 0.05;

/// The parts of the arm's configuration that shape a motion.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionSettings {
    /// Feed for moves clear of the hair, millimetres per minute.
    pub travel_feed_mm_per_min: f64,
    /// X at which the brush is in the hair, millimetres.
    pub engage_x_mm: f64,
    /// Longest stroke segment, millimetres.
    pub segment_mm: f64,
}

impl From<&ArmConfig> for MotionSettings {
    fn from(arm: &ArmConfig) -> Self {
        MotionSettings {
            travel_feed_mm_per_min: arm.travel_feed_mm_per_min,
            engage_x_mm: arm.engage_x_mm,
            segment_mm: arm.segment_mm,
        }
    }
}

/// One absolute jog of one axis, and the phase the motion is in while it runs.
#[derive(Debug, Clone, PartialEq)]
pub struct Jog {
    /// The axis that moves.
    pub axis: Axis,
    /// Where it moves to, machine millimetres.
    pub target_mm: f64,
    /// The section's Y, travelled to in the same jog: set on the travel to
    /// a stroke's start height, so that moving between sections adds no jog.
    pub section_y_mm: Option<f64>,
    /// How fast, millimetres per minute.
    pub feed_mm_per_min: f64,
    /// The phase reported until this jog has finished.
    pub phase: ArmPhase,
}

impl Jog {
    /// The GRBL line for this jog, without line ending.
    pub fn line(&self) -> String {
        match self.section_y_mm {
            Some(y) => section_jog_line(y, self.axis, self.target_mm, self.feed_mm_per_min),
            None => jog_line(self.axis, self.target_mm, self.feed_mm_per_min),
        }
    }

    /// True when `position` is at this jog's target.
    pub fn reached(&self, position: &Position) -> bool {
        let y_reached = self
            .section_y_mm
            .is_none_or(|y| (position.y - y).abs() <= REACHED_MM);
        y_reached && (self.axis.of(position) - self.target_mm).abs() <= REACHED_MM
    }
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

/// The heights a stroke from `start_z` down to `end_z` stops at: equal
/// segments no longer than `max_segment`, the last exactly at `end_z`.
pub fn segment_targets(start_z: f64, end_z: f64, max_segment: f64) -> Vec<f64> {
    let length = (start_z - end_z).abs();
    // The tolerance keeps 115 / 5 at 23 segments despite rounding.
    let count = ((length / max_segment) - 1e-9).ceil().max(1.0) as usize;
    (1..=count)
        .map(|i| {
            if i == count {
                end_z
            } else {
                start_z + (end_z - start_z) * i as f64 / count as f64
            }
        })
        .collect()
}

/// One motion being carried out: its jogs, how many were sent, how many finished.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionPlan {
    stroke: u32,
    jogs: Vec<Jog>,
    sent: usize,
    accepted: usize,
    reached: usize,
}

impl MotionPlan {
    /// Expands a command into its jogs, all absolute:
    /// a stroke disengages (X0), travels to its section (Y) and start height,
    /// engages, brushes down in segments and disengages; a park disengages
    /// and travels to its section and start height.
    pub fn new(
        command: &StrokeCommand,
        settings: &MotionSettings,
    ) -> Result<MotionPlan, PlanError> {
        let stroke = command.stroke;
        let invalid = |field, value, allowed: &str| PlanError {
            stroke,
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
        let travel = settings.travel_feed_mm_per_min;
        if !command.y_mm.is_finite() {
            return Err(invalid("y_mm", command.y_mm, "must be a finite position"));
        }
        let jog = |axis, target_mm, feed_mm_per_min, phase| Jog {
            axis,
            target_mm,
            section_y_mm: None,
            feed_mm_per_min,
            phase,
        };
        if command.kind == MotionKind::Retract {
            return Ok(MotionPlan {
                stroke,
                jogs: vec![jog(Axis::X, 0.0, travel, ArmPhase::Retracting)],
                sent: 0,
                accepted: 0,
                reached: 0,
            });
        }
        let mut jogs = vec![
            jog(Axis::X, 0.0, travel, ArmPhase::Approaching),
            Jog {
                section_y_mm: Some(command.y_mm),
                ..jog(Axis::Z, command.start_z_mm, travel, ArmPhase::Approaching)
            },
        ];
        if command.kind == MotionKind::Stroke {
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
            jogs.push(jog(
                Axis::X,
                settings.engage_x_mm,
                travel,
                ArmPhase::Approaching,
            ));
            for z in segment_targets(command.start_z_mm, command.end_z_mm, settings.segment_mm) {
                jogs.push(jog(Axis::Z, z, feed, ArmPhase::Stroking));
            }
            jogs.push(jog(Axis::X, 0.0, travel, ArmPhase::Retracting));
        }
        Ok(MotionPlan {
            stroke,
            jogs,
            sent: 0,
            accepted: 0,
            reached: 0,
        })
    }

    /// The controller's number for this motion.
    pub fn stroke(&self) -> u32 {
        self.stroke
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
    /// GRBL answers a jog when it enters the planner and reports the blocks
    /// still queued, so `accepted − queued` jogs have finished. That is exact
    /// even when blended segments pass their targets without stopping, which
    /// a polled position never shows. Without a planner report, the reported
    /// position at a jog's target is the evidence.
    pub fn observe(&mut self, position: &Position, blocks_queued: Option<usize>) {
        if let Some(queued) = blocks_queued {
            self.reached = self.reached.max(self.accepted.saturating_sub(queued));
        }
        while self.reached < self.sent && self.jogs[self.reached].reached(position) {
            self.reached += 1;
        }
    }

    /// True once every jog was sent and its target reached.
    pub fn all_reached(&self) -> bool {
        self.reached == self.jogs.len()
    }

    /// True when `position` is where the motion ends: at the last target of
    /// every axis it moves. A motion whose blocks all left the planner but
    /// that rests elsewhere was cut short by something other than the bridge.
    pub fn ends_at(&self, position: &Position) -> bool {
        let at_section = self
            .jogs
            .iter()
            .rev()
            .find_map(|jog| jog.section_y_mm)
            .is_none_or(|y| (position.y - y).abs() <= REACHED_MM);
        at_section
            && [Axis::X, Axis::Z].into_iter().all(|axis| {
                self.jogs
                    .iter()
                    .rev()
                    .find(|jog| jog.axis == axis)
                    .is_none_or(|jog| (axis.of(position) - jog.target_mm).abs() <= REACHED_MM)
            })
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

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::messages::Stamper;

    fn settings() -> MotionSettings {
        MotionSettings {
            travel_feed_mm_per_min: 15000.0,
            engage_x_mm: 30.0,
            segment_mm: 5.0,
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

    fn lines(plan: &MotionPlan) -> Vec<String> {
        plan.jogs().iter().map(Jog::line).collect()
    }

    #[test]
    fn a_stroke_expands_into_absolute_jogs() {
        let plan = MotionPlan::new(&command(MotionKind::Stroke, 120.0, 5.0), &settings()).unwrap();
        let mut expected = vec![
            "$J=G90 X0.000 F15000.000".to_string(),
            "$J=G90 Y0.000 Z120.000 F15000.000".into(),
            "$J=G90 X30.000 F15000.000".into(),
        ];
        for i in 1..=23 {
            expected.push(format!("$J=G90 Z{:.3} F6000.000", 120.0 - 5.0 * i as f64));
        }
        expected.push("$J=G90 X0.000 F15000.000".into());
        assert_eq!(lines(&plan), expected);
        assert_eq!(expected[25], "$J=G90 Z5.000 F6000.000");
        let phases: Vec<_> = plan.jogs().iter().map(|j| j.phase).collect();
        assert_eq!(phases[..3], [ArmPhase::Approaching; 3]);
        assert!(phases[3..26].iter().all(|p| *p == ArmPhase::Stroking));
        assert_eq!(phases[26], ArmPhase::Retracting);
    }

    #[test]
    fn a_travel_reaches_its_section_only_at_its_y() {
        let mut park = command(MotionKind::Park, 150.0, 0.0);
        park.y_mm = 80.0;
        let plan = MotionPlan::new(&park, &settings()).unwrap();
        let travel = &plan.jogs()[1];
        assert_eq!(travel.line(), "$J=G90 Y80.000 Z150.000 F15000.000");
        assert!(!travel.reached(&Position {
            x: 0.0,
            y: 0.0,
            z: 150.0
        }));
        assert!(travel.reached(&Position {
            x: 0.0,
            y: 80.0,
            z: 150.0
        }));
    }

    #[test]
    fn a_park_disengages_and_travels() {
        let plan = MotionPlan::new(&command(MotionKind::Park, 150.0, 0.0), &settings()).unwrap();
        assert_eq!(
            lines(&plan),
            [
                "$J=G90 X0.000 F15000.000",
                "$J=G90 Y0.000 Z150.000 F15000.000"
            ]
        );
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
            let targets = segment_targets(start, end, max);
            assert_eq!(*targets.last().unwrap(), end);
            let mut previous = start;
            for z in &targets {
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
    }

    #[test]
    fn impossible_commands_are_refused_with_the_field_named() {
        let err =
            MotionPlan::new(&command(MotionKind::Stroke, 5.0, 120.0), &settings()).unwrap_err();
        assert_eq!(err.field, "end_z_mm");
        assert!(
            err.to_string()
                .starts_with("stroke 7: end_z_mm = 120: must be"),
            "{err}"
        );
        let mut bad_feed = command(MotionKind::Stroke, 120.0, 5.0);
        bad_feed.feed_mm_per_min = 0.0;
        assert_eq!(
            MotionPlan::new(&bad_feed, &settings()).unwrap_err().field,
            "feed_mm_per_min"
        );
        let err =
            MotionPlan::new(&command(MotionKind::Park, f64::NAN, 0.0), &settings()).unwrap_err();
        assert_eq!(err.field, "start_z_mm");
    }

    #[test]
    fn phases_follow_the_reported_position() {
        let mut plan =
            MotionPlan::new(&command(MotionKind::Stroke, 20.0, 10.0), &settings()).unwrap();
        let at = |x, z| Position { x, y: 0.0, z };
        for _ in 0..plan.jogs().len() {
            plan.mark_sent();
        }
        assert_eq!(plan.phase(), ArmPhase::Approaching);
        // Already at X0: the disengage is done at once; Z not yet at 20.
        plan.observe(&at(0.0, 60.0), None);
        assert_eq!(plan.in_flight(), plan.jogs().len() - 1);
        // Passing a later target out of order does not count.
        plan.observe(&at(30.0, 60.0), None);
        assert_eq!(plan.phase(), ArmPhase::Approaching);
        plan.observe(&at(0.0, 20.03), None);
        assert_eq!(plan.phase(), ArmPhase::Approaching);
        plan.observe(&at(30.0, 20.0), None);
        assert_eq!(plan.phase(), ArmPhase::Stroking);
        plan.observe(&at(30.0, 15.0), None);
        assert_eq!(plan.phase(), ArmPhase::Stroking);
        plan.observe(&at(30.0, 10.0), None);
        assert_eq!(plan.phase(), ArmPhase::Retracting);
        assert!(!plan.all_reached());
        assert_eq!(
            plan.first_unreached().unwrap().line(),
            "$J=G90 X0.000 F15000.000"
        );
        plan.observe(&at(0.0, 10.0), None);
        assert!(plan.all_reached());
        assert_eq!(plan.in_flight(), 0);
    }

    #[test]
    fn a_retract_only_disengages() {
        let plan = MotionPlan::new(&command(MotionKind::Retract, 80.0, 80.0), &settings()).unwrap();
        let lines: Vec<String> = plan.jogs().iter().map(Jog::line).collect();
        assert_eq!(lines, ["$J=G90 X0.000 F15000.000"]);
        assert_eq!(plan.phase(), ArmPhase::Retracting);
    }

    #[test]
    fn blended_segments_finish_by_the_planner_count() {
        let mut plan =
            MotionPlan::new(&command(MotionKind::Stroke, 20.0, 10.0), &settings()).unwrap();
        let at = |x, z| Position { x, y: 0.0, z };
        for _ in 0..plan.jogs().len() {
            plan.mark_sent();
            plan.mark_accepted();
        }
        // Mid-stroke, between targets: two blocks still queued.
        plan.observe(&at(30.0, 13.7), Some(2));
        assert_eq!(plan.in_flight(), 2);
        assert_eq!(plan.phase(), ArmPhase::Stroking);
        plan.observe(&at(0.0, 10.0), Some(0));
        assert!(plan.all_reached());
    }

    #[test]
    fn unsent_jogs_are_never_counted_as_reached() {
        let mut plan = MotionPlan::new(&command(MotionKind::Park, 0.0, 0.0), &settings()).unwrap();
        plan.observe(&Position::default(), None);
        assert_eq!(plan.first_unreached(), None);
        plan.mark_sent();
        plan.observe(&Position::default(), None);
        assert!(!plan.all_reached());
        plan.mark_sent();
        plan.observe(&Position::default(), None);
        assert!(plan.all_reached());
        assert_eq!(plan.next_unsent(), None);
    }
}
