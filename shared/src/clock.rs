//! The monotonic clock that stamps every message.
//!
//! `CLOCK_MONOTONIC` is one clock for the whole machine, so a timestamp taken
//! in the sensor process can be compared with one taken in the watchdog: that
//! is what makes a force-to-stop latency measurable across processes.

use nix::time::{ClockId, clock_gettime};

/// Nanoseconds on the machine-wide monotonic clock.
pub fn now_ns() -> u64 {
    let now = clock_gettime(ClockId::CLOCK_MONOTONIC)
        .expect("CLOCK_MONOTONIC is always available on Linux");
    now.tv_sec() as u64 * 1_000_000_000 + now.tv_nsec() as u64
}

/// Nanoseconds elapsed since `earlier_ns`, zero if `earlier_ns` lies ahead.
pub fn since_ns(earlier_ns: u64) -> u64 {
    now_ns().saturating_sub(earlier_ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_never_goes_backwards() {
        let a = now_ns();
        let b = now_ns();
        assert!(b >= a);
        assert!(a > 0);
    }
}
