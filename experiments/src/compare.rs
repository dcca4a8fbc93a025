//! Fig. 11: Algorithm 1 against the paper's naive baseline on every wig of
//! the library. The naive brush strokes a third, two thirds, then the whole
//! length until the finish test holds, with no regard to force: it is
//! quicker, and it hurts on curly hair. Algorithm 1 starts where the sigmoid
//! says and grows or shrinks each stroke from the last peak, and stops a
//! stroke at the first reading at F_T.
//!
//! On the curly wigs the model finds what the paper's 10 Hz readings hid:
//! a stroke stopped at F_T has `f_max ≈ F_T`, so the shrink `b_l · F_T /
//! f_max` hardly shortens the next one, and Algorithm 1 meets F_T again. It
//! never pulls harder than F_T plus one sample's rise; the naive brush pulls
//! many times F_T.

use detangle_controller::algorithm::Brushing;
use detangle_shared::config::Wig;
use detangle_shared::messages::SessionOutcome;
use detangle_shared::model::{self, StrokeResult};

use crate::plot::{Panel, Series};
use crate::table::Table;
use crate::{ExperimentError, Lab, Results, mean_sd};

/// Sessions per wig and strategy, each on a fresh wig with its own noise.
pub const SEEDS: u64 = 3;

/// How the stroke lengths are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Strategy {
    /// Algorithm 1, as the controller runs it.
    Paper,
    /// Thirds, then full length until finished; strokes are never cut short.
    Naive,
}

impl Strategy {
    /// Its name in the CSV and the plot.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Paper => "paper",
            Strategy::Naive => "naive",
        }
    }
}

/// One brushing session's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Session {
    /// Strokes made.
    pub strokes: usize,
    /// Time from the first stroke's start to the last stroke's end, seconds.
    pub time_s: f64,
    /// The largest force of the session, newtons.
    pub max_peak_n: f64,
    /// Strokes whose peak reached F_T.
    pub over_threshold: usize,
    /// True when the finish test held before the stroke limit.
    pub finished: bool,
}

/// The state of one strategy through a session: which stroke comes next
/// and whether the hair is done.
enum Schedule {
    /// Algorithm 1, as the controller runs it.
    Paper(Brushing),
    /// Thirds, then full length; done by the same finish test (eq. 4).
    Naive {
        strokes: usize,
        previous: Option<StrokeResult>,
    },
}

impl Schedule {
    fn new(strategy: Strategy, wig: &Wig, lab: &Lab) -> Schedule {
        let config = lab.config();
        match strategy {
            Strategy::Paper => Schedule::Paper(Brushing::new(
                wig.curl_ratio(),
                &config.controller,
                &config.session,
            )),
            Strategy::Naive => Schedule::Naive {
                strokes: 0,
                previous: None,
            },
        }
    }

    /// The next stroke's fraction, and the force that stops it (Algorithm 1
    /// stops at F_T; the naive brush never stops early).
    fn next(&self, f_t: f64) -> (f64, Option<f64>) {
        match self {
            Schedule::Paper(brushing) => (brushing.next_stroke().fraction, Some(f_t)),
            Schedule::Naive { strokes, .. } => (((strokes + 1) as f64 / 3.0).min(1.0), None),
        }
    }

    /// Takes in the stroke just made; true when the hair is done.
    fn complete(&mut self, last: StrokeResult, finish_delta_n: f64) -> bool {
        match self {
            Schedule::Paper(brushing) => {
                brushing.complete(last.peak_n).outcome == SessionOutcome::Finished
            }
            Schedule::Naive { strokes, previous } => {
                *strokes += 1;
                let done = previous.is_some_and(|p| model::is_finished(p, last, finish_delta_n));
                *previous = Some(last);
                done
            }
        }
    }
}

/// Brushes a fresh `wig` with `strategy` until it is done or the session's stroke limit.
pub fn session(lab: &Lab, wig: &Wig, strategy: Strategy, seed: u64) -> Session {
    let config = lab.config();
    let f_t = lab.pain_threshold_n();
    let (mut hair, brush) = lab.fresh(wig, seed);
    let mut result = Session {
        strokes: 0,
        time_s: 0.0,
        max_peak_n: 0.0,
        over_threshold: 0,
        finished: false,
    };
    let mut schedule = Schedule::new(strategy, wig, lab);
    let limit = config.session.max_strokes as usize;
    while result.strokes < limit && !result.finished {
        let (fraction, stop_at) = schedule.next(f_t);
        let stroke = brush.stroke(&mut hair, fraction, lab.speed_mm_s(), stop_at, |_, _, _| {});
        result.strokes += 1;
        result.time_s += stroke.duration_s;
        result.max_peak_n = result.max_peak_n.max(stroke.peak_n);
        if stroke.peak_n >= f_t {
            result.over_threshold += 1;
        }
        let last = StrokeResult {
            fraction,
            peak_n: stroke.peak_n,
        };
        result.finished = schedule.complete(last, config.controller.finish_delta_n);
    }
    result
}

/// Every strategy on every wig, [`SEEDS`] sessions each.
pub fn run(lab: &Lab) -> Result<Results, ExperimentError> {
    let mut table = Table::new(&[
        "strategy",
        "wig",
        "curl_ratio",
        "seed",
        "strokes",
        "time_s",
        "max_peak_n",
        "strokes_at_or_over_ft",
        "finished",
    ]);
    let mut force_series = vec![];
    let mut time_series = vec![];
    for strategy in [Strategy::Paper, Strategy::Naive] {
        let (mut forces, mut times) = (vec![], vec![]);
        for wig in lab.config().wigs.iter() {
            let sessions: Vec<Session> = (0..SEEDS)
                .map(|seed| session(lab, wig, strategy, seed))
                .collect();
            for (seed, s) in sessions.iter().enumerate() {
                table.push(&[
                    strategy.name().into(),
                    wig.name.as_str().into(),
                    wig.curl_ratio().into(),
                    seed.into(),
                    s.strokes.into(),
                    s.time_s.into(),
                    s.max_peak_n.into(),
                    s.over_threshold.into(),
                    usize::from(s.finished).into(),
                ]);
            }
            let peak = mean_sd(&sessions.iter().map(|s| s.max_peak_n).collect::<Vec<_>>()).0;
            let time = mean_sd(&sessions.iter().map(|s| s.time_s).collect::<Vec<_>>()).0;
            // Drawn on a log scale: the naive brush pulls thousands of newtons.
            forces.push((wig.curl_ratio(), peak.log10()));
            times.push((wig.curl_ratio(), time));
        }
        forces.sort_by(|a, b| a.0.total_cmp(&b.0));
        times.sort_by(|a, b| a.0.total_cmp(&b.0));
        force_series.push(Series::measured(strategy.name(), forces));
        time_series.push(Series::measured(strategy.name(), times));
    }
    let summary = summarise(&table);
    Ok(Results {
        table,
        panels: vec![
            Panel {
                title: "Largest force of a session, by wig (Fig. 11, top)".into(),
                x_label: "curl ratio R_C".into(),
                y_label: "log10 of the largest force (N), mean of sessions".into(),
                series: force_series,
                threshold: Some((lab.pain_threshold_n().log10(), "pain threshold F_T".into())),
            },
            Panel {
                title: "Time to brush, by wig (Fig. 11, bottom)".into(),
                x_label: "curl ratio R_C".into(),
                y_label: "session time (s), mean of sessions".into(),
                series: time_series,
                threshold: None,
            },
        ],
        summary,
    })
}

/// A line per strategy: sessions, unfinished, strokes at or over F_T, mean time.
fn summarise(table: &Table) -> String {
    let mut out = String::from(
        "compare: strategy, sessions, unfinished, strokes >= F_T, mean strokes, mean time (s)\n",
    );
    for strategy in [Strategy::Paper, Strategy::Naive] {
        let rows: Vec<_> = table
            .rows()
            .filter(|r| r.text("strategy") == strategy.name())
            .collect();
        let sum = |column: &str| rows.iter().map(|r| r.number(column)).sum::<f64>();
        let n = rows.len() as f64;
        out += &format!(
            "  {:<6} {:>4} {:>4} {:>5} {:>7.1} {:>8.1}\n",
            strategy.name(),
            rows.len(),
            n - sum("finished"),
            sum("strokes_at_or_over_ft"),
            sum("strokes") / n,
            sum("time_s") / n
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Experiment;
    use crate::testing::written;

    #[test]
    fn naive_hurts_curly_hair_where_algorithm_1_stops_at_the_threshold_and_is_faster() {
        let table = written(Experiment::Compare);
        let f_t = detangle_shared::Config::default().session.pain_threshold_n;
        let rows = |strategy: Strategy| -> Vec<_> {
            table
                .rows()
                .filter(|r| r.text("strategy") == strategy.name())
                .collect()
        };
        let (paper, naive) = (rows(Strategy::Paper), rows(Strategy::Naive));
        assert_eq!(paper.len(), naive.len());
        for row in &paper {
            let wig = row.text("wig");
            let curl = row.number("curl_ratio");
            // Algorithm 1 stops a stroke on the first reading at F_T, so its
            // largest force is F_T plus at most one sample's rise.
            assert!(row.number("max_peak_n") < 1.05 * f_t, "{wig}");
            if curl < 0.5 {
                assert_eq!(row.number("strokes_at_or_over_ft"), 0.0, "{wig}");
            }
            if curl <= 0.7 {
                assert_eq!(row.number("finished"), 1.0, "{wig}");
            }
        }
        for row in naive.iter().filter(|r| r.number("curl_ratio") >= 0.4) {
            assert!(row.number("max_peak_n") > f_t, "{}", row.text("wig"));
        }
        for row in naive.iter().filter(|r| r.number("curl_ratio") >= 0.5) {
            assert!(row.number("max_peak_n") > 5.0 * f_t, "{}", row.text("wig"));
        }
        let mean_time = |rows: &[crate::table::Row<'_>]| {
            rows.iter().map(|r| r.number("time_s")).sum::<f64>() / rows.len() as f64
        };
        assert!(
            mean_time(&naive) < mean_time(&paper),
            "naive {} s, paper {} s",
            mean_time(&naive),
            mean_time(&paper)
        );
    }
}
