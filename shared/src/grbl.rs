//! What GRBL 1.1's numbered replies mean, `ALARM:n` and `error:n`, in the
//! words of its own code tables (`doc/csv/alarm_codes_en_US.csv` and
//! `error_codes_en_US.csv` in the firmware's source): the arm bridge logs
//! and publishes an alarm's code, and the controller and the operator's
//! commands turn it into a sentence without depending on the bridge.

/// What `ALARM:code` means, as GRBL 1.1h's alarm table says (codes 1–10).
pub fn alarm_meaning(code: u16) -> &'static str {
    match code {
        1 => "hard limit: a limit switch was triggered; the position is likely lost, re-home",
        2 => "soft limit: a motion target exceeds the machine's travel; the position is kept",
        3 => "abort during cycle: reset while in motion; the position is likely lost, re-home",
        4 => "probe fail: the probe was not in its expected initial state",
        5 => "probe fail: the probe did not make contact within the programmed travel",
        6 => "homing fail: the homing cycle was reset",
        7 => "homing fail: the safety door was opened during the homing cycle",
        8 => "homing fail: the pull-off ($27) did not clear the limit switch",
        9 => "homing fail: no limit switch found within the search distance (1.5 × $13x)",
        10 => "homing fail: the second switch of a dual axis did not trigger",
        _ => "not a GRBL 1.1 alarm code (1 to 10)",
    }
}

/// What `error:code` means, as GRBL 1.1h's error table says.
pub fn error_meaning(code: u16) -> &'static str {
    match code {
        1 => "expected command letter",
        2 => "bad number format",
        3 => "invalid statement: the '$' command is not recognised",
        4 => "negative value where a positive one is expected",
        5 => "setting disabled: homing is not enabled ($22=0)",
        6 => "step pulse shorter than 3 µs",
        7 => "EEPROM read failed: defaults restored",
        8 => "not idle: the '$' command needs GRBL idle",
        9 => "G-code lock: G-code is locked out during alarm or jog",
        10 => "soft limits ($20) cannot be enabled without homing ($22)",
        11 => "line overflow: more than 79 characters",
        12 => "step rate above 30 kHz",
        13 => "safety door open",
        14 => "line too long for EEPROM",
        15 => "travel exceeded: the jog target is beyond the soft limits; the jog was ignored",
        16 => "invalid jog command",
        17 => "laser mode requires PWM output",
        20 => "unsupported or invalid G-code command",
        21 => "modal group violation",
        22 => "undefined feed rate",
        23..=38 => "invalid G-code word or value",
        _ => "not a GRBL 1.1 error code",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alarm_codes_say_what_happened() {
        assert!(alarm_meaning(1).starts_with("hard limit"));
        assert!(alarm_meaning(2).starts_with("soft limit"));
        assert!(alarm_meaning(3).starts_with("abort during cycle"));
        for code in 6..=9 {
            assert!(alarm_meaning(code).starts_with("homing fail"), "{code}");
        }
        assert!(alarm_meaning(0).contains("not a GRBL"));
        assert!(alarm_meaning(11).contains("not a GRBL"));
    }

    #[test]
    fn error_codes_say_what_was_refused() {
        assert!(error_meaning(5).contains("$22"));
        assert!(error_meaning(9).contains("alarm"));
        assert!(error_meaning(15).contains("soft limits"));
        assert!(error_meaning(99).contains("not a GRBL"));
    }
}
