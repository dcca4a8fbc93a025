//! `detangle fit-k`: fits the sigmoid's steepness `k` (eq. 3) below
//! measured points of (curl ratio, longest safe normalised stroke), so that
//! the first stroke the sigmoid gives never exceeds what was safe, and
//! draws Fig. 9.
//!
//! Points come from CSV files (the `fit` experiment's `fit.csv`, or any
//! file with columns `curl_ratio` and `longest_safe_fraction`) and from
//! recorded sessions: a session gives its first stroke, where it was safe
//! (see [`session_point`]): a point the sigmoid already meets, which keeps
//! a fit from growing longer than what was safe.

use std::path::{Path, PathBuf};

use detangle_experiments::fit;
use detangle_experiments::plot;
use detangle_experiments::table::{Table, TableError};
use detangle_shared::Config;
use detangle_shared::file_start;
use detangle_shared::model::{self, SafeLength};

use crate::report;

/// Why `k` could not be fitted.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// An input's rows are not points.
    #[error("{}: {reason}", .path.display())]
    Input {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// An input could not be read at all.
    #[error("{}", .path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A CSV input could not be read.
    #[error(transparent)]
    Table(#[from] TableError),
    /// A recording could not be read.
    #[error(transparent)]
    Recording(#[from] report::ReportError),
    /// A recording gives no point.
    #[error(
        "{}: no configuration, no curl estimate, or a first stroke that was stopped or reached the pain threshold, in the recording",
        .path.display()
    )]
    NoSessionPoint {
        /// The recording.
        path: PathBuf,
    },
    /// No `k` keeps the sigmoid below every point.
    #[error("no steepness k keeps the sigmoid below every point: {0}")]
    NoFit(String),
    /// The plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] plot::PlotError),
}

/// `detangle fit-k`: fits `k` below the points of every input (with the
/// sigmoid's centre from `config`), draws the fit to `png` and prints `k`
/// beside the paper's.
pub fn run(inputs: &[PathBuf], png: &Path, config: &Config) -> Result<(), FitError> {
    let c = config.controller.c;
    let mut all = vec![];
    for input in inputs {
        all.extend(points(input)?);
    }
    let k = fit_and_plot(&all, c, png)?;
    println!(
        "k = {k:.3} from {} points (c = {c}); the paper's k = 8.5\n{}",
        all.len(),
        png.display()
    );
    Ok(())
}

/// The columns a CSV of points has, as its errors name them.
const COLUMNS: &str = "curl_ratio and longest_safe_fraction";

/// The points of one input file: a recorded session (told by its contents,
/// MCAP's magic, whatever its name) or a CSV. A file named `.mcap` that is
/// not one, and a file that is neither text nor MCAP or lacks the two
/// columns, is an error that says what it starts with.
pub fn points(path: &Path) -> Result<Vec<SafeLength>, FitError> {
    let fail = |reason: String| FitError::Input {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|source| FitError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    if report::is_mcap(&bytes) || path.extension().is_some_and(|e| e == "mcap") {
        let session = report::parse(path, &bytes)?;
        return session_point(&session)
            .map(|p| vec![p])
            .ok_or_else(|| FitError::NoSessionPoint {
                path: path.to_path_buf(),
            });
    }
    let not_points = || {
        fail(format!(
            "neither an MCAP recording nor a CSV file with columns {COLUMNS} ({})",
            file_start::describe(&bytes)
        ))
    };
    // The header first: a text file of another kind (a configuration)
    // would otherwise fail on its second line's field count.
    let text = std::str::from_utf8(&bytes).map_err(|_| not_points())?;
    let header: Vec<&str> = text.lines().next().unwrap_or("").split(',').collect();
    if !(header.contains(&"curl_ratio") && header.contains(&"longest_safe_fraction")) {
        return Err(not_points());
    }
    let table = Table::parse(text, &path.display().to_string())?;
    let points: Vec<SafeLength> = table
        .rows()
        .map(|row| SafeLength {
            curl_ratio: row.number("curl_ratio"),
            fraction: row.number("longest_safe_fraction"),
        })
        .collect();
    if let Some(row) = points
        .iter()
        .position(|p| p.curl_ratio.is_nan() || p.fraction.is_nan())
    {
        return Err(fail(format!(
            "row {}: needs numbers in the columns {COLUMNS}",
            row + 1
        )));
    }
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

/// A recorded session's point, as the module explains: the first stroke
/// of its first section, if that stroke was not stopped and stayed below
/// F_T (the sigmoid's own first stroke was safe there), with that section's
/// curl ratio, or the camera's where the configuration gives none. `None`
/// without the configuration (F_T unknown) or without such a stroke.
pub fn session_point(session: &report::Session) -> Option<SafeLength> {
    let config = session.config.as_ref()?;
    let f_t = config.session.pain_threshold_n;
    let first = session
        .reports
        .iter()
        .find(|r| r["section"].as_u64().unwrap_or(0) == 0)?;
    let safe = first["stopped"] != true && first["peak_force_n"].as_f64().is_some_and(|p| p < f_t);
    let curl_ratio = config.sections()[0].curl_ratio.or(session.curl_ratio)?;
    safe.then_some(SafeLength {
        curl_ratio,
        fraction: first["start_fraction"].as_f64()?,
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
    fn a_session_gives_its_first_stroke_where_it_was_safe() {
        let report = |fraction: f64, peak: f64, stopped: bool| json!({"section": 0, "start_fraction": fraction, "peak_force_n": peak, "stopped": stopped});
        let session = |reports| report::Session {
            reports,
            curl_ratio: Some(0.6),
            config: Some(detangle_shared::Config::default()),
            ..report::Session::default()
        };
        let point = session_point(&session(vec![
            report(0.2, 3.0, false),
            report(0.5, 6.0, false),
        ]))
        .unwrap();
        assert_eq!((point.curl_ratio, point.fraction), (0.6, 0.2));
        assert!(session_point(&session(vec![report(0.2, 11.0, true)])).is_none());
        assert!(session_point(&session(vec![report(0.2, 3.0, true)])).is_none());
        let unknown = report::Session {
            config: None,
            ..session(vec![report(0.2, 3.0, false)])
        };
        assert!(session_point(&unknown).is_none());
    }
}
