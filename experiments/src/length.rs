//! Fig. 7: the peak force of a first stroke against its normalised length,
//! for hair of different curl. Longer strokes gather more link, so the peak
//! rises with length, and it rises faster and higher the curlier the hair.

use crate::plot::Panel;
use crate::table::Table;
use crate::{ExperimentError, Lab, Results, sweep};

/// Wigs brushed, by rising curl.
pub const WIGS: [&str; 4] = [
    "straight-300",
    "loose-curl-450",
    "curl-bob-150",
    "curly-knotted-300",
];
/// Stroke lengths tried, as fractions of the hair length.
pub const FRACTIONS: [f64; 10] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0];
/// Fresh wigs per length.
pub const SEEDS: u64 = 5;

/// One first stroke per length on a fresh wig, [`SEEDS`] times over.
pub fn run(lab: &Lab) -> Result<Results, ExperimentError> {
    let mut table = Table::new(&["wig", "curl_ratio", "fraction", "peak_mean_n", "peak_sd_n"]);
    let mut series = vec![];
    for name in WIGS {
        series.push(sweep(
            lab,
            &mut table,
            name,
            &FRACTIONS,
            SEEDS,
            |wig, fraction, seed| {
                lab.first_stroke(wig, fraction, lab.speed_mm_s(), seed)
                    .peak_n
            },
        )?);
    }
    Ok(Results {
        table,
        panels: vec![Panel {
            title: "Peak force against stroke length (Fig. 7)".into(),
            x_label: "normalised stroke length l_b / l_0".into(),
            y_label: "peak force (N)".into(),
            series,
            threshold: Some((lab.pain_threshold_n(), "pain threshold F_T".into())),
        }],
        summary: format!(
            "length: {} wigs, {} lengths, first strokes on fresh wigs, mean of {SEEDS}",
            WIGS.len(),
            FRACTIONS.len()
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Experiment;
    use crate::testing::written;

    #[test]
    fn the_peak_rises_with_length_steeper_and_higher_for_curlier_hair() {
        let table = written(Experiment::Length);
        let curve = |name: &str| -> Vec<f64> {
            table
                .rows()
                .filter(|r| r.text("wig") == name)
                .map(|r| r.number("peak_mean_n"))
                .collect()
        };
        let curves: Vec<Vec<f64>> = WIGS.iter().map(|w| curve(w)).collect();
        for (name, c) in WIGS.iter().zip(&curves) {
            assert_eq!(c.len(), FRACTIONS.len());
            assert!(c.windows(2).all(|w| w[1] > w[0]), "{name}: {c:?}");
        }
        for pair in curves.windows(2) {
            let (straighter, curlier) = (&pair[0], &pair[1]);
            assert!(
                straighter.iter().zip(curlier).all(|(s, c)| c > s),
                "{straighter:?} vs {curlier:?}"
            );
            let rise = |c: &[f64]| c[c.len() - 1] - c[0];
            assert!(
                rise(curlier) > rise(straighter),
                "{straighter:?} vs {curlier:?}"
            );
        }
    }
}
