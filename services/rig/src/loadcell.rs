//! The load-cell amplifier's firmware: one ASCII line per sample, at a fixed
//! rate, in the configured unit, with the faults a test can inject on it.

use std::fmt::{self, Write};

use detangle_shared::config::SensorConfig;
use detangle_shared::messages::{LineFault, RigCommand};

/// When samples are due.
#[derive(Debug, Clone)]
pub struct LoadCell {
    start_ns: u64,
    period_ns: f64,
    sent: u64,
}

impl LoadCell {
    /// Firmware for `config` whose first sample is due at `start_ns`.
    pub fn new(config: &SensorConfig, start_ns: u64) -> LoadCell {
        LoadCell {
            start_ns,
            period_ns: 1e9 / config.rate_hz,
            sent: 0,
        }
    }

    /// When the next sample is due. Deadlines are counted from the start,
    /// so the number of samples over any span is exact and never drifts.
    pub fn next_due_ns(&self) -> u64 {
        self.start_ns + (self.sent as f64 * self.period_ns).round() as u64
    }

    /// True, and the sample counted as taken, if one is due at `now_ns`.
    /// Call until false: samples missed while the rig was behind are all due.
    pub fn take_due(&mut self, now_ns: u64) -> bool {
        let due = self.next_due_ns() <= now_ns;
        if due {
            self.sent += 1;
        }
        due
    }

    /// Bytes of unread lines beyond which a client counts as gone: about a
    /// quarter of a second of samples, within the terminal's 4 KiB queue.
    pub fn backlog_limit_bytes(&self) -> usize {
        let bytes_per_second = 10.0 * 1e9 / self.period_ns;
        ((bytes_per_second / 4.0) as usize).clamp(64, 2048)
    }
}

/// A fault to inject on the load-cell line, as the rig carries it out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// The next sample reads this force instead of the hair's.
    Spike {
        /// The force printed, newtons (in the configured unit on the line).
        force_n: f64,
    },
    /// Every sample repeats the last line sent before the fault.
    Stuck {
        /// How long, milliseconds.
        duration_ms: u32,
    },
    /// Nothing is sent; samples due meanwhile are skipped.
    Silence {
        /// How long, milliseconds.
        duration_ms: u32,
    },
    /// Each sample is a line of junk, as from a board with a bad ground or
    /// a wrong baud rate.
    Garbage {
        /// How long, milliseconds.
        duration_ms: u32,
    },
    /// The device is unplugged: the rig's loop closes its terminal and
    /// removes its path, and plugs a new one in afterwards. The line itself
    /// is untouched: it has no terminal to be printed on meanwhile.
    Unplug {
        /// How long, milliseconds.
        duration_ms: u32,
    },
}

impl From<&RigCommand> for Fault {
    fn from(command: &RigCommand) -> Fault {
        match command.fault {
            LineFault::Spike => Fault::Spike {
                force_n: command.force_n,
            },
            LineFault::Stuck => Fault::Stuck {
                duration_ms: command.duration_ms,
            },
            LineFault::Silence => Fault::Silence {
                duration_ms: command.duration_ms,
            },
            LineFault::Garbage => Fault::Garbage {
                duration_ms: command.duration_ms,
            },
            LineFault::Unplug => Fault::Unplug {
                duration_ms: command.duration_ms,
            },
        }
    }
}

/// As the record writes it: `spike 25`, `stuck 200`, `silence 200`,
/// `garbage 200`, `unplug 200`.
impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Fault::Spike { force_n } => write!(f, "spike {force_n}"),
            Fault::Stuck { duration_ms } => write!(f, "stuck {duration_ms}"),
            Fault::Silence { duration_ms } => write!(f, "silence {duration_ms}"),
            Fault::Garbage { duration_ms } => write!(f, "garbage {duration_ms}"),
            Fault::Unplug { duration_ms } => write!(f, "unplug {duration_ms}"),
        }
    }
}

/// The fault in force, with when it ends.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Active {
    Spike { force_n: f64 },
    Stuck { until_ns: u64 },
    Silence { until_ns: u64 },
    Garbage { until_ns: u64, sent: usize },
}

/// What a garbled line looks like: bytes of the wrong baud rate, a broken
/// frame, a board's error text. None parses as a force.
const GARBAGE: [&str; 4] = ["\u{7f}#@~x\n", "3.1.4\n", "ERR OVLD\n", "-\n"];

/// One line for the load-cell client.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Line<'a> {
    /// The text, ending in `\n`.
    pub text: &'a str,
    /// True for the line of an injected spike.
    pub spike: bool,
}

/// What the board prints for each due sample: the hair's reading in the
/// configured unit, or what the injected fault makes of it. A fault applies
/// to the samples asked for after it started; a new fault replaces the one
/// in force.
#[derive(Debug, Clone)]
pub struct LineFaults {
    newtons_per_unit: f64,
    active: Option<Active>,
    /// The last line printed, which a stuck line repeats.
    text: String,
}

impl LineFaults {
    /// Lines in the unit of `config`, with no fault in force.
    pub fn new(config: &SensorConfig) -> LineFaults {
        LineFaults {
            newtons_per_unit: config.unit.newtons_per_unit(),
            active: None,
            text: String::with_capacity(32),
        }
    }

    /// Puts `fault` in force from `now_ns`, replacing any fault in force.
    /// An unplug is the terminal's, not the line's: it changes nothing here.
    pub fn start(&mut self, fault: Fault, now_ns: u64) {
        let until = |ms: u32| now_ns + u64::from(ms) * 1_000_000;
        self.active = Some(match fault {
            Fault::Unplug { .. } => return,
            Fault::Spike { force_n } => Active::Spike { force_n },
            Fault::Stuck { duration_ms } => Active::Stuck {
                until_ns: until(duration_ms),
            },
            Fault::Silence { duration_ms } => Active::Silence {
                until_ns: until(duration_ms),
            },
            Fault::Garbage { duration_ms } => Active::Garbage {
                until_ns: until(duration_ms),
                sent: 0,
            },
        });
    }

    /// The line for the sample due at `t_ns`, when the hair reads
    /// `force_n` newtons; `None` when the line is silent.
    pub fn line(&mut self, t_ns: u64, force_n: f64) -> Option<Line<'_>> {
        let mut spike = false;
        match self.active {
            Some(Active::Spike { force_n }) => {
                self.active = None;
                self.print(force_n);
                spike = true;
            }
            Some(Active::Stuck { until_ns }) if t_ns < until_ns => {
                // Frozen at the last line; at the very start, at this one.
                if self.text.is_empty() {
                    self.print(force_n);
                }
            }
            Some(Active::Silence { until_ns }) if t_ns < until_ns => return None,
            Some(Active::Garbage { until_ns, sent }) if t_ns < until_ns => {
                self.text.clear();
                self.text.push_str(GARBAGE[sent % GARBAGE.len()]);
                self.active = Some(Active::Garbage {
                    until_ns,
                    sent: sent + 1,
                });
            }
            _ => {
                self.active = None;
                self.print(force_n);
            }
        }
        Some(Line {
            text: &self.text,
            spike,
        })
    }

    /// Prints `force_n` newtons as the board does, such as `3.1416\n`.
    fn print(&mut self, force_n: f64) {
        self.text.clear();
        // Writing to a String cannot fail.
        let _ = writeln!(self.text, "{:.4}", force_n / self.newtons_per_unit);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::config::ForceUnit;
    use detangle_shared::messages::Stamp;

    const MS: u64 = 1_000_000;

    #[test]
    fn the_count_over_time_is_exact() {
        let mut config = SensorConfig::default();
        for rate in [1000.0, 300.0, 10.0] {
            config.rate_hz = rate;
            let mut cell = LoadCell::new(&config, 5);
            let mut count = 0;
            // Polled at irregular moments over exactly one second.
            let mut now = 5;
            while now < 5 + 1_000_000_000 {
                while cell.take_due(now) {
                    count += 1;
                }
                now += 777_777;
            }
            while cell.take_due(5 + 999_999_999) {
                count += 1;
            }
            assert_eq!(count, rate as u64, "{rate} Hz");
        }
    }

    #[test]
    fn the_backlog_limit_is_a_quarter_second_within_the_queue() {
        let mut config = SensorConfig::default();
        assert_eq!(LoadCell::new(&config, 0).backlog_limit_bytes(), 2048);
        config.rate_hz = 100.0;
        assert_eq!(LoadCell::new(&config, 0).backlog_limit_bytes(), 250);
        config.rate_hz = 10.0;
        assert_eq!(LoadCell::new(&config, 0).backlog_limit_bytes(), 64);
    }

    fn text(faults: &mut LineFaults, t_ns: u64, force_n: f64) -> Option<String> {
        faults.line(t_ns, force_n).map(|line| line.text.to_string())
    }

    #[test]
    fn lines_are_printed_in_the_configured_unit() {
        let mut config = SensorConfig::default();
        let mut faults = LineFaults::new(&config);
        let pi = std::f64::consts::PI;
        assert_eq!(text(&mut faults, 0, pi).as_deref(), Some("3.1416\n"));
        assert_eq!(text(&mut faults, 0, -0.02).as_deref(), Some("-0.0200\n"));
        config.unit = ForceUnit::Grams;
        let mut faults = LineFaults::new(&config);
        assert_eq!(text(&mut faults, 0, 1.0).as_deref(), Some("101.9716\n"));
        config.unit = ForceUnit::Kilograms;
        let mut faults = LineFaults::new(&config);
        assert_eq!(text(&mut faults, 0, 9.80665).as_deref(), Some("1.0000\n"));
    }

    /// Runs the firmware at 1 kHz from 0 to `end_ns`, polled every
    /// `poll_ns`, the hair reading each sample's number; starts each fault
    /// of `schedule` when its time comes. Returns each line sent, with the
    /// time it was due and whether it was the spike.
    fn run(schedule: &[(u64, Fault)], end_ns: u64, poll_ns: u64) -> Vec<(u64, String, bool)> {
        let config = SensorConfig::default();
        let mut cell = LoadCell::new(&config, 0);
        let mut faults = LineFaults::new(&config);
        let mut schedule = schedule.iter().peekable();
        let mut sent = vec![];
        let mut sample = 0;
        let mut now = 0;
        while now <= end_ns {
            while cell.take_due(now) {
                let due = cell.next_due_ns() - MS;
                if let Some(line) = faults.line(due, f64::from(sample)) {
                    sent.push((due, line.text.to_string(), line.spike));
                }
                sample += 1;
            }
            while let Some((_, fault)) = schedule.next_if(|(at, _)| *at <= now) {
                faults.start(*fault, now);
            }
            now += poll_ns;
        }
        sent
    }

    fn reading(sample: u64) -> String {
        format!("{sample}.0000\n")
    }

    #[test]
    fn a_spike_replaces_exactly_the_next_sample() {
        let spike = Fault::Spike { force_n: 25.0 };
        let sent = run(&[(10 * MS, spike)], 20 * MS, MS);
        assert_eq!(sent.len(), 21);
        for (i, (due, text, is_spike)) in sent.iter().enumerate() {
            assert_eq!(*due, i as u64 * MS);
            if i == 11 {
                assert_eq!((text.as_str(), *is_spike), ("25.0000\n", true));
            } else {
                assert_eq!((text, *is_spike), (&reading(i as u64), false), "{i}");
            }
        }
    }

    #[test]
    fn a_spike_is_printed_in_the_configured_unit() {
        let config = SensorConfig {
            unit: ForceUnit::Grams,
            ..SensorConfig::default()
        };
        let mut faults = LineFaults::new(&config);
        faults.start(Fault::Spike { force_n: 9.80665 }, 0);
        let line = faults.line(1, 0.0).unwrap();
        assert_eq!(
            line,
            Line {
                text: "1000.0000\n",
                spike: true
            }
        );
        assert_eq!(text(&mut faults, 2, 0.0).as_deref(), Some("0.0000\n"));
    }

    /// The texts of `sent`.
    fn texts(sent: &[(u64, String, bool)]) -> Vec<&str> {
        sent.iter().map(|(_, text, _)| text.as_str()).collect()
    }

    /// The lines of samples `0..=last`, each as `line_of` the sample's number.
    fn lines(last: u64, line_of: impl Fn(u64) -> u64) -> Vec<String> {
        (0..=last).map(|i| reading(line_of(i))).collect()
    }

    #[test]
    fn a_stuck_line_repeats_the_last_line_byte_for_byte() {
        let stuck = Fault::Stuck { duration_ms: 5 };
        let sent = run(&[(10 * MS, stuck)], 20 * MS, MS);
        // Sample 10 was the last before the fault; 11 to 14 fall within it.
        let expected = lines(20, |i| if (11..15).contains(&i) { 10 } else { i });
        assert_eq!(texts(&sent), expected);
        assert!(sent.iter().all(|(_, _, spike)| !spike));
    }

    #[test]
    fn a_stuck_line_before_any_sample_freezes_the_first() {
        let mut faults = LineFaults::new(&SensorConfig::default());
        faults.start(Fault::Stuck { duration_ms: 3 }, 0);
        assert_eq!(text(&mut faults, MS, 7.0).as_deref(), Some("7.0000\n"));
        assert_eq!(text(&mut faults, 2 * MS, 8.0).as_deref(), Some("7.0000\n"));
        assert_eq!(text(&mut faults, 3 * MS, 9.0).as_deref(), Some("9.0000\n"));
    }

    #[test]
    fn silence_skips_the_samples_due_and_never_sends_them_late() {
        let silence = Fault::Silence { duration_ms: 5 };
        // Polled every 3 ms, so several samples fall due at each poll.
        let sent = run(&[(9 * MS, silence)], 30 * MS, 3 * MS);
        let dues: Vec<u64> = sent.iter().map(|(due, _, _)| due / MS).collect();
        let expected: Vec<u64> = (0..=9).chain(14..=30).collect();
        assert_eq!(dues, expected);
        for (due, text, _) in &sent {
            assert_eq!(text, &reading(due / MS));
        }
    }

    #[test]
    fn garbage_replaces_each_reading_with_junk_then_readings_resume() {
        let garbage = Fault::Garbage { duration_ms: 5 };
        let sent = run(&[(10 * MS, garbage)], 20 * MS, MS);
        for (due, text, spike) in &sent {
            let sample = due / MS;
            assert!(!spike);
            if (11..15).contains(&sample) {
                assert!(GARBAGE.contains(&text.as_str()), "{text:?}");
                assert!(text.trim().parse::<f64>().is_err(), "{text:?}");
            } else {
                assert_eq!(text, &reading(sample));
            }
        }
        assert_eq!(garbage.to_string(), "garbage 5");
    }

    #[test]
    fn a_later_fault_replaces_the_one_in_force() {
        let silence = Fault::Silence { duration_ms: 100 };
        let stuck = Fault::Stuck { duration_ms: 100 };
        let spike = Fault::Spike { force_n: 30.0 };

        // A spike ends a silence, and the line speaks again after it.
        let sent = run(&[(2 * MS, silence), (5 * MS, spike)], 8 * MS, MS);
        let spoken = [
            "0.0000\n",
            "1.0000\n",
            "2.0000\n",
            "30.0000\n",
            "7.0000\n",
            "8.0000\n",
        ];
        assert_eq!(texts(&sent), spoken);

        // A silence ends a stuck line.
        let sent = run(&[(2 * MS, stuck), (5 * MS, silence)], 8 * MS, MS);
        assert_eq!(texts(&sent), lines(5, |i| i.min(2)));

        // A second stuck line runs its own full length, on the same frozen line.
        let short = Fault::Stuck { duration_ms: 3 };
        let sent = run(&[(2 * MS, short), (4 * MS, short)], 9 * MS, MS);
        let expected = lines(9, |i| if (3..7).contains(&i) { 2 } else { i });
        assert_eq!(texts(&sent), expected);

        // A stuck line asked for before a pending spike was sent: no spike.
        let mut faults = LineFaults::new(&SensorConfig::default());
        assert!(faults.line(0, 1.0).is_some());
        faults.start(spike, MS);
        faults.start(Fault::Stuck { duration_ms: 2 }, MS);
        for t in [2 * MS, 3 * MS - 1] {
            let line = faults.line(t, 5.0).unwrap();
            assert_eq!(
                line,
                Line {
                    text: "1.0000\n",
                    spike: false
                }
            );
        }
        assert_eq!(text(&mut faults, 3 * MS, 5.0).as_deref(), Some("5.0000\n"));
    }

    #[test]
    fn commands_become_faults_recorded_by_name() {
        let command = |fault, force_n, duration_ms| RigCommand {
            stamp: Stamp::default(),
            fault,
            force_n,
            duration_ms,
        };
        let spike = Fault::from(&command(LineFault::Spike, 25.0, 7));
        assert_eq!(spike, Fault::Spike { force_n: 25.0 });
        assert_eq!(spike.to_string(), "spike 25");
        let stuck = Fault::from(&command(LineFault::Stuck, 25.0, 200));
        assert_eq!(stuck, Fault::Stuck { duration_ms: 200 });
        assert_eq!(stuck.to_string(), "stuck 200");
        let silence = Fault::from(&command(LineFault::Silence, 0.0, 150));
        assert_eq!(silence.to_string(), "silence 150");
        assert_eq!(Fault::Spike { force_n: 12.5 }.to_string(), "spike 12.5");
    }
}
