//! Finds the binary frames of [`detangle_shared::wire`] in a byte stream.
//!
//! The stream may start anywhere (inside a frame, inside a banner), lose
//! bytes, or carry a corrupted frame. The decoder holds at most one frame's
//! bytes: it looks for the sync word, checks the CRC, and on a mismatch
//! slides on by one byte, so a real frame that starts inside a bad one is
//! still found.

use detangle_shared::messages::BadInput;
use detangle_shared::wire::{self, FRAME_LEN, FrameError, SYNC};

/// Collects bytes into frames.
#[derive(Debug, Default)]
pub struct FrameDecoder {
    buffer: [u8; FRAME_LEN],
    len: usize,
    /// Bytes have been skipped since the last frame or rejection reported.
    skipping: bool,
    /// Bytes still to come of a frame already rejected for its CRC: skipping
    /// them is no new rejection.
    rejected_tail: usize,
}

/// What the decoder made of the bytes: a frame, or bytes that were none.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Framed {
    /// A frame's counter and ADC count.
    Frame {
        /// The board's sample counter.
        counter: u16,
        /// The 24-bit ADC count.
        count: i32,
    },
    /// Bytes that gave no frame: [`BadInput::Unframed`] once per run of
    /// skipped bytes, [`BadInput::BadChecksum`] once per corrupted frame.
    Rejected(BadInput),
}

impl FrameDecoder {
    /// Feeds `bytes`, calling `each` for every frame or rejection they complete.
    pub fn feed(&mut self, bytes: &[u8], mut each: impl FnMut(Framed)) {
        for &byte in bytes {
            self.buffer[self.len] = byte;
            self.len += 1;
            self.settle(&mut each);
        }
    }

    /// Drops bytes from the front until the buffer could start a frame, and
    /// decodes it once it is full.
    fn settle(&mut self, each: &mut impl FnMut(Framed)) {
        loop {
            let synced = self.buffer[..self.len.min(2)] == SYNC[..self.len.min(2)];
            if !synced {
                self.skip();
                continue;
            }
            if self.len < FRAME_LEN {
                return;
            }
            match wire::decode_frame(&self.buffer) {
                Ok((counter, count)) => {
                    self.end_skipping(each);
                    self.rejected_tail = 0;
                    each(Framed::Frame { counter, count });
                    self.len = 0;
                    return;
                }
                Err(FrameError::BadChecksum) => {
                    self.end_skipping(each);
                    each(Framed::Rejected(BadInput::BadChecksum));
                    // The sync word of a real frame may sit inside this one.
                    self.drop_front();
                    self.rejected_tail = FRAME_LEN - 1;
                }
                Err(FrameError::NoSync) => self.skip(),
            }
        }
    }

    /// Drops the first byte held, which starts no frame.
    fn skip(&mut self) {
        if self.rejected_tail > 0 {
            self.rejected_tail -= 1;
        } else {
            self.skipping = true;
        }
        self.drop_front();
    }

    fn end_skipping(&mut self, each: &mut impl FnMut(Framed)) {
        if std::mem::take(&mut self.skipping) {
            each(Framed::Rejected(BadInput::Unframed));
        }
    }

    fn drop_front(&mut self) {
        self.buffer.copy_within(1..self.len, 0);
        self.len -= 1;
    }

    /// Forgets a partial frame, as after opening the port.
    pub fn reset(&mut self) {
        self.len = 0;
        self.skipping = false;
        self.rejected_tail = 0;
    }

    /// Bytes held for the frame in progress; never more than [`FRAME_LEN`].
    pub fn buffered(&self) -> usize {
        self.len
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use detangle_shared::wire::encode_frame;

    fn decode(chunks: &[&[u8]]) -> Vec<Framed> {
        let mut decoder = FrameDecoder::default();
        let mut out = vec![];
        for chunk in chunks {
            decoder.feed(chunk, |f| out.push(f));
        }
        out
    }

    fn frame(counter: u16, count: i32) -> Framed {
        Framed::Frame { counter, count }
    }

    #[test]
    fn frames_in_any_pieces_are_found() {
        let a = encode_frame(1, 100);
        let b = encode_frame(2, -100);
        let stream: Vec<u8> = a.iter().chain(&b).copied().collect();
        assert_eq!(decode(&[&stream]), [frame(1, 100), frame(2, -100)]);
        assert_eq!(
            decode(&[&stream[..3], &stream[3..11], &stream[11..]]),
            [frame(1, 100), frame(2, -100)]
        );
    }

    #[test]
    fn a_banner_and_a_cut_frame_are_skipped_as_one_run() {
        let good = encode_frame(9, 42);
        let mut stream = b"HX711 v2\r\n".to_vec();
        stream.extend_from_slice(&encode_frame(8, 1)[3..]);
        stream.extend_from_slice(&good);
        assert_eq!(
            decode(&[&stream]),
            [Framed::Rejected(BadInput::Unframed), frame(9, 42)]
        );
    }

    #[test]
    fn a_corrupted_frame_is_counted_and_the_next_one_found() {
        let mut bad = encode_frame(3, 7);
        bad[5] ^= 0x10;
        let good = encode_frame(4, 8);
        let stream: Vec<u8> = bad.iter().chain(&good).copied().collect();
        assert_eq!(
            decode(&[&stream]),
            [Framed::Rejected(BadInput::BadChecksum), frame(4, 8)]
        );
    }
}
