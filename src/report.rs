//! `detangle report FILE.mcap --out DIR`: the plots a person looks at after
//! a session, drawn from the recorder's file: the force trace of each
//! stroke (as Fig. 6 of the paper), the start height and peak force of each
//! stroke (as Fig. 10), and a one-page summary.
//!
//! A file whose recorder was killed has no summary section; it is read up
//! to its last completed chunk, and the summary page says so. Only a file
//! that starts with MCAP's magic is a recording, whole or cut short; any
//! other file is an error that says what it starts with.

use std::path::{Path, PathBuf};

use detangle_experiments::plot::{self, Panel, Series, Style};
use detangle_shared::Config;
use detangle_shared::file_start;
use detangle_shared::ipc;
use serde_json::Value;

/// The stroke reports' topic in recordings made before it kept a history
/// (v3); the payload is the same, so those recordings still plot.
const STROKE_REPORT_V2: &str = "detangle/v2/stroke-report";

/// What the report needs of a recorded session.
#[derive(Debug, Default)]
pub struct Session {
    /// Every force sample: host read time (monotonic ns) and newtons.
    pub forces: Vec<(u64, f64)>,
    /// When each stroke (not park or retract) was commanded, monotonic ns.
    pub strokes_commanded: Vec<u64>,
    /// Every stroke report, as JSON.
    pub reports: Vec<Value>,
    /// Every STOP the arm bridge carried out, as JSON.
    pub stops: Vec<Value>,
    /// Messages read.
    pub messages: usize,
    /// Log times (wall clock, ns) of the first and the last message read:
    /// for a cut file, how far into the session the reading got.
    pub log_span_ns: Option<(u64, u64)>,
    /// Why reading stopped early, for a file cut short by a killed recorder.
    pub cut_short: Option<String>,
    /// The configuration the session ran with, from the file's metadata.
    pub config: Option<Config>,
    /// Why the file's configuration could not be read, if it could not.
    pub config_error: Option<String>,
    /// The first curl ratio the camera published.
    pub curl_ratio: Option<f64>,
}

impl Session {
    /// How much was read: the messages and the time they span, as a cut
    /// file's note says it.
    pub fn read_so_far(&self) -> String {
        let span_s = self
            .log_span_ns
            .map_or(0.0, |(first, last)| (last - first) as f64 / 1e9);
        format!("{} messages over the first {span_s:.1} s", self.messages)
    }
}

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The file could not be read.
    #[error("{}", .path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The file does not start with MCAP's magic: not a recording at all
    /// (a photo, a configuration, random bytes), as opposed to a recording
    /// cut short, which starts with it and is read as far as it goes.
    #[error("{} is not an MCAP recording ({found})", .path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What the file starts with instead.
        found: String,
    },
    /// The MCAP reader refused the file outright.
    #[error("{}", .path.display())]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What the MCAP reader said.
        source: mcap::McapError,
    },
    /// A plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] plot::PlotError),
    /// The output folder could not be made.
    #[error("{}", .path.display())]
    Folder {
        /// The folder.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
}

/// `detangle report`: draws the plots of the session recorded in `file`
/// into `out` and prints their paths; says so when the file was cut short.
pub fn run(file: &Path, out: &Path) -> Result<(), ReportError> {
    let session = read(file)?;
    for path in write(&session, out)? {
        println!("{}", path.display());
    }
    if let Some(why) = &session.cut_short {
        eprintln!(
            "detangle report: {}: read up to its last completed chunk, {} ({why}); its recorder repairs it when it starts again",
            file.display(),
            session.read_so_far()
        );
    }
    Ok(())
}

fn stamp_ns(message: &Value) -> u64 {
    message["stamp"]["timestamp_ns"].as_u64().unwrap_or(0)
}

/// Reads the session recorded in `path`, up to its last completed chunk.
pub fn read(path: &Path) -> Result<Session, ReportError> {
    let bytes = std::fs::read(path).map_err(|source| ReportError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(path, &bytes)
}

/// Whether `bytes` start as an MCAP file does (its magic), the one test
/// that tells a recording, whole or cut short, from any other file.
pub fn is_mcap(bytes: &[u8]) -> bool {
    bytes.starts_with(mcap::MAGIC)
}

/// The session recorded in `bytes`, read from `path` (which errors name),
/// up to its last completed chunk; a file that does not start with MCAP's
/// magic is an error that says what it starts with instead.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<Session, ReportError> {
    if !is_mcap(bytes) {
        return Err(ReportError::NotMcap {
            path: path.to_path_buf(),
            found: file_start::describe(bytes),
        });
    }
    let not_mcap = |source| ReportError::Mcap {
        path: path.to_path_buf(),
        source,
    };
    let mut session = Session::default();
    for record in mcap::read::LinearReader::new(bytes).map_err(not_mcap)? {
        match record {
            Ok(mcap::records::Record::Metadata(m))
                if m.name == detangle_recorder::recording::CONFIG_NAME =>
            {
                match m
                    .metadata
                    .get("toml")
                    .map(|text| Config::parse(text, "the recording"))
                {
                    Some(Ok(config)) => session.config = Some(config),
                    Some(Err(e)) => session.config_error = Some(e.to_string()),
                    None => {
                        session.config_error = Some("its metadata holds no configuration".into())
                    }
                }
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    for message in mcap::MessageStream::new(bytes).map_err(not_mcap)? {
        let message = match message {
            Ok(message) => message,
            Err(e) => {
                session.cut_short = Some(e.to_string());
                break;
            }
        };
        session.messages += 1;
        let (first, last) = session
            .log_span_ns
            .unwrap_or((message.log_time, message.log_time));
        session.log_span_ns = Some((first.min(message.log_time), last.max(message.log_time)));
        let Ok(value) = serde_json::from_slice::<Value>(&message.data) else {
            continue;
        };
        let topic = message.channel.topic.as_str();
        if topic == ipc::FORCE.name {
            let force = value["force_n"].as_f64().unwrap_or(f64::NAN);
            session.forces.push((stamp_ns(&value), force));
        } else if topic == ipc::STROKE_COMMAND.name && value["kind"] == "Stroke" {
            session.strokes_commanded.push(stamp_ns(&value));
        } else if topic == ipc::STROKE_REPORT.name || topic == STROKE_REPORT_V2 {
            session.reports.push(value);
        } else if topic == ipc::STOP_REPORT.name {
            session.stops.push(value);
        } else if topic == ipc::CURL.name && session.curl_ratio.is_none() {
            session.curl_ratio = value["curl_ratio"].as_f64();
        }
    }
    Ok(session)
}

/// Writes `strokes.png` (force traces), `lengths.png` (start height and
/// peak per stroke) and `summary.png` into `out`; returns their paths.
pub fn write(session: &Session, out: &Path) -> Result<Vec<PathBuf>, ReportError> {
    std::fs::create_dir_all(out).map_err(|source| ReportError::Folder {
        path: out.to_path_buf(),
        source,
    })?;
    let f_t = session
        .config
        .as_ref()
        .map_or(Config::default().session.pain_threshold_n, |c| {
            c.session.pain_threshold_n
        });
    let threshold = Some((f_t, format!("pain threshold F_T = {f_t} N")));

    let traces: Vec<Series> = session
        .strokes_commanded
        .iter()
        .zip(&session.reports)
        .enumerate()
        .map(|(i, (&start, report))| {
            let end = stamp_ns(report);
            let points = session
                .forces
                .iter()
                .filter(|(t, _)| *t >= start && *t <= end)
                .map(|&(t, f)| ((t - start) as f64 * 1e-9, f))
                .collect();
            Series {
                style: Style::Line,
                ..Series::measured(format!("stroke {}", i + 1), points)
            }
        })
        .collect();
    let strokes_png = out.join("strokes.png");
    plot::save_png(
        &strokes_png,
        &[Panel {
            title: "Force during each stroke (as Fig. 6)".into(),
            x_label: "time since the stroke was commanded (s)".into(),
            y_label: "force on the brush (N)".into(),
            series: traces,
            threshold: threshold.clone(),
        }],
    )?;

    let per_stroke = |field: &str| -> Vec<(f64, f64)> {
        session
            .reports
            .iter()
            .map(|r| {
                (
                    r["stroke"].as_f64().unwrap_or(0.0),
                    r[field].as_f64().unwrap_or(f64::NAN),
                )
            })
            .collect()
    };
    let lengths_png = out.join("lengths.png");
    plot::save_png(
        &lengths_png,
        &[
            Panel {
                title: "Start height of each stroke (as Fig. 10, top)".into(),
                x_label: "stroke".into(),
                y_label: "start height / hair length, from the free end".into(),
                series: vec![Series::measured("start", per_stroke("start_fraction"))],
                threshold: None,
            },
            Panel {
                title: "Peak force of each stroke (as Fig. 10, bottom)".into(),
                x_label: "stroke".into(),
                y_label: "peak force (N)".into(),
                series: vec![Series::measured("peak", per_stroke("peak_force_n"))],
                threshold,
            },
        ],
    )?;

    let summary_png = out.join("summary.png");
    plot::save_text_page(
        &summary_png,
        "detangle session",
        &summary_lines(session, f_t),
    )?;
    Ok(vec![strokes_png, lengths_png, summary_png])
}

/// The summary page's lines.
pub fn summary_lines(session: &Session, f_t: f64) -> Vec<String> {
    let peak = session
        .reports
        .iter()
        .filter_map(|r| r["peak_force_n"].as_f64())
        .fold(0.0, f64::max);
    let last = session.reports.last();
    let elapsed = last
        .and_then(|r| r["session_elapsed_ns"].as_f64())
        .unwrap_or(0.0)
        / 1e9;
    let stopped = session
        .reports
        .iter()
        .filter(|r| r["stopped"] == true)
        .count();
    let latencies: Vec<f64> = session
        .stops
        .iter()
        .filter_map(|s| Some((s["written_ns"].as_f64()? - s["trigger_ns"].as_f64()?) / 1e3))
        .collect();
    let mut lines = vec![
        format!("strokes: {}", session.reports.len()),
        format!("session time: {elapsed:.1} s"),
        format!("largest peak force: {peak:.2} N (pain threshold {f_t} N)"),
        format!("strokes cut short by a STOP: {stopped}"),
        format!(
            "outcome: {}",
            last.and_then(|r| r["outcome"].as_str())
                .unwrap_or("no stroke was reported")
        ),
        format!("force samples: {}", session.forces.len()),
        format!("messages recorded: {}", session.messages),
    ];
    if !latencies.is_empty() {
        let worst = latencies.iter().copied().fold(0.0, f64::max);
        lines.push(format!(
            "STOPs carried out: {} (trigger to stop byte: worst {worst:.0} us)",
            latencies.len()
        ));
    }
    if let Some(config) = &session.config {
        lines.push(format!(
            "strategy: {}; wig in the rig: {}; hair length {} mm",
            config.controller.strategy.name(),
            config.rig.wig,
            config.session.hair_length_mm
        ));
    }
    if let Some(why) = &session.config_error {
        lines.push(format!(
            "its configuration could not be read ({why}): F_T taken as {f_t} N"
        ));
    }
    if let Some(why) = &session.cut_short {
        lines.push(format!(
            "the file ends early (its recorder was stopped hard): read {} ({why})",
            session.read_so_far()
        ));
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_file_with_mcaps_magic_is_a_recording_even_when_cut_short() {
        let path = Path::new("notes.mcap");
        let err = parse(path, b"[camera]\nroi = \"auto\"\n").unwrap_err();
        assert_eq!(
            err.to_string(),
            "notes.mcap is not an MCAP recording (it starts with the text \"[camera]\")"
        );
        assert!(matches!(
            parse(path, b"").unwrap_err(),
            ReportError::NotMcap { found, .. } if found == "the file is empty"
        ));
        // The magic and then nothing more: a recording whose recorder died
        // at once, read as far as it goes.
        let session = parse(path, mcap::MAGIC).unwrap();
        assert_eq!(session.messages, 0);
        assert!(session.cut_short.is_some(), "{session:?}");
    }
}
