//! GRBL 1.1h's g-code parser (`gcode.c`, `gc_execute_line`) for what the
//! model runs: the `$J=` jog line, checked word by word and command by
//! command in the firmware's order, so that a bad line gets the error code
//! the firmware gives it; and the word check (its step 2) of other g-code
//! lines, which the model does not run.
//!
//! The parser's modal state never changes in the model (it runs no g-code,
//! and a jog leaves the modes alone), so a jog starts from GRBL's power-up
//! modes: G90, G21, G17, G54, with no offsets.

use crate::motion::Vec3;
use crate::status::GrblError;

/// Millimetres per inch, for `G20`.
const MM_PER_INCH: f64 = 25.4;
/// The highest line number (`N`) GRBL accepts.
const MAX_LINE_NUMBER: f64 = 10_000_000.0;
/// The highest tool number (`T`) GRBL accepts.
const MAX_TOOL_NUMBER: f32 = 255.0;
/// Coordinate systems G54 to G59.
const N_COORDINATE_SYSTEM: u8 = 6;
/// Significant digits `read_float` keeps.
const MAX_INT_DIGITS: u8 = 8;

/// Modal groups (`gcode.h`), as bit positions of the commands seen.
const GROUP_G0: u16 = 1 << 0; // non-modal: G4 G10 G28 G30 G53 G92
const GROUP_G1: u16 = 1 << 1; // motion: G0 G1 G2 G3 G38.x G80
const GROUP_G2: u16 = 1 << 2; // plane: G17 G18 G19
const GROUP_G3: u16 = 1 << 3; // distance: G90 G91
const GROUP_G4: u16 = 1 << 4; // arc distance: G91.1
const GROUP_G5: u16 = 1 << 5; // feed rate mode: G93 G94
const GROUP_G6: u16 = 1 << 6; // units: G20 G21
const GROUP_G7: u16 = 1 << 7; // cutter compensation: G40
const GROUP_G8: u16 = 1 << 8; // tool length offset: G43.1 G49
const GROUP_G12: u16 = 1 << 9; // coordinate system: G54-G59
const GROUP_G13: u16 = 1 << 10; // path control: G61
const GROUP_M4: u16 = 1 << 11; // program flow: M0 M1 M2 M30
const GROUP_M7: u16 = 1 << 12; // spindle: M3 M4 M5
const GROUP_M8: u16 = 1 << 13; // coolant: M8 M9

/// Value words, as bit positions of the words seen.
const WORD_F: u16 = 1 << 0;
const WORD_I: u16 = 1 << 1;
const WORD_J: u16 = 1 << 2;
const WORD_K: u16 = 1 << 3;
const WORD_L: u16 = 1 << 4;
const WORD_N: u16 = 1 << 5;
const WORD_P: u16 = 1 << 6;
const WORD_R: u16 = 1 << 7;
const WORD_S: u16 = 1 << 8;
const WORD_T: u16 = 1 << 9;
const WORD_X: u16 = 1 << 10;
const WORD_Y: u16 = 1 << 11;
const WORD_Z: u16 = 1 << 12;

/// Non-modal commands (`gcode.h`).
const NON_MODAL_NONE: u8 = 0;
const NON_MODAL_DWELL: u8 = 4;
const NON_MODAL_SET_COORDINATE_DATA: u8 = 10;
const NON_MODAL_GO_HOME_0: u8 = 28;
const NON_MODAL_GO_HOME_1: u8 = 30;
const NON_MODAL_ABSOLUTE_OVERRIDE: u8 = 53;
const NON_MODAL_SET_COORDINATE_OFFSET: u8 = 92;

/// Motion modes (`gcode.h`).
const MOTION_SEEK: u8 = 0;
const MOTION_LINEAR: u8 = 1;
const MOTION_CW_ARC: u8 = 2;
const MOTION_CCW_ARC: u8 = 3;
const MOTION_PROBE_TOWARD: u8 = 140;
const MOTION_NONE: u8 = 80;

/// What a command does with the axis words of its line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum AxisCommand {
    None,
    NonModal,
    MotionMode,
    ToolLengthOffset,
}

/// A valid jog: where to go and how fast.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jog {
    /// The machine position the jog ends at, millimetres.
    pub target: Vec3,
    /// The feed rate, millimetres per minute.
    pub feed_mm_per_min: f64,
}

/// The words of one line, as GRBL's step 2 imports them.
#[derive(Debug, Default)]
struct Words {
    command_words: u16,
    value_words: u16,
    axis_words: u8,
    ijk_words: u8,
    axis_command: Option<AxisCommand>,
    non_modal: u8,
    motion: Option<u8>,
    plane: u8,
    incremental: Option<bool>,
    inches: Option<bool>,
    tool_length_dynamic: bool,
    f: f64,
    ijk: Vec3,
    l: u8,
    n: f64,
    p: f64,
    r: f64,
    xyz: Vec3,
}

/// Reads a number at `line[*at..]` as GRBL's `read_float` does: an
/// optional sign, then digits with at most one decimal point (no
/// exponent), at least one digit; eight significant digits are kept and
/// the value is built in single precision. Advances `at` past it.
pub fn read_float(line: &[u8], at: &mut usize) -> Option<f32> {
    let mut i = *at;
    let negative = match line.get(i) {
        Some(b'-') => {
            i += 1;
            true
        }
        Some(b'+') => {
            i += 1;
            false
        }
        _ => false,
    };
    let mut intval: u32 = 0;
    let mut exp: i32 = 0;
    let mut ndigit: u8 = 0;
    let mut decimal = false;
    while let Some(&c) = line.get(i) {
        if c.is_ascii_digit() {
            ndigit = ndigit.saturating_add(1);
            if ndigit <= MAX_INT_DIGITS {
                if decimal {
                    exp -= 1;
                }
                intval = intval * 10 + u32::from(c - b'0');
            } else if !decimal {
                exp += 1;
            }
        } else if c == b'.' && !decimal {
            decimal = true;
        } else {
            break;
        }
        i += 1;
    }
    if ndigit == 0 {
        return None;
    }
    // `float *= double` as C computes it: in double, stored in single precision.
    let scale = |value: f32, by: f64| (f64::from(value) * by) as f32;
    let mut value = intval as f32;
    if value != 0.0 {
        while exp <= -2 {
            value = scale(value, 0.01);
            exp += 2;
        }
        if exp < 0 {
            value = scale(value, 0.1);
        } else {
            while exp > 0 {
                value = scale(value, 10.0);
                exp -= 1;
            }
        }
    }
    *at = i;
    Some(if negative { -value } else { value })
}

/// GRBL's `uint8_t int_value = trunc(value)`.
fn int_value(value: f32) -> u8 {
    value.trunc() as i32 as u8
}

/// Step 2 of `gc_execute_line`: imports every word of `line` from `start`,
/// with the errors GRBL gives for a bad word, an unsupported command, a
/// modal group violation, a repeated word or a negative value.
fn import(line: &[u8], start: usize) -> Result<Words, GrblError> {
    let mut w = Words::default();
    let mut i = start;
    while i < line.len() {
        let letter = line[i];
        if !letter.is_ascii_uppercase() {
            return Err(GrblError::ExpectedCommandLetter);
        }
        i += 1;
        let value = read_float(line, &mut i).ok_or(GrblError::BadNumberFormat)?;
        let int = int_value(value);
        let mut mantissa = (100.0 * (value - f32::from(int))).round() as i32 as u16;
        match letter {
            b'G' => {
                let group = match int {
                    10 | 28 | 30 | 92 | 4 | 53 => {
                        if matches!(int, 10 | 28 | 30 | 92) && mantissa == 0 {
                            if w.axis_command.is_some() {
                                return Err(GrblError::AxisCommandConflict);
                            }
                            w.axis_command = Some(AxisCommand::NonModal);
                        }
                        w.non_modal = int;
                        if matches!(int, 28 | 30 | 92) {
                            if mantissa != 0 && mantissa != 10 {
                                return Err(GrblError::UnsupportedCommand);
                            }
                            w.non_modal += mantissa as u8;
                            mantissa = 0;
                        }
                        GROUP_G0
                    }
                    0..=3 | 38 | 80 => {
                        if int != 80 {
                            if w.axis_command.is_some() {
                                return Err(GrblError::AxisCommandConflict);
                            }
                            w.axis_command = Some(AxisCommand::MotionMode);
                        }
                        let mut motion = int;
                        if int == 38 {
                            if !matches!(mantissa, 20 | 30 | 40 | 50) {
                                return Err(GrblError::UnsupportedCommand);
                            }
                            motion += (mantissa / 10) as u8 + 100;
                            mantissa = 0;
                        }
                        w.motion = Some(motion);
                        GROUP_G1
                    }
                    17..=19 => {
                        w.plane = int - 17;
                        GROUP_G2
                    }
                    90 | 91 if mantissa == 0 => {
                        w.incremental = Some(int == 91);
                        GROUP_G3
                    }
                    90 | 91 => {
                        if mantissa != 10 || int == 90 {
                            return Err(GrblError::UnsupportedCommand);
                        }
                        mantissa = 0;
                        GROUP_G4
                    }
                    93 | 94 => GROUP_G5,
                    20 | 21 => {
                        w.inches = Some(int == 20);
                        GROUP_G6
                    }
                    40 => GROUP_G7,
                    43 | 49 => {
                        if w.axis_command.is_some() {
                            return Err(GrblError::AxisCommandConflict);
                        }
                        w.axis_command = Some(AxisCommand::ToolLengthOffset);
                        if int == 43 {
                            if mantissa != 10 {
                                return Err(GrblError::UnsupportedCommand);
                            }
                            w.tool_length_dynamic = true;
                        }
                        mantissa = 0;
                        GROUP_G8
                    }
                    54..=59 => GROUP_G12,
                    61 => {
                        if mantissa != 0 {
                            return Err(GrblError::UnsupportedCommand);
                        }
                        GROUP_G13
                    }
                    _ => return Err(GrblError::UnsupportedCommand),
                };
                if mantissa > 0 {
                    return Err(GrblError::CommandValueNotInteger);
                }
                if w.command_words & group != 0 {
                    return Err(GrblError::ModalGroupViolation);
                }
                w.command_words |= group;
            }
            b'M' => {
                if mantissa > 0 {
                    return Err(GrblError::CommandValueNotInteger);
                }
                let group = match int {
                    0 | 1 | 2 | 30 => GROUP_M4,
                    3..=5 => GROUP_M7,
                    8 | 9 => GROUP_M8,
                    _ => return Err(GrblError::UnsupportedCommand),
                };
                if w.command_words & group != 0 {
                    return Err(GrblError::ModalGroupViolation);
                }
                w.command_words |= group;
            }
            _ => {
                let v = f64::from(value);
                let word = match letter {
                    b'F' => {
                        w.f = v;
                        WORD_F
                    }
                    b'I' | b'J' | b'K' => {
                        let axis = usize::from(letter - b'I');
                        w.ijk[axis] = v;
                        w.ijk_words |= 1 << axis;
                        [WORD_I, WORD_J, WORD_K][axis]
                    }
                    b'L' => {
                        w.l = int;
                        WORD_L
                    }
                    b'N' => {
                        w.n = v.trunc();
                        WORD_N
                    }
                    b'P' => {
                        w.p = v;
                        WORD_P
                    }
                    b'R' => {
                        w.r = v;
                        WORD_R
                    }
                    b'S' => WORD_S,
                    b'T' => {
                        if value > MAX_TOOL_NUMBER {
                            return Err(GrblError::MaxValueExceeded);
                        }
                        WORD_T
                    }
                    b'X' | b'Y' | b'Z' => {
                        let axis = usize::from(letter - b'X');
                        w.xyz[axis] = v;
                        w.axis_words |= 1 << axis;
                        [WORD_X, WORD_Y, WORD_Z][axis]
                    }
                    _ => return Err(GrblError::UnsupportedCommand),
                };
                if w.value_words & word != 0 {
                    return Err(GrblError::WordRepeated);
                }
                if word & (WORD_F | WORD_N | WORD_P | WORD_T | WORD_S) != 0 && value < 0.0 {
                    return Err(GrblError::NegativeValue);
                }
                w.value_words |= word;
            }
        }
    }
    Ok(w)
}

/// Checks the words of a g-code line (not a `$` line) as GRBL's step 2
/// does; the model runs no g-code, so a line that passes is still refused
/// by the caller.
pub fn check_words(line: &str) -> Result<(), GrblError> {
    import(line.as_bytes(), 0).map(drop)
}

/// Parses and checks a `$J=` line (upper case, no spaces, `$J=` included)
/// as `gc_execute_line` does, from the parser position `position`, and
/// returns the jog's machine target and feed. A jog without axis words
/// goes to machine zero, as GRBL's does.
pub fn parse_jog(line: &str, position: Vec3) -> Result<Jog, GrblError> {
    let mut w = import(line.as_bytes(), 3)?;
    // The jog's modes: G1 and G94 enforced, distance and units from the
    // line or GRBL's defaults (G90, G21).
    let motion = w.motion.unwrap_or(MOTION_LINEAR);
    let incremental = w.incremental.unwrap_or(false);
    let inches = w.inches.unwrap_or(false);
    let scale = if inches { MM_PER_INCH } else { 1.0 };
    let mut axis_command = w.axis_command.unwrap_or(AxisCommand::None);
    if w.axis_words != 0 && axis_command == AxisCommand::None {
        axis_command = AxisCommand::MotionMode;
    }
    if w.value_words & WORD_N != 0 && w.n > MAX_LINE_NUMBER {
        return Err(GrblError::InvalidLineNumber);
    }
    // [2. Feed rate mode]: a jog needs F.
    if w.value_words & WORD_F == 0 {
        return Err(GrblError::UndefinedFeedRate);
    }
    w.f *= scale;
    // [10. Dwell]
    if w.non_modal == NON_MODAL_DWELL {
        if w.value_words & WORD_P == 0 {
            return Err(GrblError::ValueWordMissing);
        }
        w.value_words &= !WORD_P;
    }
    // [11. Plane]
    let (axis_0, axis_1) = match w.plane {
        0 => (0, 1),
        1 => (2, 0),
        _ => (1, 2),
    };
    // [12. Units]
    for axis in 0..3 {
        if w.axis_words & (1 << axis) != 0 {
            w.xyz[axis] *= scale;
        }
    }
    // [14. Tool length offset]
    if axis_command == AxisCommand::ToolLengthOffset
        && w.tool_length_dynamic
        && w.axis_words ^ (1 << 2) != 0
    {
        return Err(GrblError::G43DynamicAxisError);
    }
    // [19. Non-modal actions]
    match w.non_modal {
        NON_MODAL_SET_COORDINATE_DATA => {
            if w.axis_words == 0 {
                return Err(GrblError::NoAxisWords);
            }
            if w.value_words & (WORD_P | WORD_L) == 0 {
                return Err(GrblError::ValueWordMissing);
            }
            if w.p.trunc() as i32 as u8 > N_COORDINATE_SYSTEM {
                return Err(GrblError::UnsupportedCoordSys);
            }
            if w.l != 20 && (w.l != 2 || w.value_words & WORD_R != 0) {
                return Err(GrblError::UnsupportedCommand);
            }
            w.value_words &= !(WORD_L | WORD_P);
        }
        NON_MODAL_SET_COORDINATE_OFFSET => {
            if w.axis_words == 0 {
                return Err(GrblError::NoAxisWords);
            }
        }
        _ => {
            if axis_command != AxisCommand::ToolLengthOffset && w.axis_words != 0 {
                for (axis, (value, from)) in w.xyz.iter_mut().zip(position).enumerate() {
                    if w.axis_words & (1 << axis) == 0 {
                        *value = from;
                    } else if w.non_modal != NON_MODAL_ABSOLUTE_OVERRIDE && incremental {
                        *value += from;
                    }
                }
            }
            match w.non_modal {
                NON_MODAL_GO_HOME_0 | NON_MODAL_GO_HOME_1 if w.axis_words == 0 => {
                    axis_command = AxisCommand::None;
                }
                NON_MODAL_ABSOLUTE_OVERRIDE if !matches!(motion, MOTION_SEEK | MOTION_LINEAR) => {
                    return Err(GrblError::G53InvalidMotionMode);
                }
                _ => {}
            }
        }
    }
    // [20. Motion modes]
    if motion == MOTION_NONE {
        if w.axis_words != 0 {
            return Err(GrblError::AxisWordsExist);
        }
    } else if axis_command == AxisCommand::MotionMode {
        if motion == MOTION_SEEK {
            if w.axis_words == 0 {
                axis_command = AxisCommand::None;
            }
        } else {
            if w.f == 0.0 {
                return Err(GrblError::UndefinedFeedRate);
            }
            match motion {
                MOTION_LINEAR => {
                    if w.axis_words == 0 {
                        axis_command = AxisCommand::None;
                    }
                }
                MOTION_CW_ARC | MOTION_CCW_ARC => {
                    check_arc(&mut w, position, (axis_0, axis_1), scale)?
                }
                _ => {
                    // G38.2-G38.5
                    debug_assert!(motion >= MOTION_PROBE_TOWARD);
                    if w.axis_words == 0 {
                        return Err(GrblError::NoAxisWords);
                    }
                    if w.xyz == position {
                        return Err(GrblError::InvalidTarget);
                    }
                }
            }
        }
    }
    // [0. Unused words]: a jog uses N, F and the axis words.
    w.value_words &= !(WORD_N | WORD_F);
    if axis_command != AxisCommand::None {
        w.value_words &= !(WORD_X | WORD_Y | WORD_Z);
    }
    if w.value_words != 0 {
        return Err(GrblError::UnusedWords);
    }
    // Only distance and units modes and G53 are allowed in a jog.
    if w.command_words & !(GROUP_G3 | GROUP_G6 | GROUP_G0) != 0
        || !matches!(w.non_modal, NON_MODAL_NONE | NON_MODAL_ABSOLUTE_OVERRIDE)
    {
        return Err(GrblError::InvalidJogCommand);
    }
    Ok(Jog {
        target: w.xyz,
        feed_mm_per_min: w.f,
    })
}

/// The arc checks of step 3 (G2/G3), which a jog meets before it is
/// refused for carrying a motion command.
fn check_arc(
    w: &mut Words,
    position: Vec3,
    (axis_0, axis_1): (usize, usize),
    scale: f64,
) -> Result<(), GrblError> {
    if w.axis_words == 0 {
        return Err(GrblError::NoAxisWords);
    }
    if w.axis_words & ((1 << axis_0) | (1 << axis_1)) == 0 {
        return Err(GrblError::NoAxisWordsInPlane);
    }
    let mut x = w.xyz[axis_0] - position[axis_0];
    let mut y = w.xyz[axis_1] - position[axis_1];
    if w.value_words & WORD_R != 0 {
        w.value_words &= !WORD_R;
        if w.xyz == position {
            return Err(GrblError::InvalidTarget);
        }
        let r = w.r * scale;
        if 4.0 * r * r - x * x - y * y < 0.0 {
            return Err(GrblError::ArcRadiusError);
        }
    } else {
        if w.ijk_words & ((1 << axis_0) | (1 << axis_1)) == 0 {
            return Err(GrblError::NoOffsetsInPlane);
        }
        w.value_words &= !(WORD_I | WORD_J | WORD_K);
        for axis in 0..3 {
            if w.ijk_words & (1 << axis) != 0 {
                w.ijk[axis] *= scale;
            }
        }
        x -= w.ijk[axis_0];
        y -= w.ijk[axis_1];
        let target_r = x.hypot(y);
        let r = w.ijk[axis_0].hypot(w.ijk[axis_1]);
        let delta_r = (target_r - r).abs();
        if delta_r > 0.005 && (delta_r > 0.5 || delta_r > 0.001 * r) {
            return Err(GrblError::InvalidTarget);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jog(line: &str) -> Result<Jog, GrblError> {
        parse_jog(line, [1.0, 2.0, 30.0])
    }

    #[test]
    fn absolute_incremental_and_machine_jogs() {
        let j = jog("$J=G90X10Z50F600").unwrap();
        assert_eq!(j.target, [10.0, 2.0, 50.0]);
        assert_eq!(j.feed_mm_per_min, 600.0);
        assert_eq!(jog("$J=G91Z-5F6000").unwrap().target, [1.0, 2.0, 25.0]);
        // Without G90/G91 the parser's mode, G90, applies.
        assert_eq!(jog("$J=X10F100").unwrap().target, [10.0, 2.0, 30.0]);
        assert_eq!(jog("$J=G53G91X1F100").unwrap().target, [1.0, 2.0, 30.0]);
        // No axis word: GRBL's target is machine zero.
        assert_eq!(jog("$J=G91F100").unwrap().target, [0.0; 3]);
    }

    #[test]
    fn inches_scale_targets_and_feed() {
        let j = parse_jog("$J=G20G91X1F10", [0.0; 3]).unwrap();
        assert!((j.target[0] - 25.4).abs() < 1e-6);
        assert!((j.feed_mm_per_min - 254.0).abs() < 1e-4);
        assert!(jog("$J=N12X1F10").is_ok());
    }

    /// The codes the firmware gave for these lines (see tests/differential.rs).
    #[test]
    fn invalid_jogs_get_the_firmware_codes() {
        use GrblError::*;
        let cases = [
            ("$J=X10", UndefinedFeedRate),
            ("$J=", UndefinedFeedRate),
            ("$J=X10F0", UndefinedFeedRate),
            ("$J=G0X10F100", InvalidJogCommand),
            ("$J=G1X1F1", InvalidJogCommand),
            ("$J=G17X1F1", InvalidJogCommand),
            ("$J=G91.1X1F1", InvalidJogCommand),
            ("$J=G38.2X5F1", InvalidJogCommand),
            ("$J=G28X1F1", InvalidJogCommand),
            ("$J=G54X1F1", InvalidJogCommand),
            ("$J=X10F100M3", InvalidJogCommand),
            ("$J=X1.2.3F100", ExpectedCommandLetter),
            ("$J=10F100", ExpectedCommandLetter),
            ("$J=XF100", BadNumberFormat),
            ("$J=X-F100", BadNumberFormat),
            ("$J=X1X2F100", WordRepeated),
            ("$J=G21G20X1F1", ModalGroupViolation),
            ("$J=G90G91X1F1", ModalGroupViolation),
            ("$J=X10F100S100", UnusedWords),
            ("$J=X1F1T1", UnusedWords),
            ("$J=X1F1P1", UnusedWords),
            ("$J=G4X1F1", ValueWordMissing),
            ("$J=N99999999X1F1", InvalidLineNumber),
            ("$J=X-1F-1", NegativeValue),
            ("$J=X1F1E1", UnsupportedCommand),
            ("$J=G10.5X1F1", CommandValueNotInteger),
            ("$J=G0G28X1F1", AxisCommandConflict),
            ("$J=G2X1F1", NoOffsetsInPlane),
            ("$J=G2Z1F1", NoAxisWordsInPlane),
        ];
        for (line, error) in cases {
            assert_eq!(jog(line), Err(error), "{line}");
        }
    }

    #[test]
    fn g_code_words_are_checked() {
        assert_eq!(check_words("G0X1"), Ok(()));
        assert_eq!(check_words("G0X"), Err(GrblError::BadNumberFormat));
        assert_eq!(check_words("1"), Err(GrblError::ExpectedCommandLetter));
        assert_eq!(check_words("G5"), Err(GrblError::UnsupportedCommand));
        assert_eq!(check_words("M7"), Err(GrblError::UnsupportedCommand));
    }

    #[test]
    fn numbers_follow_read_float() {
        let read = |text: &str| {
            let mut at = 0;
            read_float(text.as_bytes(), &mut at).map(|v| (v, at))
        };
        assert_eq!(read("-1.5"), Some((-1.5, 4)));
        assert_eq!(read("+.5"), Some((0.5, 3)));
        assert_eq!(read("3."), Some((3.0, 2)));
        assert_eq!(read("1.2.3"), Some((1.2, 3)));
        assert_eq!(read("1e3"), Some((1.0, 1)));
        // Eight significant digits are kept; the ninth is dropped.
        let (v, used) = read("12345.6789").unwrap();
        assert!((v - 12345.678).abs() < 1e-3 && used == 10, "{v}");
        assert_eq!(read("."), None);
        assert_eq!(read(""), None);
        assert_eq!(read("-"), None);
    }
}
