//! `detangle fit-k`: fits the sigmoid's steepness `k` (eq. 3) below
//! measured points of (curl ratio, longest safe normalised stroke), so that
//! the first stroke the sigmoid gives never exceeds what was safe, and
//! draws Fig. 9.
//!
//! Points come from CSV files (the `fit` experiment's `fit.csv`, or any
//! file with columns `curl_ratio` and `longest_safe_fraction`) and from
//! recorded sessions: a session gives its camera's curl ratio and the
//! longest stroke it made below F_T before its first stroke that reached
//! F_T (all of its strokes if none did).

use std::path::Path;

use detangle_experiments::fit;
use detangle_experiments::plot;
use detangle_experiments::table::Table;
use detangle_shared::model::{self, SafeLength};

use crate::report;

/// Why `k` could not be fitted.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// An input could not be read.
    #[error("{path}: {reason}")]
    Input {
        /// The file.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
    /// No `k` keeps the sigmoid below every point.
    #[error("no steepness k keeps the sigmoid below every point: {0}")]
    NoFit(String),
    /// The plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] plot::PlotError),
}

/// The points of one input file: a CSV or a recorded session (`.mcap`).
pub fn points(path: &Path) -> Result<Vec<SafeLength>, FitError> {
    let fail = |reason: String| FitError::Input {
        path: path.display().to_string(),
        reason,
    };
    if path.extension().is_some_and(|e| e == "mcap") {
        let session = report::read(path).map_err(|e| fail(e.to_string()))?;
        return session_point(&session).map(|p| vec![p]).ok_or_else(|| {
            fail("no curl estimate, or no stroke below the pain threshold, in the recording".into())
        });
    }
    let table = Table::read(path).map_err(|e| fail(e.to_string()))?;
    let points: Vec<SafeLength> = table
        .rows()
        .map(|row| SafeLength {
            curl_ratio: row.number("curl_ratio"),
            fraction: row.number("longest_safe_fraction"),
        })
        .collect();
    let valid = |p: &SafeLength| {
        (0.0..=1.0).contains(&p.curl_ratio) && p.fraction > 0.0 && p.fraction <= 1.0
    };
    if let Some(bad) = points.iter().find(|p| !valid(p)) {
        return Err(fail(format!(
            "curl_ratio {} and longest_safe_fraction {}: each must lie in [0, 1], the fraction above 0",
            bad.curl_ratio, bad.fraction
        )));
    }
    if points.is_empty() {
        return Err(fail(
            "no rows with curl_ratio and longest_safe_fraction".into(),
        ));
    }
    Ok(points)
}

/// A recorded session's point, as the module explains.
pub fn session_point(session: &report::Session) -> Option<SafeLength> {
    let f_t = session
        .config
        .as_ref()
        .map_or(10.0, |c| c.session.pain_threshold_n);
    let fraction = session
        .reports
        .iter()
        .take_while(|r| r["peak_force_n"].as_f64().is_some_and(|p| p < f_t))
        .filter_map(|r| r["start_fraction"].as_f64())
        .fold(None, |longest: Option<f64>, f| {
            Some(longest.map_or(f, |l| l.max(f)))
        })?;
    Some(SafeLength {
        curl_ratio: session.curl_ratio?,
        fraction,
    })
}

/// Fits `k` (with the sigmoid's centre `c`) below `points` and writes the
/// plot to `png`.
pub fn fit_and_plot(points: &[SafeLength], c: f64, png: &Path) -> Result<f64, FitError> {
    let k = model::fit_k(points, c).ok_or_else(|| {
        let listed: Vec<String> = points
            .iter()
            .map(|p| format!("({:.2}, {:.3})", p.curl_ratio, p.fraction))
            .collect();
        FitError::NoFit(listed.join(", "))
    })?;
    plot::save_png(png, &[fit::panel(points, k, c, "longest safe stroke")])?;
    Ok(k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_csv_of_points_fits_k_below_them_all() {
        let dir = std::env::temp_dir().join(format!("detangle-fit-k-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("points.csv");
        std::fs::write(
            &csv,
            "curl_ratio,longest_safe_fraction\n0.2,1.0\n0.6,0.3\n0.9,0.05\n",
        )
        .unwrap();
        let points = points(&csv).unwrap();
        assert_eq!(points.len(), 3);
        let k = fit_and_plot(&points, 0.5, &dir.join("fit.png")).unwrap();
        for p in &points {
            assert!(
                model::start_fraction(p.curl_ratio, k, 0.5) <= p.fraction + 1e-9,
                "{p:?}"
            );
        }
        assert!(std::fs::metadata(dir.join("fit.png")).unwrap().len() > 10_000);
        std::fs::write(&csv, "curl_ratio,longest_safe_fraction\n0.3,0\n").unwrap();
        let err = super::points(&csv).unwrap_err().to_string();
        assert!(err.contains("longest_safe_fraction 0"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_session_gives_the_longest_stroke_before_the_first_at_the_threshold() {
        let report =
            |fraction: f64, peak: f64| json!({"start_fraction": fraction, "peak_force_n": peak});
        let session = report::Session {
            reports: vec![
                report(0.2, 3.0),
                report(0.5, 6.0),
                report(0.7, 10.2),
                report(1.0, 2.0),
            ],
            curl_ratio: Some(0.6),
            ..report::Session::default()
        };
        let point = session_point(&session).unwrap();
        assert_eq!((point.curl_ratio, point.fraction), (0.6, 0.5));
        let first_too_hard = report::Session {
            reports: vec![report(0.2, 11.0)],
            curl_ratio: Some(0.6),
            ..report::Session::default()
        };
        assert!(session_point(&first_too_hard).is_none());
    }
}
