//! GRBL 1.1h's error codes (`report.h`, `doc/csv/error_codes_en_US.csv`),
//! as the model answers `error:N` to a rejected line.

/// Why a line was rejected; the number is GRBL's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GrblError {
    /// A word did not start with a letter (`error:1`).
    ExpectedCommandLetter = 1,
    /// A number was missing or could not be read (`error:2`).
    BadNumberFormat = 2,
    /// A `$` statement that GRBL does not know, or a malformed one (`error:3`).
    InvalidStatement = 3,
    /// A negative value where a positive one is needed (`error:4`).
    NegativeValue = 4,
    /// Homing (`$H`) while it is disabled by `$22=0` (`error:5`).
    SettingDisabled = 5,
    /// A step pulse (`$0`) shorter than 3 µs (`error:6`).
    StepPulseMin = 6,
    /// A `$` command the current state does not allow (`error:8`).
    IdleError = 8,
    /// G-code while in alarm or jogging (`error:9`).
    SystemGcLock = 9,
    /// Soft limits (`$20=1`) without homing (`$22=1`) (`error:10`).
    SoftLimitError = 10,
    /// The line was longer than GRBL's 80-character line buffer (`error:11`).
    Overflow = 11,
    /// A jog target lies outside the machine's travel with soft limits on (`error:15`).
    TravelExceeded = 15,
    /// A jog with a word or command a jog may not carry (`error:16`).
    InvalidJogCommand = 16,
    /// A g-code command or word GRBL does not support, or one the model does not run (`error:20`).
    UnsupportedCommand = 20,
    /// Two commands of one modal group in a line, e.g. G90 and G91 (`error:21`).
    ModalGroupViolation = 21,
    /// No feed rate: a jog without F, or a feed motion with F0 (`error:22`).
    UndefinedFeedRate = 22,
    /// A G or M command that needs an integer value, e.g. G10.5 (`error:23`).
    CommandValueNotInteger = 23,
    /// Two commands in a line that both use the axis words (`error:24`).
    AxisCommandConflict = 24,
    /// The same word twice in a line (`error:25`).
    WordRepeated = 25,
    /// A command that needs axis words got none (`error:26`).
    NoAxisWords = 26,
    /// A line number above 10,000,000 (`error:27`).
    InvalidLineNumber = 27,
    /// A command lacks a value word it needs, e.g. G4 without P (`error:28`).
    ValueWordMissing = 28,
    /// A coordinate system beyond G59 (`error:29`).
    UnsupportedCoordSys = 29,
    /// G53 with a motion mode other than G0 or G1 (`error:30`).
    G53InvalidMotionMode = 30,
    /// Axis words with G80 (`error:31`).
    AxisWordsExist = 31,
    /// An arc without axis words in its plane (`error:32`).
    NoAxisWordsInPlane = 32,
    /// An arc or probe target that cannot be reached (`error:33`).
    InvalidTarget = 33,
    /// An arc radius too small for its chord (`error:34`).
    ArcRadiusError = 34,
    /// An arc without offsets in its plane (`error:35`).
    NoOffsetsInPlane = 35,
    /// Words a command does not use, e.g. S in a jog (`error:36`).
    UnusedWords = 36,
    /// G43.1 with an axis other than Z (`error:37`).
    G43DynamicAxisError = 37,
    /// A tool number above 255 (`error:38`).
    MaxValueExceeded = 38,
}

impl GrblError {
    /// GRBL's reply for this error.
    pub fn reply(self) -> String {
        format!("error:{}\r\n", self as u8)
    }
}
