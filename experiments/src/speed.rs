//! Fig. 8: the peak force at several brushing speeds, one straight and one
//! curly wig (the paper's curly one had `R_C = 0.4`), a fixed stroke length.
//! The model, like the paper, finds the peak nearly independent of speed,
//! with more spread when brushing curly hair slowly.

use crate::plot::Panel;
use crate::table::Table;
use crate::{ExperimentError, Lab, Results, sweep};

/// The straight wig and the curly one.
pub const WIGS: [&str; 2] = ["straight-300", "curl-bob-150"];
/// Brushing speeds, millimetres per second.
pub const SPEEDS_MM_S: [f64; 5] = [10.0, 20.0, 50.0, 100.0, 200.0];
/// The fixed stroke length, as a fraction of the hair length.
pub const FRACTION: f64 = 0.3;
/// Fresh wigs per speed.
pub const SEEDS: u64 = 20;

/// [`SEEDS`] first strokes from [`FRACTION`] at each speed on fresh wigs.
pub fn run(lab: &Lab) -> Result<Results, ExperimentError> {
    let mut table = Table::new(&[
        "wig",
        "curl_ratio",
        "speed_mm_s",
        "peak_mean_n",
        "peak_sd_n",
    ]);
    let mut series = vec![];
    for name in WIGS {
        series.push(sweep(
            lab,
            &mut table,
            name,
            &SPEEDS_MM_S,
            SEEDS,
            |wig, speed, seed| lab.first_stroke(wig, FRACTION, speed, seed).peak_n,
        )?);
    }
    Ok(Results {
        table,
        panels: vec![Panel {
            title: format!("Peak force against brushing speed, strokes of {FRACTION} l_0 (Fig. 8)"),
            x_label: "brushing speed (mm/s)".into(),
            y_label: "peak force (N), mean ± 1 sd".into(),
            series,
            threshold: None,
        }],
        summary: format!(
            "speed: {} wigs, {} speeds, {SEEDS} fresh wigs each",
            WIGS.len(),
            SPEEDS_MM_S.len()
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Experiment;
    use crate::testing::written;

    #[test]
    fn speed_hardly_moves_the_peak_but_slow_curly_strokes_vary_more() {
        let table = written(Experiment::Speed);
        let of = |name: &str, column: &str| -> Vec<f64> {
            table
                .rows()
                .filter(|r| r.text("wig") == name)
                .map(|r| r.number(column))
                .collect()
        };
        let [straight, curly] = WIGS;
        for name in WIGS {
            let means = of(name, "peak_mean_n");
            let (low, high) = means
                .iter()
                .fold((f64::INFINITY, 0.0_f64), |(l, h), m| (l.min(*m), h.max(*m)));
            assert!(high / low < 1.15, "{name}: {means:?}");
        }
        let curly_sd = of(curly, "peak_sd_n");
        assert!(
            curly_sd[0] > 2.0 * curly_sd[curly_sd.len() - 1],
            "{curly_sd:?}"
        );
        let straight_sd = of(straight, "peak_sd_n");
        assert!(
            straight_sd[0] < 0.5 * curly_sd[0],
            "{straight_sd:?} vs {curly_sd:?}"
        );
    }
}
