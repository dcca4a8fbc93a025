//! The camera's estimator checked against ground truth and timed:
//! `detangle wig-image`, `detangle vision-eval` and `detangle bench vision`
//! ([`mod@bench`]).
//!
//! The ground truth is the synthetic wig of `detangle_camera::synthetic`:
//! helices of known `R/P` under perspective, in five hair colours and three
//! lightings, blurred and noisy, hanging in the upper part of the frame so
//! that the automatic crop has to find them.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use detangle_camera::synthetic::{HairColour, Lighting};
use detangle_camera::{Calibration, CameraError, Estimator, WigImage};
use detangle_experiments::plot::{self, Panel, PlotError, Series, Style};
use detangle_shared::Config;
use detangle_shared::config::CameraConfig;
use serde::Serialize;

use crate::output::{self, OutputError};

pub mod bench;
mod opencv;

/// Why a vision command could not finish.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// The output folder could not be made.
    #[error("cannot create {}", .path.display())]
    Folder {
        /// The folder.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// An image could not be written.
    #[error("cannot write {}", .path.display())]
    Image {
        /// The file.
        path: PathBuf,
        /// What the encoder or the OS said.
        source: image::ImageError,
    },
    /// `truth.csv` could not be written.
    #[error("cannot write {}", .path.display())]
    Truth {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The estimator could not measure a case.
    #[error("measuring {file}")]
    Measure {
        /// The case's file name.
        file: String,
        /// Why not.
        source: CameraError,
    },
    /// The measured ratios do not span enough to fit a calibration.
    #[error("the set has too few distinct ratios to fit a calibration")]
    TooFewRatios,
    /// A plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// A requested output file could not be written.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// detangle's sums at a frame size disagreed with imageproc's or
    /// OpenCV's, so the bench's timings mean nothing.
    #[error("at {width}x{height}, detangle's sums {ours:?} differ from {peer}'s {theirs:?}")]
    SumsDiffer {
        /// Frame width, pixels.
        width: u32,
        /// Frame height, pixels.
        height: u32,
        /// `imageproc` or `OpenCV`.
        peer: &'static str,
        /// detangle's `(Σ|Gx|, Σ|Gy|)`.
        ours: (u64, u64),
        /// The peer's.
        theirs: (f64, f64),
    },
    /// The OpenCV peer failed after it had started.
    #[error("the OpenCV peer: {0}")]
    OpenCv(String),
}

/// The smallest frame side `wig-image` draws, pixels: below it the hair of
/// a dim image is too few pixels for the camera's automatic crop to find
/// (at 32×32, 3 of the 315 images of 21 curls are refused by `curl`; at
/// 64×64 none of the 1,515 of 101 curls).
pub const MIN_FRAME_SIDE: u32 = 64;

/// The largest frame side `wig-image` draws, pixels: beyond a 4K webcam's
/// 3840, and a 4096×4096 frame's buffers stay under 200 MB.
pub const MAX_FRAME_SIDE: u32 = 4096;

/// The fewest values of `R/P` a set spans: both ends, 0 and 1 (a
/// calibration is fitted on at least two distinct ratios).
pub const MIN_CURLS: usize = 2;

/// The most values of `R/P` a set spans: steps of 0.01, 1,515 images.
pub const MAX_CURLS: usize = 101;

/// The file name `wig-image` gives `wig`: its curl, colour, lighting and seed.
pub fn file_name(wig: &WigImage) -> String {
    format!(
        "wig-rp{:.3}-{}-{}-{}.png",
        wig.curl,
        wig.colour.name(),
        wig.lighting.name(),
        wig.seed
    )
}

/// The set `vision-eval` measures: `curls` values of `R/P` evenly from 0 to
/// 1, each in every colour and lighting, each its own seed, in frames of
/// `width`×`height` with the wig over 70 % of the width and 85 % of the height.
pub fn eval_set(curls: usize, width: u32, height: u32) -> Vec<WigImage> {
    let mut cases = vec![];
    for i in 0..curls {
        let curl = i as f64 / (curls - 1).max(1) as f64;
        for colour in HairColour::ALL {
            for lighting in Lighting::ALL {
                let seed = cases.len() as u64 + 1;
                cases.push(WigImage {
                    width,
                    height,
                    curl,
                    strands: width / 5,
                    coverage: (0.7, 0.85),
                    colour,
                    lighting,
                    seed,
                    ..WigImage::default()
                });
            }
        }
    }
    cases
}

/// Writes every case's PNG (in colour, as a camera would give it) and a
/// `truth.csv` of file, `R/P`, colour, lighting and seed into `out`;
/// returns the CSV's path.
pub fn write_set(cases: &[WigImage], out: &Path) -> Result<PathBuf, VisionError> {
    create_folder(out)?;
    let mut csv = String::from("file,r_over_p,colour,lighting,seed\n");
    for (i, wig) in cases.iter().enumerate() {
        let name = file_name(wig);
        let path = out.join(&name);
        wig.render_rgb()
            .save(&path)
            .map_err(|source| VisionError::Image {
                path: path.clone(),
                source,
            })?;
        csv += &format!(
            "{name},{},{},{},{}\n",
            wig.curl,
            wig.colour.name(),
            wig.lighting.name(),
            wig.seed
        );
        progress("wig-image", i + 1, cases.len());
    }
    let truth = out.join("truth.csv");
    std::fs::write(&truth, csv).map_err(|source| VisionError::Truth {
        path: truth.clone(),
        source,
    })?;
    Ok(truth)
}

fn create_folder(path: &Path) -> Result<(), VisionError> {
    std::fs::create_dir_all(path).map_err(|source| VisionError::Folder {
        path: path.to_path_buf(),
        source,
    })
}

/// `detangle wig-image`: writes the set of `curls` values of `R/P` in
/// frames of `width`×`height` into `out` and prints how many and where the
/// truth is, for looking at or replaying through the camera.
pub fn write_wig_images(
    out: &Path,
    curls: usize,
    width: u32,
    height: u32,
) -> Result<(), VisionError> {
    let cases = eval_set(curls, width, height);
    let truth = write_set(&cases, out)?;
    println!("{} images\n{}", cases.len(), truth.display());
    Ok(())
}

/// `detangle vision-eval`: measures the 640×480 set of `curls` values with
/// the camera `config` sets up, prints the table, and writes the scatter,
/// the fitted calibration and every case with the figures into `out`.
pub fn run_eval(config: &Config, out: &Path, curls: usize) -> Result<(), VisionError> {
    let cases = eval_set(curls, 640, 480);
    let evaluation = evaluate(&cases, &config.camera)?;
    print!("{}", evaluation.table());
    create_folder(out)?;
    let png = out.join("vision-eval.png");
    evaluation.plot(&png)?;
    let calibration = out.join("calibration.toml");
    output::write_text(
        &calibration,
        &format!("[camera]\n{}", evaluation.calibration_toml()),
    )?;
    let json = out.join("vision-eval.json");
    output::write_json(&json, &evaluation)?;
    println!(
        "fitted: {}{}\n{}\n{}",
        evaluation.calibration_toml(),
        png.display(),
        calibration.display(),
        json.display()
    );
    Ok(())
}

/// One measured case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Measured {
    /// The true curl `R/P`.
    pub r_over_p: f64,
    /// Hair colour.
    pub colour: &'static str,
    /// Lighting.
    pub lighting: &'static str,
    /// `Σ|Gy| / Σ|Gx|` over the crop, unsaturated.
    pub raw_ratio: f64,
    /// The paper's `R_C = min(1, raw)`.
    pub paper_rc: f64,
    /// The calibrated curl the camera publishes.
    pub calibrated: f64,
    /// The crop the automatic ROI chose, `[x, y, width, height]`.
    pub crop: [u32; 4],
}

/// What `vision-eval` found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// Every case.
    pub cases: Vec<Measured>,
    /// Spearman's rank correlation of the raw ratio with `R/P`.
    pub spearman_raw: f64,
    /// The same for the paper's saturating `R_C`.
    pub spearman_paper: f64,
    /// The same for the calibrated curl (with the calibration in use).
    pub spearman_calibrated: f64,
    /// The largest `|calibrated − R/P|`.
    pub max_calibrated_error: f64,
    /// The calibration fitted over this set, (raw ratio, `R/P`) points.
    pub fitted_calibration: Vec<[f64; 2]>,
}

/// Measures every case with the estimator `camera` configures (automatic
/// crop and its calibration) and fits a calibration over them.
pub fn evaluate(cases: &[WigImage], camera: &CameraConfig) -> Result<Evaluation, VisionError> {
    let estimator = Estimator::new(camera);
    let mut measured = vec![];
    for (i, wig) in cases.iter().enumerate() {
        let image = wig.render();
        let estimate = estimator
            .estimate(&image)
            .map_err(|source| VisionError::Measure {
                file: file_name(wig),
                source,
            })?;
        let raw = estimate.sum_abs_gy / estimate.sum_abs_gx;
        let c = estimate.crop;
        measured.push(Measured {
            r_over_p: wig.curl,
            colour: wig.colour.name(),
            lighting: wig.lighting.name(),
            raw_ratio: raw,
            paper_rc: raw.min(1.0),
            calibrated: estimate.curl_ratio,
            crop: [c.x, c.y, c.width, c.height],
        });
        progress("vision-eval", i + 1, cases.len());
    }
    let truth: Vec<f64> = measured.iter().map(|m| m.r_over_p).collect();
    let column = |f: fn(&Measured) -> f64| measured.iter().map(f).collect::<Vec<f64>>();
    let fitted = Calibration::fit(
        &measured
            .iter()
            .map(|m| (m.raw_ratio, m.r_over_p))
            .collect::<Vec<_>>(),
    )
    .ok_or(VisionError::TooFewRatios)?;
    Ok(Evaluation {
        spearman_raw: spearman(&column(|m| m.raw_ratio), &truth),
        spearman_paper: spearman(&column(|m| m.paper_rc), &truth),
        spearman_calibrated: spearman(&column(|m| m.calibrated), &truth),
        max_calibrated_error: measured
            .iter()
            .map(|m| (m.calibrated - m.r_over_p).abs())
            .fold(0.0, f64::max),
        fitted_calibration: fitted.points().to_vec(),
        cases: measured,
    })
}

impl Evaluation {
    /// The table a person reads: one row per `R/P`, over its colours and lightings.
    pub fn table(&self) -> String {
        let mut out = format!(
            "{:>6} {:>6} {:>17} {:>10} {:>11}\n",
            "R/P", "cases", "raw ratio min-max", "paper R_C", "calibrated"
        );
        let mut curls: Vec<f64> = self.cases.iter().map(|c| c.r_over_p).collect();
        curls.dedup();
        for curl in curls {
            let rows: Vec<&Measured> = self.cases.iter().filter(|c| c.r_over_p == curl).collect();
            let (lo, hi) = rows.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), r| {
                (lo.min(r.raw_ratio), hi.max(r.raw_ratio))
            });
            let mean = |f: fn(&Measured) -> f64| {
                rows.iter().map(|r| f(r)).sum::<f64>() / rows.len() as f64
            };
            out += &format!(
                "{curl:>6.2} {:>6} {:>8.3}-{:<8.3} {:>10.3} {:>11.3}\n",
                rows.len(),
                lo,
                hi,
                mean(|r| r.paper_rc),
                mean(|r| r.calibrated)
            );
        }
        out += &format!(
            "Spearman with R/P: raw ratio {:.4}, paper R_C {:.4}, calibrated {:.4}; largest calibrated error {:.3}\n",
            self.spearman_raw,
            self.spearman_paper,
            self.spearman_calibrated,
            self.max_calibrated_error
        );
        out
    }

    /// The fitted calibration as the `[camera]` key to paste into a configuration.
    pub fn calibration_toml(&self) -> String {
        let points: Vec<String> = self
            .fitted_calibration
            .iter()
            .map(|[r, c]| format!("[{r:.4}, {c:.4}]"))
            .collect();
        format!("calibration = [{}]\n", points.join(", "))
    }

    /// The scatter of R_C against `R/P` (as the paper's Fig. 4, bottom): the
    /// paper's saturating ratio and the calibrated curl, with the identity.
    pub fn plot(&self, path: &Path) -> Result<(), PlotError> {
        let points = |f: fn(&Measured) -> f64| -> Vec<(f64, f64)> {
            self.cases.iter().map(|m| (m.r_over_p, f(m))).collect()
        };
        let scatter = |label: &str, points| Series {
            label: label.into(),
            points,
            spread: None,
            open: vec![],
            style: Style::Markers,
        };
        let panel = Panel {
            title: format!(
                "Curl estimate against the true R/P, {} synthetic wigs",
                self.cases.len()
            ),
            x_label: "true curl R/P".into(),
            y_label: "estimate (R_C, or calibrated R/P)".into(),
            series: vec![
                scatter(
                    &format!(
                        "paper R_C = min(1, sum|Gy| / sum|Gx|), Spearman {:.3}",
                        self.spearman_paper
                    ),
                    points(|m| m.paper_rc),
                ),
                scatter(
                    &format!("calibrated, Spearman {:.3}", self.spearman_calibrated),
                    points(|m| m.calibrated),
                ),
                Series {
                    label: "identity".into(),
                    points: vec![(0.0, 0.0), (1.0, 1.0)],
                    spread: None,
                    open: vec![],
                    style: Style::Line,
                },
            ],
            threshold: None,
        };
        plot::save_png(path, &[panel])
    }
}

/// Spearman's rank correlation: Pearson's of the ranks, ties given their mean rank.
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = ra.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let (mut cov, mut va, mut vb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        cov += (x - ma) * (y - mb);
        va += (x - ma) * (x - ma);
        vb += (y - mb) * (y - mb);
    }
    cov / (va * vb).sqrt()
}

fn ranks(values: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&i, &j| values[i].total_cmp(&values[j]));
    let mut ranks = vec![0.0; values.len()];
    let mut start = 0;
    while start < order.len() {
        let mut end = start;
        while end + 1 < order.len() && values[order[end + 1]] == values[order[start]] {
            end += 1;
        }
        let rank = (start + end) as f64 / 2.0 + 1.0;
        for &i in &order[start..=end] {
            ranks[i] = rank;
        }
        start = end + 1;
    }
    ranks
}

/// A progress line on a terminal, overwritten in place; nothing in a log.
fn progress(what: &str, done: usize, total: usize) {
    use std::io::IsTerminal as _;
    let mut err = std::io::stderr();
    if err.is_terminal() {
        let _ = write!(err, "\r{what}: {done}/{total}");
        if done == total {
            let _ = writeln!(err);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_is_one_for_any_rising_map_and_ties_share_ranks() {
        let a = [0.1, 0.5, 0.2, 0.9];
        let b: Vec<f64> = a.iter().map(|x: &f64| x.powi(3) + 2.0).collect();
        assert!((spearman(&a, &b) - 1.0).abs() < 1e-12);
        let reversed: Vec<f64> = a.iter().map(|x| -x).collect();
        assert!((spearman(&a, &reversed) + 1.0).abs() < 1e-12);
        assert_eq!(ranks(&[3.0, 1.0, 3.0, 2.0]), [3.5, 1.0, 3.5, 2.0]);
        // Saturation ties the top: below 1.
        assert!(spearman(&[0.1, 0.2, 0.3, 0.4], &[0.2, 0.6, 1.0, 1.0]) < 1.0);
    }

    /// The stored calibration holds on wigs it was not fitted on (other
    /// seeds, another frame size): ranks and values.
    #[test]
    fn the_estimate_ranks_wigs_by_curl_and_the_stored_calibration_recovers_r_over_p() {
        let mut cases = eval_set(6, 320, 240);
        cases.retain(|c| c.seed % 3 == 0);
        for wig in &mut cases {
            wig.seed += 1000;
        }
        let evaluation = evaluate(&cases, &CameraConfig::default()).unwrap();
        let table = evaluation.table();
        assert!(evaluation.spearman_raw >= 0.95, "{table}");
        assert!(evaluation.spearman_calibrated >= 0.95, "{table}");
        // The paper's saturating R_C cannot tell the curly wigs apart.
        assert!(
            evaluation.spearman_paper < evaluation.spearman_raw,
            "{table}"
        );
        assert!(evaluation.max_calibrated_error < 0.15, "{table}");
    }

    #[test]
    fn the_set_spans_every_curl_colour_and_lighting_with_distinct_seeds() {
        let set = eval_set(3, 64, 48);
        assert_eq!(set.len(), 3 * 5 * 3);
        let curls: Vec<f64> = set.iter().map(|c| c.curl).collect();
        assert!(curls.contains(&0.0) && curls.contains(&0.5) && curls.contains(&1.0));
        let seeds: std::collections::BTreeSet<u64> = set.iter().map(|c| c.seed).collect();
        assert_eq!(seeds.len(), set.len());
        assert_eq!(file_name(&set[0]), "wig-rp0.000-black-studio-1.png");
    }
}
