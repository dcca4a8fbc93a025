//! What the robot does after each stroke, as plain structs: from how the
//! stroke ended and its peak, the next length, how to clear the way for
//! it, whether to park, and how the stroke's outcome folds into its
//! section's and the session's. No IPC here: the live controller carries
//! these decisions out through the arm bridge and the watchdog, and the
//! experiments run the very same policy on the offline hair model, so the
//! figures they give are the robot's.
//!
//! [`SectionPolicy`] wraps a strategy ([`Brushing`]) with what a strategy
//! does not know: a stroke stopped at F_T pulled at least F_T, a STOP for
//! any other cause or an arm fault says nothing about the hair, and
//! [`MAX_MOTION_FAULTS`] faults in a row end the section. [`SessionPolicy`]
//! folds each section's outcome into the session's.

use detangle_shared::config::{ControllerConfig, SessionConfig};
use detangle_shared::messages::{SessionOutcome, StopCause};

use crate::algorithm::Brushing;

/// Strokes in a row that may fail (arm bridge restarted, lease lost) before
/// the section, and with it the session, gives up.
pub const MAX_MOTION_FAULTS: u32 = 5;

/// How a stroke ended, as far as the policy cares.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StrokeEnd {
    /// It ran down past the free end.
    Completed,
    /// A STOP latched during it (or the arm reported one), for this cause.
    Stopped(StopCause),
    /// A limit of the controller's own, below F_T, ended it before the free
    /// end. The live controller has no such limit; the experiments try one
    /// (`headroom`). The arm did as told, so it counts as no fault.
    Cut,
    /// The arm abandoned the stroke, lost it (a restarted bridge), or did
    /// not finish it in time.
    Fault,
}

/// What clears the way for the next motion after a stroke.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Recovery {
    /// Nothing: the brush left the hair at the stroke's end.
    None,
    /// Wait until the arm bridge is idle and no STOP is latched: after a
    /// fault the bridge may still be restarting, the watchdog latched.
    Settle,
    /// Pull the brush out of the hair where it stands: it stopped inside
    /// the hair, and the next stroke or the park must not drag it through.
    /// After a STOP the live controller has already withdrawn the brush
    /// slowly under the watchdog's leave and waited for the clear (it reads
    /// the peak only once the arm stands still), so the retract finds it
    /// clear of the hair.
    Retract,
}

/// What comes after one stroke of a section.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The next stroke's start fraction (the same length when the stroke
    /// taught nothing about the hair).
    pub next_fraction: f64,
    /// What clears the way for the next motion.
    pub recovery: Recovery,
    /// The section's outcome: [`SessionOutcome::Brushing`] while it goes on.
    pub outcome: SessionOutcome,
}

/// One section's policy: its strategy, and the faults in a row so far.
#[derive(Debug)]
pub struct SectionPolicy {
    brushing: Brushing,
    pain_threshold_n: f64,
    faults_in_a_row: u32,
}

impl SectionPolicy {
    /// The policy for a section of hair with curl ratio `curl_ratio`, with
    /// the strategy of `controller` and the geometry and F_T of `session`.
    pub fn new(
        curl_ratio: f64,
        controller: &ControllerConfig,
        session: &SessionConfig,
    ) -> SectionPolicy {
        SectionPolicy {
            brushing: Brushing::new(curl_ratio, controller, session),
            pain_threshold_n: session.pain_threshold_n,
            faults_in_a_row: 0,
        }
    }

    /// The strategy, for the stroke to do next, its prediction and the park.
    pub fn brushing(&self) -> &Brushing {
        &self.brushing
    }

    /// Replaces the next stroke's start fraction: for an experiment that
    /// chooses lengths by means no strategy has (see
    /// [`Brushing::choose_next`]).
    pub fn choose_next(&mut self, fraction: f64) {
        self.brushing.choose_next(fraction);
    }

    /// Takes in the stroke just made, which ended as `end` with the largest
    /// force `peak_n` (not finite when no force sample came; for a stopped
    /// stroke, read once the arm stood still, so the pull while it braked
    /// counts), and decides what comes next.
    ///
    /// Only a stroke that ran to its end with samples resets the count of
    /// faults in a row; a STOP in between neither adds to it nor resets it.
    pub fn after(&mut self, end: StrokeEnd, peak_n: f64) -> Step {
        let (outcome, recovery) = match end {
            // Nothing to learn from a stroke no force sample came from: it
            // is tried again.
            StrokeEnd::Completed if !peak_n.is_finite() => {
                (SessionOutcome::Brushing, Recovery::None)
            }
            StrokeEnd::Completed => {
                self.faults_in_a_row = 0;
                (self.brushing.complete(peak_n).outcome, Recovery::None)
            }
            // The sample that tripped the STOP was at least F_T, whatever
            // the samples read here say.
            StrokeEnd::Stopped(StopCause::ForceThreshold) => {
                let peak_n = peak_n.max(self.pain_threshold_n);
                (self.brushing.complete(peak_n).outcome, Recovery::Retract)
            }
            // A sensor or watchdog fault says nothing about the hair: the
            // same stroke is tried again.
            StrokeEnd::Stopped(_) => (SessionOutcome::Brushing, Recovery::Retract),
            StrokeEnd::Cut => {
                self.faults_in_a_row = 0;
                (
                    self.brushing.complete_cut(peak_n).outcome,
                    Recovery::Retract,
                )
            }
            StrokeEnd::Fault => {
                self.faults_in_a_row += 1;
                if self.faults_in_a_row >= MAX_MOTION_FAULTS {
                    (SessionOutcome::ArmFault, Recovery::None)
                } else {
                    (SessionOutcome::Brushing, Recovery::Settle)
                }
            }
        };
        Step {
            next_fraction: self.brushing.next_stroke().fraction,
            recovery,
            outcome,
        }
    }
}

/// How a stroke's outcome ends up in the session.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Close {
    /// The stroke ended its section: finished, or at the stroke limit.
    pub section_done: bool,
    /// The brush is parked now, clear of the hair: the last section is
    /// done, or the operator ended the session.
    pub park: bool,
    /// The session's outcome, as the stroke's report gives it.
    pub reported: SessionOutcome,
}

/// The session's policy across its sections: only the last section's end
/// ends the session, and the session is finished only if every section was.
#[derive(Debug, Clone)]
pub struct SessionPolicy {
    /// No section so far ended at the stroke limit.
    all_finished: bool,
}

impl Default for SessionPolicy {
    fn default() -> SessionPolicy {
        SessionPolicy { all_finished: true }
    }
}

impl SessionPolicy {
    /// Folds the `outcome` of a stroke of a section (after its recovery:
    /// a recovery that failed ends the section with the failure's outcome)
    /// into the session's; `last` when the section is the session's last.
    pub fn close(&mut self, outcome: SessionOutcome, last: bool) -> Close {
        let section_done = ends_section(outcome);
        self.all_finished &= outcome != SessionOutcome::StrokeLimit;
        let reported = match outcome {
            // Not the last section: the session goes on with the next.
            _ if section_done && !last => SessionOutcome::Brushing,
            SessionOutcome::Finished | SessionOutcome::StrokeLimit if !self.all_finished => {
                SessionOutcome::StrokeLimit
            }
            outcome => outcome,
        };
        // The operator's stop parks the brush as a finished session does;
        // a STOP or a fault leaves the arm where it stands.
        let operator_stopped = outcome == SessionOutcome::OperatorStopped;
        Close {
            section_done,
            park: (section_done && last) || operator_stopped,
            reported,
        }
    }

    /// Whether the session goes on with the next section after one that
    /// ended with `outcome`; `last` when it was the session's last.
    pub fn next_section(outcome: SessionOutcome, last: bool) -> bool {
        ends_section(outcome) && !last
    }
}

/// A section is done, and the next may start, once it finished or met the
/// stroke limit; a STOP that would not clear or an arm fault ends the session.
fn ends_section(outcome: SessionOutcome) -> bool {
    matches!(
        outcome,
        SessionOutcome::Finished | SessionOutcome::StrokeLimit
    )
}

#[cfg(test)]
mod tests {
    use detangle_shared::config::Strategy;
    use detangle_shared::model;

    use super::*;

    /// Algorithm 1 on hair of curl ratio 0.5, which starts at half the
    /// length (`b_i = 0.5`), with F_T = 10 N.
    fn paper() -> SectionPolicy {
        paper_with(SessionConfig::default())
    }

    fn paper_with(session: SessionConfig) -> SectionPolicy {
        let controller = ControllerConfig {
            strategy: Strategy::Paper,
            ..ControllerConfig::default()
        };
        SectionPolicy::new(0.5, &controller, &session)
    }

    const B_I: f64 = 0.5;
    const F_T: f64 = 10.0;

    fn next_fraction(policy: &SectionPolicy) -> f64 {
        policy.brushing().next_stroke().fraction
    }

    /// The step that tries the first stroke (at `b_i`) again after `recovery`.
    fn first_again(recovery: Recovery) -> Step {
        Step {
            next_fraction: B_I,
            recovery,
            outcome: SessionOutcome::Brushing,
        }
    }

    #[test]
    fn the_defaults_are_what_the_tests_assume() {
        assert_eq!(SessionConfig::default().pain_threshold_n, F_T);
        let controller = ControllerConfig::default();
        let sigmoid = model::start_fraction(0.5, controller.k, controller.c);
        assert!((sigmoid - B_I).abs() < 1e-12);
        assert!((next_fraction(&paper()) - B_I).abs() < 1e-12);
    }

    #[test]
    fn a_completed_stroke_grows_the_next_by_algorithm_1_and_needs_no_recovery() {
        let mut policy = paper();
        let step = policy.after(StrokeEnd::Completed, 3.0);
        // b_l + b_i (1 − f_max / (0.5 F_T)) = 0.5 + 0.5 · (1 − 3/5)
        let expected = B_I + B_I * (1.0 - 3.0 / (0.5 * F_T));
        assert!((step.next_fraction - expected).abs() < 1e-12);
        assert_eq!(step.next_fraction, next_fraction(&policy));
        assert_eq!(step.recovery, Recovery::None);
        assert_eq!(step.outcome, SessionOutcome::Brushing);
        assert_eq!(policy.brushing().next_stroke().stroke, 2);
    }

    #[test]
    fn a_stroke_stopped_at_the_threshold_shrinks_the_next_by_at_least_f_t_and_retracts() {
        let mut policy = paper();
        let step = policy.after(StrokeEnd::Stopped(StopCause::ForceThreshold), 12.0);
        // b_l · F_T / f_max
        assert!((step.next_fraction - B_I * F_T / 12.0).abs() < 1e-12);
        assert_eq!(step.recovery, Recovery::Retract);
        assert_eq!(step.outcome, SessionOutcome::Brushing);
        // The samples read missed the one that tripped the STOP: the peak
        // is taken as F_T (b_l · F_T / F_T), not as the 6 N read, which
        // Algorithm 1 would take for a light stroke and shorten less.
        let mut policy = paper();
        let step = policy.after(StrokeEnd::Stopped(StopCause::ForceThreshold), 6.0);
        assert_eq!(step, first_again(Recovery::Retract));
    }

    #[test]
    fn any_other_stop_tries_the_same_stroke_again_after_a_retract() {
        for cause in [
            StopCause::StaleSamples,
            StopCause::InvalidSample,
            StopCause::SensorGone,
            StopCause::StuckSensor,
            StopCause::WatchdogSilent,
            StopCause::LeaseExpired,
        ] {
            let mut policy = paper();
            policy.after(StrokeEnd::Completed, 3.0);
            let before = policy.brushing().next_stroke();
            let step = policy.after(StrokeEnd::Stopped(cause), 12.0);
            assert_eq!(step.next_fraction, before.fraction, "{cause:?}");
            assert_eq!(policy.brushing().next_stroke(), before, "{cause:?}");
            assert_eq!(step.recovery, Recovery::Retract, "{cause:?}");
            assert_eq!(step.outcome, SessionOutcome::Brushing, "{cause:?}");
        }
    }

    #[test]
    fn a_stroke_without_force_samples_is_tried_again() {
        let mut policy = paper();
        for peak_n in [f64::NEG_INFINITY, f64::NAN] {
            let step = policy.after(StrokeEnd::Completed, peak_n);
            assert_eq!(step, first_again(Recovery::None));
            assert_eq!(policy.brushing().next_stroke().stroke, 1);
        }
    }

    #[test]
    fn a_fault_settles_and_tries_again_and_five_in_a_row_end_the_section() {
        let mut policy = paper();
        for _ in 1..MAX_MOTION_FAULTS {
            let step = policy.after(StrokeEnd::Fault, f64::NEG_INFINITY);
            assert_eq!(step, first_again(Recovery::Settle));
        }
        let step = policy.after(StrokeEnd::Fault, f64::NEG_INFINITY);
        assert_eq!(step.outcome, SessionOutcome::ArmFault);
        assert_eq!(step.recovery, Recovery::None);
    }

    #[test]
    fn only_a_stroke_run_to_its_end_resets_the_faults_in_a_row() {
        let mut policy = paper();
        let faults = |policy: &mut SectionPolicy, n: u32| {
            (0..n)
                .map(|_| policy.after(StrokeEnd::Fault, f64::NEG_INFINITY).outcome)
                .last()
        };
        faults(&mut policy, MAX_MOTION_FAULTS - 1);
        policy.after(StrokeEnd::Completed, 3.0);
        assert_eq!(
            faults(&mut policy, MAX_MOTION_FAULTS - 1),
            Some(SessionOutcome::Brushing)
        );
        // Neither a STOP nor a stroke without samples resets them.
        policy.after(StrokeEnd::Stopped(StopCause::StaleSamples), 1.0);
        policy.after(StrokeEnd::Completed, f64::NEG_INFINITY);
        assert_eq!(faults(&mut policy, 1), Some(SessionOutcome::ArmFault));
    }

    #[test]
    fn a_cut_stroke_counts_as_cut_and_retracts() {
        let mut policy = paper();
        let mut brushing = paper().brushing;
        let step = policy.after(StrokeEnd::Cut, 6.0);
        let expected = brushing.complete_cut(6.0);
        assert_eq!(step.next_fraction, expected.next_fraction);
        assert_eq!(step.outcome, expected.outcome);
        assert_eq!(step.recovery, Recovery::Retract);
    }

    #[test]
    fn light_full_strokes_finish_the_section_with_no_recovery() {
        let mut policy = paper();
        let outcomes: Vec<_> = (0..4)
            .map(|_| policy.after(StrokeEnd::Completed, 1.0))
            .map(|step| (step.outcome, step.recovery))
            .collect();
        // 0.5 → 0.9 → 1 → 1: finished on the second full-length stroke.
        let brushing = (SessionOutcome::Brushing, Recovery::None);
        assert_eq!(
            outcomes,
            [
                brushing,
                brushing,
                brushing,
                (SessionOutcome::Finished, Recovery::None)
            ]
        );
    }

    #[test]
    fn the_stroke_limit_ends_the_section_and_a_stopped_last_stroke_still_retracts() {
        let mut policy = paper_with(SessionConfig {
            max_strokes: 2,
            ..SessionConfig::default()
        });
        let stop = StrokeEnd::Stopped(StopCause::ForceThreshold);
        assert_eq!(policy.after(stop, 11.0).outcome, SessionOutcome::Brushing);
        let step = policy.after(stop, 11.0);
        assert_eq!(step.outcome, SessionOutcome::StrokeLimit);
        assert_eq!(step.recovery, Recovery::Retract);
    }

    #[test]
    fn a_section_done_before_the_last_goes_on_to_the_next_unparked() {
        let mut session = SessionPolicy::default();
        for outcome in [SessionOutcome::Finished, SessionOutcome::StrokeLimit] {
            let close = session.close(outcome, false);
            assert_eq!(
                close,
                Close {
                    section_done: true,
                    park: false,
                    reported: SessionOutcome::Brushing
                }
            );
            assert!(SessionPolicy::next_section(outcome, false));
            assert!(!SessionPolicy::next_section(outcome, true));
        }
    }

    #[test]
    fn the_last_section_done_parks_and_reports_finished_only_if_every_section_was() {
        let mut session = SessionPolicy::default();
        session.close(SessionOutcome::Finished, false);
        let close = session.close(SessionOutcome::Finished, true);
        assert_eq!(
            close,
            Close {
                section_done: true,
                park: true,
                reported: SessionOutcome::Finished
            }
        );
        let mut session = SessionPolicy::default();
        session.close(SessionOutcome::StrokeLimit, false);
        let close = session.close(SessionOutcome::Finished, true);
        assert!(close.park);
        assert_eq!(close.reported, SessionOutcome::StrokeLimit);
    }

    #[test]
    fn brushing_goes_on_and_a_stop_or_fault_ends_the_session_unparked() {
        let mut session = SessionPolicy::default();
        for last in [false, true] {
            for outcome in [
                SessionOutcome::Brushing,
                SessionOutcome::Stopped,
                SessionOutcome::ArmFault,
            ] {
                let close = session.close(outcome, last);
                assert_eq!(
                    close,
                    Close {
                        section_done: false,
                        park: false,
                        reported: outcome
                    },
                    "{outcome:?}, last {last}"
                );
                assert!(!SessionPolicy::next_section(outcome, last));
            }
        }
    }

    #[test]
    fn the_operators_stop_parks_and_ends_the_session_in_any_section() {
        for last in [false, true] {
            let mut session = SessionPolicy::default();
            let close = session.close(SessionOutcome::OperatorStopped, last);
            assert!(close.park && !close.section_done, "last {last}");
            assert_eq!(close.reported, SessionOutcome::OperatorStopped);
            assert!(!SessionPolicy::next_section(
                SessionOutcome::OperatorStopped,
                last
            ));
        }
    }
}
