//! The binary frame a load-cell board sends when text is too slow, and the
//! limits of its 24-bit ADC: the one definition the sensor's decoder and the
//! simulated board's firmware share.
//!
//! A frame is [`FRAME_LEN`] bytes:
//!
//! | bytes | content                                              |
//! |-------|------------------------------------------------------|
//! | 0–1   | sync word [`SYNC`] (`A5 5A`)                         |
//! | 2–3   | sample counter, u16 little-endian, wrapping          |
//! | 4–6   | ADC count, signed 24-bit little-endian               |
//! | 7     | CRC-8 (polynomial 0x07, initial 0) of bytes 2 to 6   |
//!
//! Eight bytes at 2 kHz are 160 kbit/s on the line: 230400 baud carries it.

/// The bytes every frame starts with.
pub const SYNC: [u8; 2] = [0xA5, 0x5A];
/// Bytes in one frame.
pub const FRAME_LEN: usize = 8;
/// Largest count a 24-bit ADC gives; HX711-class chips report an input
/// beyond their range as this count (or its negative minus one).
pub const ADC_FULL_SCALE: i32 = (1 << 23) - 1;

/// True for a count pinned at either end of the ADC's range: the input is
/// out of range and the number means nothing.
pub fn saturated(count: i64) -> bool {
    count >= i64::from(ADC_FULL_SCALE) || count < -i64::from(ADC_FULL_SCALE)
}

/// CRC-8 with polynomial 0x07 and initial value 0 (CRC-8/SMBUS), which
/// catches every error of up to two bits in a frame.
pub fn crc8(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0u8, |crc, &byte| {
        (0..8).fold(crc ^ byte, |crc, _| {
            if crc & 0x80 != 0 {
                (crc << 1) ^ 0x07
            } else {
                crc << 1
            }
        })
    })
}

/// One frame for `counter` and `count`; a count outside 24 bits is sent saturated.
pub fn encode_frame(counter: u16, count: i32) -> [u8; FRAME_LEN] {
    let count = count.clamp(-ADC_FULL_SCALE - 1, ADC_FULL_SCALE);
    let [c0, c1] = counter.to_le_bytes();
    let [v0, v1, v2, _] = count.to_le_bytes();
    let mut frame = [SYNC[0], SYNC[1], c0, c1, v0, v1, v2, 0];
    frame[7] = crc8(&frame[2..7]);
    frame
}

/// Why a frame-sized run of bytes is no frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// It does not start with [`SYNC`].
    NoSync,
    /// Its CRC does not match its content.
    BadChecksum,
}

/// The counter and the count of one frame.
pub fn decode_frame(frame: &[u8; FRAME_LEN]) -> Result<(u16, i32), FrameError> {
    if frame[..2] != SYNC {
        return Err(FrameError::NoSync);
    }
    if crc8(&frame[2..7]) != frame[7] {
        return Err(FrameError::BadChecksum);
    }
    let counter = u16::from_le_bytes([frame[2], frame[3]]);
    // Sign-extend the 24-bit count through the top byte.
    let count = i32::from_le_bytes([0, frame[4], frame[5], frame[6]]) >> 8;
    Ok((counter, count))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc8_matches_the_published_check_value() {
        // The catalogue check value of CRC-8/SMBUS over "123456789".
        assert_eq!(crc8(b"123456789"), 0xF4);
    }

    #[test]
    fn the_bring_up_guides_example_is_sample_17_at_minus_67796_counts() {
        // docs/bring-up.md, "The load-cell board".
        let frame = [0xA5, 0x5A, 0x11, 0x00, 0x2C, 0xF7, 0xFE, 0x62];
        assert_eq!(encode_frame(17, -67_796), frame);
    }

    #[test]
    fn frames_round_trip_across_the_whole_range() {
        for (counter, count) in [
            (0, 0),
            (1, -1),
            (65535, ADC_FULL_SCALE),
            (7, -ADC_FULL_SCALE - 1),
        ] {
            let frame = encode_frame(counter, count);
            assert_eq!(decode_frame(&frame), Ok((counter, count)));
        }
        let (_, clamped) = decode_frame(&encode_frame(3, i32::MAX)).unwrap();
        assert_eq!(clamped, ADC_FULL_SCALE);
        assert!(saturated(i64::from(clamped)));
        assert!(!saturated(i64::from(ADC_FULL_SCALE - 1)));
    }

    #[test]
    fn any_flipped_bit_is_caught() {
        let frame = encode_frame(513, -83_412);
        for byte in 2..FRAME_LEN {
            for bit in 0..8 {
                let mut bad = frame;
                bad[byte] ^= 1 << bit;
                assert_eq!(decode_frame(&bad), Err(FrameError::BadChecksum));
            }
        }
        let mut unsynced = frame;
        unsynced[0] = 0;
        assert_eq!(decode_frame(&unsynced), Err(FrameError::NoSync));
    }
}
