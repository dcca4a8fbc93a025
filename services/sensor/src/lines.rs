//! Splits a byte stream from a serial line into lines, with a bound.
//!
//! A serial line delivers bytes in whatever pieces the driver hands over, so a
//! line may arrive split across reads. The buffer never grows past its bound:
//! a line longer than that is discarded up to its end, because a board that
//! never sends a line end must not exhaust memory.

/// Longest line kept, bytes; longer lines are discarded whole.
pub const MAX_LINE: usize = 128;

/// Collects bytes until a line end (LF, CR or CRLF) completes a line.
#[derive(Debug, Default)]
pub struct LineSplitter {
    buffer: Vec<u8>,
    overlong: bool,
}

/// What the splitter made of a completed line.
#[derive(Debug, PartialEq, Eq)]
pub enum Line<'a> {
    /// A complete line without its line end.
    Text(&'a [u8]),
    /// A line longer than [`MAX_LINE`] was thrown away.
    Overlong,
}

impl LineSplitter {
    /// Feeds `bytes`, calling `each` for every line they complete.
    pub fn feed(&mut self, bytes: &[u8], mut each: impl FnMut(Line<'_>)) {
        for &byte in bytes {
            if byte == b'\n' || byte == b'\r' {
                if self.overlong {
                    each(Line::Overlong);
                } else if !self.buffer.is_empty() {
                    each(Line::Text(&self.buffer));
                }
                self.buffer.clear();
                self.overlong = false;
            } else if self.overlong {
                continue;
            } else if self.buffer.len() == MAX_LINE {
                self.buffer.clear();
                self.overlong = true;
            } else {
                self.buffer.push(byte);
            }
        }
    }

    /// Forgets a partial line, as after reopening the port.
    pub fn reset(&mut self) {
        self.buffer.clear();
        self.overlong = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lines(chunks: &[&[u8]]) -> Vec<String> {
        let mut splitter = LineSplitter::default();
        let mut out = vec![];
        for chunk in chunks {
            splitter.feed(chunk, |line| {
                out.push(match line {
                    Line::Text(t) => String::from_utf8_lossy(t).into_owned(),
                    Line::Overlong => "<overlong>".into(),
                })
            });
        }
        out
    }

    #[test]
    fn any_line_end_completes_a_line() {
        assert_eq!(
            lines(&[b"1.0\n2.0\r\n3.0\r4.0\n"]),
            ["1.0", "2.0", "3.0", "4.0"]
        );
    }

    #[test]
    fn a_line_split_across_reads_is_joined() {
        assert_eq!(lines(&[b"1.", b"25", b"\r", b"\n7\n"]), ["1.25", "7"]);
    }

    #[test]
    fn an_overlong_line_is_discarded_to_its_end() {
        let long = vec![b'9'; MAX_LINE + 10];
        assert_eq!(lines(&[&long, b"\n1.5\n"]), ["<overlong>", "1.5"]);
    }

    #[test]
    fn an_unfinished_line_waits() {
        assert!(lines(&[b"1.5"]).is_empty());
    }
}
