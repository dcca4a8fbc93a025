//! The load cell's items: is the line's format the configured one, how
//! fast does the board send, how fine does it print and how noisy is it at
//! rest, does it repeat itself, does it count its samples.
//!
//! The readings come from the port itself, through the sensor's own
//! decoder ([`detangle_sensor::decode`]), or from the bus while the sensor
//! runs. The arithmetic (rate, step, runs, noise) is plain functions on
//! the samples, unit-tested below.

use std::io::{ErrorKind, Read};
use std::time::{Duration, Instant};

use detangle_sensor::calibration::{Calibration, CounterGaps};
use detangle_sensor::decode::{Decoded, Decoder};
use detangle_shared::Config;
use detangle_shared::clock;
use detangle_shared::config::{SensorConfig, SensorFormat};
use detangle_shared::messages::{BadInput, ForceSample, SensorLink};

use super::{Device, Item, significant};
use crate::calibrate::describe_rejected;
use crate::status::Heard;

/// Readings needed before anything but the format is judged.
pub const MIN_READINGS: usize = 5;
/// How far the measured rate may lie from `sensor.rate_hz`, as a share.
pub const RATE_TOLERANCE: f64 = 0.1;

/// One reading, as the sensor would publish it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// When its bytes were read, monotonic nanoseconds.
    pub at_ns: u64,
    /// Calibrated, newtons.
    pub force_n: f64,
    /// The board's counter, where the format carries one.
    pub counter: Option<u64>,
}

/// What the line gave in the window.
#[derive(Debug, Clone, PartialEq)]
pub struct Capture {
    /// Every reading, oldest first.
    pub samples: Vec<Sample>,
    /// Inputs that gave no reading, by kind ([`BadInput::index`]);
    /// `not-finite` readings are counted here too.
    pub rejected: [u64; BadInput::ALL.len()],
    /// Samples the board counted that never arrived.
    pub lost: u64,
    /// The bytes read, for guessing the format; empty from the bus.
    pub bytes: Vec<u8>,
    /// The sensor's link, when read from the bus.
    pub link: Option<SensorLink>,
    /// Samples the sensor published since it started, when read from the
    /// bus: what its rejected counts, kept as long, are weighed against.
    pub published: Option<u64>,
}

impl Capture {
    /// Reads `sensor.port` for `window` through the sensor's decoder; a
    /// port that does not open is a failed item naming it.
    pub fn from_port(sensor: &SensorConfig, window: Duration) -> Result<Capture, Item> {
        let mut port = serialport::new(&sensor.port, sensor.baud)
            .timeout(Duration::from_millis(5))
            .open_native()
            .map_err(|e| {
                Item::fail(
                    Device::LoadCell,
                    "open",
                    format!("cannot open {}: {e}", sensor.port),
                    "sensor.port",
                    "the load cell's device",
                    "the device the board is on (a udev rule names it; ls /dev/serial/by-id)",
                )
            })?;
        // What waits from before the open is old, and on a pseudo-terminal
        // nobody read it may hold a line cut by a full buffer and joined to
        // a later one (`48` + `1.111`): drop it, as `detangle calibrate` does.
        let _ = serialport::SerialPort::clear(&port, serialport::ClearBuffer::Input);
        let mut decoder = Decoder::new(sensor);
        decoder.reset();
        let calibration = Calibration::new(sensor);
        let modulus = decoder.counter_modulus();
        let mut gaps = CounterGaps::default();
        let mut capture = Capture {
            samples: vec![],
            rejected: [0; BadInput::ALL.len()],
            lost: 0,
            bytes: vec![],
            link: None,
            published: None,
        };
        let mut buffer = [0u8; 512];
        let end = Instant::now() + window;
        while Instant::now() < end {
            let n = match port.read(&mut buffer) {
                Ok(0) => break,
                Ok(n) => n,
                Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::Interrupted) => {
                    continue;
                }
                Err(_) => break,
            };
            let at_ns = clock::now_ns();
            capture.bytes.extend_from_slice(&buffer[..n]);
            decoder.feed(&buffer[..n], |decoded| match decoded {
                Decoded::Reading(reading) => {
                    if let Some(counter) = reading.counter {
                        gaps.observe(counter, modulus);
                    }
                    capture.samples.push(Sample {
                        at_ns,
                        force_n: calibration.newtons(reading.value),
                        counter: reading.counter,
                    });
                }
                Decoded::NotFinite => capture.rejected[BadInput::NotFinite.index()] += 1,
                Decoded::Rejected(kind) => capture.rejected[kind.index()] += 1,
            });
        }
        capture.lost = gaps.lost();
        Ok(capture)
    }

    /// The samples and the sensor's health heard on the bus.
    pub fn from_bus(heard: &Heard) -> Capture {
        let counter = |s: &ForceSample| {
            (s.device_counter != ForceSample::NO_COUNTER).then_some(s.device_counter)
        };
        Capture {
            samples: heard
                .forces
                .iter()
                .filter(|s| s.force_n.is_finite())
                .map(|s| Sample {
                    at_ns: s.stamp.timestamp_ns,
                    force_n: s.force_n,
                    counter: counter(s),
                })
                .collect(),
            rejected: heard.health.map(|h| h.rejected).unwrap_or_default(),
            lost: heard.health.map_or(0, |h| h.lost),
            bytes: vec![],
            link: heard.health.map(|h| h.link),
            published: heard.health.map(|h| h.samples),
        }
    }

    /// Inputs that are neither readings nor what a board sends at a reset
    /// (banner, empty lines).
    fn bad(&self) -> u64 {
        BadInput::ALL
            .iter()
            .filter(|k| !matches!(k, BadInput::Banner | BadInput::Empty))
            .map(|k| self.rejected[k.index()])
            .sum()
    }

    fn forces(&self) -> Vec<f64> {
        self.samples.iter().map(|s| s.force_n).collect()
    }

    fn times(&self) -> Vec<u64> {
        self.samples.iter().map(|s| s.at_ns).collect()
    }
}

/// True when `readings` with `bad` other inputs are the format's: at least
/// [`MIN_READINGS`], and no more than one input in twenty rejected.
fn recognised(readings: usize, bad: u64) -> bool {
    readings >= MIN_READINGS && bad * 20 <= readings as u64 + bad
}

/// The format item: the line reads as `sensor.format`; when it does not,
/// the format that would read it, tried on the same bytes.
pub fn format(capture: &Capture, config: &Config) -> Item {
    let sensor = &config.sensor;
    let readings = capture.samples.len();
    let bad = capture.bad();
    let measured = format!(
        "{} as {}: {readings} readings, rejected {}{}",
        sensor.port,
        format_name(sensor),
        describe_rejected(&capture.rejected),
        if capture.published.is_some() {
            " since the sensor started"
        } else {
            ""
        }
    );
    let weighed = capture.published.map_or(readings, |n| n as usize);
    if recognised(readings, 0) && recognised(weighed, bad) {
        return Item::pass(Device::LoadCell, "format", measured);
    }
    if capture.link.is_some_and(|l| l != SensorLink::Open) {
        return Item::fail(
            Device::LoadCell,
            "format",
            format!(
                "{measured}; the sensor's link is {:?}",
                capture.link.unwrap()
            ),
            "sensor.port",
            "the load cell's device",
            "the sensor cannot open its port",
        );
    }
    if let Some(other) = guess(&capture.bytes, sensor) {
        return Item::fail(
            Device::LoadCell,
            "format",
            measured,
            "sensor.format",
            format_name(&other),
            "the same bytes read as this format",
        );
    }
    let garbled = capture.rejected[BadInput::NotUtf8.index()] * 2 > bad;
    Item::fail(
        Device::LoadCell,
        "format",
        measured,
        if garbled {
            "sensor.baud"
        } else {
            "sensor.format"
        },
        if garbled {
            "the board's baud rate".to_string()
        } else {
            "the board's format (docs/load-cell.md)".to_string()
        },
        if garbled {
            "the bytes are not text: a wrong baud rate garbles them"
        } else {
            "no format detangle reads fits these bytes"
        },
    )
}

/// How the configuration names `sensor`'s format.
fn format_name(sensor: &SensorConfig) -> String {
    let name = serde_json::to_string(&sensor.format).expect("a plain enum");
    match sensor.format {
        SensorFormat::Csv => format!(
            "{name} (csv_field {}, csv_counter_field {})",
            sensor.csv_field, sensor.csv_counter_field
        ),
        _ => name,
    }
}

/// The first format that reads `bytes`, other than the configured one.
fn guess(bytes: &[u8], sensor: &SensorConfig) -> Option<SensorConfig> {
    let with = |format, csv_field| SensorConfig {
        format,
        csv_field,
        csv_counter_field: 0,
        ..sensor.clone()
    };
    let mut candidates = vec![
        with(SensorFormat::Number, 1),
        with(SensorFormat::Labelled, 1),
        with(SensorFormat::Counts, 1),
        with(SensorFormat::Binary, 1),
    ];
    candidates.extend((1..=6).map(|field| with(SensorFormat::Csv, field)));
    candidates.into_iter().find(|candidate| {
        if candidate.format == sensor.format && candidate.csv_field == sensor.csv_field {
            return false;
        }
        let mut decoder = Decoder::new(candidate);
        decoder.reset();
        let (mut readings, mut bad) = (0, 0);
        decoder.feed(bytes, |decoded| match decoded {
            Decoded::Reading(_) | Decoded::NotFinite => readings += 1,
            Decoded::Rejected(BadInput::Banner | BadInput::Empty) => {}
            Decoded::Rejected(_) => bad += 1,
        });
        recognised(readings, bad)
    })
}

/// The load cell's items after the format: rate, resolution, noise, zero,
/// repeats, counter.
pub fn items(capture: &Capture, config: &Config) -> Vec<Item> {
    vec![
        rate(capture, config),
        resolution(capture, config),
        noise(capture, config),
        zero(capture, config),
        repeats(capture, config),
        counter(capture),
    ]
}

/// Samples per second from the read times of `times`: the readings after
/// the first over the time they span. `None` with fewer than three or no
/// time between them.
pub fn rate_hz(times: &[u64]) -> Option<f64> {
    let (first, last) = (*times.first()?, *times.last()?);
    let span_s = last.saturating_sub(first) as f64 / 1e9;
    (times.len() >= 3 && span_s > 0.0).then(|| (times.len() - 1) as f64 / span_s)
}

/// The longest wait between two readings, milliseconds.
pub fn max_gap_ms(times: &[u64]) -> f64 {
    times
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]) as f64 / 1e6)
        .fold(0.0, f64::max)
}

/// The measured rate, or the configured one when too few readings came.
pub fn measured_rate(capture: &Capture, config: &Config) -> f64 {
    rate_hz(&capture.times()).unwrap_or(config.sensor.rate_hz)
}

fn rate(capture: &Capture, config: &Config) -> Item {
    let configured = config.sensor.rate_hz;
    let Some(measured) = rate_hz(&capture.times()) else {
        return Item::fail(
            Device::LoadCell,
            "rate",
            format!("{} readings: too few to measure", capture.samples.len()),
            "sensor.port",
            "the load cell's device",
            "the board sends too little to judge",
        );
    };
    let text = format!("{measured:.1} Hz measured, sensor.rate_hz = {configured}");
    if (measured / configured - 1.0).abs() <= RATE_TOLERANCE {
        return Item::pass(Device::LoadCell, "rate", text);
    }
    Item::fail(
        Device::LoadCell,
        "rate",
        text,
        "sensor.rate_hz",
        significant(measured.clamp(10.0, 2000.0), 2).to_string(),
        "the board's own rate: the watchdog's automatic staleness bound and the tare's time derive from it",
    )
}

/// The smallest step between two different values, the line's printed
/// resolution; `None` when every value is the same.
pub fn step(values: &[f64]) -> Option<f64> {
    let mut sorted: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    let largest = sorted.iter().map(|v| v.abs()).fold(0.0, f64::max);
    let floor = largest * 1e-9 + 1e-12;
    sorted
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > floor)
        .min_by(f64::total_cmp)
}

/// Decimals a step of `step` prints with: 0.001 is 3.
pub fn decimals(step: f64) -> u32 {
    (-step.log10()).round().max(0.0) as u32
}

fn resolution(capture: &Capture, config: &Config) -> Item {
    let finest = config.controller.finish_delta_n / 4.0;
    let Some(step_n) = step(&capture.forces()) else {
        return Item::pass(
            Device::LoadCell,
            "resolution",
            "every reading the same: the step does not show at rest",
        );
    };
    let reading_step = step_n / config.sensor.scale.abs();
    let text = if config.sensor.format.is_counts() {
        format!(
            "step {step_n:.2e} N ({} counts)",
            significant(reading_step, 2)
        )
    } else {
        format!(
            "step {} N ({} decimals printed)",
            significant(step_n, 2),
            decimals(reading_step)
        )
    };
    if step_n <= finest {
        return Item::pass(Device::LoadCell, "resolution", text);
    }
    Item::fail(
        Device::LoadCell,
        "resolution",
        format!("{text}, coarser than {finest} N"),
        "the board's output",
        format!("a step of at most {finest} N (more decimals, or a finer unit)"),
        "the finish test compares peaks controller.finish_delta_n apart",
    )
}

/// Mean, standard deviation and spread (largest less smallest) of `values`.
pub fn spread(values: &[f64]) -> (f64, f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    (mean, variance.sqrt(), (hi - lo).max(0.0))
}

fn noise(capture: &Capture, config: &Config) -> Item {
    let (_, sigma, range) = spread(&capture.forces());
    let text = format!("at rest {sigma:.4} N rms, {range:.3} N from lowest to highest");
    let rise = config.watchdog.withdraw_rise_n;
    if range > rise {
        let suggested = (range * 1.5 * 20.0).ceil() / 20.0;
        return Item::fail(
            Device::LoadCell,
            "noise",
            text,
            "watchdog.withdraw_rise_n",
            if suggested <= 2.0 {
                suggested.to_string()
            } else {
                "at most 2: quieten the load cell (shielded cable, the board's filter)".into()
            },
            format!(
                "a withdrawal stops when the pull rises {rise} N, and the noise alone spans more"
            ),
        );
    }
    let finish = config.controller.finish_delta_n;
    if 4.0 * sigma > finish {
        return Item::fail(
            Device::LoadCell,
            "noise",
            text,
            "controller.finish_delta_n",
            significant(4.0 * sigma, 2).to_string(),
            "two peaks closer than four times the noise cannot be told apart",
        );
    }
    Item::pass(Device::LoadCell, "noise", text)
}

fn zero(capture: &Capture, config: &Config) -> Item {
    let (mean, _, _) = spread(&capture.forces());
    let limit = config.sensor.tare_limit_n;
    // `+ 0.0` prints a mean of -0.0001 as 0.000, not -0.000.
    let text = format!(
        "mean at rest {:.3} N",
        (mean * 1000.0).round() / 1000.0 + 0.0
    );
    if mean.abs() <= limit {
        return Item::pass(Device::LoadCell, "zero", text);
    }
    Item::fail(
        Device::LoadCell,
        "zero",
        format!("{text}, more than sensor.tare_limit_n ({limit} N) from 0"),
        "sensor.zero and sensor.scale",
        "what detangle calibrate measures",
        "with nothing on the brush the force must read 0; a tare refuses to move the zero this far",
    )
}

/// The longest run of exactly equal readings: how many, and how long
/// from its first reading to its last, milliseconds.
pub fn longest_run(samples: &[Sample]) -> (u64, f64) {
    let mut best = (0, 0.0);
    let mut start = 0;
    for i in 0..samples.len() {
        if i + 1 == samples.len() || samples[i + 1].force_n != samples[start].force_n {
            let count = (i - start + 1) as u64;
            let ms = samples[i].at_ns.saturating_sub(samples[start].at_ns) as f64 / 1e6;
            if count > best.0 {
                best = (count, ms);
            }
            start = i + 1;
        }
    }
    best
}

/// True when a run of `run` outlasts the watchdog's stuck window: the
/// watchdog then takes the line for a quiet one, with no stuck test by value.
pub fn outlasts_stuck_window(run: (u64, f64), config: &Config) -> bool {
    run.0 >= config.watchdog.stuck_after_samples && run.1 >= config.watchdog.stuck_after_ms
}

/// True when the line carries the board's counter.
pub fn has_counter(capture: &Capture) -> bool {
    !capture.samples.is_empty() && capture.samples.iter().all(|s| s.counter.is_some())
}

fn repeats(capture: &Capture, config: &Config) -> Item {
    let run = longest_run(&capture.samples);
    let text = format!(
        "longest run of equal readings {} ({:.0} ms); stuck window {} ms and {} readings",
        run.0, run.1, config.watchdog.stuck_after_ms, config.watchdog.stuck_after_samples
    );
    if has_counter(capture) || !outlasts_stuck_window(run, config) {
        return Item::pass(Device::LoadCell, "repeats", text);
    }
    Item::fail(
        Device::LoadCell,
        "repeats",
        format!("{text}: a quiet line, on which a frozen board looks the same"),
        "sensor.format",
        "\"csv\" with sensor.csv_counter_field, or \"binary\" (a board format with a counter)",
        "without a counter the watchdog cannot tell a frozen board on a quiet line",
    )
}

/// Readings whose counter stood where the one before left it.
fn frozen_counts(samples: &[Sample]) -> usize {
    samples
        .windows(2)
        .filter(|w| w[0].counter.is_some() && w[0].counter == w[1].counter)
        .count()
}

fn counter(capture: &Capture) -> Item {
    if !has_counter(capture) {
        return Item::pass(
            Device::LoadCell,
            "counter",
            "none in this format: the watchdog judges a frozen line by its value",
        );
    }
    let frozen = frozen_counts(&capture.samples);
    let text = format!(
        "counted by the board: {frozen} repeated, {} lost",
        capture.lost
    );
    if frozen > 0 {
        return Item::fail(
            Device::LoadCell,
            "counter",
            format!("{text}: the board is frozen"),
            "the load-cell board",
            "a reset (power it off and on)",
            "a counter that stands is a board that stopped converting",
        );
    }
    if capture.lost > 0 {
        return Item::fail(
            Device::LoadCell,
            "counter",
            text,
            "sensor.baud",
            "a faster rate on the board and here",
            "samples the board counted never arrived: the line cannot carry them",
        );
    }
    Item::pass(Device::LoadCell, "counter", text)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn samples(values: &[f64], period_ms: u64) -> Vec<Sample> {
        values
            .iter()
            .enumerate()
            .map(|(i, &force_n)| Sample {
                at_ns: i as u64 * period_ms * MS,
                force_n,
                counter: None,
            })
            .collect()
    }

    #[test]
    fn the_rate_counts_the_readings_after_the_first_over_their_span() {
        let even: Vec<u64> = (0..11).map(|i| i * 100 * MS).collect();
        assert!((rate_hz(&even).unwrap() - 10.0).abs() < 1e-9);
        // Read in bursts of four, as a pty or a USB adapter delivers them:
        // the rate over the span stays the board's.
        let bursts: Vec<u64> = (0..400).map(|i| (i / 4) * 4 * MS).collect();
        let measured = rate_hz(&bursts).unwrap();
        assert!((measured / 1000.0 - 1.0).abs() < 0.02, "{measured}");
        assert_eq!(max_gap_ms(&bursts), 4.0);
        assert_eq!(rate_hz(&even[..2]), None);
        assert_eq!(rate_hz(&[5, 5, 5]), None);
    }

    #[test]
    fn the_step_is_the_smallest_difference_between_different_readings() {
        assert_eq!(step(&[0.0, 0.0]), None);
        let s = step(&[1.2345, 1.2347, 1.2346, 1.2345]).unwrap();
        assert!((s - 0.0001).abs() < 1e-9, "{s}");
        assert_eq!(decimals(s), 4);
        assert_eq!(decimals(0.01), 2);
        assert_eq!(decimals(1.0), 0);
        // Counts through a scale: one count.
        let scale = 1.0 / 42_000.0;
        let forces: Vec<f64> = [8000.0, 8003.0, 8001.0].iter().map(|c| c * scale).collect();
        assert!((step(&forces).unwrap() / scale - 1.0).abs() < 1e-6);
    }

    #[test]
    fn noise_is_the_spread_and_the_rms_about_the_mean() {
        let (mean, sigma, range) = spread(&[1.0, 3.0, 1.0, 3.0]);
        assert_eq!((mean, sigma, range), (2.0, 1.0, 2.0));
    }

    #[test]
    fn the_longest_run_of_equal_readings_and_its_time() {
        let line = samples(&[0.1, 0.1, 0.2, 0.2, 0.2, 0.2, 0.3], 10);
        assert_eq!(longest_run(&line), (4, 30.0));
        assert_eq!(longest_run(&[]), (0, 0.0));
        let config = Config::default();
        // 100 ms and 5 readings by default.
        assert!(!outlasts_stuck_window((4, 30.0), &config));
        assert!(!outlasts_stuck_window((200, 99.0), &config));
        assert!(outlasts_stuck_window((5, 100.0), &config));
    }

    #[test]
    fn a_format_is_recognised_when_few_inputs_are_rejected() {
        assert!(recognised(100, 5));
        assert!(!recognised(100, 6));
        assert!(!recognised(4, 0));
    }

    #[test]
    fn a_line_in_another_format_is_named_with_the_format_that_reads_it() {
        let sensor = SensorConfig::default();
        let labelled: String = (0..20).map(|i| format!("Reading: {i}.5 g\r\n")).collect();
        let found = guess(labelled.as_bytes(), &sensor).unwrap();
        assert_eq!(found.format, SensorFormat::Labelled);
        let csv: String = (0..20).map(|i| format!("{i},{},{i}.5\n", i * 2)).collect();
        let found = guess(csv.as_bytes(), &sensor).unwrap();
        assert_eq!(found.format, SensorFormat::Csv);
        assert_eq!(found.csv_field, 1, "the first field that reads");
        assert_eq!(guess(b"\xff\xfe\xfd\n\xff\xfe\n", &sensor), None);
    }
}
