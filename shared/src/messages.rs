//! The messages that cross process boundaries.
//!
//! Every message is fixed-size `#[repr(C)]` plain data so that iceoryx2 can
//! hand it from one process to another without copying or serialising, and
//! each carries an explicit type name so that the same struct compiled into
//! two binaries is recognised as one type when a service is opened.
//! Every message starts with a [`Stamp`]: when it was made (machine-wide
//! monotonic clock) and its place in its publisher's sequence. Each also
//! serialises to JSON with a JSON Schema, which is how the session recorder
//! writes it into MCAP files any reader can open.
//!
//! Every type that crosses a process boundary is in this one file (about
//! 950 lines before its tests), on purpose: a field added to one message
//! changes the shared-memory layout of every process, so the types and
//! their versions are reviewed together.

use iceoryx2::prelude::*;
use schemars::JsonSchema;
use serde::Serialize;

use crate::clock;
use crate::config::Strategy;

/// When a message was made and where it stands in its publisher's sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.Stamp")]
pub struct Stamp {
    /// Monotonic clock, nanoseconds, when the message was made.
    pub timestamp_ns: u64,
    /// Counts up by one per message from the same publisher, starting at 1.
    pub sequence: u64,
}

/// Hands out stamps with consecutive sequence numbers for one publisher.
#[derive(Debug, Default)]
pub struct Stamper {
    sent: u64,
}

impl Stamper {
    /// Stamps the next message with the current time.
    pub fn stamp(&mut self) -> Stamp {
        self.stamp_at(clock::now_ns())
    }

    /// Stamps the next message with a time taken earlier, such as the moment
    /// a serial line was read.
    pub fn stamp_at(&mut self, timestamp_ns: u64) -> Stamp {
        self.sent += 1;
        Stamp {
            timestamp_ns,
            sequence: self.sent,
        }
    }

    /// How many stamps were handed out.
    pub fn sent(&self) -> u64 {
        self.sent
    }
}

/// One reading of the load cell in the brush, in newtons, pulling positive.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v2.ForceSample")]
pub struct ForceSample {
    /// Stamped on the host when the line was read.
    pub stamp: Stamp,
    /// Force along the brushing direction, newtons.
    pub force_n: f64,
    /// The board's own sample counter, where its format carries one (a CSV
    /// field, the binary frame's counter), else [`ForceSample::NO_COUNTER`]:
    /// a jump in it is a sample lost on the line, before the host saw it.
    pub device_counter: u64,
}

impl ForceSample {
    /// `device_counter` of a format without a counter.
    pub const NO_COUNTER: u64 = u64::MAX;

    /// A sample from a format without a device counter.
    pub fn new(stamp: Stamp, force_n: f64) -> ForceSample {
        ForceSample {
            stamp,
            force_n,
            device_counter: ForceSample::NO_COUNTER,
        }
    }
}

/// Every kind of input from the load-cell line that gives no sample. The
/// sensor counts each kind and publishes the counts in [`SensorHealth`], so a
/// flaky cable, a wrong baud rate or a misconfigured format shows up as a
/// number that grows, not as silence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.BadInput")]
pub enum BadInput {
    /// An empty line.
    Empty,
    /// Text before the first reading after the port opened: the tail of a
    /// line cut by the open, or the banner of a board that resets then.
    Banner,
    /// Bytes that are not UTF-8: noise, or a wrong baud rate.
    NotUtf8,
    /// Text that is no reading in the configured format.
    NotANumber,
    /// `nan`, `inf`, `ovf`, or an ADC count at full scale (saturated).
    NotFinite,
    /// A line longer than the bound, discarded to its end.
    Overlong,
    /// A CSV line without the configured field, or a labelled line without a value.
    MissingField,
    /// A labelled value whose unit is none the sensor knows.
    UnknownUnit,
    /// A binary frame whose CRC does not match.
    BadChecksum,
    /// Bytes between binary frames that belong to none.
    Unframed,
}

impl BadInput {
    /// Every kind, in the order of [`SensorHealth::rejected`].
    pub const ALL: [BadInput; 10] = [
        BadInput::Empty,
        BadInput::Banner,
        BadInput::NotUtf8,
        BadInput::NotANumber,
        BadInput::NotFinite,
        BadInput::Overlong,
        BadInput::MissingField,
        BadInput::UnknownUnit,
        BadInput::BadChecksum,
        BadInput::Unframed,
    ];

    /// Its index in [`SensorHealth::rejected`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// Its name in logs and tables.
    pub fn name(self) -> &'static str {
        match self {
            BadInput::Empty => "empty",
            BadInput::Banner => "banner",
            BadInput::NotUtf8 => "not-utf8",
            BadInput::NotANumber => "not-a-number",
            BadInput::NotFinite => "not-finite",
            BadInput::Overlong => "overlong",
            BadInput::MissingField => "missing-field",
            BadInput::UnknownUnit => "unknown-unit",
            BadInput::BadChecksum => "bad-checksum",
            BadInput::Unframed => "unframed",
        }
    }
}

/// Where the sensor stands with its device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.SensorLink")]
pub enum SensorLink {
    /// Not opened yet since the sensor started.
    Opening,
    /// Open and read.
    Open,
    /// It was open and went away (read error, hang-up); reopening with backoff.
    Vanished,
}

/// How the last tare went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v2.TareOutcome")]
pub enum TareOutcome {
    /// No tare was asked for yet.
    None,
    /// Collecting samples.
    Running,
    /// The zero was set from the samples.
    Done,
    /// Refused: the mean was farther from the calibrated zero than
    /// `sensor.tare_limit_n` (something presses on the brush); the zero stays.
    TooFar,
    /// Refused: the samples spread more than `sensor.tare_limit_n` (the brush
    /// moved or was touched); the zero stays.
    Unsteady,
    /// Refused: the device vanished before enough samples came.
    NoSamples,
    /// Refused: the arm was not at rest clear of the hair (see
    /// [`ArmState::clear_of_the_hair`]), or no arm state was known, so the
    /// reading may hold a pull that a tare would hide; the zero stays.
    ArmNotClear,
}

/// The sensor's account of its line, published a few times a second and
/// whenever the link changes.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v2.SensorHealth")]
pub struct SensorHealth {
    /// Stamped when published.
    pub stamp: Stamp,
    /// Where the sensor stands with its device.
    pub link: SensorLink,
    /// How many times the device was opened.
    pub opened: u32,
    /// Samples published since the sensor started.
    pub samples: u64,
    /// Inputs that gave no sample, by kind, indexed by [`BadInput::index`].
    pub rejected: [u64; 10],
    /// Samples the board counted that never arrived (jumps in the device counter).
    pub lost: u64,
    /// The zero in use, in the format's reading unit (see `sensor.zero`).
    pub zero: f64,
    /// The stamp time of the last tare request handled: unique across
    /// restarts of the requester, unlike its sequence.
    pub tare_request_ns: u64,
    /// How that tare went.
    pub tare: TareOutcome,
}

impl SensorHealth {
    /// Inputs of `kind` rejected so far.
    pub fn rejected(&self, kind: BadInput) -> u64 {
        self.rejected[kind.index()]
    }
}

/// Asks the sensor to take the current reading as zero, averaged over
/// `sensor.tare_samples` samples; the controller sends it at the start of a
/// session with the brush clear of the hair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.TareRequest")]
pub struct TareRequest {
    /// Stamped when sent; the sensor echoes the time in its health.
    pub stamp: Stamp,
}

/// A rectangle of pixels, used for the crop the curl ratio was taken from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.PixelRect")]
pub struct PixelRect {
    /// Left edge, pixels.
    pub x: u32,
    /// Top edge, pixels.
    pub y: u32,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

/// What comes with the pixels of a frame the camera measured: which
/// estimate it belongs to and its size. The payload is the grey image, row
/// by row, `width · height` bytes.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.FrameHeader")]
pub struct FrameHeader {
    /// The stamp of the [`CurlEstimate`] computed from this frame.
    pub estimate: Stamp,
    /// That estimate's curl.
    pub curl_ratio: f64,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

/// The camera's estimate of how curly the hair is (eq. 5), with what it was
/// computed from so that a recording can be checked afterwards.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.CurlEstimate")]
pub struct CurlEstimate {
    /// Stamped when the estimate was computed.
    pub stamp: Stamp,
    /// The curl: `camera.calibration` applied to `Σ|Gy| / Σ|Gx|` (an
    /// estimate of `R/P`), or without a calibration the paper's `R_C =
    /// min(1, Σ|Gy| / Σ|Gx|)`; 0 for straight hair, towards 1 for tight curls.
    pub curl_ratio: f64,
    /// Σ|Gx| over the crop.
    pub sum_abs_gx: f64,
    /// Σ|Gy| over the crop.
    pub sum_abs_gy: f64,
    /// Width of the whole image, pixels.
    pub image_width: u32,
    /// Height of the whole image, pixels.
    pub image_height: u32,
    /// The part of the image that was measured.
    pub crop: PixelRect,
}

/// What the controller asks the arm bridge to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.MotionKind")]
pub enum MotionKind {
    /// Travel clear of the hair to `start_z_mm`, engage, brush down to `end_z_mm`, disengage.
    Stroke,
    /// Disengage and travel to `start_z_mm`, touching no hair.
    Park,
    /// Disengage where the brush stands (after a STOP): heights are ignored.
    Retract,
}

/// One motion for the arm bridge; heights are machine Z in millimetres.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v2.StrokeCommand")]
pub struct StrokeCommand {
    /// Stamped when the controller sent it.
    pub stamp: Stamp,
    /// The controller's number for this motion; the arm reports it back.
    pub stroke: u32,
    /// Stroke or park.
    pub kind: MotionKind,
    /// Machine Y of the section, millimetres (ignored by a retract).
    pub y_mm: f64,
    /// Machine Z where the brush enters the hair, millimetres.
    pub start_z_mm: f64,
    /// Machine Z where the stroke ends, below the free end, millimetres.
    pub end_z_mm: f64,
    /// Brushing feed rate, millimetres per minute.
    pub feed_mm_per_min: f64,
}

/// Where the arm bridge is in carrying out the current motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.ArmPhase")]
pub enum ArmPhase {
    /// Not yet talking to the arm.
    Connecting,
    /// At rest; `stroke` is the last motion it completed (0 for none).
    Idle,
    /// Travelling clear of the hair to the start of `stroke`.
    Approaching,
    /// Brushing down through the hair.
    Stroking,
    /// Disengaging from the hair at the end of `stroke`.
    Retracting,
    /// Halted by a STOP; `stop_cause` says why. Motion is refused.
    Stopped,
    /// The arm refused or lost `stroke` (a GRBL `error:`/`ALARM:`, or the
    /// serial line went away); the motion was abandoned. With `alarm` set,
    /// the board is locked in that alarm and every motion is refused.
    Fault,
}

/// What the arm bridge reports about the arm.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v3.ArmState")]
pub struct ArmState {
    /// Stamped when the arm's status was read.
    pub stamp: Stamp,
    /// The motion the phase refers to.
    pub stroke: u32,
    /// Where the arm is in that motion.
    pub phase: ArmPhase,
    /// Machine Z of the brush, millimetres.
    pub z_mm: f64,
    /// Machine X of the brush (0 = clear of the hair), millimetres.
    pub x_mm: f64,
    /// Why the arm is stopped, when it is.
    pub stop_cause: StopCause,
    /// The GRBL alarm the board is locked in (`ALARM:n`, with the phase
    /// Fault), 0 for none: what ends a session with the alarm's meaning
    /// ([`crate::grbl::alarm_meaning`]), until someone unlocks the board by hand.
    pub alarm: u16,
}

impl ArmState {
    /// How near X = 0 (where a park leaves the brush) the brush must be to
    /// count as clear of the hair, millimetres.
    pub const CLEAR_X_MM: f64 = 0.5;

    /// True when the arm is at rest with the brush clear of the hair: the
    /// only state in which nothing pulls on the load cell, so the only one
    /// in which a tare may take the reading as zero.
    pub fn clear_of_the_hair(&self) -> bool {
        self.phase == ArmPhase::Idle && self.x_mm.abs() <= Self::CLEAR_X_MM
    }
}

/// Why a STOP was latched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v3.StopCause")]
pub enum StopCause {
    /// No STOP.
    None,
    /// A force sample reached the pain threshold F_T.
    ForceThreshold,
    /// No valid force sample arrived within the staleness bound.
    StaleSamples,
    /// A force sample was not a number, outside the sensor's range, or out
    /// of sequence (going backwards, or a gap larger than allowed).
    InvalidSample,
    /// The sensor process is gone (its iceoryx2 node is dead or missing).
    SensorGone,
    /// The load cell's line froze: the board's counter stopped advancing,
    /// or, on a line noisy at its last digit, the readings stopped changing
    /// (a frozen amplifier or firmware).
    StuckSensor,
    /// The watchdog has just started: it begins latched and, like any STOP,
    /// clears only on request once the force has been calm for the dwell time.
    Startup,
    /// Seen by the arm bridge: the watchdog's safety state stopped arriving,
    /// and a dead watchdog is a STOP.
    WatchdogSilent,
    /// Seen by the arm bridge: the controller's lease on the motion ran
    /// out, so the motion was cancelled (a controller that stops renewing
    /// may be dead).
    LeaseExpired,
    /// A withdrawal of the brush, allowed while latched, was ended: the pull
    /// rose while the brush was backed out of a snag.
    PullRose,
    /// The operator's emergency stop (`detangle stop`); only the operator's
    /// `detangle clear` clears it.
    OperatorStop,
    /// The arm's firmware raised an alarm (GRBL `ALARM:n`) and locked
    /// itself; it is unlocked by hand, and only the operator's `detangle
    /// clear` clears the STOP.
    ArmAlarm,
    /// The arm's own safety ended the motion: a Franka reflex (a
    /// collision threshold passed, commands lost); only the operator's
    /// `detangle clear` clears the STOP.
    ArmReflex,
    /// The arm's own force estimate and the load cell disagreed by more
    /// than `franka.disagreement_n`: one of them is lying; only the
    /// operator's `detangle clear` clears the STOP.
    SensorsDisagree,
}

impl StopCause {
    /// A short name for logs and tables.
    pub fn describe(self) -> &'static str {
        match self {
            StopCause::None => "none",
            StopCause::ForceThreshold => "force reached the pain threshold",
            StopCause::StaleSamples => "force samples stopped arriving",
            StopCause::InvalidSample => "invalid force sample",
            StopCause::SensorGone => "the sensor process is gone",
            StopCause::StuckSensor => {
                "the load cell froze (its counter or reading stopped changing)"
            }
            StopCause::Startup => "the watchdog has started and not yet been cleared",
            StopCause::WatchdogSilent => "the watchdog went silent",
            StopCause::LeaseExpired => "the controller's lease ran out",
            StopCause::PullRose => "the pull rose while the brush was withdrawn",
            StopCause::OperatorStop => "the operator's emergency stop",
            StopCause::ArmAlarm => "the arm's firmware raised an alarm",
            StopCause::ArmReflex => "the arm's own reflex stopped the motion",
            StopCause::SensorsDisagree => "the arm's force estimate and the load cell disagree",
        }
    }

    /// True for the causes a person must clear: the controller's clear
    /// requests are refused for them, and no session starts over them.
    pub fn operator_clears(self) -> bool {
        matches!(
            self,
            StopCause::OperatorStop
                | StopCause::ArmAlarm
                | StopCause::ArmReflex
                | StopCause::SensorsDisagree
        )
    }
}

/// The watchdog's verdict, published on every change and at a fixed rate so
/// that its absence is noticed.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v4.SafetyState")]
pub struct SafetyState {
    /// Stamped when the watchdog published it.
    pub stamp: Stamp,
    /// True while a STOP is latched.
    pub latched: bool,
    /// Why, when latched.
    pub cause: StopCause,
    /// The force of the sample that tripped the STOP, newtons (0 otherwise).
    pub force_n: f64,
    /// When that sample was read, so the stop latency can be measured.
    pub sample_timestamp_ns: u64,
    /// Sequence number of the last clear request answered (0 for none).
    pub clear_request: u64,
    /// Why that request was refused; [`ClearRefusal::None`] when it was granted.
    pub clear_refusal: ClearRefusal,
    /// While latched: the arm may withdraw a snagged brush (and nothing
    /// else), until this turns false again, which is a new STOP.
    pub withdraw_allowed: bool,
}

/// Why the watchdog refused to clear a STOP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v4.ClearRefusal")]
pub enum ClearRefusal {
    /// Not refused: the STOP was cleared (or there was nothing to answer).
    None,
    /// There was no STOP to clear.
    NotLatched,
    /// The force is at or above the release level.
    ForceTooHigh,
    /// The force has not yet stayed below the release level for the dwell time.
    DwellNotMet,
    /// Valid samples are not arriving.
    NoSamples,
    /// The sensor process is gone.
    SensorGone,
    /// The load cell's line froze and has shown no life since (its counter
    /// or its reading unchanged).
    SensorStuck,
    /// The STOP's cause is one a person clears ([`StopCause::operator_clears`])
    /// and the request did not come from the operator.
    OperatorClears,
    /// The watchdog has seen no sign of life from the load cell since it
    /// started (no counter advancing, no reading changing): a board frozen
    /// from power-up, or before a restart of the watchdog, looks calm.
    LoadCellUnproven,
    /// A withdrawal was stopped by a rising pull: no other is allowed, and
    /// only the operator's clear (`detangle clear`) ends the STOP, once a
    /// person has freed the brush and the pull is calm.
    WithdrawalStopped,
}

impl ClearRefusal {
    /// A sentence for logs and the operator.
    pub fn describe(self) -> &'static str {
        match self {
            ClearRefusal::None => "cleared",
            ClearRefusal::NotLatched => "no STOP is latched",
            ClearRefusal::ForceTooHigh => "the force is still above the release level",
            ClearRefusal::DwellNotMet => {
                "the force has not stayed below the release level for the dwell time"
            }
            ClearRefusal::NoSamples => "valid force samples are not arriving",
            ClearRefusal::SensorGone => "the sensor process is gone",
            ClearRefusal::SensorStuck => "the load cell froze and has not counted or changed since",
            ClearRefusal::OperatorClears => {
                "this STOP is cleared only by the operator (`detangle clear`)"
            }
            ClearRefusal::LoadCellUnproven => {
                "the load cell has shown no sign of life since the watchdog started (no counter advancing, no reading changing)"
            }
            ClearRefusal::WithdrawalStopped => {
                "a withdrawal was stopped by a rising pull: a person frees the brush, then the operator clears (`detangle clear`)"
            }
        }
    }
}

/// A request to the watchdog to clear its latched STOP. The answer comes in
/// the next [`SafetyState`], which names this request's sequence number.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v3.ClearRequest")]
pub struct ClearRequest {
    /// Stamped when sent; the sequence number identifies the request.
    pub stamp: Stamp,
    /// Who asks.
    pub requester: Role,
    /// Asks leave to withdraw a snagged brush while the STOP stays latched,
    /// instead of a clear; the answer is [`SafetyState::withdraw_allowed`].
    pub withdraw: bool,
}

/// A request to the watchdog to latch a STOP: the operator's emergency
/// stop, or the arm bridge's report that its firmware raised an alarm or
/// its robot a reflex.
/// Whoever sends one rings [`crate::ipc::REQUEST_EVENT`] after it, so that
/// the watchdog acts on it at once rather than at its next sample.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.StopRequest")]
pub struct StopRequest {
    /// Stamped when sent: the stop latency is measured from here.
    pub stamp: Stamp,
    /// Who asks.
    pub requester: Role,
    /// The cause to latch: [`StopCause::OperatorStop`],
    /// [`StopCause::ArmAlarm`] or [`StopCause::ArmReflex`]; the watchdog
    /// latches any other as the operator's stop.
    pub cause: StopCause,
}

/// The controller's permission for the arm to go on with `stroke` until
/// `valid_until_ns`: if the controller stops renewing it (it died or hung),
/// the arm bridge cancels the motion when it runs out.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.Lease")]
pub struct Lease {
    /// Stamped when granted.
    pub stamp: Stamp,
    /// The motion the lease covers.
    pub stroke: u32,
    /// Monotonic nanoseconds until which the motion may go on.
    pub valid_until_ns: u64,
}

/// The arm bridge's account of one STOP it carried out, with the times
/// along the stop path so that its latency can be measured and recorded.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v2.StopReport")]
pub struct StopReport {
    /// Stamped when published.
    pub stamp: Stamp,
    /// Why the arm was stopped.
    pub cause: StopCause,
    /// When the sensor read the sample that tripped the STOP (or when the
    /// staleness bound ran out), monotonic nanoseconds.
    pub trigger_ns: u64,
    /// When the watchdog published the STOP.
    pub latched_ns: u64,
    /// When the arm bridge's stop thread received it (for a silent
    /// watchdog, when it noticed the silence): splits the second hop into
    /// delivery and what the bridge does before the byte goes out.
    pub received_ns: u64,
    /// When the arm bridge wrote the stop byte to the arm.
    pub written_ns: u64,
    /// The byte written: `0x85` (jog cancel) or `!` (feed hold); 0 for a
    /// Franka FR3, stopped by libfranka's `StopMove`.
    pub stop_byte: u8,
}

/// What the simulated rig should do wrong on its load-cell line, for fault
/// injection and the latency benchmark. Real hardware never listens to this.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v5.LineFault")]
pub enum LineFault {
    /// One sample of `force_n` (above F_T to trip a STOP).
    Spike,
    /// The reading freezes at its current value for the duration.
    Stuck,
    /// Nothing is sent for the duration.
    Silence,
    /// Lines of junk no parser accepts are sent instead of readings for the duration.
    Garbage,
    /// The device goes away for the duration, as a USB cable pulled out:
    /// its terminal closes (readers see a hang-up) and its path vanishes,
    /// then a new terminal appears at the same path.
    Unplug,
    /// Each sample is replaced by one input of the kind `bad_input`, in the
    /// configured format, for the duration.
    Malformed,
    /// A mass rests on the brush from now on, pulling `force_n`; 0 lifts it
    /// (for `detangle calibrate`, which asks for a known mass).
    Load,
    /// The next time the brush comes to rest in the hair, it stays caught
    /// there pulling `force_n`; the pull falls as the brush backs up out of
    /// the tangle and rises if it goes further down; leaving the hair in X
    /// frees it. For the system tests that withdraw a brush stopped in a
    /// tangle, which a hair model whose resting brush pulls nothing never
    /// asks of them.
    Snag,
    /// Not a fault: the rig takes its wig down and hangs the library's
    /// `wig`-th, freshly tangled (`detangle session start --wig NAME`, as a
    /// person would hang a wig on the real rig's mount).
    HangWig,
    /// Not the load cell's: the arm's limit pin changes once, as noise on a
    /// limit line or a switch knocked does; with hard limits on (`$21=1`)
    /// the rig's model of GRBL raises `ALARM:1`. grbl-sim has no switches
    /// and ignores it.
    LimitSwitch,
    /// The board goes on counting but its reading freezes for the
    /// duration: each sample repeats the last value, with a fresh counter
    /// and clock, as a non-blocking HX711 loop reprints its cached value
    /// when the chip stops converting (or a bridge wire breaks).
    FrozenReading,
    /// The next time the brush moves in X while in the hair, a lock of
    /// hair hooks on its tines where it is: from then on each millimetre
    /// of X travel away from there stretches the lock, anchored at its
    /// root, and pulls `force_n` newtons harder (N/mm), whichever way the
    /// brush goes; Z travel slides the tines along the lock and changes
    /// nothing. It lets go only when the brush comes back to where it
    /// hooked. For the system tests of the motions that sweep X through
    /// the hair (docs/rig.md).
    Hook,
}

/// A fault for the rig to inject now.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v6.RigCommand")]
pub struct RigCommand {
    /// Stamped when sent.
    pub stamp: Stamp,
    /// Which fault.
    pub fault: LineFault,
    /// The spike's, the load's or the snag's force, newtons (a hook's
    /// stiffness, newtons per millimetre).
    pub force_n: f64,
    /// How long a stuck value, silence, garbage, unplug, malformed input or
    /// frozen reading lasts, milliseconds.
    pub duration_ms: u32,
    /// The kind of input a `Malformed` fault sends.
    pub bad_input: BadInput,
    /// The wig a `HangWig` hangs: its place in the configuration's library.
    pub wig: u32,
}

/// Which process a heartbeat comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v2.Role")]
pub enum Role {
    /// The load-cell reader.
    Sensor,
    /// The curl estimator.
    Camera,
    /// Algorithm 1.
    Controller,
    /// The arm bridge.
    Arm,
    /// The independent stop.
    Watchdog,
    /// The simulated hardware.
    Rig,
    /// The session recorder.
    Recorder,
    /// The live view for Foxglove; not on the stop path, and not started
    /// by the demo unless asked (see [`Role::ALL`]).
    Live,
    /// A person, through the operator's commands (`detangle session`,
    /// `detangle stop`, `detangle clear`); no process has this role.
    Operator,
}

impl Role {
    /// Every role, in the order the demo starts them: the recorder first,
    /// so that it sees everything the others publish.
    pub const ALL: [Role; 7] = [
        Role::Recorder,
        Role::Rig,
        Role::Watchdog,
        Role::Sensor,
        Role::Arm,
        Role::Camera,
        Role::Controller,
    ];

    /// The process's name, which is also its binary's suffix.
    pub fn name(self) -> &'static str {
        match self {
            Role::Sensor => "sensor",
            Role::Camera => "camera",
            Role::Controller => "controller",
            Role::Arm => "arm",
            Role::Watchdog => "watchdog",
            Role::Rig => "rig",
            Role::Recorder => "recorder",
            Role::Live => "live",
            Role::Operator => "operator",
        }
    }
}

/// "I am alive and my channels are open", sent by every process at a fixed rate.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v2.Heartbeat")]
pub struct Heartbeat {
    /// Stamped when sent.
    pub stamp: Stamp,
    /// Who sent it.
    pub role: Role,
    /// The sender's process id, to tell a restarted process from its predecessor.
    pub pid: u32,
}

/// How a brushing session stands after a stroke.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v2.SessionOutcome")]
pub enum SessionOutcome {
    /// More strokes follow.
    Brushing,
    /// The finish test of eq. (4) holds.
    Finished,
    /// The configured stroke limit was reached before the finish test held.
    StrokeLimit,
    /// A STOP latched and brushing cannot go on.
    Stopped,
    /// The arm stopped answering or refused a motion.
    ArmFault,
    /// The operator ended it (`detangle session stop`) after a stroke.
    OperatorStopped,
}

impl SessionOutcome {
    /// A sentence for the operator.
    pub fn describe(self) -> &'static str {
        match self {
            SessionOutcome::Brushing => "brushing",
            SessionOutcome::Finished => {
                "finished: full-length strokes no longer change the peak force"
            }
            SessionOutcome::StrokeLimit => "not finished: the stroke limit was reached",
            SessionOutcome::Stopped => "not finished: the watchdog latched a STOP",
            SessionOutcome::ArmFault => "not finished: the arm did not complete a motion",
            SessionOutcome::OperatorStopped => "not finished: stopped by the operator",
        }
    }
}

/// The controller's account of one completed stroke.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v3.StrokeReport")]
pub struct StrokeReport {
    /// Stamped when the stroke ended.
    pub stamp: Stamp,
    /// Stroke number, from 1, counted over the whole session.
    pub stroke: u32,
    /// Which section of the head, from 0 (see `Config::sections`).
    pub section: u32,
    /// True on the stroke that finished its section (the finish test held,
    /// or the stroke limit ended it); the session goes on with the next.
    pub section_done: bool,
    /// Start height as a fraction of the hair length, measured up from the free end.
    pub start_fraction: f64,
    /// The largest force seen during the stroke, newtons.
    pub peak_force_n: f64,
    /// True when a STOP cut the stroke short.
    pub stopped: bool,
    /// The start fraction Algorithm 1 chose for the next stroke.
    pub next_fraction: f64,
    /// Nanoseconds since the session's first stroke began.
    pub session_elapsed_ns: u64,
    /// Whether the session goes on.
    pub outcome: SessionOutcome,
    /// The STOP cause when `stopped`.
    pub stop_cause: StopCause,
}

/// What the operator asks of the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.SessionAction")]
pub enum SessionAction {
    /// Start a session (refused while one runs, a process is not ready or
    /// a STOP is latched).
    Start,
    /// End the running session after its current stroke, and park.
    Stop,
}

/// The operator's request to start or end a session (`detangle session
/// start`, `detangle session stop`). Nothing moves but on one: every
/// process starts at rest. The answer is the next [`SessionState`] that
/// names this request's sequence number.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.SessionRequest")]
pub struct SessionRequest {
    /// Stamped when sent; the sequence number identifies the request.
    pub stamp: Stamp,
    /// Start or stop.
    pub action: SessionAction,
    /// The hair's length for this session, millimetres (a start's only).
    pub hair_length_mm: f64,
    /// The strategy for this session (a start's only).
    pub strategy: Strategy,
}

/// Where the controller stands between sessions and in one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.SessionPhase")]
pub enum SessionPhase {
    /// No session runs; the arm is at rest and waits for a start.
    Idle,
    /// A session is brushing.
    Running,
    /// The operator asked the session to stop: it ends after the current
    /// stroke and parks.
    Stopping,
}

/// Why the controller refused a session request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.SessionRefusal")]
pub enum SessionRefusal {
    /// Not refused (or nothing to answer).
    None,
    /// A process is not ready: [`SessionState::not_ready`] names it.
    NotReady,
    /// A STOP is latched: [`SessionState::latched_cause`] gives its cause.
    Latched,
    /// A session is already running.
    AlreadyRunning,
    /// A stop was asked with no session running.
    NotRunning,
    /// The hair length is outside what the controller takes.
    BadHairLength,
}

impl SessionRefusal {
    /// A sentence for the operator.
    pub fn describe(self) -> &'static str {
        match self {
            SessionRefusal::None => "accepted",
            SessionRefusal::NotReady => "a process is not ready",
            SessionRefusal::Latched => "a STOP is latched",
            SessionRefusal::AlreadyRunning => "a session is already running",
            SessionRefusal::NotRunning => "no session is running",
            SessionRefusal::BadHairLength => "the hair length is out of range",
        }
    }
}

/// The controller's account of the sessions: the running one, or the last
/// one and how it ended; and its answer to the last request. Published on
/// every change and once a second, with history 1 so a late reader (the
/// operator's commands, the recorder) gets the current state.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, JsonSchema)]
#[repr(C)]
#[type_name("detangle.v1.SessionState")]
pub struct SessionState {
    /// Stamped when published.
    pub stamp: Stamp,
    /// The running or last session's id (0 before the first): its start in
    /// milliseconds since the Unix epoch, which names its recording.
    pub session_id: u64,
    /// Idle, running or stopping.
    pub phase: SessionPhase,
    /// How the session stands: [`SessionOutcome::Brushing`] while it runs,
    /// then how it ended.
    pub outcome: SessionOutcome,
    /// The running or last session's hair length, millimetres.
    pub hair_length_mm: f64,
    /// The running or last session's strategy.
    pub strategy: Strategy,
    /// Strokes so far in the running or last session.
    pub strokes: u32,
    /// Sequence number of the last request answered (0 for none).
    pub request: u64,
    /// Why that request was refused; [`SessionRefusal::None`] when accepted.
    pub refusal: SessionRefusal,
    /// With [`SessionRefusal::NotReady`]: which process.
    pub not_ready: Role,
    /// With [`SessionRefusal::Latched`]: the STOP's cause.
    pub latched_cause: StopCause,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamper_counts_from_one() {
        let mut stamper = Stamper::default();
        let a = stamper.stamp_at(5);
        let b = stamper.stamp();
        assert_eq!((a.sequence, a.timestamp_ns), (1, 5));
        assert_eq!(b.sequence, 2);
    }

    #[test]
    fn type_names_are_explicit() {
        // SAFETY: type_name only returns the literal from the attribute.
        let name = unsafe { <ForceSample as ZeroCopySend>::type_name() };
        assert_eq!(name, "detangle.v2.ForceSample");
    }
}
