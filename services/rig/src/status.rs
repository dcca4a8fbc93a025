//! GRBL 1.1's error codes, as the rig answers `error:N` to a rejected line.

/// Why a line was rejected; the number is GRBL's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GrblError {
    /// A word did not start with a letter (`error:1`).
    ExpectedCommandLetter = 1,
    /// A word's number could not be read (`error:2`).
    BadNumberFormat = 2,
    /// A `$` statement that is not supported (`error:3`).
    InvalidStatement = 3,
    /// A setting got a negative or zero value where it needs a positive one (`error:4`).
    NegativeValue = 4,
    /// A `$` command that needs Idle (or Jog) arrived in another state (`error:8`).
    IdleError = 8,
    /// The line was longer than GRBL's 80-character line buffer (`error:11`).
    Overflow = 11,
    /// A jog target lies outside the machine's travel (`error:15`).
    TravelExceeded = 15,
    /// A jog lacks F or an axis word, or carries a word a jog may not (`error:16`).
    InvalidJogCommand = 16,
    /// A g-code command the simulated controller does not run (`error:20`).
    UnsupportedCommand = 20,
    /// Two commands of one modal group in a line, e.g. G90 and G91 (`error:21`).
    ModalGroupViolation = 21,
    /// The same word twice in a line (`error:25`).
    WordRepeated = 25,
}

impl GrblError {
    /// GRBL's reply for this error.
    pub fn reply(self) -> String {
        format!("error:{}\r\n", self as u8)
    }
}
