//! Flow control towards GRBL: which lines may be written now.
//!
//! Two limits apply to every jog line:
//!
//! - character counting: the bytes of lines written but not yet answered
//!   (`ok`/`error`) never exceed [`MAX_UNANSWERED_BYTES`], so GRBL's 128-byte
//!   receive buffer cannot overflow;
//! - planner depth: at most [`MAX_PLANNER_BLOCKS`] motion blocks may be in
//!   the arm's planner (the running one and one queued behind it), counted
//!   from the last status report's `Bf:B,R` (the planner's free blocks when
//!   empty, read from the board, less `B`: see [`crate::planner`]) plus
//!   every line that may have entered the planner since. If the bridge
//!   dies, the arm has at most that much motion left.

use std::collections::VecDeque;

use crate::grbl::RX_BUFFER_BYTES;

/// Most bytes of written, unanswered lines: one less than GRBL's receive buffer.
pub const MAX_UNANSWERED_BYTES: usize = RX_BUFFER_BYTES - 1;
/// Most motion blocks allowed in the arm's planner.
pub const MAX_PLANNER_BLOCKS: usize = 2;

/// A line written to GRBL and not yet answered.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unanswered {
    /// The line, without its line ending.
    pub line: String,
    /// True when the motion it belonged to was abandoned (STOP or fault)
    /// after it was written: if GRBL accepts it, the jog must be cancelled.
    pub abandoned: bool,
}

/// Character-counting and planner-depth flow control for one serial link.
#[derive(Debug, Default)]
pub struct Streamer {
    unanswered: VecDeque<Unanswered>,
    unanswered_bytes: usize,
    /// Blocks in the planner by the last status report, where it said.
    reported: Option<usize>,
    since_report: usize,
}

impl Streamer {
    /// True when a line of `line_bytes` (line ending included) may be written
    /// now. `in_flight` is the caller's own count of jogs sent and not yet
    /// finished, used for the planner depth when GRBL does not report `Bf`.
    pub fn may_send(&self, line_bytes: usize, in_flight: usize) -> bool {
        self.unanswered_bytes + line_bytes <= MAX_UNANSWERED_BYTES
            && self.planner_blocks(in_flight) < MAX_PLANNER_BLOCKS
    }

    /// Upper bound on the motion blocks in the arm's planner.
    pub fn planner_blocks(&self, in_flight: usize) -> usize {
        match self.reported {
            Some(queued) => queued + self.since_report,
            None => in_flight,
        }
    }

    /// Records that `line` was written (its line ending is counted too).
    pub fn sent(&mut self, line: String) {
        self.unanswered_bytes += line.len() + 1;
        self.since_report += 1;
        self.unanswered.push_back(Unanswered {
            line,
            abandoned: false,
        });
    }

    /// Takes the oldest unanswered line, which an `ok` or `error:N` answers;
    /// `None` if every line was already answered.
    pub fn answered(&mut self) -> Option<Unanswered> {
        let line = self.unanswered.pop_front()?;
        self.unanswered_bytes -= line.line.len() + 1;
        Some(line)
    }

    /// Takes in the blocks a status report shows in the planner (`None`
    /// without `Bf:`). Lines still unanswered were not in the planner when
    /// GRBL made the report (it answers a line when the line enters the
    /// planner, and its answers and reports leave in order), so they still
    /// count on top of the report.
    pub fn on_report(&mut self, queued: Option<usize>) {
        self.reported = queued;
        self.since_report = self.unanswered.len();
    }

    /// Marks every unanswered line as belonging to an abandoned motion.
    pub fn abandon(&mut self) {
        for line in &mut self.unanswered {
            line.abandoned = true;
        }
    }

    /// True when every line written was answered.
    pub fn all_answered(&self) -> bool {
        self.unanswered.is_empty()
    }

    /// How many lines were written and not yet answered.
    pub fn unanswered_lines(&self) -> usize {
        self.unanswered.len()
    }

    /// Bytes of lines written and not yet answered.
    pub fn unanswered_bytes(&self) -> usize {
        self.unanswered_bytes
    }

    /// Forgets everything, for a new link or after GRBL reset (which empties its buffers).
    pub fn reset(&mut self) {
        *self = Streamer::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn empty_planner() -> Option<usize> {
        Some(0)
    }

    #[test]
    fn character_counting_never_exceeds_127_unanswered_bytes() {
        let mut streamer = Streamer::default();
        // A small linear congruential generator: lines of 1 to 70 bytes,
        // answers arriving at random moments; the planner is reported empty
        // so that only character counting limits.
        let mut seed: u32 = 12345;
        let mut random = move |n: u32| {
            seed = seed.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            (seed >> 16) % n
        };
        let mut written = 0;
        let mut refused = 0;
        for _ in 0..10_000 {
            if random(3) == 0 {
                streamer.answered();
                streamer.on_report(empty_planner());
            } else {
                let len = 1 + random(70) as usize;
                if streamer.may_send(len + 1, 0) {
                    streamer.sent("x".repeat(len));
                    written += 1;
                } else {
                    refused += 1;
                }
                // Reports keep the planner count out of the way.
                streamer.reported = empty_planner();
                streamer.since_report = 0;
            }
            assert!(streamer.unanswered_bytes() <= MAX_UNANSWERED_BYTES);
        }
        assert!(
            written > 1000 && refused > 100,
            "{written} written, {refused} refused"
        );
    }

    #[test]
    fn a_line_that_would_overflow_waits_for_an_answer() {
        let mut streamer = Streamer::default();
        streamer.on_report(empty_planner());
        let line = "$J=G90 Z115.000 F6000.000".to_string(); // 26 bytes with '\n'
        for _ in 0..4 {
            assert!(streamer.unanswered_bytes() + 26 <= MAX_UNANSWERED_BYTES);
            streamer.sent(line.clone());
            streamer.since_report = 0;
        }
        assert_eq!(streamer.unanswered_bytes(), 104);
        assert!(streamer.may_send(23, 0));
        assert!(!streamer.may_send(24, 0));
        streamer.answered();
        assert!(streamer.may_send(26, 0));
    }

    #[test]
    fn at_most_two_blocks_are_in_the_planner() {
        let mut streamer = Streamer::default();
        streamer.on_report(empty_planner());
        assert!(streamer.may_send(26, 0));
        streamer.sent("a".into());
        assert!(streamer.may_send(26, 0));
        streamer.sent("b".into());
        assert!(
            !streamer.may_send(26, 0),
            "two lines sent since an empty report"
        );
        streamer.answered();
        streamer.answered();
        // GRBL accepted both, then reported one running and one queued.
        streamer.on_report(Some(2));
        assert!(!streamer.may_send(26, 0));
        streamer.on_report(Some(1));
        assert!(streamer.may_send(26, 0));
    }

    #[test]
    fn unanswered_lines_still_count_after_a_report() {
        let mut streamer = Streamer::default();
        streamer.on_report(empty_planner());
        streamer.sent("a".into());
        // The report was made before GRBL took the line in.
        streamer.on_report(empty_planner());
        assert_eq!(streamer.planner_blocks(0), 1);
        streamer.answered();
        streamer.on_report(empty_planner());
        assert_eq!(streamer.planner_blocks(0), 0);
    }

    #[test]
    fn without_bf_the_callers_count_is_used() {
        let mut streamer = Streamer::default();
        streamer.on_report(None);
        assert!(streamer.may_send(26, 1));
        assert!(!streamer.may_send(26, 2));
    }

    #[test]
    fn abandoned_lines_are_marked_and_reset_forgets_them() {
        let mut streamer = Streamer::default();
        streamer.sent("a".into());
        streamer.abandon();
        streamer.sent("b".into());
        assert!(streamer.answered().unwrap().abandoned);
        assert!(!streamer.answered().unwrap().abandoned);
        assert_eq!(streamer.answered(), None);
        streamer.sent("c".into());
        streamer.reset();
        assert!(streamer.all_answered());
        assert_eq!(streamer.unanswered_bytes(), 0);
    }
}
