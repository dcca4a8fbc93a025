//! The per-stroke table and the summary the demo prints.

use detangle_shared::messages::{SessionOutcome, StrokeReport};

/// The table's header line.
pub const HEADER: &str = "stroke  start (l/l0)  peak force (N)  stopped";

/// One row of the table for one stroke.
pub fn row(report: &StrokeReport) -> String {
    let stopped = if report.stopped {
        format!("yes: {}", report.stop_cause.describe())
    } else {
        "no".to_string()
    };
    format!(
        "{:>6}  {:>12.3}  {:>14.2}  {stopped}",
        report.stroke, report.start_fraction, report.peak_force_n
    )
}

/// What a whole session came to.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Strokes carried out.
    pub strokes: u32,
    /// The largest force of any stroke, newtons.
    pub peak_force_n: f64,
    /// From the first stroke's start to the last one's end, seconds.
    pub session_s: f64,
    /// How it ended.
    pub outcome: SessionOutcome,
}

impl Summary {
    /// Sums up a session from its reports, the last of which ended it.
    pub fn from_reports(reports: &[StrokeReport]) -> Option<Summary> {
        let last = reports.last()?;
        Some(Summary {
            strokes: reports.len() as u32,
            peak_force_n: reports
                .iter()
                .map(|r| r.peak_force_n)
                .fold(f64::NEG_INFINITY, f64::max),
            session_s: last.session_elapsed_ns as f64 / 1e9,
            outcome: last.outcome,
        })
    }

    /// The summary line, with the pain threshold for comparison.
    pub fn line(&self, pain_threshold_n: f64) -> String {
        format!(
            "{} strokes, peak force {:.2} N (F_T {:.1} N), session time {:.1} s, {}",
            self.strokes,
            self.peak_force_n,
            pain_threshold_n,
            self.session_s,
            self.outcome.describe()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::messages::{Stamp, StopCause};

    fn report(stroke: u32, peak: f64, outcome: SessionOutcome) -> StrokeReport {
        StrokeReport {
            stamp: Stamp::default(),
            stroke,
            section: 0,
            section_done: outcome != SessionOutcome::Brushing,
            start_fraction: 0.25,
            peak_force_n: peak,
            stopped: false,
            next_fraction: 0.5,
            session_elapsed_ns: stroke as u64 * 2_000_000_000,
            outcome,
            stop_cause: StopCause::None,
        }
    }

    #[test]
    fn rows_line_up_under_the_header() {
        let line = row(&report(3, 6.456, SessionOutcome::Brushing));
        assert_eq!(line, "     3         0.250            6.46  no");
        assert_eq!(line.find("no"), HEADER.find("stopped"));
    }

    #[test]
    fn summary_takes_the_largest_peak_and_the_last_outcome() {
        let reports = [
            report(1, 4.0, SessionOutcome::Brushing),
            report(2, 7.5, SessionOutcome::Brushing),
            report(3, 2.0, SessionOutcome::Finished),
        ];
        let summary = Summary::from_reports(&reports).unwrap();
        assert_eq!(summary.strokes, 3);
        assert_eq!(summary.peak_force_n, 7.5);
        assert_eq!(summary.session_s, 6.0);
        assert_eq!(summary.outcome, SessionOutcome::Finished);
        assert!(summary.line(10.0).starts_with(
            "3 strokes, peak force 7.50 N (F_T 10.0 N), session time 6.0 s, finished"
        ));
        assert_eq!(Summary::from_reports(&[]), None);
    }
}
