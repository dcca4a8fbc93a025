//! How fast can brushing be with no stroke at F_T? The `adaptive` strategy
//! never reaches F_T but is slower than `paper`, which reaches it now and
//! then. This experiment measures where the time goes, over the same wigs
//! and seeds as [`compare`](crate::compare):
//!
//! - `foresight-S`: `adaptive`'s rule with a perfect predictor. Before each
//!   stroke it brushes exact copies of the hair (its noise included, so each
//!   copy pulls exactly as the real stroke will) and makes the longest
//!   stroke whose peak stays under `S · F_T` ([`longest_below`] says how it
//!   searches). It shares the finish test. It is not a bound on every
//!   strategy: the shortest session is not always made of the longest strokes.
//! - `soft-S-Dms`: `adaptive` aiming higher ([`SOFT_MARGIN`] of F_T), its
//!   controller also ending a stroke at its first reading at `S · F_T`, the
//!   arm standing still `D` ms later while the brush goes on pulling; the
//!   watchdog's STOP at F_T still applies. A stroke it ends counts for the
//!   strategy as one stopped at F_T: cut short, its peak unknown.
//!
//! What it shows: the rule itself is fast enough (with exact predictions it
//! beats `paper` at half of F_T), the predictions are what costs, and a
//! limit inside the stroke does not make up for them once the time it
//! takes to stop the arm is counted.

use detangle_controller::algorithm::Brushing;
use detangle_rig::brush::{Brush, SoftLimit, Stops};
use detangle_rig::hair::Hair;
use detangle_shared::config::{Strategy, Wig};
use detangle_shared::messages::SessionOutcome;

use crate::compare::{self, Run, Session, Summary};
use crate::plot::{Panel, Series, Style};
use crate::{ExperimentError, Lab, Results, mean_sd};

/// The `adaptive_margin` of the soft-limit policies: above the default,
/// since the limit is there to catch the strokes that pull more than predicted.
pub const SOFT_MARGIN: f64 = 0.6;

/// Steps of the stroke lengths `foresight` tries, as a fraction of the hair.
const FORESIGHT_STEP: f64 = 0.01;

/// One way of choosing strokes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Policy {
    /// A strategy as the controller runs it, guarded at F_T.
    Strategy(Strategy),
    /// The longest stroke whose true peak stays under `share · F_T`.
    Foresight {
        /// The share of F_T.
        share: f64,
    },
    /// `adaptive` with the controller's own limit inside each stroke.
    Soft {
        /// Where the controller ends a stroke, as a share of F_T.
        share: f64,
        /// From that reading to the arm standing still, milliseconds.
        delay_ms: f64,
    },
}

impl Policy {
    /// Every policy of the experiment, in the order of its table.
    pub const ALL: [Policy; 9] = [
        Policy::Strategy(Strategy::Paper),
        Policy::Strategy(Strategy::Adaptive),
        Policy::Foresight { share: 0.5 },
        Policy::Foresight { share: 0.6 },
        Policy::Foresight { share: 0.7 },
        Policy::Foresight { share: 0.9 },
        Policy::Soft {
            share: 0.7,
            delay_ms: 0.0,
        },
        Policy::Soft {
            share: 0.7,
            delay_ms: 20.0,
        },
        Policy::Soft {
            share: 0.7,
            delay_ms: 50.0,
        },
    ];

    /// Its name in the CSV, the table and the plot.
    pub fn name(self) -> String {
        match self {
            Policy::Strategy(strategy) => strategy.name().into(),
            Policy::Foresight { share } => format!("foresight-{share}"),
            Policy::Soft { share, delay_ms } => format!("soft-{share}-{delay_ms}ms"),
        }
    }
}

/// Brushes a fresh `wig` as `policy` says.
pub fn session(lab: &Lab, wig: &Wig, policy: Policy, seed: u64) -> Session {
    match policy {
        Policy::Strategy(strategy) => compare::session(lab, wig, Run::guarded(strategy), seed),
        Policy::Foresight { share } => {
            let limit_n = share * lab.pain_threshold_n();
            brush_session(lab, wig, Strategy::Paper, seed, |hair, brush, b| {
                b.choose_next(longest_below(lab, hair, brush, limit_n));
                Stops::hard(lab.pain_threshold_n())
            })
        }
        Policy::Soft { share, delay_ms } => {
            let stops = Stops {
                hard_n: Some(lab.pain_threshold_n()),
                soft: Some(SoftLimit {
                    at_n: share * lab.pain_threshold_n(),
                    delay_s: delay_ms / 1e3,
                }),
            };
            let mut lab = lab.clone();
            lab.config_mut().controller.adaptive_margin = SOFT_MARGIN;
            brush_session(&lab, wig, Strategy::Adaptive, seed, |_, _, _| stops)
        }
    }
}

/// A session of `strategy` on a fresh `wig`, `before` choosing each
/// stroke's stops (and, if it likes, its length) on the hair as it is.
fn brush_session(
    lab: &Lab,
    wig: &Wig,
    strategy: Strategy,
    seed: u64,
    mut before: impl FnMut(&Hair, &Brush, &mut Brushing) -> Stops,
) -> Session {
    let mut config = lab.config().clone();
    config.controller.strategy = strategy;
    let f_t = lab.pain_threshold_n();
    let (mut hair, brush) = lab.fresh(wig, seed);
    let mut brushing = Brushing::new(wig.curl_ratio(), &config.controller, &config.session);
    let mut result = Session::default();
    loop {
        let stops = before(&hair, &brush, &mut brushing);
        let fraction = brushing.next_stroke().fraction;
        let stroke = brush.stroke(&mut hair, fraction, lab.speed_mm_s(), stops, |_, _, _| {});
        result.add(&stroke, f_t);
        let peak_n = if stroke.soft_stopped {
            stroke.peak_n.max(f_t)
        } else {
            stroke.peak_n
        };
        match brushing.complete(peak_n).outcome {
            SessionOutcome::Brushing => {}
            outcome => {
                result.finished = outcome == SessionOutcome::Finished;
                return result;
            }
        }
    }
}

/// The longest stroke whose peak on an exact copy of `hair` stays under
/// `limit_n`, at least the shortest allowed: found from the root down, in
/// tenths of the length, then in [`FORESIGHT_STEP`]s above the first tenth
/// that stays under. (The peak does not always grow with the length, since
/// each stroke draws its own stick-slip; a longer stroke above a tenth that
/// pulls too hard is not looked for.)
fn longest_below(lab: &Lab, hair: &Hair, brush: &Brush, limit_n: f64) -> f64 {
    let shortest = lab.config().controller.min_fraction;
    let under = |fraction: f64| {
        let mut copy = hair.clone();
        let stroke = brush.stroke(
            &mut copy,
            fraction,
            lab.speed_mm_s(),
            Stops::NONE,
            |_, _, _| {},
        );
        stroke.peak_n < limit_n
    };
    let scan = |from: f64, step: f64, to: f64| {
        let steps = ((from - to) / step + 1e-9).floor() as usize;
        (0..=steps).map(move |i| from - i as f64 * step)
    };
    let Some(coarse) = scan(1.0, 0.1, shortest).find(|&f| under(f)) else {
        return shortest;
    };
    if coarse >= 1.0 {
        return 1.0;
    }
    scan(coarse + 0.1 - FORESIGHT_STEP, FORESIGHT_STEP, coarse)
        .find(|&f| f <= coarse + 1e-9 || under(f))
        .unwrap_or(coarse)
}

/// Every policy on every wig of the lab, its seeds each.
pub fn run(lab: &Lab) -> Result<Results, ExperimentError> {
    let mut table = compare::session_table();
    let seeds = lab.seeds(compare::SEEDS);
    let mut progress = lab.progress("headroom", Policy::ALL.len() * lab.wigs().len());
    let mut by_wig = vec![];
    for policy in Policy::ALL {
        let mut times = vec![];
        for wig in lab.wigs() {
            let sessions: Vec<Session> = (0..seeds)
                .map(|seed| session(lab, wig, policy, seed))
                .collect();
            compare::push_sessions(&mut table, &policy.name(), wig, &sessions);
            progress.step(sessions.iter().map(|s| s.strokes).sum());
            let time = mean_sd(&sessions.iter().map(|s| s.time_s).collect::<Vec<_>>()).0;
            times.push((wig.curl_ratio(), time));
        }
        times.sort_by(|a, b| a.0.total_cmp(&b.0));
        by_wig.push(Series::measured(policy.name(), times));
    }
    progress.finish();
    let names: Vec<String> = Policy::ALL.iter().map(|p| p.name()).collect();
    let summary = Summary::of_runs(&table, &names);
    let paper_time = summary.runs[0].mean_time_s;
    let overall = summary
        .runs
        .iter()
        .map(|run| Series {
            style: Style::Markers,
            ..Series::measured(
                run.strategy.clone(),
                vec![(run.strokes_at_or_over_ft as f64, run.mean_time_s)],
            )
        })
        .collect();
    Ok(Results {
        table,
        panels: vec![
            Panel {
                title: "Time to brush, by wig and policy".into(),
                x_label: "curl ratio R_C".into(),
                y_label: "session time (s), mean of sessions".into(),
                series: by_wig,
                threshold: None,
            },
            Panel {
                title: "Faster than paper, and never at F_T? (lower left is better)".into(),
                x_label: "strokes that reached F_T, all sessions".into(),
                y_label: "mean session time (s)".into(),
                series: overall,
                threshold: Some((paper_time, "paper's mean time".into())),
            },
        ],
        summary: summary.table_named("headroom"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Experiment;
    use crate::testing::written;

    #[test]
    fn exact_predictions_beat_paper_and_a_soft_limit_does_not() {
        let table = written(Experiment::Headroom);
        let names: Vec<String> = Policy::ALL.iter().map(|p| p.name()).collect();
        let summary = Summary::of_runs(&table, &names);
        let run = |policy: Policy| {
            summary
                .runs
                .iter()
                .find(|r| r.strategy == policy.name())
                .unwrap()
                .clone()
        };
        let paper = run(Policy::Strategy(Strategy::Paper));
        let text = summary.table_named("headroom");
        assert!(paper.strokes_at_or_over_ft > 0, "{text}");
        // Foresight never reaches F_T, and gets faster as it may pull harder.
        let foresight: Vec<_> = [0.5, 0.6, 0.7, 0.9]
            .map(|share| run(Policy::Foresight { share }))
            .into();
        for (slower, faster) in foresight.iter().zip(&foresight[1..]) {
            assert_eq!(slower.strokes_at_or_over_ft, 0, "{text}");
            assert!(faster.total_time_s < slower.total_time_s, "{text}");
        }
        // With exact predictions, adaptive's rule aiming at half of F_T is
        // faster than paper; with its own predictions it is slower.
        let adaptive = run(Policy::Strategy(Strategy::Adaptive));
        assert!(foresight[0].total_time_s < paper.total_time_s, "{text}");
        assert!(adaptive.total_time_s > paper.total_time_s, "{text}");
        // A soft limit that acts at once never reaches F_T, and is still
        // slower than paper; one that takes 50 ms to stop the arm reaches F_T.
        let instant = run(Policy::Soft {
            share: 0.7,
            delay_ms: 0.0,
        });
        let late = run(Policy::Soft {
            share: 0.7,
            delay_ms: 50.0,
        });
        assert_eq!(instant.strokes_at_or_over_ft, 0, "{text}");
        assert!(instant.total_time_s > paper.total_time_s, "{text}");
        assert!(late.strokes_at_or_over_ft > 0, "{text}");
    }

    #[test]
    fn foresight_makes_the_longest_stroke_under_its_limit() {
        let lab = Lab::new(&detangle_shared::Config::default());
        let wig = lab.wig("curly-600").unwrap().clone();
        let (hair, brush) = lab.fresh(&wig, 0);
        let limit_n = 5.0;
        let fraction = longest_below(&lab, &hair, &brush, limit_n);
        let peak = |fraction: f64| {
            let mut copy = hair.clone();
            brush
                .stroke(
                    &mut copy,
                    fraction,
                    lab.speed_mm_s(),
                    Stops::NONE,
                    |_, _, _| {},
                )
                .peak_n
        };
        assert!(
            fraction < 1.0,
            "a curly wig cannot take a full stroke under 5 N"
        );
        assert!(peak(fraction) < limit_n);
        assert!(peak(fraction + FORESIGHT_STEP) >= limit_n);
        assert!(peak(fraction + 0.1) >= limit_n);
    }
}
