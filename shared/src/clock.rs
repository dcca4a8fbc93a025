//! The monotonic clock that stamps every message.
//!
//! `CLOCK_MONOTONIC` is one clock for the whole machine, so a timestamp taken
//! in the sensor process can be compared with one taken in the watchdog: that
//! is what makes a force-to-stop latency measurable across processes.
//! Wall-clock time names things a person looks up later: a session's id
//! and its recording.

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

/// Milliseconds since the Unix epoch, on the wall clock (0 if the clock
/// is set before 1970).
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// `unix_ms` as a compact UTC time for a file name: `20261223T203242Z`.
pub fn utc_compact(unix_ms: u64) -> String {
    let seconds = unix_ms / 1000;
    let (days, of_day) = ((seconds / 86_400) as i64, seconds % 86_400);
    // Days since 1970-01-01 to a civil date (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let day_of_era = z.rem_euclid(146_097);
    let year_of_era =
        (day_of_era - day_of_era / 1460 + day_of_era / 36_524 - day_of_era / 146_096) / 365;
    let day_of_year = day_of_era - (365 * year_of_era + year_of_era / 4 - year_of_era / 100);
    let month_index = (5 * day_of_year + 2) / 153;
    let day = day_of_year - (153 * month_index + 2) / 5 + 1;
    let month = if month_index < 10 {
        month_index + 3
    } else {
        month_index - 9
    };
    let year = year_of_era + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z",
        of_day / 3600,
        (of_day / 60) % 60,
        of_day % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wall_times_read_as_utc_dates() {
        assert_eq!(utc_compact(0), "19700101T000000Z");
        // 2000-02-29 12:34:56 UTC, a leap day.
        assert_eq!(utc_compact(951_827_696_000), "20000229T123456Z");
        // 2026-12-23 20:32:42 UTC.
        assert_eq!(utc_compact(1_798_057_962_999), "20261223T203242Z");
    }

    #[test]
    fn monotonic_clock_never_goes_backwards() {
        let a = now_ns();
        let b = now_ns();
        assert!(b >= a);
        assert!(a > 0);
    }
}
