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
    /// Dropping bytes up to the first line end since a reset.
    cutting: bool,
    /// The last byte was a CR, so an LF right after it ends no new line.
    after_cr: bool,
}

/// What the splitter made of a completed line.
#[derive(Debug, PartialEq, Eq)]
pub enum Line<'a> {
    /// A complete line without its line end (possibly empty).
    Text(&'a [u8]),
    /// A line longer than [`MAX_LINE`] was thrown away.
    Overlong,
    /// The bytes before the first line end after a reset: the tail of a
    /// line the open cut into, never a whole reading.
    Cut,
}

impl LineSplitter {
    /// Feeds `bytes`, calling `each` for every line they complete.
    pub fn feed(&mut self, bytes: &[u8], mut each: impl FnMut(Line<'_>)) {
        for &byte in bytes {
            let after_cr = std::mem::replace(&mut self.after_cr, byte == b'\r');
            if byte == b'\n' && after_cr {
                continue;
            }
            if byte == b'\n' || byte == b'\r' {
                if self.cutting {
                    each(Line::Cut);
                } else if self.overlong {
                    each(Line::Overlong);
                } else {
                    each(Line::Text(&self.buffer));
                }
                self.buffer.clear();
                self.overlong = false;
                self.cutting = false;
            } else if self.overlong || self.cutting {
                continue;
            } else if self.buffer.len() == MAX_LINE {
                self.buffer.clear();
                self.overlong = true;
            } else {
                self.buffer.push(byte);
            }
        }
    }

    /// Forgets a partial line and drops everything up to the next line
    /// end, as after opening the port: the first bytes may be the tail of a
    /// line, and a tail such as `56` of `1.2356` parses as a wrong reading.
    pub fn reset(&mut self) {
        self.buffer.clear();
        self.overlong = false;
        self.after_cr = false;
        self.cutting = true;
    }

    /// Bytes held for the line in progress; never more than [`MAX_LINE`].
    pub fn buffered(&self) -> usize {
        self.buffer.len()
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
                    Line::Cut => "<cut>".into(),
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

    #[test]
    fn empty_lines_are_lines_but_crlf_is_one_line_end() {
        assert_eq!(lines(&[b"1\r", b"\n\n2\r\r3\n"]), ["1", "", "2", "", "3"]);
    }

    #[test]
    fn after_a_reset_the_first_line_is_cut() {
        let mut splitter = LineSplitter::default();
        splitter.feed(b"1.2", |_| {});
        splitter.reset();
        let mut out = vec![];
        splitter.feed(b"56\r\n7.5\r\n", |line| out.push(format!("{line:?}")));
        assert_eq!(out, ["Cut", "Text([55, 46, 53])"]);
    }
}
