//! The load-cell amplifier's firmware: one sample at a fixed rate, in the
//! configured format (a number, raw ADC counts, a labelled value, a CSV
//! line or a binary frame) with the configured line ending, a banner when
//! it boots, and the faults a test can inject on it.

use std::fmt;
use std::io::Write;

use detangle_shared::Config;
use detangle_shared::config::{ForceUnit, SensorConfig, SensorFormat};
use detangle_shared::messages::{BadInput, LineFault, RigCommand};
use detangle_shared::wire::{self, ADC_FULL_SCALE};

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
    /// Each sample is one input of `kind`, in the configured format.
    Malformed {
        /// What kind of bad input.
        kind: BadInput,
        /// How long, milliseconds.
        duration_ms: u32,
    },
    /// A mass rests on the brush, pulling `force_n` on every reading from
    /// now on (0 lifts it). Not a fault of the line, but it arrives the same way.
    Load {
        /// The mass's pull, newtons.
        force_n: f64,
    },
    /// A snag in the hair, armed now: the next time the brush comes to
    /// rest in the hair it is caught there, pulling `force_n`. It lives
    /// with the hair (`Hair::arm_snag`), since its pull depends on where
    /// the brush is; it arrives here the same way as the line's faults.
    Snag {
        /// The snag's pull where it catches, newtons.
        force_n: f64,
    },
    /// A fresh wig hung in the rig: the library's `wig`-th. Not a fault
    /// either; the hair model takes it.
    HangWig {
        /// Its place in the configuration's library.
        wig: u32,
    },
    /// A change of the arm's limit pin: the arm's controller takes it.
    LimitSwitch,
    /// The board counts on but its reading freezes: each sample prints the
    /// last reading again with its own counter and clock, as a
    /// non-blocking HX711 loop reprints its cached value when the chip
    /// stops converting.
    FrozenReading {
        /// How long, milliseconds.
        duration_ms: u32,
    },
    /// A hook in the hair, armed now: the next move in X with the brush in
    /// the hair hooks a lock on it (`Hair::arm_hook`, [`crate::hook`]).
    Hook {
        /// How much harder the lock pulls per millimetre of X travel, newtons per millimetre.
        n_per_mm: f64,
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
            LineFault::Malformed => Fault::Malformed {
                kind: command.bad_input,
                duration_ms: command.duration_ms,
            },
            LineFault::Load => Fault::Load {
                force_n: command.force_n,
            },
            LineFault::Snag => Fault::Snag {
                force_n: command.force_n,
            },
            LineFault::HangWig => Fault::HangWig { wig: command.wig },
            LineFault::LimitSwitch => Fault::LimitSwitch,
            LineFault::FrozenReading => Fault::FrozenReading {
                duration_ms: command.duration_ms,
            },
            LineFault::Hook => Fault::Hook {
                n_per_mm: command.force_n,
            },
        }
    }
}

/// As the record writes it: `spike 25`, `stuck 200`, `silence 200`,
/// `garbage 200`, `unplug 200`, `malformed not-utf8 200`, `load 4.9`,
/// `snag 6`, `hang-wig 3`, `limit-switch`, `frozen-reading 200`, `hook 1.5`.
impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Fault::Spike { force_n } => write!(f, "spike {force_n}"),
            Fault::Stuck { duration_ms } => write!(f, "stuck {duration_ms}"),
            Fault::Silence { duration_ms } => write!(f, "silence {duration_ms}"),
            Fault::Garbage { duration_ms } => write!(f, "garbage {duration_ms}"),
            Fault::Unplug { duration_ms } => write!(f, "unplug {duration_ms}"),
            Fault::Malformed { kind, duration_ms } => {
                write!(f, "malformed {} {duration_ms}", kind.name())
            }
            Fault::Load { force_n } => write!(f, "load {force_n}"),
            Fault::Snag { force_n } => write!(f, "snag {force_n}"),
            Fault::HangWig { wig } => write!(f, "hang-wig {wig}"),
            Fault::LimitSwitch => write!(f, "limit-switch"),
            Fault::FrozenReading { duration_ms } => write!(f, "frozen-reading {duration_ms}"),
            Fault::Hook { n_per_mm } => write!(f, "hook {n_per_mm}"),
        }
    }
}

/// The fault in force, with when it ends.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Active {
    Spike { force_n: f64 },
    Stuck { until_ns: u64 },
    FrozenReading { until_ns: u64 },
    Silence { until_ns: u64 },
    Garbage { until_ns: u64, sent: usize },
    Malformed { until_ns: u64, kind: BadInput },
}

/// What a garbled line looks like: bytes of the wrong baud rate, a broken
/// frame, a board's error text. None parses as a force.
const GARBAGE: [&str; 4] = ["\u{7f}#@~x", "3.1.4", "ERR OVLD", "-"];
/// Bytes of a binary board that lost its framing: no sync byte among them.
const BINARY_JUNK: &[u8] = &[0x00, 0x13, 0x37, 0xFF, 0x42];
/// What the board prints when it boots.
pub const BANNER: [&str; 2] = ["HX711 load cell v2.1 (detangle rig)", "taring... done"];
/// Bytes of a line that a cut leaves: the last few of the one an open cuts
/// into, the first few of the one a reset cuts off.
const CUT_TAIL: usize = 3;

/// What one sample was sent as.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sent {
    /// The hair's reading.
    Reading,
    /// An injected spike of this many newtons.
    Spike(f64),
    /// An injected bad input of this kind.
    Bad(BadInput),
    /// A junk line of the garbage fault.
    Garbage,
}

/// One sample's bytes for the load-cell client.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line<'a> {
    /// The bytes, with their line end (or a whole frame).
    pub bytes: &'a [u8],
    /// What they carry.
    pub sent: Sent,
}

/// How the board prints one sample, in the configured format.
#[derive(Debug, Clone)]
struct Printer {
    format: SensorFormat,
    unit: ForceUnit,
    ending: &'static str,
    /// Digits after the decimal point of a number, a CSV value and a
    /// labelled newton reading (`rig.decimals`).
    decimals: usize,
    /// 0-based fields of a CSV line: the reading's, the counter's, how many.
    csv_field: usize,
    csv_counter: Option<usize>,
    csv_fields: usize,
    adc_zero: f64,
    adc_per_n: f64,
}

impl Printer {
    fn new(config: &Config) -> Printer {
        let sensor = &config.sensor;
        let csv_field = (sensor.csv_field as usize).saturating_sub(1);
        let csv_counter = (sensor.csv_counter_field as usize).checked_sub(1);
        Printer {
            format: sensor.format,
            unit: sensor.unit,
            ending: config.rig.line_ending.as_str(),
            decimals: config.rig.decimals as usize,
            csv_field,
            csv_counter,
            csv_fields: (csv_field + 1).max(csv_counter.map_or(0, |c| c + 1)).max(2),
            adc_zero: config.rig.adc_zero_counts,
            adc_per_n: config.rig.adc_counts_per_newton,
        }
    }

    /// The ADC's count for `force_n`, pinned at full scale as the chip does.
    fn count(&self, force_n: f64) -> i32 {
        let count = (self.adc_zero + force_n * self.adc_per_n).round();
        count.clamp(f64::from(-ADC_FULL_SCALE - 1), f64::from(ADC_FULL_SCALE)) as i32
    }

    /// Appends the sample `counter` reading `force_n` at `t_ms` since boot.
    /// A number, a CSV value and a labelled newton reading have
    /// `rig.decimals` digits; labelled grams and kilograms keep the fixed
    /// digits of the boards that print them.
    fn reading(&self, out: &mut Vec<u8>, counter: u64, t_ms: u64, force_n: f64) {
        let in_unit = force_n / self.unit.newtons_per_unit();
        let digits = self.decimals;
        // Writing to a Vec cannot fail.
        let _ = match self.format {
            SensorFormat::Number => write!(out, "{in_unit:.digits$}"),
            SensorFormat::Counts => write!(out, "{}", self.count(force_n)),
            SensorFormat::Labelled => match self.unit {
                ForceUnit::Newtons => write!(out, "F: {in_unit:.digits$} N"),
                ForceUnit::Grams => write!(out, "Reading: {in_unit:.2} g"),
                ForceUnit::Kilograms => write!(out, "w={in_unit:.5}kg"),
            },
            SensorFormat::Csv => {
                self.csv(out, counter, t_ms, &format!("{in_unit:.digits$}"));
                Ok(())
            }
            SensorFormat::Binary => {
                out.extend_from_slice(&wire::encode_frame(counter as u16, self.count(force_n)));
                return;
            }
        };
        out.extend_from_slice(self.ending.as_bytes());
    }

    /// A CSV line with `value` in its field, the counter in its own, and
    /// the board's clock in milliseconds in the others.
    fn csv(&self, out: &mut Vec<u8>, counter: u64, t_ms: u64, value: &str) {
        for field in 0..self.csv_fields {
            if field > 0 {
                out.push(b',');
            }
            let _ = if field == self.csv_field {
                write!(out, "{value}")
            } else if Some(field) == self.csv_counter {
                write!(out, "{counter}")
            } else {
                write!(out, "{t_ms}")
            };
        }
    }

    /// Appends one input of `kind` in this format. A kind the format cannot
    /// carry is sent as what the format shows for junk: a line that is no
    /// number, or bytes outside any frame.
    fn bad(&self, out: &mut Vec<u8>, kind: BadInput, counter: u64, t_ms: u64) {
        if self.format == SensorFormat::Binary {
            match kind {
                BadInput::BadChecksum => {
                    let mut frame = wire::encode_frame(counter as u16, self.count(0.0));
                    frame[5] ^= 0x04;
                    out.extend_from_slice(&frame);
                }
                BadInput::NotFinite => {
                    out.extend_from_slice(&wire::encode_frame(counter as u16, ADC_FULL_SCALE))
                }
                _ => out.extend_from_slice(BINARY_JUNK),
            }
            return;
        }
        let csv = self.format == SensorFormat::Csv;
        let labelled = self.format == SensorFormat::Labelled;
        match kind {
            BadInput::Empty => {}
            BadInput::NotUtf8 => out.extend_from_slice(&[0xC3, 0x28, 0xA0, 0xFF]),
            BadInput::Overlong => out.extend_from_slice(&[b'9'; 200]),
            BadInput::NotFinite if csv => self.csv(out, counter, t_ms, "nan"),
            BadInput::NotFinite if labelled => out.extend_from_slice(b"Reading: ovf"),
            BadInput::NotFinite if self.format == SensorFormat::Counts => {
                let _ = write!(out, "{ADC_FULL_SCALE}");
            }
            BadInput::NotFinite => out.extend_from_slice(b"ovf"),
            BadInput::MissingField if csv => {
                let _ = write!(out, "{counter}");
            }
            BadInput::MissingField if labelled => out.extend_from_slice(b"Reading: "),
            BadInput::UnknownUnit if labelled => out.extend_from_slice(b"w=1.52furlong"),
            _ if csv => self.csv(out, counter, t_ms, "ERR"),
            _ => out.extend_from_slice(b"ERR 3"),
        }
        out.extend_from_slice(self.ending.as_bytes());
    }
}

/// What the board prints for each due sample: the hair's reading (plus any
/// mass resting on the brush) in the configured format, or what the
/// injected fault makes of it. A fault applies to the samples asked for
/// after it started; a new fault replaces the one in force.
#[derive(Debug, Clone)]
pub struct Firmware {
    printer: Printer,
    active: Option<Active>,
    /// A mass resting on the brush, newtons.
    load_n: f64,
    /// The board's sample counter, from 0 at each boot.
    counter: u64,
    boot_ns: u64,
    /// The last sample's bytes, which a stuck line repeats.
    bytes: Vec<u8>,
    /// The last reading printed, newtons, which a frozen reading repeats.
    reading_n: Option<f64>,
}

impl Firmware {
    /// The board for `config`, booted at `now_ns`, with no fault in force.
    pub fn new(config: &Config, now_ns: u64) -> Firmware {
        Firmware {
            printer: Printer::new(config),
            active: None,
            load_n: 0.0,
            counter: 0,
            boot_ns: now_ns,
            bytes: Vec::with_capacity(256),
            reading_n: None,
        }
    }

    /// Puts `fault` in force from `now_ns`, replacing any fault in force.
    /// An unplug is the terminal's, not the line's, and a snag the hair's:
    /// they change nothing here.
    pub fn start(&mut self, fault: Fault, now_ns: u64) {
        let until = |ms: u32| now_ns + u64::from(ms) * 1_000_000;
        self.active = Some(match fault {
            Fault::Unplug { .. }
            | Fault::Snag { .. }
            | Fault::Hook { .. }
            | Fault::HangWig { .. }
            | Fault::LimitSwitch => return,
            Fault::Load { force_n } => {
                self.load_n = force_n;
                return;
            }
            Fault::Spike { force_n } => Active::Spike { force_n },
            Fault::Stuck { duration_ms } => Active::Stuck {
                until_ns: until(duration_ms),
            },
            Fault::FrozenReading { duration_ms } => Active::FrozenReading {
                until_ns: until(duration_ms),
            },
            Fault::Silence { duration_ms } => Active::Silence {
                until_ns: until(duration_ms),
            },
            Fault::Garbage { duration_ms } => Active::Garbage {
                until_ns: until(duration_ms),
                sent: 0,
            },
            Fault::Malformed { kind, duration_ms } => Active::Malformed {
                until_ns: until(duration_ms),
                kind,
            },
        });
    }

    /// What the board sends when a reset at `now_ns` (the port opening,
    /// through DTR) cuts it off: the first few bytes of the line it had
    /// begun, with no line end, then its banner. The counter starts over.
    pub fn boot(&mut self, now_ns: u64) -> Vec<u8> {
        let ending = self.printer.ending.as_bytes();
        let mut out = self.bytes[..self.bytes.len().min(CUT_TAIL)].to_vec();
        for line in BANNER {
            out.extend_from_slice(line.as_bytes());
            out.extend_from_slice(ending);
        }
        self.counter = 0;
        self.boot_ns = now_ns;
        out
    }

    /// The last few bytes of the latest line with its line end, as a host
    /// that opens the port mid-line reads them first (nothing before the
    /// first sample).
    pub fn cut_tail(&self) -> Vec<u8> {
        let ending = self.printer.ending.len();
        if self.printer.format == SensorFormat::Binary || self.bytes.len() <= ending {
            return self.bytes[self.bytes.len().saturating_sub(CUT_TAIL)..].to_vec();
        }
        let text = &self.bytes[..self.bytes.len() - ending];
        let mut out = text[text.len().saturating_sub(CUT_TAIL)..].to_vec();
        out.extend_from_slice(&self.bytes[text.len()..]);
        out
    }

    /// The bytes for the sample due at `t_ns`, when the hair reads
    /// `force_n` newtons; `None` when the line is silent.
    pub fn sample(&mut self, t_ns: u64, force_n: f64) -> Option<Line<'_>> {
        let force_n = force_n + self.load_n;
        let counter = self.counter;
        let t_ms = t_ns.saturating_sub(self.boot_ns) / 1_000_000;
        let mut sent = Sent::Reading;
        match self.active {
            Some(Active::Spike { force_n }) => {
                self.active = None;
                self.print(counter, t_ms, force_n);
                sent = Sent::Spike(force_n);
            }
            Some(Active::Stuck { until_ns }) if t_ns < until_ns => {
                // Frozen at the last sample; at the very start, at this one.
                if self.bytes.is_empty() {
                    self.print(counter, t_ms, force_n);
                }
            }
            Some(Active::FrozenReading { until_ns }) if t_ns < until_ns => {
                // The cached conversion, counted and timed afresh.
                let frozen_n = self.reading_n.unwrap_or(force_n);
                self.print(counter, t_ms, frozen_n);
            }
            Some(Active::Silence { until_ns }) if t_ns < until_ns => return None,
            Some(Active::Garbage {
                until_ns,
                sent: count,
            }) if t_ns < until_ns => {
                self.bytes.clear();
                self.bytes
                    .extend_from_slice(GARBAGE[count % GARBAGE.len()].as_bytes());
                self.bytes.extend_from_slice(self.printer.ending.as_bytes());
                self.active = Some(Active::Garbage {
                    until_ns,
                    sent: count + 1,
                });
                sent = Sent::Garbage;
            }
            Some(Active::Malformed { until_ns, kind }) if t_ns < until_ns => {
                self.bytes.clear();
                self.printer.bad(&mut self.bytes, kind, counter, t_ms);
                sent = Sent::Bad(kind);
            }
            _ => {
                self.active = None;
                self.print(counter, t_ms, force_n);
            }
        }
        self.counter += 1;
        Some(Line {
            bytes: &self.bytes,
            sent,
        })
    }

    fn print(&mut self, counter: u64, t_ms: u64, force_n: f64) {
        self.reading_n = Some(force_n);
        self.bytes.clear();
        self.printer
            .reading(&mut self.bytes, counter, t_ms, force_n);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hair::Hair;
    use detangle_shared::config::LineEnding;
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

    /// The default configuration with LF line ends, in `format` and `unit`.
    fn config(format: SensorFormat, unit: ForceUnit) -> Config {
        let mut config = Config::default();
        config.rig.line_ending = LineEnding::Lf;
        config.sensor.format = format;
        config.sensor.unit = unit;
        config
    }

    fn lf() -> Firmware {
        Firmware::new(&config(SensorFormat::Number, ForceUnit::Newtons), 0)
    }

    fn text(board: &mut Firmware, t_ns: u64, force_n: f64) -> Option<String> {
        board
            .sample(t_ns, force_n)
            .map(|line| String::from_utf8_lossy(line.bytes).into_owned())
    }

    #[test]
    fn numbers_are_printed_in_the_configured_unit() {
        let mut board = lf();
        let pi = std::f64::consts::PI;
        assert_eq!(text(&mut board, 0, pi).as_deref(), Some("3.1416\n"));
        assert_eq!(text(&mut board, 0, -0.02).as_deref(), Some("-0.0200\n"));
        let mut grams = Firmware::new(&config(SensorFormat::Number, ForceUnit::Grams), 0);
        assert_eq!(text(&mut grams, 0, 1.0).as_deref(), Some("101.9716\n"));
        let mut kilograms = Firmware::new(&config(SensorFormat::Number, ForceUnit::Kilograms), 0);
        assert_eq!(
            text(&mut kilograms, 0, 9.80665).as_deref(),
            Some("1.0000\n")
        );
    }

    #[test]
    fn by_default_the_number_csv_and_labelled_newtons_have_four_decimals() {
        let mut board = lf();
        assert_eq!(text(&mut board, 0, 0.5).as_deref(), Some("0.5000\n"));
        let mut labelled = Firmware::new(&config(SensorFormat::Labelled, ForceUnit::Newtons), 0);
        assert_eq!(
            text(&mut labelled, 0, 0.5).as_deref(),
            Some("F: 0.5000 N\n")
        );
        let mut csv = Firmware::new(&config(SensorFormat::Csv, ForceUnit::Newtons), 0);
        assert_eq!(text(&mut csv, 0, 0.5).as_deref(), Some("0.5000,0\n"));
    }

    #[test]
    fn fewer_decimals_set_every_decimal_format_but_labelled_grams_and_kilograms() {
        let with = |format, unit, decimals| {
            let mut config = config(format, unit);
            config.rig.decimals = decimals;
            Firmware::new(&config, 0)
        };
        let cases = [
            (SensorFormat::Number, ForceUnit::Newtons, "1.2\n"),
            (SensorFormat::Csv, ForceUnit::Newtons, "1.2,0\n"),
            (SensorFormat::Labelled, ForceUnit::Newtons, "F: 1.2 N\n"),
            (
                SensorFormat::Labelled,
                ForceUnit::Grams,
                "Reading: 125.40 g\n",
            ),
            (
                SensorFormat::Labelled,
                ForceUnit::Kilograms,
                "w=0.12540kg\n",
            ),
        ];
        for (format, unit, expected) in cases {
            let force_n = 0.1254 * ForceUnit::Kilograms.newtons_per_unit();
            let line = text(&mut with(format, unit, 1), 0, force_n);
            assert_eq!(line.as_deref(), Some(expected), "{format:?} {unit:?}");
        }
        let mut zero = with(SensorFormat::Number, ForceUnit::Newtons, 0);
        assert_eq!(text(&mut zero, 0, 2.4).as_deref(), Some("2\n"));
    }

    #[test]
    fn a_quiet_board_at_rest_printing_two_decimals_mostly_repeats_itself() {
        let mut config = config(SensorFormat::Number, ForceUnit::Newtons);
        config.rig.decimals = 2;
        config.rig.noise_n = 0.002;
        config.validate().unwrap();
        let mut hair = Hair::new(config.wig(), &config);
        let mut board = Firmware::new(&config, 0);
        let lines: Vec<String> = (0..100)
            .map(|i| text(&mut board, i * MS, hair.sample_n()).unwrap())
            .collect();
        // As on an Arduino board, a reading just below zero prints `-0.00`;
        // the sensor reads it as 0, as does the watchdog's stuck test.
        let values: Vec<f64> = lines
            .iter()
            .map(|l| l.trim_end().parse().unwrap())
            .collect();
        let repeats = values.windows(2).filter(|w| w[0] == w[1]).count();
        assert!(repeats > 80, "{repeats} of 99 repeat: {lines:?}");
        // With the default four decimals, the same noise hardly ever repeats.
        config.rig.decimals = 4;
        let mut hair = Hair::new(config.wig(), &config);
        let mut board = Firmware::new(&config, 0);
        let lines: Vec<String> = (0..100)
            .map(|i| text(&mut board, i * MS, hair.sample_n()).unwrap())
            .collect();
        let repeats = lines.windows(2).filter(|w| w[0] == w[1]).count();
        assert!(repeats < 20, "{repeats} of 99 repeat: {lines:?}");
    }

    #[test]
    fn every_format_prints_as_its_boards_do() {
        let g = ForceUnit::Grams.newtons_per_unit();
        let cases = [
            (SensorFormat::Counts, ForceUnit::Newtons, 1.5, "71000\n"),
            (
                SensorFormat::Labelled,
                ForceUnit::Grams,
                123.45 * g,
                "Reading: 123.45 g\n",
            ),
            (
                SensorFormat::Labelled,
                ForceUnit::Kilograms,
                15.2 * g * 100.0,
                "w=1.52000kg\n",
            ),
            (
                SensorFormat::Labelled,
                ForceUnit::Newtons,
                2.0,
                "F: 2.0000 N\n",
            ),
        ];
        for (format, unit, force_n, expected) in cases {
            let mut board = Firmware::new(&config(format, unit), 0);
            assert_eq!(
                text(&mut board, 0, force_n).as_deref(),
                Some(expected),
                "{format:?}"
            );
        }
        let mut csv = config(SensorFormat::Csv, ForceUnit::Newtons);
        csv.sensor.csv_field = 3;
        csv.sensor.csv_counter_field = 1;
        csv.rig.line_ending = LineEnding::Crlf;
        let mut board = Firmware::new(&csv, 0);
        assert_eq!(text(&mut board, 0, 1.0).as_deref(), Some("0,0,1.0000\r\n"));
        assert_eq!(
            text(&mut board, 7_000_000, 2.0).as_deref(),
            Some("1,7,2.0000\r\n")
        );

        let mut board = Firmware::new(&config(SensorFormat::Binary, ForceUnit::Newtons), 0);
        for counter in 0..3 {
            let line = board.sample(0, -0.5).unwrap();
            let frame: [u8; wire::FRAME_LEN] = line.bytes.try_into().unwrap();
            assert_eq!(wire::decode_frame(&frame), Ok((counter, 8000 - 21_000)));
        }
    }

    #[test]
    fn an_open_and_a_reset_cut_lines_then_the_banner_comes_and_the_count_starts_over() {
        // The tail of `1.2500` reads as 500 N: the sensor must drop it.
        let mut board = lf();
        board.sample(0, 1.25);
        assert_eq!(board.cut_tail(), b"500\n");
        // A reset cuts the next line after `1.2`, which runs into the banner.
        let boot = board.boot(10_000_000);
        let expected = format!("1.2{}\n{}\n", BANNER[0], BANNER[1]);
        assert_eq!(String::from_utf8(boot).unwrap(), expected);

        let mut csv = config(SensorFormat::Csv, ForceUnit::Newtons);
        csv.sensor.csv_counter_field = 2;
        let mut board = Firmware::new(&csv, 0);
        for _ in 0..5 {
            board.sample(0, 1.25);
        }
        board.boot(10_000_000);
        assert_eq!(
            text(&mut board, 10_000_000, 1.0).as_deref(),
            Some("1.0000,0\n")
        );
    }

    #[test]
    fn a_resting_mass_adds_its_pull_until_lifted() {
        let mut board = lf();
        board.start(Fault::Load { force_n: 4.9 }, 0);
        assert_eq!(text(&mut board, 1, 0.1).as_deref(), Some("5.0000\n"));
        board.start(Fault::Load { force_n: 0.0 }, 2);
        assert_eq!(text(&mut board, 3, 0.1).as_deref(), Some("0.1000\n"));
    }

    /// Runs the firmware at 1 kHz from 0 to `end_ns`, polled every
    /// `poll_ns`, the hair reading each sample's number; starts each fault
    /// of `schedule` when its time comes. Returns each line sent, with the
    /// time it was due and whether it was the spike.
    fn run(schedule: &[(u64, Fault)], end_ns: u64, poll_ns: u64) -> Vec<(u64, String, bool)> {
        let config = config(SensorFormat::Number, ForceUnit::Newtons);
        let mut cell = LoadCell::new(&config.sensor, 0);
        let mut board = Firmware::new(&config, 0);
        let mut schedule = schedule.iter().peekable();
        let mut sent = vec![];
        let mut sample = 0;
        let mut now = 0;
        while now <= end_ns {
            while cell.take_due(now) {
                let due = cell.next_due_ns() - MS;
                if let Some(line) = board.sample(due, f64::from(sample)) {
                    let text = String::from_utf8_lossy(line.bytes).into_owned();
                    sent.push((due, text, matches!(line.sent, Sent::Spike(_))));
                }
                sample += 1;
            }
            while let Some((_, fault)) = schedule.next_if(|(at, _)| *at <= now) {
                board.start(*fault, now);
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
        let mut board = Firmware::new(&config(SensorFormat::Number, ForceUnit::Grams), 0);
        board.start(Fault::Spike { force_n: 9.80665 }, 0);
        let line = board.sample(1, 0.0).unwrap();
        assert_eq!(
            line,
            Line {
                bytes: b"1000.0000\n",
                sent: Sent::Spike(9.80665)
            }
        );
        assert_eq!(text(&mut board, 2, 0.0).as_deref(), Some("0.0000\n"));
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
        let mut board = lf();
        board.start(Fault::Stuck { duration_ms: 3 }, 0);
        assert_eq!(text(&mut board, MS, 7.0).as_deref(), Some("7.0000\n"));
        assert_eq!(text(&mut board, 2 * MS, 8.0).as_deref(), Some("7.0000\n"));
        assert_eq!(text(&mut board, 3 * MS, 9.0).as_deref(), Some("9.0000\n"));
    }

    #[test]
    fn a_frozen_reading_repeats_the_value_with_the_counter_counting_on() {
        let mut csv = config(SensorFormat::Csv, ForceUnit::Newtons);
        csv.sensor.csv_field = 2;
        csv.sensor.csv_counter_field = 1;
        let mut board = Firmware::new(&csv, 0);
        assert_eq!(text(&mut board, 0, 1.5).as_deref(), Some("0,1.5000\n"));
        board.start(Fault::FrozenReading { duration_ms: 2 }, MS / 2);
        assert_eq!(text(&mut board, MS, 1.6).as_deref(), Some("1,1.5000\n"));
        assert_eq!(text(&mut board, 2 * MS, 1.7).as_deref(), Some("2,1.5000\n"));
        assert_eq!(
            text(&mut board, 3 * MS, 1.8).as_deref(),
            Some("3,1.8000\n"),
            "converting again"
        );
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
                assert!(GARBAGE.contains(&text.trim_end()), "{text:?}");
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
        let mut board = lf();
        assert!(board.sample(0, 1.0).is_some());
        board.start(spike, MS);
        board.start(Fault::Stuck { duration_ms: 2 }, MS);
        for t in [2 * MS, 3 * MS - 1] {
            let line = board.sample(t, 5.0).unwrap();
            assert_eq!(
                line,
                Line {
                    bytes: b"1.0000\n",
                    sent: Sent::Reading
                }
            );
        }
        assert_eq!(text(&mut board, 3 * MS, 5.0).as_deref(), Some("5.0000\n"));
    }

    #[test]
    fn commands_become_faults_recorded_by_name() {
        let command = |fault, force_n, duration_ms| RigCommand {
            stamp: Stamp::default(),
            fault,
            force_n,
            duration_ms,
            bad_input: BadInput::NotUtf8,
            wig: 0,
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
        let malformed = Fault::from(&command(LineFault::Malformed, 0.0, 50));
        assert_eq!(malformed.to_string(), "malformed not-utf8 50");
        let load = Fault::from(&command(LineFault::Load, 4.9, 0));
        assert_eq!(load, Fault::Load { force_n: 4.9 });
        let snag = Fault::from(&command(LineFault::Snag, 6.0, 0));
        assert_eq!(snag, Fault::Snag { force_n: 6.0 });
        assert_eq!(snag.to_string(), "snag 6");
        let frozen = Fault::from(&command(LineFault::FrozenReading, 0.0, 300));
        assert_eq!(frozen, Fault::FrozenReading { duration_ms: 300 });
        assert_eq!(frozen.to_string(), "frozen-reading 300");
    }
}
