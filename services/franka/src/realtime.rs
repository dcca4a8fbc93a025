//! The 1 kHz loop's scheduling: real-time priority where the system grants
//! it, and a measure of the loop's periods either way, so that a late
//! loop is seen in the log rather than only in the robot's reflex.

use std::time::Duration;

use tracing::{info, warn};

/// Asks for `SCHED_FIFO` at `priority` for the calling thread; 0 asks for
/// nothing. Returns whether the loop runs at real-time priority.
pub fn raise(priority: i32) -> bool {
    if priority == 0 {
        info!("franka.realtime_priority = 0: the command loop runs at normal priority");
        return false;
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sched_setscheduler reads `param` for the call only; pid 0 is this thread.
    let result = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if result == 0 {
        info!(
            priority,
            "the command loop runs at real-time priority (SCHED_FIFO)"
        );
        true
    } else {
        let error = std::io::Error::last_os_error();
        warn!(
            priority,
            %error,
            "no real-time priority for the command loop (it needs CAP_SYS_NICE or an rtprio limit, see docs/franka.md): its periods are measured and logged instead"
        );
        false
    }
}

/// The loop's periods over a window: how many, the longest, and how many
/// took longer than the robot tolerates.
#[derive(Debug, Clone, Default)]
pub struct Periods {
    count: u64,
    late: u64,
    longest: Duration,
}

/// A period longer than this misses the robot's next state.
pub const LATE: Duration = Duration::from_millis(2);

impl Periods {
    /// Counts one period.
    pub fn record(&mut self, period: Duration) {
        self.count += 1;
        self.longest = self.longest.max(period);
        if period > LATE {
            self.late += 1;
        }
    }

    /// Logs the window and starts a new one.
    pub fn report(&mut self) {
        if self.count == 0 {
            return;
        }
        let late_share = self.late as f64 / self.count as f64;
        let longest_ms = self.longest.as_secs_f64() * 1e3;
        if self.late > 0 {
            warn!(
                periods = self.count,
                late = self.late,
                late_share,
                longest_ms,
                "command loop periods"
            );
        } else {
            info!(periods = self.count, longest_ms, "command loop periods");
        }
        *self = Periods::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn late_periods_are_counted_and_the_window_restarts() {
        let mut periods = Periods::default();
        for ms in [1, 1, 3, 1] {
            periods.record(Duration::from_millis(ms));
        }
        assert_eq!((periods.count, periods.late), (4, 1));
        assert_eq!(periods.longest, Duration::from_millis(3));
        periods.report();
        assert_eq!(periods.count, 0);
    }
}
