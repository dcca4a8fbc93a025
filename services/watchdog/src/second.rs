//! The second force source: the arm's own estimate of the external force
//! (a Franka FR3's `O_F_ext_hat_K`), judged beside the load cell's. Either
//! reaching F_T is a STOP; the two disagreeing by more than the margin for
//! longer than a short dwell is a STOP of its own,
//! [`StopCause::SensorsDisagree`]: one of the two is lying, and a person
//! must find out which.

use detangle_shared::messages::{ForceSample, StopCause};

/// Longest the two sources' newest samples may lie apart to be compared,
/// nanoseconds.
const PAIRED_NS: u64 = 20_000_000;
/// How long a disagreement must last to be a STOP, nanoseconds: longer than
/// the stick-slip of a single strand, which the two filter differently.
pub const DISAGREE_DWELL_NS: u64 = 50_000_000;

/// What the second source decides.
#[derive(Debug, Clone, PartialEq)]
pub struct SecondSource {
    pain_threshold_n: f64,
    margin_n: f64,
    /// The load cell's newest sample: when, and its force.
    cell: Option<(u64, f64)>,
    disagree_since_ns: Option<u64>,
}

impl SecondSource {
    /// Judges the arm's estimate against `pain_threshold_n`, and against
    /// the load cell with `margin_n`.
    pub fn new(pain_threshold_n: f64, margin_n: f64) -> SecondSource {
        SecondSource {
            pain_threshold_n,
            margin_n,
            cell: None,
            disagree_since_ns: None,
        }
    }

    /// The load cell's sample, for the comparison.
    pub fn on_cell(&mut self, sample: &ForceSample) {
        self.cell = Some((sample.stamp.timestamp_ns, sample.force_n));
    }

    /// The arm's estimate: the cause and the force of a STOP it calls for.
    pub fn on_arm(&mut self, sample: &ForceSample) -> Option<(StopCause, f64)> {
        let (at, force) = (sample.stamp.timestamp_ns, sample.force_n);
        if !force.is_finite() || force >= self.pain_threshold_n {
            return Some((StopCause::ForceThreshold, force));
        }
        let Some((cell_at, cell_force)) = self.cell.filter(|(t, _)| t.abs_diff(at) <= PAIRED_NS)
        else {
            self.disagree_since_ns = None;
            return None;
        };
        let difference = (force - cell_force).abs();
        if difference <= self.margin_n {
            self.disagree_since_ns = None;
            return None;
        }
        let since = *self.disagree_since_ns.get_or_insert(at.max(cell_at));
        (at.saturating_sub(since) >= DISAGREE_DWELL_NS)
            .then_some((StopCause::SensorsDisagree, difference))
    }
}

#[cfg(test)]
mod tests {
    use detangle_shared::messages::Stamp;

    use super::*;

    fn sample(at_ms: u64, force_n: f64) -> ForceSample {
        ForceSample {
            stamp: Stamp {
                timestamp_ns: at_ms * 1_000_000,
                sequence: at_ms,
            },
            force_n,
            device_counter: at_ms,
        }
    }

    #[test]
    fn the_arms_estimate_at_the_pain_threshold_is_a_stop() {
        let mut second = SecondSource::new(10.0, 4.0);
        assert_eq!(second.on_arm(&sample(1, 9.99)), None);
        assert_eq!(
            second.on_arm(&sample(2, 10.0)),
            Some((StopCause::ForceThreshold, 10.0))
        );
        assert!(second.on_arm(&sample(3, f64::NAN)).is_some());
    }

    #[test]
    fn a_disagreement_beyond_the_margin_for_the_dwell_is_a_stop_of_its_own() {
        let mut second = SecondSource::new(10.0, 4.0);
        second.on_cell(&sample(0, 1.0));
        // 4 N apart is within the margin.
        assert_eq!(second.on_arm(&sample(1, 5.0)), None);
        for ms in 2..52 {
            second.on_cell(&sample(ms, 1.0));
            assert_eq!(second.on_arm(&sample(ms, 6.0)), None, "at {ms} ms");
        }
        second.on_cell(&sample(52, 1.0));
        let (cause, difference) = second.on_arm(&sample(52, 6.0)).unwrap();
        assert_eq!(cause, StopCause::SensorsDisagree);
        assert_eq!(difference, 5.0);
    }

    #[test]
    fn a_short_disagreement_or_a_stale_load_cell_is_no_stop() {
        let mut second = SecondSource::new(10.0, 4.0);
        for ms in 0..200 {
            second.on_cell(&sample(ms, 1.0));
            // 30 ms of disagreement in every 60.
            let force = if ms % 60 < 30 { 6.0 } else { 1.0 };
            assert_eq!(second.on_arm(&sample(ms, force)), None);
        }
        // A load cell last heard 100 ms ago is not compared.
        for ms in 300..400 {
            assert_eq!(second.on_arm(&sample(ms, 8.0)), None);
        }
    }
}
