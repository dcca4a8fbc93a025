//! GRBL 1.1's serial protocol: reading what the controller says (`ok`,
//! `error:N`, `ALARM:N`, status reports, the banner) and writing the jogs that
//! move it.
//!
//! Plain functions on text, no I/O, so that every quirk of the protocol is
//! pinned down by a unit test rather than discovered on the arm.

/// Realtime byte: ask for a status report. GRBL answers at once, whatever it is doing.
pub const STATUS_QUERY: u8 = b'?';
/// Realtime byte: feed hold. While jogging GRBL 1.1 treats it as a jog
/// cancel (decelerate, flush the planner); at rest it enters `Hold:0`,
/// where GRBL parses no line (a line received then waits in its receive
/// buffer, and runs once [`CYCLE_START`] ends the hold).
pub const FEED_HOLD: u8 = b'!';
/// Realtime byte: cycle start, which ends a hold.
pub const CYCLE_START: u8 = b'~';
/// Realtime byte: decelerate to a stop and flush the planner. GRBL honours
/// it only in the `Jog` state, and keeps what waits in its receive buffer:
/// a jog line there runs after the cancel.
pub const JOG_CANCEL: u8 = 0x85;
/// Realtime byte: soft reset. At rest it empties the receive buffer and
/// the planner and keeps the position; while moving it raises an alarm.
pub const SOFT_RESET: u8 = 0x18;
/// Size of GRBL's serial receive buffer, bytes.
pub const RX_BUFFER_BYTES: usize = 128;

/// What GRBL says it is doing, the first field of a status report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MachineState {
    /// At rest with an empty planner.
    Idle,
    /// Running a G-code program (detangle never sends one).
    Run,
    /// Running jogs.
    Jog,
    /// Feed hold: `complete` once the axes have stopped (`Hold:0`), still
    /// decelerating before (`Hold:1`).
    Hold {
        /// True for `Hold:0`: stopped and ready to resume or be cancelled.
        complete: bool,
    },
    /// Locked after an alarm; motion is refused until it is unlocked.
    Alarm,
    /// Safety door opened, with GRBL's sub-state 0–3.
    Door(u8),
    /// G-code check mode.
    Check,
    /// Homing cycle.
    Home,
    /// Sleep mode.
    Sleep,
}

/// Machine position, millimetres (`MPos:`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Position {
    /// X: 0 is clear of the hair, positive engages the brush.
    pub x: f64,
    /// Y, unused by detangle but reported by GRBL.
    pub y: f64,
    /// Z: height of the brush.
    pub z: f64,
}

/// GRBL's buffers as reported in `Bf:B,R`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Buffers {
    /// Planner blocks available: the planner's size less one when nothing
    /// is queued (`plan_get_block_buffer_available`).
    pub blocks_free: u16,
    /// Bytes free in the serial receive buffer.
    pub rx_free: u16,
}

impl Buffers {
    /// Motion blocks in the planner, including the one running, on a
    /// board whose empty planner reports `free_when_empty` blocks.
    pub fn blocks_queued(&self, free_when_empty: u16) -> usize {
        free_when_empty.saturating_sub(self.blocks_free) as usize
    }
}

/// One status report, `<State|MPos:x,y,z|Bf:B,R|...>`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    /// What GRBL is doing.
    pub state: MachineState,
    /// Where the axes are.
    pub position: Position,
    /// The planner and receive buffers, when GRBL reports them (`$10` bit 1).
    pub buffers: Option<Buffers>,
}

/// One line from GRBL.
#[derive(Debug, Clone, PartialEq)]
pub enum Response {
    /// The oldest line not yet answered was accepted (for a jog: it entered the planner).
    Ok,
    /// The oldest line not yet answered was refused, with GRBL's error code.
    Error(u16),
    /// GRBL raised an alarm and stopped; it refuses motion until unlocked.
    Alarm(u16),
    /// A status report, the answer to `?`.
    Status(Status),
    /// The banner GRBL prints after a reset, with its version (`1.1h`).
    Welcome(String),
    /// A bracketed message such as `[MSG:'$H'|'$X' to unlock]`, without the brackets.
    Feedback(String),
    /// One line of the `$$` settings report, `$110=20000.000`.
    Setting {
        /// The setting's number.
        number: u16,
        /// Its value.
        value: f64,
    },
}

/// A line from GRBL that is not what GRBL 1.1 sends.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("GRBL line {line:?}: {reason}")]
pub struct ParseError {
    /// The line as received.
    pub line: String,
    /// What was wrong and what was expected.
    pub reason: String,
}

fn malformed(line: &str, reason: impl Into<String>) -> ParseError {
    ParseError {
        line: line.to_string(),
        reason: reason.into(),
    }
}

/// Parses one line from GRBL (without its line ending).
pub fn parse_line(line: &str) -> Result<Response, ParseError> {
    let text = line.trim_end_matches(['\r', '\n']);
    if text == "ok" {
        Ok(Response::Ok)
    } else if let Some(code) = text.strip_prefix("error:") {
        parse_code(text, code).map(Response::Error)
    } else if let Some(code) = text.strip_prefix("ALARM:") {
        parse_code(text, code).map(Response::Alarm)
    } else if text.starts_with('<') {
        parse_status(text).map(Response::Status)
    } else if let Some(rest) = text.strip_prefix("Grbl ") {
        let version = rest.split_whitespace().next().unwrap_or_default();
        Ok(Response::Welcome(version.to_string()))
    } else if let Some(inner) = text.strip_prefix('[').and_then(|t| t.strip_suffix(']')) {
        Ok(Response::Feedback(inner.to_string()))
    } else if let Some((number, value)) = text.strip_prefix('$').and_then(|t| t.split_once('=')) {
        match (number.parse(), value.parse::<f64>()) {
            (Ok(number), Ok(value)) if value.is_finite() => Ok(Response::Setting { number, value }),
            _ => Err(malformed(
                text,
                "a setting is $N=value, with N a whole number and value a finite number",
            )),
        }
    } else {
        Err(malformed(
            text,
            "not a GRBL 1.1 response: expected ok, error:N, ALARM:N, <status>, [message], $N=value or the Grbl banner",
        ))
    }
}

fn parse_code(line: &str, code: &str) -> Result<u16, ParseError> {
    code.parse().map_err(|_| {
        malformed(
            line,
            format!("code {code:?} is not a number from 0 to 65535"),
        )
    })
}

/// Parses a status report, `<State|MPos:x,y,z|Bf:B,R|...>`; fields other
/// than the state, `MPos` and `Bf` are skipped.
pub fn parse_status(report: &str) -> Result<Status, ParseError> {
    let inner = report
        .strip_prefix('<')
        .and_then(|r| r.strip_suffix('>'))
        .ok_or_else(|| malformed(report, "a status report is enclosed in '<' and '>'"))?;
    let mut fields = inner.split('|');
    let state_text = fields.next().unwrap_or_default();
    let state = parse_state(state_text).ok_or_else(|| {
        malformed(
            report,
            format!(
                "unknown state {state_text:?}: expected Idle, Run, Jog, Hold:0, Hold:1, Alarm, Door:0-3, Check, Home or Sleep"
            ),
        )
    })?;
    let mut position = None;
    let mut buffers = None;
    for field in fields {
        if let Some(values) = field.strip_prefix("MPos:") {
            let [x, y, z] = parse_numbers::<f64, 3>(values)
                .filter(|v| v.iter().all(|n| n.is_finite()))
                .ok_or_else(|| {
                    malformed(
                        report,
                        format!("MPos {values:?} must be three finite numbers x,y,z"),
                    )
                })?;
            position = Some(Position { x, y, z });
        } else if let Some(values) = field.strip_prefix("Bf:") {
            let [blocks_free, rx_free] = parse_numbers::<u16, 2>(values).ok_or_else(|| {
                malformed(
                    report,
                    format!("Bf {values:?} must be two whole numbers: blocks,bytes"),
                )
            })?;
            buffers = Some(Buffers {
                blocks_free,
                rx_free,
            });
        } else if field.starts_with("WPos:") {
            return Err(malformed(
                report,
                "reports WPos; detangle needs MPos (set GRBL $10=3 for MPos and Bf)",
            ));
        }
    }
    let position = position
        .ok_or_else(|| malformed(report, "has no MPos field (set GRBL $10=3 for MPos and Bf)"))?;
    Ok(Status {
        state,
        position,
        buffers,
    })
}

/// The state of a status report's first field (`Idle`, `Hold:0`, …); for
/// `detangle check`, which names the state of a report it cannot read
/// whole (no `MPos` under `$10=0`).
pub fn parse_state(text: &str) -> Option<MachineState> {
    Some(match text {
        "Idle" => MachineState::Idle,
        "Run" => MachineState::Run,
        "Jog" => MachineState::Jog,
        "Hold:0" => MachineState::Hold { complete: true },
        "Hold:1" => MachineState::Hold { complete: false },
        "Alarm" => MachineState::Alarm,
        "Check" => MachineState::Check,
        "Home" => MachineState::Home,
        "Sleep" => MachineState::Sleep,
        _ => {
            let sub: u8 = text.strip_prefix("Door:")?.parse().ok()?;
            if sub > 3 {
                return None;
            }
            MachineState::Door(sub)
        }
    })
}

fn parse_numbers<T: std::str::FromStr + Copy + Default, const N: usize>(
    text: &str,
) -> Option<[T; N]> {
    let mut out = [T::default(); N];
    let mut parts = text.split(',');
    for slot in &mut out {
        *slot = parts.next()?.trim().parse().ok()?;
    }
    parts.next().is_none().then_some(out)
}

/// An absolute jog of the axes given, in the order X, Y, Z, e.g.
/// `$J=G90 Y80.000 Z115.000 F15000.000` (no line ending).
pub fn jog_line(target: [Option<f64>; 3], feed_mm_per_min: f64) -> String {
    let mut line = String::from("$J=G90");
    for (name, value) in ["X", "Y", "Z"].into_iter().zip(target) {
        if let Some(mm) = value {
            line.push_str(&format!(" {name}{}", millimetres(mm)));
        }
    }
    line.push_str(&format!(" F{}", millimetres(feed_mm_per_min)));
    line
}

/// A number with three decimals, never `-0.000`.
fn millimetres(value: f64) -> String {
    let text = format!("{value:.3}");
    if text == "-0.000" {
        "0.000".into()
    } else {
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status(text: &str) -> Status {
        match parse_line(text).unwrap() {
            Response::Status(s) => s,
            other => panic!("not a status: {other:?}"),
        }
    }

    #[test]
    fn status_reports_of_every_state_are_read() {
        let cases = [
            ("Idle", MachineState::Idle),
            ("Run", MachineState::Run),
            ("Jog", MachineState::Jog),
            ("Hold:0", MachineState::Hold { complete: true }),
            ("Hold:1", MachineState::Hold { complete: false }),
            ("Alarm", MachineState::Alarm),
            ("Door:2", MachineState::Door(2)),
            ("Check", MachineState::Check),
            ("Home", MachineState::Home),
            ("Sleep", MachineState::Sleep),
        ];
        for (text, state) in cases {
            let s = status(&format!(
                "<{text}|MPos:1.500,0.000,-120.250|Bf:13,101|FS:6000,0>"
            ));
            assert_eq!(s.state, state, "{text}");
            assert_eq!(
                s.position,
                Position {
                    x: 1.5,
                    y: 0.0,
                    z: -120.25
                }
            );
            assert_eq!(
                s.buffers,
                Some(Buffers {
                    blocks_free: 13,
                    rx_free: 101
                })
            );
            assert_eq!(s.buffers.unwrap().blocks_queued(15), 2);
            assert_eq!(s.buffers.unwrap().blocks_queued(35), 22);
        }
    }

    #[test]
    fn buffers_and_other_fields_are_optional() {
        let s =
            status("<Idle|MPos:0.000,0.000,5.000|FS:0,0|WCO:0.000,0.000,0.000|Ov:100,100,100>\r");
        assert_eq!(s.buffers, None);
        assert_eq!(s.position.z, 5.0);
    }

    #[test]
    fn malformed_status_reports_are_errors_not_panics() {
        let bad = [
            "<Idle|MPos:0,0,0",
            "<Walking|MPos:0,0,0|Bf:15,128>",
            "<Hold|MPos:0,0,0>",
            "<Door:7|MPos:0,0,0>",
            "<Idle|MPos:0,0>",
            "<Idle|MPos:0,0,0,0>",
            "<Idle|MPos:a,b,c>",
            "<Idle|MPos:NaN,0,0>",
            "<Idle|MPos:0,0,0|Bf:15>",
            "<Idle|MPos:0,0,0|Bf:-1,128>",
            "<Idle|WPos:0,0,0>",
            "<Idle|Bf:15,128>",
            "<Idle,MPos:0.000,0.000,0.000,WPos:0.000,0.000,0.000>",
            "<>",
            "<|||>",
        ];
        for line in bad {
            let err = parse_line(line).unwrap_err();
            assert_eq!(err.line, line);
            assert!(err.to_string().contains(line), "{err}");
        }
        let err = parse_line("<Walking|MPos:0,0,0>").unwrap_err();
        assert!(err.reason.contains("Hold:0"), "{err}");
        let err = parse_line("<Idle|WPos:0,0,0>").unwrap_err();
        assert!(err.reason.contains("$10"), "{err}");
    }

    #[test]
    fn acknowledgements_errors_and_alarms_are_read() {
        assert_eq!(parse_line("ok").unwrap(), Response::Ok);
        assert_eq!(parse_line("ok\r").unwrap(), Response::Ok);
        assert_eq!(parse_line("error:15").unwrap(), Response::Error(15));
        assert_eq!(parse_line("ALARM:2").unwrap(), Response::Alarm(2));
        assert!(
            parse_line("error:x")
                .unwrap_err()
                .reason
                .contains("not a number")
        );
        assert!(parse_line("ALARM:").is_err());
        assert!(parse_line("okay").is_err());
        assert!(parse_line("").is_err());
    }

    #[test]
    fn settings_lines_are_read() {
        assert_eq!(
            parse_line("$110=20000.000\r").unwrap(),
            Response::Setting {
                number: 110,
                value: 20000.0
            }
        );
        assert_eq!(
            parse_line("$10=1").unwrap(),
            Response::Setting {
                number: 10,
                value: 1.0
            }
        );
        for bad in ["$x=1", "$110=", "$110=fast", "$=3"] {
            assert!(parse_line(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn banner_and_messages_are_read() {
        assert_eq!(
            parse_line("Grbl 1.1h ['$' for help]").unwrap(),
            Response::Welcome("1.1h".into())
        );
        assert_eq!(
            parse_line("[MSG:'$H'|'$X' to unlock]").unwrap(),
            Response::Feedback("MSG:'$H'|'$X' to unlock".into())
        );
    }

    #[test]
    fn jogs_are_absolute_with_three_decimals() {
        let x = |mm| [Some(mm), None, None];
        let z = |mm| [None, None, Some(mm)];
        assert_eq!(jog_line(x(0.0), 15000.0), "$J=G90 X0.000 F15000.000");
        assert_eq!(jog_line(z(115.0), 6000.0), "$J=G90 Z115.000 F6000.000");
        assert_eq!(jog_line(z(12.34567), 600.5), "$J=G90 Z12.346 F600.500");
        assert_eq!(jog_line(x(-0.0001), 100.0), "$J=G90 X0.000 F100.000");
        assert_eq!(jog_line(z(-3.5), 100.0), "$J=G90 Z-3.500 F100.000");
        assert_eq!(
            jog_line([None, Some(80.0), Some(115.0)], 15000.0),
            "$J=G90 Y80.000 Z115.000 F15000.000"
        );
    }
}
