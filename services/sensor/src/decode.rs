//! Bytes from the load-cell line to readings, for every format: the one
//! parser that the sensor, `detangle calibrate` and the benchmark share.

use detangle_shared::config::SensorConfig;
use detangle_shared::messages::BadInput;

use crate::frames::{FrameDecoder, Framed};
use crate::lines::{Line, LineSplitter};
use crate::parse::{Reading, TextFormat};

/// What the decoder made of a piece of the stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decoded {
    /// A reading, before the calibration.
    Reading(Reading),
    /// A sample the board could not measure (`nan`, `ovf`, an ADC pinned at
    /// full scale): the strongest sign that something is wrong, so the
    /// sensor publishes it as NaN and the watchdog stops at once.
    NotFinite,
    /// Input that gave no reading, by kind.
    Rejected(BadInput),
}

/// Turns the bytes of one open port into readings.
#[derive(Debug)]
pub struct Decoder {
    framing: Framing,
    /// Rejected inputs still counted as the board's banner: the first few
    /// after a reset, until the first reading.
    banner_left: u32,
}

/// Rejected inputs after a reset that count as the board's banner at most:
/// a banner is a few lines, and a wrong format must show as its own kind.
const BANNER_LINES: u32 = 8;

#[derive(Debug)]
enum Framing {
    Text(LineSplitter, TextFormat),
    Binary(FrameDecoder),
}

impl Decoder {
    /// A decoder for the format `config` names.
    pub fn new(config: &SensorConfig) -> Decoder {
        let framing = match TextFormat::of(config) {
            Some(format) => Framing::Text(LineSplitter::default(), format),
            None => Framing::Binary(FrameDecoder::default()),
        };
        Decoder {
            framing,
            banner_left: 0,
        }
    }

    /// Feeds `bytes`, calling `each` for every reading or rejection they complete.
    pub fn feed(&mut self, bytes: &[u8], mut each: impl FnMut(Decoded)) {
        let banner_left = &mut self.banner_left;
        let mut emit = |result: Result<Reading, BadInput>| {
            let decoded = match result {
                Ok(reading) => {
                    *banner_left = 0;
                    Decoded::Reading(reading)
                }
                Err(BadInput::NotFinite) => Decoded::NotFinite,
                Err(BadInput::Empty) => Decoded::Rejected(BadInput::Empty),
                Err(_) if *banner_left > 0 => {
                    *banner_left -= 1;
                    Decoded::Rejected(BadInput::Banner)
                }
                Err(kind) => Decoded::Rejected(kind),
            };
            each(decoded);
        };
        match &mut self.framing {
            Framing::Text(splitter, format) => splitter.feed(bytes, |line| {
                emit(match line {
                    Line::Text(text) => format.parse(text),
                    Line::Overlong => Err(BadInput::Overlong),
                    Line::Cut => Err(BadInput::Banner),
                })
            }),
            Framing::Binary(frames) => frames.feed(bytes, |framed| {
                emit(match framed {
                    Framed::Frame { counter, count } => {
                        if detangle_shared::wire::saturated(i64::from(count)) {
                            Err(BadInput::NotFinite)
                        } else {
                            Ok(Reading {
                                value: f64::from(count),
                                counter: Some(u64::from(counter)),
                            })
                        }
                    }
                    Framed::Rejected(kind) => Err(kind),
                })
            }),
        }
    }

    /// Starts over on a freshly opened port: the partial line or frame is
    /// dropped, and the first few rejected inputs before the first reading
    /// count as banner.
    pub fn reset(&mut self) {
        match &mut self.framing {
            Framing::Text(splitter, _) => splitter.reset(),
            Framing::Binary(frames) => frames.reset(),
        }
        self.banner_left = BANNER_LINES;
    }

    /// Bytes held for the line or frame in progress.
    pub fn buffered(&self) -> usize {
        match &self.framing {
            Framing::Text(splitter, _) => splitter.buffered(),
            Framing::Binary(frames) => frames.buffered(),
        }
    }

    /// The counter's modulus in this format: the binary frame's counter
    /// wraps at 2^16; a CSV counter is taken as never wrapping.
    pub fn counter_modulus(&self) -> Option<u64> {
        match self.framing {
            Framing::Text(..) => None,
            Framing::Binary(_) => Some(1 << 16),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::config::{ForceUnit, SensorFormat};
    use detangle_shared::wire::{FRAME_LEN, encode_frame};
    use proptest::prelude::*;

    fn config(format: SensorFormat) -> SensorConfig {
        SensorConfig {
            format,
            unit: ForceUnit::Grams,
            csv_field: 3,
            csv_counter_field: 1,
            ..SensorConfig::default()
        }
    }

    /// A stream in `format` of the readings `0..n`, each in the format's
    /// own way, with the line ends varying.
    fn stream(format: SensorFormat, n: u32) -> Vec<u8> {
        let mut bytes = vec![];
        for i in 0..n {
            let end = ["\n", "\r\n", "\r"][i as usize % 3];
            let line = match format {
                SensorFormat::Number => format!("{i}.5{end}"),
                SensorFormat::Counts => format!("{}{end}", i as i64 * 1000 - 5000),
                SensorFormat::Labelled => format!("Reading: {i}.5 g{end}"),
                SensorFormat::Csv => format!("{i},{},{i}.5{end}", i * 2),
                SensorFormat::Binary => {
                    bytes.extend_from_slice(&encode_frame(i as u16, i as i32 * 1000 - 5000));
                    continue;
                }
            };
            bytes.extend_from_slice(line.as_bytes());
        }
        bytes
    }

    fn decode(format: SensorFormat, chunks: &[&[u8]]) -> Vec<Decoded> {
        let mut decoder = Decoder::new(&config(format));
        let mut out = vec![];
        for chunk in chunks {
            decoder.feed(chunk, |d| out.push(d));
        }
        out
    }

    const FORMATS: [SensorFormat; 5] = [
        SensorFormat::Number,
        SensorFormat::Counts,
        SensorFormat::Labelled,
        SensorFormat::Csv,
        SensorFormat::Binary,
    ];

    #[test]
    fn every_format_gives_every_reading() {
        for format in FORMATS {
            let out = decode(format, &[&stream(format, 20)]);
            assert_eq!(out.len(), 20, "{format:?}: {out:?}");
            assert!(
                out.iter().all(|d| matches!(d, Decoded::Reading(_))),
                "{format:?}"
            );
        }
    }

    #[test]
    fn after_a_reset_the_cut_line_and_the_banner_are_banner() {
        let mut decoder = Decoder::new(&config(SensorFormat::Number));
        let mut out = vec![];
        decoder.reset();
        decoder.feed(b"56\r\nHX711 scale v1.2\r\nnan\r\n1.5\r\nnan\r\n", |d| {
            out.push(d)
        });
        let kinds: Vec<_> = out
            .iter()
            .map(|d| match d {
                Decoded::Rejected(kind) => kind.name(),
                Decoded::NotFinite => "not-finite",
                Decoded::Reading(_) => "reading",
            })
            .collect();
        // `nan` is never banner: it reaches the watchdog even before a reading.
        assert_eq!(
            kinds,
            ["banner", "banner", "not-finite", "reading", "not-finite"]
        );
    }

    proptest! {
        #[test]
        fn any_split_gives_the_same_readings(
            format in prop::sample::select(FORMATS.to_vec()),
            cuts in prop::collection::vec(any::<prop::sample::Index>(), 0..12),
        ) {
            let bytes = stream(format, 30);
            let whole = decode(format, &[&bytes]);
            let mut at: Vec<usize> = cuts.iter().map(|c| c.index(bytes.len() + 1)).collect();
            at.sort_unstable();
            let mut chunks = vec![];
            let mut start = 0;
            for cut in at {
                chunks.push(&bytes[start..cut]);
                start = cut;
            }
            chunks.push(&bytes[start..]);
            prop_assert_eq!(decode(format, &chunks), whole);
        }

        #[test]
        fn random_bytes_never_panic_nor_grow_the_buffer(
            format in prop::sample::select(FORMATS.to_vec()),
            chunks in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..400), 0..20),
        ) {
            let mut decoder = Decoder::new(&config(format));
            let bound = match format {
                SensorFormat::Binary => FRAME_LEN,
                _ => crate::lines::MAX_LINE,
            };
            for chunk in &chunks {
                decoder.feed(chunk, |d| {
                    if let Decoded::Reading(r) = d {
                        assert!(r.value.is_finite());
                    }
                });
                prop_assert!(decoder.buffered() <= bound);
            }
        }
    }
}
