//! The size of the board's planner, read from its own status reports.
//!
//! GRBL 1.1 reports `Bf:<free blocks>,<free rx bytes>` with `$10` bit 1
//! (`$10=3`). The free blocks are `plan_get_block_buffer_available()`:
//! `BLOCK_BUFFER_SIZE − 1` when the planner is empty, the ring keeping one
//! slot free (15 on an Uno's 16-block build, 14 with line numbers; Grbl-Mega
//! reports 35, grblHAL up to 100). The blocks queued are that figure less
//! the free blocks of a report, so a bridge that assumed 15 would read a
//! bigger planner as empty, stream a whole stroke into it, and resume a
//! hold with blocks still waiting. The size is read from the report at
//! rest (`Idle`, or `Alarm`, whose reset empties the planner) that comes
//! before the settings are checked, and raised should any report show more
//! free blocks. A board whose `$10` asks for `Bf:` but whose reports carry
//! none is refused: its build left the field out, and nothing else shows
//! what its planner holds.

use crate::grbl::{Buffers, MachineState, Status};

/// `$10` bit 1: status reports carry `Bf:`.
const BUFFER_STATE_BIT: u32 = 1 << 1;

/// What the bridge knows of the planner of the board on this line.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Planner {
    /// Free blocks of the empty planner, once a report at rest showed them.
    free_when_empty: Option<u16>,
}

impl Planner {
    /// Takes in a status report: one at rest gives the planner's size, and
    /// no report may show more free blocks than the size allows.
    pub fn on_report(&mut self, status: &Status) {
        let Some(buffers) = status.buffers else {
            return;
        };
        let at_rest = matches!(status.state, MachineState::Idle | MachineState::Alarm);
        if at_rest || self.free_when_empty.is_some() {
            let known = self.free_when_empty.unwrap_or(0);
            self.free_when_empty = Some(known.max(buffers.blocks_free));
        }
    }

    /// The free blocks of the empty planner, once read.
    pub fn free_when_empty(&self) -> Option<u16> {
        self.free_when_empty
    }

    /// Blocks in the planner by `buffers` (the one running included);
    /// `None` until the planner's size is known.
    pub fn queued(&self, buffers: Buffers) -> Option<usize> {
        self.free_when_empty.map(|free| buffers.blocks_queued(free))
    }

    /// At rest with nothing queued: `Idle` and, where the report gives
    /// `Bf:`, every block free.
    pub fn at_rest(&self, status: &Status) -> bool {
        status.state == MachineState::Idle
            && status
                .buffers
                .is_none_or(|b| self.queued(b).is_some_and(|queued| queued == 0))
    }

    /// Checks what the board showed against its `$10`: the error names `$10`
    /// and `Bf:` when `$10` asks for the buffer state and no report at rest
    /// carried it.
    pub fn check(&self, status_mask: f64) -> Result<(), String> {
        if (status_mask as u32) & BUFFER_STATE_BIT != 0 && self.free_when_empty.is_none() {
            return Err(format!(
                "$10={status_mask} asks for the buffer state (Bf:) in status reports, and the board's report at rest had none: its planner's size cannot be read, and the bridge will not guess it; use a build that reports Bf: (GRBL's REPORT_FIELD_BUFFER_STATE), or set $10=1"
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grbl::parse_status;

    fn report(text: &str) -> Status {
        parse_status(text).unwrap()
    }

    #[test]
    fn the_size_is_read_at_rest_and_blocks_are_counted_from_it() {
        for (idle, free) in [
            ("<Idle|MPos:0,0,0|Bf:15,128>", 15),
            ("<Idle|MPos:0,0,0|Bf:35,128>", 35),
            ("<Alarm|MPos:0,0,0|Bf:99,1023>", 99),
        ] {
            let mut planner = Planner::default();
            planner.on_report(&report(idle));
            assert_eq!(planner.free_when_empty(), Some(free), "{idle}");
            assert!(planner.check(3.0).is_ok());
        }
        // Grbl-Mega, two jogs in: 33 free of 35.
        let mut planner = Planner::default();
        planner.on_report(&report("<Idle|MPos:0,0,0|Bf:35,128>"));
        let jogging = report("<Jog|MPos:0,0,1|Bf:33,128>");
        planner.on_report(&jogging);
        assert_eq!(planner.queued(jogging.buffers.unwrap()), Some(2));
        assert!(!planner.at_rest(&jogging));
        assert!(planner.at_rest(&report("<Idle|MPos:0,0,1|Bf:35,128>")));
        assert!(!planner.at_rest(&report("<Idle|MPos:0,0,1|Bf:34,128>")));
        assert!(planner.at_rest(&report("<Idle|MPos:0,0,1>")));
    }

    #[test]
    fn a_report_while_moving_gives_no_size_but_a_later_one_may_raise_it() {
        let mut planner = Planner::default();
        planner.on_report(&report("<Jog|MPos:0,0,0|Bf:30,128>"));
        assert_eq!(planner.free_when_empty(), None);
        let jogging = report("<Jog|MPos:0,0,0|Bf:30,128>");
        assert_eq!(planner.queued(jogging.buffers.unwrap()), None);
        assert!(!planner.at_rest(&report("<Idle|MPos:0,0,0|Bf:30,128>")));
        // Read at rest while a block was still planned: the next report
        // that shows more free blocks corrects it.
        planner.on_report(&report("<Idle|MPos:0,0,0|Bf:34,128>"));
        planner.on_report(&report("<Jog|MPos:0,0,0|Bf:35,128>"));
        assert_eq!(planner.free_when_empty(), Some(35));
    }

    #[test]
    fn a_board_asked_for_bf_that_reports_none_is_refused_naming_10_and_bf() {
        let mut planner = Planner::default();
        planner.on_report(&report("<Idle|MPos:0,0,0>"));
        let refusal = planner.check(3.0).unwrap_err();
        assert!(
            refusal.starts_with("$10=3 asks for the buffer state (Bf:)"),
            "{refusal}"
        );
        // $10=1 asks for none: the bridge counts its own jogs instead.
        assert!(planner.check(1.0).is_ok());
    }
}
