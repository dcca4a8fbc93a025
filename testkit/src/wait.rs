//! Waits bounded by a deadline: a test that could hang guards itself with
//! one, and never asserts how long a wait took (iceoryx2's
//! `BEST_PRACTICES.md`), since a shared two-core machine may take its time.

use std::time::{Duration, Instant};

/// How long a wait sleeps between two looks: short beside any deadline,
/// long enough not to take a core from the processes under test.
const POLL: Duration = Duration::from_millis(1);

/// Calls `done` until it returns true, sleeping a millisecond between
/// calls; false if `timeout` passed first, for the caller to say what
/// never happened.
pub fn wait_until(timeout: Duration, mut done: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if done() {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(POLL);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wait_ends_when_done_or_at_its_deadline() {
        let mut calls = 0;
        assert!(wait_until(Duration::from_secs(5), || {
            calls += 1;
            calls == 3
        }));
        assert_eq!(calls, 3);
        assert!(!wait_until(Duration::from_millis(5), || false));
    }
}
