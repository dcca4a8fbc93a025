//! The one TOML configuration file, a section per service.
//!
//! Every value has a default for the simulated rig, so an empty file (or no
//! file) runs the demo. Every value is checked when it is loaded, and an error
//! names the key, the value and what was allowed, for example
//! `arm.segment_mm = 0: must be between 0.5 and 50`.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Everything a detangle process can be told, one section per service,
/// and the simulated rig's library of wigs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Where the shared memory lives.
    pub ipc: IpcConfig,
    /// The person and the hair: pain threshold and geometry.
    pub session: SessionConfig,
    /// The load cell.
    pub sensor: SensorConfig,
    /// The curl estimator.
    pub camera: CameraConfig,
    /// Algorithm 1.
    pub controller: ControllerConfig,
    /// The arm bridge.
    pub arm: ArmConfig,
    /// The independent stop.
    pub watchdog: WatchdogConfig,
    /// The simulated rig.
    pub rig: RigConfig,
    /// The wigs the simulated rig and the experiments can brush.
    pub wigs: WigLibrary,
    /// The session recorder.
    pub recorder: RecorderConfig,
    /// The sections of the head, brushed in turn; empty for one section
    /// of `session.hair_length_mm` at Y 0 with the wig `rig.wig`.
    pub sections: Vec<Section>,
}

/// One section of a head: a lock of hair the controller brushes on its own,
/// at its own place along the arm's Y axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Section {
    /// What logs and reports call it.
    pub name: String,
    /// Where along the arm's Y axis it hangs, millimetres.
    pub y_mm: f64,
    /// Its length `l_0`, millimetres.
    pub length_mm: f64,
    /// Its curl ratio where known; otherwise the camera's estimate is used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curl_ratio: Option<f64>,
    /// For the simulated rig: the wig of the library that hangs there (its
    /// length must be `length_mm`).
    pub wig: String,
}

/// The Y positions of neighbouring sections are at least this far apart,
/// millimetres, so the brush in one touches no other.
pub const SECTION_SPACING_MM: f64 = 40.0;

/// Where and how the session recorder writes its MCAP files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecorderConfig {
    /// Folder of the recordings, one `session-<unix ms>.mcap` per session.
    pub dir: String,
    /// Longest a message waits in memory before its chunk is written out,
    /// milliseconds: what a recorder killed with SIGKILL can lose.
    pub flush_ms: f64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            dir: "/tmp/detangle/sessions".into(),
            flush_ms: 500.0,
        }
    }
}

/// Where iceoryx2 keeps its files, so that instances never collide.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IpcConfig {
    /// Prefix of every shared-memory file (`/dev/shm/<prefix>…`).
    pub prefix: String,
    /// Directory for iceoryx2's node and service files.
    pub root_path: String,
    /// How the stop path (watchdog, and the arm bridge's stop thread) waits.
    pub wait_mode: WaitMode,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            prefix: "detangle_".into(),
            root_path: "/tmp/detangle/iceoryx2/".into(),
            wait_mode: WaitMode::Event,
        }
    }
}

/// The longest `root_path` and `prefix` together, in bytes. iceoryx2 binds
/// each event listener to a unix socket named `<root_path><prefix><id>.event`
/// with an id of up to 39 digits, and a socket name holds at most 107 bytes:
/// a longer root path fails only when a listener opens, and only for large ids.
pub const MAX_IPC_PATH_BYTES: usize = 107 - 39 - ".event".len();

impl IpcConfig {
    /// A private instance named `prefix`, its files in `/tmp/detangle/<prefix>/`:
    /// for a demo, a benchmark or a test that must not see any other
    /// instance. The root path is short on purpose, so it does not live in
    /// the run's own (possibly deep) directory: with a prefix of up to 23
    /// bytes it stays within [`MAX_IPC_PATH_BYTES`].
    pub fn private(prefix: &str) -> IpcConfig {
        IpcConfig {
            prefix: prefix.into(),
            root_path: format!("/tmp/detangle/{prefix}/"),
            ..IpcConfig::default()
        }
    }
}

/// How a process on the stop path waits for its next message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitMode {
    /// Sleep until an iceoryx2 event (or a deadline) wakes the process.
    Event,
    /// Poll without sleeping: lowest latency, for a core reserved with
    /// `isolcpus` on the robot PC; it burns that core.
    Spin,
}

/// The person being brushed and where their hair hangs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SessionConfig {
    /// The pain threshold F_T, newtons: no stroke may pull harder.
    pub pain_threshold_n: f64,
    /// Length of the hair section `l_0`, millimetres.
    pub hair_length_mm: f64,
    /// Machine Z of the hair's free end, millimetres.
    pub free_end_z_mm: f64,
    /// Strokes after which a session ends unfinished.
    pub max_strokes: u32,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            pain_threshold_n: 10.0,
            hair_length_mm: 200.0,
            free_end_z_mm: 20.0,
            max_strokes: 60,
        }
    }
}

/// The load cell on its serial line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// Serial device of the load-cell amplifier.
    pub port: String,
    /// Baud rate of that line.
    pub baud: u32,
    /// Unit of the numbers the board prints.
    pub unit: ForceUnit,
    /// Samples per second the board sends.
    pub rate_hz: f64,
    /// Largest force the load cell measures, newtons; beyond it a reading is invalid.
    pub range_n: f64,
    /// What the board sends for each sample.
    pub format: SensorFormat,
    /// For `csv`: the field holding the reading (in `unit`), counted from 1.
    pub csv_field: u32,
    /// For `csv`: the field holding the board's sample counter, counted
    /// from 1; 0 when the board sends none.
    pub csv_counter_field: u32,
    /// Calibration: the reading at no load, in the format's reading unit
    /// (counts for `counts` and `binary`, newtons for the others). Force is
    /// `scale * (reading - zero)`. Written by `detangle calibrate`.
    pub zero: f64,
    /// Calibration: newtons per count for `counts` and `binary`, a
    /// correction factor for the others (1 trusts the board). It may be
    /// negative: many boards count down under tension, and `detangle
    /// calibrate` measures the sign with a known pull. A wrong sign cannot
    /// hide a pull from the watchdog, which judges the force's size.
    pub scale: f64,
    /// Tare at the start of each session: the controller asks for it with
    /// the brush clear of the hair, and the sensor takes the mean reading as
    /// zero.
    pub tare_at_session_start: bool,
    /// Samples averaged by a tare.
    pub tare_samples: u32,
    /// A tare whose mean lies farther than this from the calibrated zero, or
    /// whose samples spread wider, is refused, newtons: something touches
    /// the brush, and taring it away would hide that much pull.
    pub tare_limit_n: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            port: "/tmp/detangle/loadcell".into(),
            baud: 115_200,
            unit: ForceUnit::Newtons,
            rate_hz: 1000.0,
            range_n: 50.0,
            format: SensorFormat::Number,
            csv_field: 1,
            csv_counter_field: 0,
            zero: 0.0,
            scale: 1.0,
            tare_at_session_start: true,
            tare_samples: 100,
            tare_limit_n: 0.5,
        }
    }
}

/// What a load-cell board sends for each sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SensorFormat {
    /// One number per line, in `sensor.unit`: `1.2345`.
    Number,
    /// One raw ADC reading per line, a signed 24-bit count as HX711-class
    /// boards print it: `-83412`. Needs the calibration.
    Counts,
    /// A value with its unit after a label: `w=1.52kg`, `Reading: 12.3 g`.
    /// A value without a unit is in `sensor.unit`.
    Labelled,
    /// One field of a comma-separated line (`sensor.csv_field`), in
    /// `sensor.unit`, with the board's counter in another field if it sends one.
    Csv,
    /// Frames of [`crate::wire::FRAME_LEN`] bytes with a sync word, a 16-bit
    /// counter, a 24-bit count and a CRC-8, for rates where text is too slow.
    /// Needs the calibration.
    Binary,
}

impl SensorFormat {
    /// True for formats that carry raw ADC counts, which only the
    /// calibration turns into newtons.
    pub fn is_counts(self) -> bool {
        matches!(self, SensorFormat::Counts | SensorFormat::Binary)
    }
}

/// What plays the arm's GRBL controller in the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RigArm {
    /// The rig's own model of GRBL 1.1, stepped in simulated time: fast,
    /// and checked against the firmware by the rig's differential test.
    #[serde(rename = "model")]
    Model,
    /// The real GRBL 1.1h firmware (grbl-sim, built from
    /// `../shared/peers/grbl-1.1h`), which the rig relays the line to and
    /// whose step trace moves the brush.
    #[serde(rename = "grbl-1.1h")]
    Grbl11h,
}

/// How the simulated board ends each text line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LineEnding {
    /// `\n`.
    Lf,
    /// `\r\n`, as Arduino's `println` sends.
    Crlf,
    /// A lone `\r`.
    Cr,
}

impl LineEnding {
    /// The bytes that end a line.
    pub fn as_str(self) -> &'static str {
        match self {
            LineEnding::Lf => "\n",
            LineEnding::Crlf => "\r\n",
            LineEnding::Cr => "\r",
        }
    }
}

/// Units a load-cell board may print its readings in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ForceUnit {
    /// Newtons.
    Newtons,
    /// Grams-force.
    Grams,
    /// Kilograms-force.
    Kilograms,
}

impl ForceUnit {
    /// Newtons per unit.
    pub fn newtons_per_unit(self) -> f64 {
        const G: f64 = 9.806_65;
        match self {
            ForceUnit::Newtons => 1.0,
            ForceUnit::Grams => G / 1000.0,
            ForceUnit::Kilograms => G,
        }
    }
}

/// Where the camera's frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FrameSourceKind {
    /// A synthetic wig of curl `camera.synthetic_curl` (no build or CI
    /// machine has a webcam).
    Synthetic,
    /// One image file, `camera.path`, measured once.
    File,
    /// Every image of the directory `camera.path`, in name order, one each
    /// `camera.period_s`; the last stays in use.
    Directory,
    /// A V4L2 webcam, `camera.path` (say `/dev/video0`), one frame each `camera.period_s`.
    Webcam,
}

/// Which part of the frame is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Roi {
    /// The whole frame.
    Full,
    /// The bounding box of the hair, found in each frame from where its
    /// gradients are.
    Auto,
    /// A fixed rectangle: `x`, `y`, `width`, `height` in pixels.
    Fixed {
        /// Left edge, pixels.
        x: u32,
        /// Top edge, pixels.
        y: u32,
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
    },
}

impl Roi {
    /// Reads `full`, `auto` or X11 geometry `WIDTHxHEIGHT+X+Y`.
    pub fn parse(text: &str) -> Option<Roi> {
        match text {
            "full" => return Some(Roi::Full),
            "auto" => return Some(Roi::Auto),
            _ => {}
        }
        let (size, offset) = text.split_once('+')?;
        let (width, height) = size.split_once('x')?;
        let (x, y) = offset.split_once('+')?;
        Some(Roi::Fixed {
            x: x.parse().ok()?,
            y: y.parse().ok()?,
            width: width.parse().ok()?,
            height: height.parse().ok()?,
        })
    }
}

impl fmt::Display for Roi {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Roi::Full => f.write_str("full"),
            Roi::Auto => f.write_str("auto"),
            Roi::Fixed {
                x,
                y,
                width,
                height,
            } => write!(f, "{width}x{height}+{x}+{y}"),
        }
    }
}

impl Serialize for Roi {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Roi {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Roi, D::Error> {
        let text = String::deserialize(deserializer)?;
        Roi::parse(&text).ok_or_else(|| {
            serde::de::Error::custom(format!(
                "camera.roi {text:?} is not \"full\", \"auto\" or WIDTHxHEIGHT+X+Y"
            ))
        })
    }
}

/// The camera: where its frames come from, what part it measures, and the
/// calibration from the raw gradient ratio to the curl `R/P`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Where frames come from.
    pub source: FrameSourceKind,
    /// The image file, the directory or the V4L2 device, as `source` says.
    pub path: String,
    /// Curl `R/P` of the synthetic wig rendered when `source` is `synthetic`.
    pub synthetic_curl: f64,
    /// Frame size asked of a webcam, pixels (it may give the nearest it has).
    pub width: u32,
    /// Frame height asked of a webcam, pixels.
    pub height: u32,
    /// Time between frames from a directory or a webcam, seconds.
    pub period_s: f64,
    /// The part of each frame measured.
    pub roi: Roi,
    /// Points (raw ratio `Σ|Gy|/Σ|Gx|`, curl `R/P`) of a monotone
    /// calibration, rising in both; between them it is linear, beyond them
    /// flat. Empty: the paper's `min(1, ratio)` is published as it is.
    pub calibration: Vec<[f64; 2]>,
}

/// The calibration `detangle vision-eval` fitted over its 165 synthetic
/// wigs (isotonic, then thinned): the raw ratio of an ideal helix seen from
/// the side is `4 R/P`; blur, noise, perspective and the crop bend it.
pub const DEFAULT_CALIBRATION: [[f64; 2]; 16] = [
    [0.1118, 0.0000],
    [0.4665, 0.1000],
    [0.8653, 0.2000],
    [1.2260, 0.3000],
    [1.5417, 0.4000],
    [1.7829, 0.5000],
    [1.9279, 0.5500],
    [1.9943, 0.6000],
    [2.1787, 0.7000],
    [2.2230, 0.7250],
    [2.3098, 0.7636],
    [2.3665, 0.8000],
    [2.4587, 0.8583],
    [2.5619, 0.9333],
    [2.5833, 0.9500],
    [2.8679, 1.0000],
];

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            source: FrameSourceKind::Synthetic,
            path: String::new(),
            synthetic_curl: WigLibrary::default()
                .get(DEFAULT_WIG)
                .map_or(0.0, Wig::curl_ratio),
            width: 640,
            height: 480,
            period_s: 1.0,
            roi: Roi::Auto,
            calibration: DEFAULT_CALIBRATION.to_vec(),
        }
    }
}

/// Algorithm 1's parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// Steepness `k` of the start-length sigmoid, eq. (3).
    pub k: f64,
    /// Centre `c` of the sigmoid, eq. (3).
    pub c: f64,
    /// Shortest stroke, as a fraction of the hair length.
    pub min_fraction: f64,
    /// Peak-force change below which full-length strokes count as done, newtons (eq. 4).
    pub finish_delta_n: f64,
    /// Brushing speed, millimetres per minute.
    pub feed_mm_per_min: f64,
    /// How far below the free end a stroke ends, millimetres.
    pub overshoot_mm: f64,
    /// Longest the controller waits for the arm to finish one motion, seconds.
    pub motion_timeout_s: f64,
    /// How long each lease on a motion lasts, milliseconds; the controller
    /// renews it four times per lease while the motion runs.
    pub lease_ms: f64,
    /// Longest the controller waits, after a STOP or a fault, for the
    /// watchdog to clear and the arm to be idle again, seconds.
    pub clear_timeout_s: f64,
    /// How each stroke's length is chosen. `adaptive` by default: with
    /// Algorithm 1 a stroke meets F_T now and then, and its pull rises past
    /// F_T while the arm brakes.
    pub strategy: Strategy,
    /// `adaptive`: the largest share of F_T a stroke's predicted peak may reach.
    pub adaptive_margin: f64,
    /// `adaptive`: the farthest a stroke may reach beyond the longest one
    /// already made, as a fraction of the hair length: the fit is not
    /// trusted far outside what it has seen.
    pub adaptive_reach: f64,
}

/// How the controller chooses each stroke's length; all three share the
/// finish test (eq. 4) and the STOP handling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Strategy {
    /// Algorithm 1 as the paper states it: the sigmoid's start, then the
    /// stroke update from each peak.
    Paper,
    /// The paper's baseline: a third, two thirds, then full length.
    Naive,
    /// detangle's own: learns online how this hair's peak force grows with
    /// stroke length and makes the longest stroke predicted to stay under
    /// `adaptive_margin · F_T`, falling back to `paper` while the fit is poor.
    Adaptive,
}

impl Strategy {
    /// Every strategy, in the order tables list them.
    pub const ALL: [Strategy; 3] = [Strategy::Paper, Strategy::Naive, Strategy::Adaptive];

    /// Its name in the configuration and in tables.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Paper => "paper",
            Strategy::Naive => "naive",
            Strategy::Adaptive => "adaptive",
        }
    }
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            k: 8.5,
            c: 0.5,
            min_fraction: 0.02,
            finish_delta_n: 0.4,
            feed_mm_per_min: 6000.0,
            overshoot_mm: 15.0,
            motion_timeout_s: 30.0,
            lease_ms: 100.0,
            clear_timeout_s: 10.0,
            strategy: Strategy::Adaptive,
            adaptive_margin: 0.4,
            adaptive_reach: 0.2,
        }
    }
}

/// How the arm bridge drives a GRBL controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmConfig {
    /// Serial device of the GRBL board.
    pub port: String,
    /// Baud rate of that line.
    pub baud: u32,
    /// The realtime byte sent on STOP.
    pub stop_action: StopAction,
    /// Feed rate for moves clear of the hair, millimetres per minute.
    pub travel_feed_mm_per_min: f64,
    /// Machine X at which the brush is in the hair (X = 0 is clear of it), millimetres.
    pub engage_x_mm: f64,
    /// Longest single jog of a stroke, millimetres.
    pub segment_mm: f64,
    /// A snagged brush, withdrawn while a STOP is latched, first backs up
    /// this far along the stroke (the way that slackens the hair),
    /// millimetres…
    pub withdraw_back_mm: f64,
    /// …then leaves the hair, both at this slow feed, millimetres per minute.
    pub withdraw_feed_mm_per_min: f64,
    /// How often the arm's status is polled, hertz.
    pub status_hz: f64,
    /// How long the watchdog's safety state may be missing before the arm
    /// bridge treats the watchdog as dead and stops, milliseconds.
    pub watchdog_timeout_ms: f64,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            port: "/tmp/detangle/arm".into(),
            baud: 115_200,
            stop_action: StopAction::FeedHold,
            travel_feed_mm_per_min: 15_000.0,
            engage_x_mm: 30.0,
            segment_mm: 5.0,
            withdraw_back_mm: 10.0,
            withdraw_feed_mm_per_min: 300.0,
            status_hz: 50.0,
            watchdog_timeout_ms: 50.0,
        }
    }
}

/// How GRBL is told to stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StopAction {
    /// `0x85`: cancels a running jog (decelerate, flush the planner); GRBL
    /// ignores it in any other state.
    JogCancel,
    /// `!`: cancels a running jog as `0x85` does; at rest GRBL holds, and a
    /// jog line that reaches it then waits instead of starting.
    FeedHold,
}

/// The floor of the automatic staleness bound, milliseconds.
///
/// Serial data reaches a process without real-time scheduling in bursts: on
/// a pseudo-terminal the kernel hands bytes over from a worker thread, and a
/// USB serial adapter delivers whole frames. Gaps of 4–6 ms were measured at
/// 1 kHz on an idle two-core machine, so a 3 ms bound would STOP sessions
/// for nothing. 20 ms is 2 mm of travel at the default brushing speed; a
/// robot PC with a reserved core can set `watchdog.stale_after_ms` lower.
pub const MIN_AUTO_STALE_MS: f64 = 20.0;

/// The independent stop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WatchdogConfig {
    /// Longest gap between valid samples before a STOP, milliseconds.
    /// 0: three sample periods of `sensor.rate_hz`, never less than
    /// [`MIN_AUTO_STALE_MS`].
    pub stale_after_ms: f64,
    /// How often the safety state is published even when nothing changes,
    /// hertz: it is the watchdog's heartbeat, which the arm bridge watches.
    pub publish_hz: f64,
    /// Largest allowed jump in the sensor's sequence numbers (1 = no sample
    /// may be lost); a larger one is an invalid sample.
    pub max_sequence_gap: u64,
    /// How often the watchdog checks that the sensor process is alive, milliseconds.
    pub sensor_check_ms: f64,
    /// A board whose counter stops advancing is frozen at once. Without a
    /// counter, readings that stay exactly the same this long, on a line
    /// noisy at its last printed digit, mean a stuck sensor, milliseconds…
    /// (On a quiet line, one that repeats its readings, equal readings
    /// prove nothing and are not judged: see the README's safety contract.)
    pub stuck_after_ms: f64,
    /// …and over at least this many samples, so that a slow line (10 Hz)
    /// is not called stuck for two equal readings.
    pub stuck_after_samples: u64,
    /// A STOP clears only once the force stayed below this share of F_T…
    pub release_fraction: f64,
    /// …for this long, milliseconds (at least [`MIN_RELEASE_DWELL_MS`]).
    pub release_dwell_ms: f64,
    /// During a withdrawal of a snagged brush, how far the pull may rise
    /// above the lowest seen since before the withdrawal is stopped, newtons:
    /// the load cell's noise and the friction of a brush that starts to
    /// move (0.3 N in the rig's hair, for a twitch of a few micrometres),
    /// not a pull.
    pub withdraw_rise_n: f64,
}

/// The shortest release dwell: a clear must rest on more than one calm
/// sample, and 50 ms is five samples at the paper's 100 Hz.
pub const MIN_RELEASE_DWELL_MS: f64 = 50.0;

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            stale_after_ms: 0.0,
            publish_hz: 100.0,
            max_sequence_gap: 16,
            sensor_check_ms: 10.0,
            stuck_after_ms: 100.0,
            stuck_after_samples: 5,
            release_fraction: 0.5,
            release_dwell_ms: 200.0,
            withdraw_rise_n: 0.5,
        }
    }
}

/// The simulated wig and hardware.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigConfig {
    /// Name of the wig in the library that hangs in the live rig.
    pub wig: String,
    /// What plays the arm's controller: the rig's model or the real firmware.
    pub arm: RigArm,
    /// Share of the removable link a stroke removes from the hair it passes.
    pub removal: f64,
    /// Standard deviation of the load cell's noise, newtons.
    pub noise_n: f64,
    /// Digits the simulated board prints after the decimal point in the
    /// number, CSV and labelled-newton formats, 0 to 6: a real HX711 board
    /// prints few, so that at rest its readings repeat exactly (labelled
    /// grams and kilograms keep their boards' fixed 2 and 5).
    pub decimals: u32,
    /// Seed of the noise, so a run is reproducible.
    pub seed: u64,
    /// Creep of the load cell's zero, newtons per second, as a bridge
    /// amplifier warming up shows; 0 for none.
    pub drift_n_per_s: f64,
    /// Acceleration of each arm axis, millimetres per second squared (GRBL `$120`…).
    pub accel_mm_per_s2: f64,
    /// Fastest feed the arm accepts, millimetres per minute (GRBL `$110`…).
    pub max_feed_mm_per_min: f64,
    /// Where the rig writes its record of arm positions and realtime bytes. Empty: none.
    pub record: String,
    /// How the simulated board ends its text lines.
    pub line_ending: LineEnding,
    /// The simulated board resets when its port is opened (DTR), as most
    /// Arduino-style boards do: the line in progress is cut, and its banner
    /// comes before the readings.
    pub reset_on_open: bool,
    /// The simulated ADC's count at no load.
    pub adc_zero_counts: f64,
    /// The simulated ADC's counts per newton.
    pub adc_counts_per_newton: f64,
}

impl Default for RigConfig {
    fn default() -> Self {
        Self {
            wig: DEFAULT_WIG.to_string(),
            arm: RigArm::Model,
            removal: 0.5,
            noise_n: 0.03,
            decimals: 4,
            seed: 1,
            drift_n_per_s: 0.0,
            accel_mm_per_s2: 2000.0,
            max_feed_mm_per_min: 20_000.0,
            record: String::new(),
            line_ending: LineEnding::Crlf,
            reset_on_open: true,
            adc_zero_counts: 8_000.0,
            adc_counts_per_newton: 42_000.0,
        }
    }
}

/// The wig the live rig brushes unless told otherwise: 200 mm of loose waves.
pub const DEFAULT_WIG: &str = "wavy-200";

/// One wig: a section of hair whose fibres are entwined double helices
/// (section II-A of the paper), with its true geometry, so that experiments
/// can compare what the method does with what the hair is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wig {
    /// What experiments and `rig.wig` call it.
    pub name: String,
    /// Pitch `P` of the helices, millimetres.
    pub pitch_mm: f64,
    /// Curl radius `R` of the helices, millimetres.
    pub radius_mm: f64,
    /// Length `l_0` of the section, millimetres.
    pub length_mm: f64,
    /// Knots: local link that takes several short strokes to work out.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub knots: Vec<Knot>,
}

impl Wig {
    /// The true curl ratio `R_C = R/P`, eq. (1).
    pub fn curl_ratio(&self) -> f64 {
        self.radius_mm / self.pitch_mm
    }

    /// The number of entanglements `q_0 = l_0/P`, eq. (2).
    pub fn entanglements(&self) -> f64 {
        self.length_mm / self.pitch_mm
    }
}

/// A knot in a wig.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Knot {
    /// Height above the free end, as a fraction of the length.
    pub at: f64,
    /// Its extra link, as the length of ordinary hair (a fraction of the
    /// wig) that carries as much.
    pub link: f64,
}

/// The library of wigs, straight to very curly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct WigLibrary(pub Vec<Wig>);

impl WigLibrary {
    /// The wig called `name`.
    pub fn get(&self, name: &str) -> Option<&Wig> {
        self.0.iter().find(|w| w.name == name)
    }

    /// Every wig, in the order the configuration lists them.
    pub fn iter(&self) -> std::slice::Iter<'_, Wig> {
        self.0.iter()
    }

    /// The names, for error messages and listings.
    pub fn names(&self) -> Vec<&str> {
        self.0.iter().map(|w| w.name.as_str()).collect()
    }
}

impl Default for WigLibrary {
    /// Eleven wigs from `R_C` 0.05 to 0.95 and 150 to 600 mm, four with knots.
    fn default() -> Self {
        let wig = |name: &str, pitch_mm, radius_mm, length_mm, knots: &[(f64, f64)]| Wig {
            name: name.to_string(),
            pitch_mm,
            radius_mm,
            length_mm,
            knots: knots.iter().map(|&(at, link)| Knot { at, link }).collect(),
        };
        WigLibrary(vec![
            wig("straight-500", 40.0, 2.0, 500.0, &[]),
            wig("straight-300", 30.0, 3.0, 300.0, &[]),
            wig(DEFAULT_WIG, 25.0, 3.0, 200.0, &[]),
            wig("wavy-knotted-350", 20.0, 4.0, 350.0, &[(0.55, 0.05)]),
            wig("loose-curl-450", 20.0, 6.0, 450.0, &[]),
            wig("curl-bob-150", 12.0, 4.8, 150.0, &[]),
            wig("curly-knotted-300", 14.0, 7.0, 300.0, &[(0.65, 0.03)]),
            wig("curly-600", 12.0, 7.2, 600.0, &[]),
            wig("tight-curl-250", 8.0, 5.6, 250.0, &[(0.2, 0.02)]),
            wig("coily-200", 6.0, 4.8, 200.0, &[]),
            wig("kinky-knotted-150", 5.0, 4.75, 150.0, &[(0.05, 0.01)]),
        ])
    }
}

/// Why a configuration could not be used.
#[derive(Debug)]
pub enum ConfigError {
    /// The file could not be read.
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The file is not valid TOML for this configuration (unknown key, wrong type…).
    Parse {
        /// The file, or `<string>`.
        origin: String,
        /// The parser's message, which names the key and line.
        message: String,
    },
    /// A value lies outside what is allowed.
    Invalid {
        /// `section.key`.
        key: String,
        /// The value as written.
        value: String,
        /// What would have been accepted.
        allowed: String,
    },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::Read { path, source } => {
                write!(f, "cannot read configuration {}: {source}", path.display())
            }
            ConfigError::Parse { origin, message } => {
                write!(f, "configuration {origin}: {}", message.trim_end())
            }
            ConfigError::Invalid {
                key,
                value,
                allowed,
            } => write!(f, "{key} = {value}: {allowed}"),
        }
    }
}

impl std::error::Error for ConfigError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ConfigError::Read { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl Config {
    /// Reads and checks a configuration file; `None` gives the built-in defaults.
    pub fn load(path: Option<&Path>) -> Result<Config, ConfigError> {
        let Some(path) = path else {
            return Ok(Config::default());
        };
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Config::parse(&text, &path.display().to_string())
    }

    /// Parses and checks configuration text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// The configuration as TOML, as a process started with it would read it.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("every configuration value has a TOML form")
    }

    /// The staleness bound the watchdog enforces, nanoseconds.
    pub fn stale_after_ns(&self) -> u64 {
        let ms = if self.watchdog.stale_after_ms > 0.0 {
            self.watchdog.stale_after_ms
        } else {
            (3000.0 / self.sensor.rate_hz).max(MIN_AUTO_STALE_MS)
        };
        (ms * 1e6) as u64
    }

    /// Checks every value against its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let ipc = &self.ipc;
        check_name("ipc.prefix", &ipc.prefix)?;
        check_absolute("ipc.root_path", &ipc.root_path)?;
        let ipc_path_bytes = ipc.root_path.len() + ipc.prefix.len();
        if ipc_path_bytes > MAX_IPC_PATH_BYTES {
            return Err(ConfigError::Invalid {
                key: "ipc.root_path".into(),
                value: format!(
                    "{:?} (with ipc.prefix {:?}: {ipc_path_bytes} bytes)",
                    ipc.root_path, ipc.prefix
                ),
                allowed: format!(
                    "at most {MAX_IPC_PATH_BYTES} bytes with ipc.prefix: iceoryx2 names unix sockets after them, and a socket name has at most 107 bytes"
                ),
            });
        }

        let s = &self.session;
        range("session.pain_threshold_n", s.pain_threshold_n, 0.5, 100.0)?;
        range("session.hair_length_mm", s.hair_length_mm, 20.0, 1500.0)?;
        range("session.free_end_z_mm", s.free_end_z_mm, 0.0, 1000.0)?;
        range("session.max_strokes", s.max_strokes as f64, 1.0, 1000.0)?;

        if self.recorder.dir.is_empty() {
            return Err(ConfigError::Invalid {
                key: "recorder.dir".into(),
                value: "\"\"".into(),
                allowed: "must name a folder for the session recordings".into(),
            });
        }
        range("recorder.flush_ms", self.recorder.flush_ms, 10.0, 60_000.0)?;

        let sensor = &self.sensor;
        check_path("sensor.port", &sensor.port)?;
        check_baud("sensor.baud", sensor.baud)?;
        range("sensor.rate_hz", sensor.rate_hz, 10.0, 2000.0)?;
        range("sensor.range_n", sensor.range_n, 1.0, 10_000.0)?;
        if sensor.format == SensorFormat::Binary {
            let bits_per_second = sensor.rate_hz * (crate::wire::FRAME_LEN * 10) as f64;
            if bits_per_second > f64::from(sensor.baud) {
                return Err(ConfigError::Invalid {
                    key: "sensor.baud".into(),
                    value: sensor.baud.to_string(),
                    allowed: format!(
                        "must carry {} binary frames a second (sensor.rate_hz), at least {bits_per_second} baud",
                        sensor.rate_hz
                    ),
                });
            }
        }
        range("sensor.csv_field", f64::from(sensor.csv_field), 1.0, 64.0)?;
        range(
            "sensor.csv_counter_field",
            f64::from(sensor.csv_counter_field),
            0.0,
            64.0,
        )?;
        if sensor.csv_counter_field == sensor.csv_field {
            return Err(ConfigError::Invalid {
                key: "sensor.csv_counter_field".into(),
                value: sensor.csv_counter_field.to_string(),
                allowed: "must differ from sensor.csv_field (or be 0 for none)".into(),
            });
        }
        range("sensor.zero", sensor.zero, -16_777_216.0, 16_777_216.0)?;
        range("sensor.scale", sensor.scale.abs(), 1e-9, 1000.0).map_err(|_| {
            ConfigError::Invalid {
                key: "sensor.scale".into(),
                value: sensor.scale.to_string(),
                allowed: "must be a number between 1e-9 and 1000 in size, either sign".into(),
            }
        })?;
        range(
            "sensor.tare_samples",
            f64::from(sensor.tare_samples),
            1.0,
            100_000.0,
        )?;
        range(
            "sensor.tare_limit_n",
            sensor.tare_limit_n,
            0.0,
            s.pain_threshold_n / 2.0,
        )?;
        if sensor.range_n <= s.pain_threshold_n {
            return Err(ConfigError::Invalid {
                key: "sensor.range_n".into(),
                value: sensor.range_n.to_string(),
                allowed: format!(
                    "must exceed session.pain_threshold_n ({}), or a painful pull could not be measured",
                    s.pain_threshold_n
                ),
            });
        }

        self.camera.check()?;

        let c = &self.controller;
        range("controller.k", c.k, 0.1, 100.0)?;
        range("controller.c", c.c, 0.0, 1.0)?;
        range("controller.min_fraction", c.min_fraction, 0.01, 0.5)?;
        range("controller.finish_delta_n", c.finish_delta_n, 0.01, 5.0)?;
        range("controller.adaptive_margin", c.adaptive_margin, 0.1, 0.95)?;
        range("controller.adaptive_reach", c.adaptive_reach, 0.05, 1.0)?;
        range(
            "controller.feed_mm_per_min",
            c.feed_mm_per_min,
            60.0,
            30_000.0,
        )?;
        range("controller.overshoot_mm", c.overshoot_mm, 0.0, 100.0)?;
        range(
            "controller.motion_timeout_s",
            c.motion_timeout_s,
            1.0,
            600.0,
        )?;
        if c.overshoot_mm > s.free_end_z_mm {
            return Err(ConfigError::Invalid {
                key: "controller.overshoot_mm".into(),
                value: c.overshoot_mm.to_string(),
                allowed: format!(
                    "must not exceed session.free_end_z_mm ({}), or strokes would end below machine zero",
                    s.free_end_z_mm
                ),
            });
        }

        let arm = &self.arm;
        check_path("arm.port", &arm.port)?;
        check_baud("arm.baud", arm.baud)?;
        range(
            "arm.travel_feed_mm_per_min",
            arm.travel_feed_mm_per_min,
            60.0,
            30_000.0,
        )?;
        range("arm.engage_x_mm", arm.engage_x_mm, 1.0, 200.0)?;
        range("arm.segment_mm", arm.segment_mm, 0.5, 50.0)?;
        range("arm.withdraw_back_mm", arm.withdraw_back_mm, 0.0, 100.0)?;
        range(
            "arm.withdraw_feed_mm_per_min",
            arm.withdraw_feed_mm_per_min,
            10.0,
            3000.0,
        )?;
        range("arm.status_hz", arm.status_hz, 5.0, 200.0)?;
        range(
            "arm.watchdog_timeout_ms",
            arm.watchdog_timeout_ms,
            5.0,
            5000.0,
        )?;

        let w = &self.watchdog;
        if w.stale_after_ms != 0.0 {
            range("watchdog.stale_after_ms", w.stale_after_ms, 2.0, 1000.0)?;
        }
        range("watchdog.publish_hz", w.publish_hz, 10.0, 1000.0)?;
        range(
            "watchdog.max_sequence_gap",
            w.max_sequence_gap as f64,
            1.0,
            1e6,
        )?;
        range("watchdog.sensor_check_ms", w.sensor_check_ms, 1.0, 1000.0)?;
        range("watchdog.stuck_after_ms", w.stuck_after_ms, 10.0, 10_000.0)?;
        range(
            "watchdog.stuck_after_samples",
            w.stuck_after_samples as f64,
            2.0,
            10_000.0,
        )?;
        range("watchdog.release_fraction", w.release_fraction, 0.05, 0.95)?;
        range(
            "watchdog.release_dwell_ms",
            w.release_dwell_ms,
            MIN_RELEASE_DWELL_MS,
            10_000.0,
        )?;
        range("watchdog.withdraw_rise_n", w.withdraw_rise_n, 0.01, 2.0)?;
        let period_ms = 1000.0 / w.publish_hz;
        if arm.watchdog_timeout_ms < 2.0 * period_ms {
            return Err(ConfigError::Invalid {
                key: "arm.watchdog_timeout_ms".into(),
                value: arm.watchdog_timeout_ms.to_string(),
                allowed: format!(
                    "must be at least two periods of watchdog.publish_hz ({} ms), or a live watchdog would look dead",
                    2.0 * period_ms
                ),
            });
        }

        let r = &self.rig;
        self.validate_wigs()?;
        self.validate_sections()?;
        range("rig.removal", r.removal, 0.01, 1.0)?;
        range("rig.noise_n", r.noise_n, 0.0, 2.0)?;
        range("rig.decimals", f64::from(r.decimals), 0.0, 6.0)?;
        range("rig.drift_n_per_s", r.drift_n_per_s, -1.0, 1.0)?;
        range(
            "rig.adc_counts_per_newton",
            r.adc_counts_per_newton,
            1.0,
            1e6,
        )?;
        let full_scale = crate::wire::ADC_FULL_SCALE as f64;
        let widest = r.adc_zero_counts.abs() + r.adc_counts_per_newton * self.sensor.range_n;
        if !r.adc_zero_counts.is_finite() || widest >= full_scale {
            return Err(ConfigError::Invalid {
                key: "rig.adc_zero_counts".into(),
                value: r.adc_zero_counts.to_string(),
                allowed: format!(
                    "with rig.adc_counts_per_newton over sensor.range_n, must stay within the 24-bit ADC's {full_scale} counts"
                ),
            });
        }
        range("rig.accel_mm_per_s2", r.accel_mm_per_s2, 10.0, 50_000.0)?;
        range(
            "rig.max_feed_mm_per_min",
            r.max_feed_mm_per_min,
            60.0,
            60_000.0,
        )?;
        for (key, feed) in [
            ("controller.feed_mm_per_min", c.feed_mm_per_min),
            ("arm.travel_feed_mm_per_min", arm.travel_feed_mm_per_min),
        ] {
            if feed > r.max_feed_mm_per_min {
                return Err(ConfigError::Invalid {
                    key: key.into(),
                    value: feed.to_string(),
                    allowed: format!(
                        "must not exceed rig.max_feed_mm_per_min ({})",
                        r.max_feed_mm_per_min
                    ),
                });
            }
        }
        Ok(())
    }
}

impl Config {
    /// The wig hanging in the live rig (`rig.wig`), which validation
    /// guarantees is in the library.
    pub fn wig(&self) -> &Wig {
        self.wigs
            .get(&self.rig.wig)
            .expect("validation checks that rig.wig names a wig of the library")
    }

    /// The sections the controller brushes, in order: those configured, or
    /// the one that `session.hair_length_mm` and `rig.wig` describe.
    pub fn sections(&self) -> Vec<Section> {
        if !self.sections.is_empty() {
            return self.sections.clone();
        }
        vec![Section {
            name: "hair".into(),
            y_mm: 0.0,
            length_mm: self.session.hair_length_mm,
            curl_ratio: None,
            wig: self.rig.wig.clone(),
        }]
    }

    fn validate_sections(&self) -> Result<(), ConfigError> {
        for (i, section) in self.sections.iter().enumerate() {
            let key = |field: &str| format!("sections[{i}].{field}");
            check_name(&key("name"), &section.name)?;
            range(&key("y_mm"), section.y_mm, 0.0, 1000.0)?;
            range(&key("length_mm"), section.length_mm, 20.0, 1500.0)?;
            if let Some(curl) = section.curl_ratio {
                range(&key("curl_ratio"), curl, 0.0, 1.0)?;
            }
            if self.sections[..i].iter().any(|s| s.name == section.name) {
                return invalid(
                    key("name"),
                    format!("{:?}", section.name),
                    "must differ from every other section's".into(),
                );
            }
            if let Some(near) = self.sections[..i]
                .iter()
                .find(|s| (s.y_mm - section.y_mm).abs() < SECTION_SPACING_MM)
            {
                return invalid(
                    key("y_mm"),
                    section.y_mm.to_string(),
                    format!(
                        "must be at least {SECTION_SPACING_MM} mm from section {:?} at {}",
                        near.name, near.y_mm
                    ),
                );
            }
            let Some(wig) = self.wigs.get(&section.wig) else {
                return invalid(
                    key("wig"),
                    format!("{:?}", section.wig),
                    format!(
                        "must name a wig of the library: {}",
                        self.wigs.names().join(", ")
                    ),
                );
            };
            if (wig.length_mm - section.length_mm).abs() > 1e-9 {
                return invalid(
                    key("length_mm"),
                    section.length_mm.to_string(),
                    format!(
                        "must be the length of its wig ({:?} is {} mm long)",
                        wig.name, wig.length_mm
                    ),
                );
            }
        }
        Ok(())
    }

    fn validate_wigs(&self) -> Result<(), ConfigError> {
        if self.wigs.0.is_empty() {
            return invalid(
                "wigs".into(),
                "[]".into(),
                "must list at least one wig".into(),
            );
        }
        for (i, wig) in self.wigs.iter().enumerate() {
            let key = |field: &str| format!("wigs[{i}] ({}).{field}", wig.name);
            // Names go into CSV files and plots unquoted.
            check_name(&format!("wigs[{i}].name"), &wig.name)?;
            if self.wigs.iter().filter(|w| w.name == wig.name).count() > 1 {
                return invalid(
                    format!("wigs[{i}].name"),
                    format!("{:?}", wig.name),
                    "must be a name no other wig has".into(),
                );
            }
            range(&key("pitch_mm"), wig.pitch_mm, 1.0, 200.0)?;
            range(&key("radius_mm"), wig.radius_mm, 0.0, wig.pitch_mm)?;
            range(&key("length_mm"), wig.length_mm, 50.0, 1000.0)?;
            for (j, knot) in wig.knots.iter().enumerate() {
                range(&key(&format!("knots[{j}].at")), knot.at, 0.0, 1.0)?;
                range(&key(&format!("knots[{j}].link")), knot.link, 0.0, 1.0)?;
            }
        }
        let Some(wig) = self.wigs.get(&self.rig.wig) else {
            return invalid(
                "rig.wig".into(),
                format!("{:?}", self.rig.wig),
                format!(
                    "must name a wig of the library: {}",
                    self.wigs.names().join(", ")
                ),
            );
        };
        if (wig.length_mm - self.session.hair_length_mm).abs() > 1e-9 {
            return invalid(
                "session.hair_length_mm".into(),
                self.session.hair_length_mm.to_string(),
                format!(
                    "must be the length of the wig in the rig (rig.wig = {:?} is {} mm long)",
                    wig.name, wig.length_mm
                ),
            );
        }
        Ok(())
    }
}

impl CameraConfig {
    /// Checks the camera's keys: a path where the source needs one, a frame
    /// size and period a webcam can give, a non-empty fixed crop, and a
    /// calibration that rises.
    fn check(&self) -> Result<(), ConfigError> {
        range("camera.synthetic_curl", self.synthetic_curl, 0.0, 1.0)?;
        if self.source != FrameSourceKind::Synthetic && self.path.is_empty() {
            return invalid(
                "camera.path".into(),
                "\"\"".into(),
                format!(
                    "must name the {} to read when camera.source is {:?}",
                    match self.source {
                        FrameSourceKind::File => "image file",
                        FrameSourceKind::Directory => "directory of images",
                        _ => "V4L2 device, such as /dev/video0,",
                    },
                    self.source
                ),
            );
        }
        range("camera.width", f64::from(self.width), 16.0, 7680.0)?;
        range("camera.height", f64::from(self.height), 16.0, 4320.0)?;
        range("camera.period_s", self.period_s, 0.01, 3600.0)?;
        if let Roi::Fixed { width, height, .. } = self.roi
            && (width == 0 || height == 0)
        {
            return invalid(
                "camera.roi".into(),
                self.roi.to_string(),
                "must be at least 1x1 pixels, or \"full\" or \"auto\"".into(),
            );
        }
        if self.calibration.len() == 1 {
            return invalid(
                "camera.calibration".into(),
                format!("{:?}", self.calibration),
                "must have at least two points (or none): one point maps every frame to the same curl".into(),
            );
        }
        for (i, pair) in self.calibration.windows(2).enumerate() {
            let rises = pair[1][0] > pair[0][0] && pair[1][1] >= pair[0][1];
            if !rises {
                return invalid(
                    format!("camera.calibration[{}]", i + 1),
                    format!("{:?}", pair[1]),
                    format!(
                        "must lie above and right of the point before it, {:?}: the calibration is monotone",
                        pair[0]
                    ),
                );
            }
        }
        for (i, [ratio, curl]) in self.calibration.iter().enumerate() {
            range(&format!("camera.calibration[{i}][0]"), *ratio, 0.0, 100.0)?;
            range(&format!("camera.calibration[{i}][1]"), *curl, 0.0, 1.0)?;
        }
        Ok(())
    }
}

/// The error for `key = value`, saying what is `allowed`.
fn invalid<T>(key: String, value: String, allowed: String) -> Result<T, ConfigError> {
    Err(ConfigError::Invalid {
        key,
        value,
        allowed,
    })
}

fn range(key: &str, value: f64, min: f64, max: f64) -> Result<(), ConfigError> {
    if value.is_finite() && (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            key: key.into(),
            value: value.to_string(),
            allowed: format!("must be between {min} and {max}"),
        })
    }
}

fn check_baud(key: &str, baud: u32) -> Result<(), ConfigError> {
    const ALLOWED: [u32; 10] = [
        9600, 19_200, 38_400, 57_600, 115_200, 230_400, 250_000, 460_800, 921_600, 1_000_000,
    ];
    if ALLOWED.contains(&baud) {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            key: key.into(),
            value: baud.to_string(),
            allowed: format!("must be one of {ALLOWED:?}"),
        })
    }
}

fn check_path(key: &str, path: &str) -> Result<(), ConfigError> {
    if path.is_empty() {
        Err(ConfigError::Invalid {
            key: key.into(),
            value: "\"\"".into(),
            allowed: "must name a serial device, such as /dev/ttyUSB0".into(),
        })
    } else {
        Ok(())
    }
}

fn check_absolute(key: &str, path: &str) -> Result<(), ConfigError> {
    if path.starts_with('/') && path.ends_with('/') {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            key: key.into(),
            value: format!("{path:?}"),
            allowed: "must be an absolute directory path ending in '/'".into(),
        })
    }
}

fn check_name(key: &str, name: &str) -> Result<(), ConfigError> {
    let allowed = |c: char| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.';
    if (1..=32).contains(&name.len()) && name.chars().all(allowed) {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            key: key.into(),
            value: format!("{name:?}"),
            allowed: "must be 1 to 32 characters of A-Z, a-z, 0-9, '_', '-' or '.'".into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wig_errors_name_the_wig_and_what_is_allowed() {
        let with = |change: fn(&mut Config)| {
            let mut config = Config::default();
            change(&mut config);
            config.validate().unwrap_err().to_string()
        };
        assert_eq!(
            with(|c| c.wigs.0[2].radius_mm = 30.0),
            "wigs[2] (wavy-200).radius_mm = 30: must be between 0 and 25"
        );
        assert!(
            with(|c| c.wigs.0[1].name = "a,b".into())
                .starts_with("wigs[1].name = \"a,b\": must be")
        );
        assert!(
            with(|c| c.wigs.0[1].name = "wavy-200".into())
                .starts_with("wigs[1].name = \"wavy-200\": must be a name no other wig has")
        );
        assert!(
            with(|c| c.rig.wig = "bald".into())
                .starts_with("rig.wig = \"bald\": must name a wig of the library: straight-500, ")
        );
        assert_eq!(
            with(|c| c.rig.wig = "straight-300".into())
                .split(" (")
                .next()
                .unwrap(),
            "session.hair_length_mm = 200: must be the length of the wig in the rig"
        );
        assert!(
            with(|c| c.wigs.0[3].knots[0].at = 1.5)
                .starts_with("wigs[3] (wavy-knotted-350).knots[0].at = 1.5")
        );
    }

    #[test]
    fn camera_errors_name_the_key_and_what_is_allowed() {
        let parse = |text: &str| Config::parse(text, "test").map_err(|e| e.to_string());
        assert_eq!(
            parse("[camera]\nsource = \"webcam\"\n").unwrap_err(),
            "camera.path = \"\": must name the V4L2 device, such as /dev/video0, to read when camera.source is Webcam"
        );
        assert_eq!(
            parse("[camera]\nroi = \"0x10+5+5\"\n").unwrap_err(),
            "camera.roi = 0x10+5+5: must be at least 1x1 pixels, or \"full\" or \"auto\""
        );
        let bad_roi = parse("[camera]\nroi = \"middle\"\n").unwrap_err();
        assert!(
            bad_roi.contains("\"full\", \"auto\" or WIDTHxHEIGHT+X+Y"),
            "{bad_roi}"
        );
        assert_eq!(
            parse("[camera]\ncalibration = [[0.5, 0.1], [0.4, 0.2]]\n").unwrap_err(),
            "camera.calibration[1] = [0.4, 0.2]: must lie above and right of the point before it, [0.5, 0.1]: the calibration is monotone"
        );
        assert!(
            parse("[camera]\ncalibration = [[0.5, 0.1], [0.6, 1.5]]\n")
                .unwrap_err()
                .starts_with("camera.calibration[1][1] = 1.5: must be between 0 and 1")
        );
        assert!(
            parse("[camera]\ncalibration = [[0.5, 0.1]]\n")
                .unwrap_err()
                .starts_with("camera.calibration = [[0.5, 0.1]]: must have at least two points")
        );
        assert!(
            parse("[camera]\nperiod_s = 0\n")
                .unwrap_err()
                .starts_with("camera.period_s = 0")
        );
    }

    #[test]
    fn a_roi_reads_back_as_it_prints() {
        for text in ["full", "auto", "320x200+10+20"] {
            assert_eq!(Roi::parse(text).unwrap().to_string(), text);
        }
        assert_eq!(
            Roi::parse("320x200+10+20"),
            Some(Roi::Fixed {
                x: 10,
                y: 20,
                width: 320,
                height: 200
            })
        );
        for bad in ["", "320x200", "320x200+10", "ax2+1+1", "3x2+1+-1"] {
            assert_eq!(Roi::parse(bad), None, "{bad}");
        }
    }

    #[test]
    fn empty_file_gives_the_defaults() {
        let config = Config::parse("", "test").unwrap();
        assert_eq!(config, Config::default());
    }

    #[test]
    fn the_shipped_configuration_is_the_defaults() {
        let text = include_str!("../../../deploy/detangle.toml");
        assert_eq!(
            Config::parse(text, "deploy/detangle.toml").unwrap(),
            Config::default()
        );
    }

    #[test]
    fn defaults_survive_a_round_trip() {
        let text = Config::default().to_toml();
        assert_eq!(Config::parse(&text, "test").unwrap(), Config::default());
    }

    #[test]
    fn a_release_dwell_below_its_floor_is_refused() {
        let err = Config::parse("[watchdog]\nrelease_dwell_ms = 0\n", "test").unwrap_err();
        assert_eq!(
            err.to_string(),
            "watchdog.release_dwell_ms = 0: must be between 50 and 10000"
        );
        let config = Config::parse("[watchdog]\nrelease_dwell_ms = 50\n", "test").unwrap();
        assert_eq!(config.watchdog.release_dwell_ms, MIN_RELEASE_DWELL_MS);
    }

    #[test]
    fn out_of_range_value_names_key_and_range() {
        let err = Config::parse("[arm]\nsegment_mm = 0\n", "test").unwrap_err();
        assert_eq!(
            err.to_string(),
            "arm.segment_mm = 0: must be between 0.5 and 50"
        );
    }

    #[test]
    fn a_quiet_board_printing_few_decimals_is_accepted_and_too_many_refused() {
        let config = Config::parse("[rig]\ndecimals = 2\nnoise_n = 0.002\n", "test").unwrap();
        assert_eq!((config.rig.decimals, config.rig.noise_n), (2, 0.002));
        let err = Config::parse("[rig]\ndecimals = 7\n", "test").unwrap_err();
        assert_eq!(err.to_string(), "rig.decimals = 7: must be between 0 and 6");
    }

    #[test]
    fn a_root_path_too_long_for_a_socket_name_is_refused() {
        let mut config = Config::default();
        config.ipc.root_path = format!("/{}/", "d".repeat(MAX_IPC_PATH_BYTES));
        let err = config.validate().unwrap_err().to_string();
        assert!(err.starts_with("ipc.root_path = "), "{err}");
        assert!(
            err.contains(&format!("at most {MAX_IPC_PATH_BYTES} bytes")),
            "{err}"
        );

        // A private instance with a prefix of up to 23 bytes fits.
        let config = Config {
            ipc: IpcConfig::private(&format!("{}_", "p".repeat(22))),
            ..Config::default()
        };
        config.validate().unwrap();
    }

    #[test]
    fn sections_are_checked_and_default_to_the_one_hair() {
        let config = Config::default();
        let one = config.sections();
        assert_eq!(one.len(), 1);
        assert_eq!(
            (one[0].length_mm, one[0].wig.as_str()),
            (200.0, DEFAULT_WIG)
        );
        let text = "[[sections]]\nname = \"left\"\ny_mm = 0.0\nlength_mm = 300.0\nwig = \"straight-300\"\n\
                    [[sections]]\nname = \"right\"\ny_mm = 20.0\nlength_mm = 200.0\ncurl_ratio = 0.4\nwig = \"wavy-200\"\n";
        let err = Config::parse(text, "test").unwrap_err().to_string();
        assert!(
            err.starts_with("sections[1].y_mm = 20: must be at least 40 mm"),
            "{err}"
        );
        let err = Config::parse(
            &text.replace("20.0", "90.0").replace("300.0", "310.0"),
            "test",
        )
        .unwrap_err()
        .to_string();
        assert!(err.starts_with("sections[0].length_mm = 310"), "{err}");
        let config = Config::parse(&text.replace("20.0", "90.0"), "test").unwrap();
        assert_eq!(config.sections()[1].curl_ratio, Some(0.4));
    }

    #[test]
    fn unknown_key_is_named() {
        let err = Config::parse("[arm]\nsegmnt_mm = 3\n", "test").unwrap_err();
        assert!(err.to_string().contains("segmnt_mm"), "{err}");
    }

    #[test]
    fn wrong_enum_value_lists_what_is_allowed() {
        let err = Config::parse("[arm]\nstop_action = \"brake\"\n", "test").unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("jog-cancel") && text.contains("feed-hold"),
            "{text}"
        );
    }

    #[test]
    fn nan_is_rejected() {
        let err = Config::parse("[session]\npain_threshold_n = nan\n", "test").unwrap_err();
        assert!(
            err.to_string()
                .starts_with("session.pain_threshold_n = NaN"),
            "{err}"
        );
    }

    #[test]
    fn sensor_range_must_cover_the_pain_threshold() {
        let err = Config::parse("[sensor]\nrange_n = 5\n", "test").unwrap_err();
        assert!(err.to_string().starts_with("sensor.range_n = 5"), "{err}");
    }

    #[test]
    fn staleness_defaults_to_three_periods_but_at_least_the_floor() {
        let mut config = Config::default();
        config.sensor.rate_hz = 10.0;
        assert_eq!(config.stale_after_ns(), 300_000_000);
        config.sensor.rate_hz = 2000.0;
        assert_eq!(config.stale_after_ns(), 20_000_000);
        config.watchdog.stale_after_ms = 50.0;
        assert_eq!(config.stale_after_ns(), 50_000_000);
    }

    #[test]
    fn the_watchdog_timeout_must_span_two_safety_periods() {
        let err = Config::parse("[arm]\nwatchdog_timeout_ms = 15\n", "test").unwrap_err();
        assert!(
            err.to_string()
                .starts_with("arm.watchdog_timeout_ms = 15: must be at least two periods"),
            "{err}"
        );
    }

    #[test]
    fn missing_file_is_named() {
        let err = Config::load(Some(Path::new("/nonexistent/detangle.toml"))).unwrap_err();
        assert!(
            err.to_string().contains("/nonexistent/detangle.toml"),
            "{err}"
        );
    }
}
