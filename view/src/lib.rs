//! detangle's messages as Foxglove shows them, written once for the two
//! places that show them: the live view (`detangle-live`) and the session
//! recorder. A live view and a replayed recording therefore carry the same
//! channels with the same schemas, and one layout shows both.
//!
//! Every bus topic keeps its own JSON channel, named as its iceoryx2
//! service, with its JSON Schema. Beside them, where one of Foxglove's
//! well-known schemas fits, the same facts go out in it, so that the app's
//! own panels understand them:
//!
//! | topic | schema | from |
//! |---|---|---|
//! | [`CAMERA`] | `foxglove.CompressedImage` (PNG) | the frame each curl estimate came from |
//! | [`BRUSH`] | `foxglove.FrameTransform`, [`ARM_FRAME`] → [`BRUSH_FRAME`] | the arm's state |
//! | [`LOG`] | `foxglove.Log` | each STOP, its clearing, the arm's stop, each stroke |
//! | [`LIMITS`] | [`Limits`] as JSON | the configured pain threshold, for a plot's F_T line |

use std::time::{SystemTime, UNIX_EPOCH};

use detangle_shared::clock;
use detangle_shared::messages::{
    ArmState, FrameHeader, Role, SafetyState, SessionOutcome, StopCause, StopReport, StrokeReport,
};
use foxglove::Encode;
use foxglove::messages::{
    CompressedImage, FrameTransform, Log, Quaternion, Timestamp, Vector3, log::Level,
};
use schemars::generate::SchemaSettings;
use schemars::transform::RecursiveTransform;
use schemars::{JsonSchema, Schema};
use serde::Serialize;
use serde_json::Value;

/// The camera frame each curl estimate came from, as a PNG.
pub const CAMERA: &str = "detangle/camera";
/// Where the brush is: the arm frame to the brush frame.
pub const BRUSH: &str = "detangle/brush";
/// One line per STOP, clearing, arm stop and stroke.
pub const LOG: &str = "detangle/log";
/// The pain threshold, sent once a second so a plot can draw it as a line.
pub const LIMITS: &str = "detangle/limits";

/// The arm's machine coordinates, millimetres in the messages, metres here.
pub const ARM_FRAME: &str = "arm";
/// The brush, placed in [`ARM_FRAME`] where the arm reports it.
pub const BRUSH_FRAME: &str = "brush";
/// The camera's image frame.
pub const CAMERA_FRAME: &str = "camera";

/// Why a message could not be put in Foxglove's form.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    /// A frame's pixels do not fill the size its header gives.
    #[error("a {width}×{height} frame came with {bytes} bytes of pixels")]
    FrameSize {
        /// Width the header gives.
        width: u32,
        /// Height the header gives.
        height: u32,
        /// Bytes that came.
        bytes: usize,
    },
    /// The PNG encoder failed.
    #[error("encoding a frame as PNG: {0}")]
    Png(#[from] image::ImageError),
    /// A JSON Schema or message would not serialise.
    #[error("encoding JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// A protobuf message would not encode.
    #[error("encoding {schema}: {message}")]
    Protobuf {
        /// The schema's name.
        schema: String,
        /// What the encoder said.
        message: String,
    },
}

/// The configured limits a viewer draws beside the force.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Limits {
    /// F_T: no stroke may pull harder, newtons.
    pub pain_threshold_n: f64,
}

/// The JSON Schema of `T`, named as schemars names it, as a Foxglove (and
/// MCAP) schema of encoding `jsonschema`, in the subset of JSON Schema that
/// Lichtblick's and Foxglove's reader (`parseJsonSchema` of their
/// `mcap-support`) takes: every definition inline (it follows no `$ref`),
/// one type per field (it takes no type list), and an enum as a string
/// field listing its names (its `oneOf` holds only numeric constants). A
/// channel whose schema it cannot read is dropped whole, and with it every
/// panel on that topic. The schema describes the serialised form, which is
/// what a channel carries.
pub fn json_schema<T: JsonSchema>() -> Result<foxglove::Schema, ViewError> {
    let schema = SchemaSettings::draft2020_12()
        .for_serialize()
        .with(|s| s.inline_subschemas = true)
        .with_transform(RecursiveTransform(names_as_strings))
        .into_generator()
        .into_root_schema_for::<T>();
    Ok(foxglove::Schema::new(
        T::schema_name(),
        JSON_SCHEMA_ENCODING,
        serde_json::to_vec(&schema)?,
    ))
}

/// An enum serialised as its variants' names, which schemars writes as a
/// `oneOf` of string constants (one per documented variant), written
/// instead as one string field with their `enum`; the variants' own
/// descriptions stay in the code.
fn names_as_strings(schema: &mut Schema) {
    let Some(alternatives) = schema.get("oneOf").and_then(Value::as_array) else {
        return;
    };
    let names: Option<Vec<Value>> = alternatives
        .iter()
        .map(|a| (a.get("type")? == "string").then(|| a.get("const").cloned())?)
        .collect();
    if let Some(names) = names {
        schema.remove("oneOf");
        schema.insert("type".into(), "string".into());
        schema.insert("enum".into(), names.into());
    }
}

/// Encoding of the JSON channels' schemas, as MCAP and Foxglove name it.
pub const JSON_SCHEMA_ENCODING: &str = "jsonschema";
/// Encoding of the JSON channels' messages.
pub const JSON_ENCODING: &str = "json";

/// The schema of one of Foxglove's well-known types (a protobuf file
/// descriptor set) and its message encoding.
pub fn well_known_schema<T: Encode>() -> (foxglove::Schema, String) {
    let schema = T::get_schema().expect("every Foxglove well-known type has a schema");
    (schema, T::get_message_encoding())
}

/// `message` encoded as its channel carries it.
pub fn encode<T: Encode>(message: &T) -> Result<Vec<u8>, ViewError> {
    let mut data = Vec::with_capacity(message.encoded_len().unwrap_or(64));
    message.encode(&mut data).map_err(|e| ViewError::Protobuf {
        schema: T::get_schema().map(|s| s.name).unwrap_or_default(),
        message: e.to_string(),
    })?;
    Ok(data)
}

/// The wall-clock time of `monotonic_ns`, a stamp of the machine's
/// monotonic clock: Foxglove places messages by wall-clock time, the bus
/// stamps them monotonically.
pub fn wall_ns(monotonic_ns: u64) -> u64 {
    let now_wall = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    now_wall.saturating_sub(clock::now_ns().saturating_sub(monotonic_ns))
}

fn timestamp(monotonic_ns: u64) -> Option<Timestamp> {
    let wall = wall_ns(monotonic_ns);
    Some(Timestamp::new(
        (wall / 1_000_000_000) as u32,
        (wall % 1_000_000_000) as u32,
    ))
}

/// The grey frame an estimate came from, as a PNG: the recorder attaches
/// it, and both the recorder and the live view send it on [`CAMERA`].
pub fn frame_png(header: &FrameHeader, pixels: &[u8]) -> Result<Vec<u8>, ViewError> {
    let frame = image::GrayImage::from_raw(header.width, header.height, pixels.to_vec()).ok_or(
        ViewError::FrameSize {
            width: header.width,
            height: header.height,
            bytes: pixels.len(),
        },
    )?;
    let mut png = std::io::Cursor::new(Vec::new());
    frame.write_to(&mut png, image::ImageFormat::Png)?;
    Ok(png.into_inner())
}

/// The frame as Foxglove's Image panel shows it, stamped with its estimate.
pub fn camera_image(png: Vec<u8>, header: &FrameHeader) -> CompressedImage {
    CompressedImage {
        timestamp: timestamp(header.estimate.timestamp_ns),
        frame_id: CAMERA_FRAME.into(),
        data: png.into(),
        format: "png".into(),
    }
}

/// Where the arm says the brush is, for the 3D panel: machine X and Z,
/// in metres, without rotation.
pub fn brush_transform(arm: &ArmState) -> FrameTransform {
    FrameTransform {
        timestamp: timestamp(arm.stamp.timestamp_ns),
        parent_frame_id: ARM_FRAME.into(),
        child_frame_id: BRUSH_FRAME.into(),
        translation: Some(Vector3 {
            x: arm.x_mm / 1000.0,
            y: 0.0,
            z: arm.z_mm / 1000.0,
        }),
        rotation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

fn log(monotonic_ns: u64, level: Level, source: Role, message: String) -> Log {
    Log {
        timestamp: timestamp(monotonic_ns),
        level: level as i32,
        message,
        name: format!("detangle-{}", source.name()),
        file: String::new(),
        line: 0,
    }
}

/// A stroke's report as one line: where it started, its peak, where the
/// next one starts, and how it ended if it did not simply complete.
pub fn stroke_log(report: &StrokeReport) -> Log {
    let mut line = format!(
        "stroke {} (section {}): from {:.3} of the length, peak {:.2} N, next from {:.3}",
        report.stroke,
        report.section,
        report.start_fraction,
        report.peak_force_n,
        report.next_fraction
    );
    if report.stopped {
        line += &format!("; cut by a STOP: {}", report.stop_cause.describe());
    }
    if report.outcome != SessionOutcome::Brushing {
        line += &format!("; {}", report.outcome.describe());
    }
    let level = if report.stopped {
        Level::Warning
    } else {
        Level::Info
    };
    log(report.stamp.timestamp_ns, level, Role::Controller, line)
}

/// The arm bridge's account of a STOP it carried out, with its latency.
pub fn stop_report_log(report: &StopReport) -> Log {
    let line = format!(
        "arm stopped with byte 0x{:02x}, {:.2} ms after the trigger: {}",
        report.stop_byte,
        report.written_ns.saturating_sub(report.trigger_ns) as f64 / 1e6,
        report.cause.describe()
    );
    log(report.stamp.timestamp_ns, Level::Warning, Role::Arm, line)
}

/// Turns the watchdog's stream of safety states, most of them repeats,
/// into lines for the changes: a STOP latched (with its cause and force),
/// a withdrawal allowed, a STOP cleared.
#[derive(Debug, Default)]
pub struct SafetyLog {
    last: Option<SafetyState>,
}

impl SafetyLog {
    /// The line `state` deserves, if it changed anything that matters.
    pub fn next(&mut self, state: &SafetyState) -> Option<Log> {
        let before = self.last.replace(*state);
        let was_latched = before.is_some_and(|b| b.latched);
        let line =
            if state.latched && (!was_latched || before.is_some_and(|b| b.cause != state.cause)) {
                let level = if state.cause == StopCause::Startup {
                    Level::Warning
                } else {
                    Level::Error
                };
                (
                    level,
                    format!(
                        "STOP: {} (force {:.2} N)",
                        state.cause.describe(),
                        state.force_n
                    ),
                )
            } else if state.latched
                && state.withdraw_allowed
                && !before.is_some_and(|b| b.withdraw_allowed)
            {
                (
                    Level::Warning,
                    "STOP still latched; the arm may withdraw the snagged brush".into(),
                )
            } else if was_latched && !state.latched {
                (Level::Info, "STOP cleared".into())
            } else {
                return None;
            };
        Some(log(
            state.stamp.timestamp_ns,
            line.0,
            Role::Watchdog,
            line.1,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::messages::{ArmPhase, ClearRefusal, Stamp};
    use foxglove::Decode;

    fn stamp(ns: u64) -> Stamp {
        Stamp {
            sequence: 1,
            timestamp_ns: ns,
        }
    }

    fn safety(latched: bool, cause: StopCause, withdraw_allowed: bool) -> SafetyState {
        SafetyState {
            stamp: stamp(clock::now_ns()),
            latched,
            cause,
            force_n: 10.4,
            sample_timestamp_ns: 0,
            clear_request: 0,
            clear_refusal: ClearRefusal::None,
            withdraw_allowed,
        }
    }

    #[test]
    fn a_stop_its_withdrawal_and_its_clearing_each_give_one_line() {
        let mut log = SafetyLog::default();
        let lines: Vec<_> = [
            safety(true, StopCause::Startup, false),
            safety(true, StopCause::Startup, false),
            safety(false, StopCause::None, false),
            safety(false, StopCause::None, false),
            safety(true, StopCause::ForceThreshold, false),
            safety(true, StopCause::ForceThreshold, true),
            safety(true, StopCause::PullRose, false),
            safety(false, StopCause::None, false),
        ]
        .iter()
        .filter_map(|s| log.next(s))
        .map(|l| (l.level, l.message))
        .collect();
        let error = Level::Error as i32;
        let warning = Level::Warning as i32;
        let info = Level::Info as i32;
        assert_eq!(
            lines,
            [
                (
                    warning,
                    "STOP: the watchdog has started and not yet been cleared (force 10.40 N)"
                        .to_string()
                ),
                (info, "STOP cleared".into()),
                (
                    error,
                    "STOP: force reached the pain threshold (force 10.40 N)".into()
                ),
                (
                    warning,
                    "STOP still latched; the arm may withdraw the snagged brush".into()
                ),
                (
                    error,
                    "STOP: the pull rose while the brush was withdrawn (force 10.40 N)".into()
                ),
                (info, "STOP cleared".into()),
            ]
        );
    }

    #[test]
    fn the_brush_is_placed_in_metres_where_the_arm_says() {
        let arm = ArmState {
            stamp: stamp(clock::now_ns()),
            stroke: 2,
            phase: ArmPhase::Stroking,
            z_mm: 212.5,
            x_mm: 40.0,
            stop_cause: StopCause::None,
            alarm: 0,
        };
        let transform = brush_transform(&arm);
        let decoded = FrameTransform::decode(encode(&transform).unwrap().as_slice()).unwrap();
        let t = decoded.translation.unwrap();
        assert_eq!((t.x, t.y, t.z), (0.04, 0.0, 0.2125));
        assert_eq!(
            (
                decoded.parent_frame_id.as_str(),
                decoded.child_frame_id.as_str()
            ),
            (ARM_FRAME, BRUSH_FRAME)
        );
    }

    #[test]
    fn a_frame_goes_out_as_a_png_that_decodes_to_its_pixels() {
        let header = FrameHeader {
            estimate: stamp(clock::now_ns()),
            curl_ratio: 0.3,
            width: 4,
            height: 2,
        };
        let pixels = [0, 10, 20, 30, 40, 50, 60, 70];
        let image = camera_image(frame_png(&header, &pixels).unwrap(), &header);
        assert_eq!(image.format, "png");
        let decoded = image::load_from_memory(&image.data).unwrap().to_luma8();
        assert_eq!(decoded.into_raw(), pixels);
        assert!(matches!(
            frame_png(&header, &pixels[..7]),
            Err(ViewError::FrameSize { bytes: 7, .. })
        ));
    }

    #[test]
    fn a_bus_stamp_is_placed_at_its_wall_clock_time() {
        let a_second_ago = clock::now_ns() - 1_000_000_000;
        let now_wall = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64;
        let placed = wall_ns(a_second_ago);
        let off_ms = (now_wall as i64 - placed as i64 - 1_000_000_000).abs() as f64 / 1e6;
        assert!(off_ms < 50.0, "placed {off_ms} ms away from a second ago");
    }

    #[test]
    fn a_cut_stroke_says_why_and_how_the_session_ended() {
        let report = StrokeReport {
            stamp: stamp(clock::now_ns()),
            stroke: 4,
            section: 1,
            section_done: false,
            start_fraction: 0.5,
            peak_force_n: 10.0,
            stopped: true,
            next_fraction: 0.5,
            session_elapsed_ns: 0,
            outcome: SessionOutcome::Stopped,
            stop_cause: StopCause::ForceThreshold,
        };
        let line = stroke_log(&report);
        assert_eq!(line.level, Level::Warning as i32);
        assert_eq!(
            line.message,
            "stroke 4 (section 1): from 0.500 of the length, peak 10.00 N, next from 0.500; \
             cut by a STOP: force reached the pain threshold; \
             not finished: the watchdog latched a STOP"
        );
    }
}
