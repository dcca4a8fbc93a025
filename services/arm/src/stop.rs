//! The stop decision without I/O: given the watchdog's safety states and the
//! time, when the stop byte must be written, and why.
//!
//! The arm is stopped while the watchdog's STOP is latched and while the
//! watchdog is silent (no safety state for `arm.watchdog_timeout_ms`: its
//! periodic publication is its heartbeat). It may move again only once a
//! fresh safety state says nothing is latched. The decision starts stopped,
//! as if the watchdog were silent, because nothing has been heard from it.
//!
//! While latched, the watchdog may allow a withdrawal of a snagged brush.
//! The end of that allowance, or silence during it, is a new STOP: the arm
//! is moving then.

use detangle_shared::config::StopAction;
use detangle_shared::messages::{SafetyState, StopCause};

use crate::grbl::{FEED_HOLD, JOG_CANCEL};

/// The realtime byte that stops the arm: `0x85` (jog cancel) or `!` (feed
/// hold, which GRBL 1.1 turns into a jog cancel while jogging).
pub fn stop_byte(action: StopAction) -> u8 {
    match action {
        StopAction::JogCancel => JOG_CANCEL,
        StopAction::FeedHold => FEED_HOLD,
    }
}

/// What the stop thread has decided, as the main loop reads it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StopState {
    /// Why the arm is stopped; `None` while it may move.
    pub cause: Option<StopCause>,
    /// How many STOPs the stop thread carried out: a new number is a new STOP.
    pub count: u64,
    /// The stop byte of STOP number `count` reached the serial line.
    pub written: bool,
    /// Why STOP number `count` was made. The main loop may first see a
    /// STOP after it was already released (a trip and a release between
    /// two of its reads); it must still halt the motion, for this cause.
    pub tripped: StopCause,
    /// While stopped, the watchdog allows a withdrawal of the brush (and no
    /// other motion).
    pub withdraw: bool,
}

impl StopState {
    /// Before the watchdog was heard: stopped, with no STOP carried out yet.
    pub const INITIAL: StopState = StopState {
        cause: Some(StopCause::WatchdogSilent),
        count: 0,
        written: false,
        tripped: StopCause::None,
        withdraw: false,
    };
}

/// A new STOP: write the stop byte now, then report these times.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Trip {
    /// Why.
    pub cause: StopCause,
    /// When the cause arose: the sample that tripped the watchdog, or for a
    /// silent watchdog the moment its timeout ran out (last heard + timeout).
    pub trigger_ns: u64,
    /// When the STOP latched: the watchdog's publication, or for a silent
    /// watchdog the moment the bridge noticed.
    pub latched_ns: u64,
    /// When the bridge received the latched state (or noticed the silence).
    pub received_ns: u64,
}

/// What an input changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Change {
    /// Nothing.
    Same,
    /// A new STOP: write the stop byte at once.
    Trip(Trip),
    /// Still stopped for another reason, or released; nothing to write.
    Cause,
}

/// Decides, from each safety state and the passing time, whether the arm must stop.
#[derive(Debug, Clone)]
pub struct StopDecider {
    timeout_ns: u64,
    /// When the newest fresh safety state was published (by the
    /// watchdog's stamp, on the same machine-wide clock): silence is
    /// counted from there, not from its arrival, so that a state that
    /// was late already does not stretch the bound.
    last_heard_ns: Option<u64>,
    cause: Option<StopCause>,
    /// The watchdog allows a withdrawal while latched.
    withdraw: bool,
}

impl StopDecider {
    /// A decider that counts the watchdog as silent after `timeout_ns`
    /// without a fresh safety state; it starts stopped.
    pub fn new(timeout_ns: u64) -> StopDecider {
        StopDecider {
            timeout_ns,
            last_heard_ns: None,
            cause: StopState::INITIAL.cause,
            withdraw: false,
        }
    }

    /// Why the arm is stopped now; `None` while it may move.
    pub fn cause(&self) -> Option<StopCause> {
        self.cause
    }

    /// True while stopped with a withdrawal allowed.
    pub fn withdraw(&self) -> bool {
        self.withdraw
    }

    /// A safety state arrived at `now_ns`. It is fresh when it was published
    /// within the timeout; only a fresh state counts as the watchdog's
    /// heartbeat (from the moment it was published) or releases a STOP,
    /// but any latched state stops the arm.
    pub fn on_safety(&mut self, safety: &SafetyState, now_ns: u64) -> Change {
        let published_ns = safety.stamp.timestamp_ns.min(now_ns);
        let fresh = now_ns - published_ns <= self.timeout_ns;
        if fresh {
            self.last_heard_ns = Some(
                self.last_heard_ns
                    .map_or(published_ns, |t| t.max(published_ns)),
            );
        }
        let trip = Trip {
            cause: safety.cause,
            trigger_ns: safety.sample_timestamp_ns,
            latched_ns: safety.stamp.timestamp_ns,
            received_ns: now_ns,
        };
        match (safety.latched, self.cause) {
            (true, None) => {
                self.cause = Some(safety.cause);
                self.withdraw = false;
                Change::Trip(trip)
            }
            (true, Some(_)) if self.withdraw && !safety.withdraw_allowed => {
                // The withdrawal was ended while the arm moves: a new STOP,
                // from the moment the watchdog said so.
                self.cause = Some(safety.cause);
                self.withdraw = false;
                Change::Trip(Trip {
                    trigger_ns: safety.stamp.timestamp_ns,
                    ..trip
                })
            }
            (true, Some(cause))
                if fresh && (cause != safety.cause || self.withdraw != safety.withdraw_allowed) =>
            {
                self.cause = Some(safety.cause);
                self.withdraw = safety.withdraw_allowed;
                Change::Cause
            }
            (false, Some(_)) if fresh => {
                self.cause = None;
                self.withdraw = false;
                Change::Cause
            }
            _ => Change::Same,
        }
    }

    /// The first instant at which the watchdog counts as silent: the stamp
    /// of its newest fresh state plus the timeout, and a nanosecond
    /// (silence is longer than the timeout). `None` before it was heard.
    /// The stop thread sleeps no later than this.
    pub fn silent_from_ns(&self) -> Option<u64> {
        self.last_heard_ns
            .map(|heard| heard.saturating_add(self.timeout_ns).saturating_add(1))
    }

    /// Time passed: a watchdog not heard for longer than the timeout is a
    /// STOP (or, if the arm is already stopped, the reason it stays stopped).
    pub fn on_time(&mut self, now_ns: u64) -> Change {
        // Never heard: stopped from the start, for this very reason.
        let Some(heard_ns) = self.last_heard_ns else {
            return Change::Same;
        };
        if now_ns.saturating_sub(heard_ns) <= self.timeout_ns {
            return Change::Same;
        }
        match self.cause {
            None => {
                self.cause = Some(StopCause::WatchdogSilent);
                Change::Trip(Trip {
                    cause: StopCause::WatchdogSilent,
                    trigger_ns: heard_ns + self.timeout_ns,
                    latched_ns: now_ns,
                    received_ns: now_ns,
                })
            }
            Some(_) if self.withdraw => {
                self.cause = Some(StopCause::WatchdogSilent);
                self.withdraw = false;
                Change::Trip(Trip {
                    cause: StopCause::WatchdogSilent,
                    trigger_ns: heard_ns + self.timeout_ns,
                    latched_ns: now_ns,
                    received_ns: now_ns,
                })
            }
            Some(StopCause::WatchdogSilent) => Change::Same,
            Some(_) => {
                self.cause = Some(StopCause::WatchdogSilent);
                Change::Cause
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use detangle_shared::messages::{ClearRefusal, Stamp};

    use super::*;

    const MS: u64 = 1_000_000;
    const TIMEOUT: u64 = 50 * MS;

    fn state(latched: bool, cause: StopCause, published_ns: u64) -> SafetyState {
        SafetyState {
            stamp: Stamp {
                timestamp_ns: published_ns,
                sequence: 1,
            },
            latched,
            cause,
            force_n: 10.3,
            sample_timestamp_ns: published_ns.saturating_sub(MS),
            clear_request: 0,
            clear_refusal: ClearRefusal::None,
            withdraw_allowed: false,
        }
    }

    fn clear(published_ns: u64) -> SafetyState {
        state(false, StopCause::None, published_ns)
    }

    fn latched(cause: StopCause, published_ns: u64) -> SafetyState {
        state(true, cause, published_ns)
    }

    /// A decider that has heard the watchdog say "not latched" at 1 s.
    fn running() -> StopDecider {
        let mut decider = StopDecider::new(TIMEOUT);
        assert_eq!(
            decider.on_safety(&clear(1000 * MS), 1000 * MS),
            Change::Cause
        );
        assert_eq!(decider.cause(), None);
        decider
    }

    #[test]
    fn stop_bytes_follow_the_configured_action() {
        assert_eq!(stop_byte(StopAction::JogCancel), 0x85);
        assert_eq!(stop_byte(StopAction::FeedHold), b'!');
    }

    #[test]
    fn it_starts_stopped_and_nothing_trips_before_the_watchdog_is_heard() {
        let mut decider = StopDecider::new(TIMEOUT);
        assert_eq!(decider.cause(), Some(StopCause::WatchdogSilent));
        assert_eq!(decider.on_time(10_000 * MS), Change::Same);
        // The watchdog starts latched: still stopped, now for its reason, and no byte.
        let startup = latched(StopCause::Startup, 10_001 * MS);
        assert_eq!(decider.on_safety(&startup, 10_001 * MS), Change::Cause);
        assert_eq!(decider.cause(), Some(StopCause::Startup));
        assert_eq!(decider.on_safety(&startup, 10_002 * MS), Change::Same);
        assert_eq!(
            decider.on_safety(&clear(10_003 * MS), 10_003 * MS),
            Change::Cause
        );
        assert_eq!(decider.cause(), None);
    }

    #[test]
    fn a_newly_latched_state_trips_once_with_its_times() {
        let mut decider = running();
        let stop = latched(StopCause::ForceThreshold, 1010 * MS);
        assert_eq!(
            decider.on_safety(&stop, 1010 * MS + 40_000),
            Change::Trip(Trip {
                cause: StopCause::ForceThreshold,
                trigger_ns: 1009 * MS,
                latched_ns: 1010 * MS,
                received_ns: 1010 * MS + 40_000,
            })
        );
        // The watchdog keeps publishing the latched state at its rate: no second byte.
        for t in 1..20 {
            let again = latched(StopCause::ForceThreshold, (1010 + 10 * t) * MS);
            assert_eq!(
                decider.on_safety(&again, (1010 + 10 * t) * MS),
                Change::Same
            );
        }
        assert_eq!(decider.cause(), Some(StopCause::ForceThreshold));
    }

    #[test]
    fn a_latch_after_a_release_trips_again() {
        let mut decider = running();
        let first = latched(StopCause::ForceThreshold, 1010 * MS);
        assert!(matches!(
            decider.on_safety(&first, 1010 * MS),
            Change::Trip(_)
        ));
        assert_eq!(
            decider.on_safety(&clear(1020 * MS), 1020 * MS),
            Change::Cause
        );
        let second = latched(StopCause::StaleSamples, 1030 * MS);
        assert!(matches!(
            decider.on_safety(&second, 1030 * MS),
            Change::Trip(Trip {
                cause: StopCause::StaleSamples,
                ..
            })
        ));
    }

    #[test]
    fn a_stale_state_neither_releases_nor_counts_as_a_heartbeat() {
        let mut decider = StopDecider::new(TIMEOUT);
        // Published long ago (a history sample, say): it proves nothing about now.
        assert_eq!(decider.on_safety(&clear(100 * MS), 1000 * MS), Change::Same);
        assert_eq!(decider.cause(), Some(StopCause::WatchdogSilent));
        let mut decider = running();
        assert_eq!(
            decider.on_safety(&clear(1000 * MS), 1060 * MS),
            Change::Same
        );
        assert!(matches!(decider.on_time(1060 * MS), Change::Trip(_)));
        // But a stale latched state still stops a running arm.
        let mut decider = running();
        let old_stop = latched(StopCause::ForceThreshold, 900 * MS);
        assert!(matches!(
            decider.on_safety(&old_stop, 1001 * MS),
            Change::Trip(_)
        ));
    }

    #[test]
    fn silence_trips_after_the_timeout_and_a_fresh_release_resumes() {
        let mut decider = running();
        assert_eq!(decider.on_time(1000 * MS + TIMEOUT), Change::Same);
        assert_eq!(
            decider.on_time(1000 * MS + TIMEOUT + 1),
            Change::Trip(Trip {
                cause: StopCause::WatchdogSilent,
                trigger_ns: 1000 * MS + TIMEOUT,
                latched_ns: 1000 * MS + TIMEOUT + 1,
                received_ns: 1000 * MS + TIMEOUT + 1,
            })
        );
        assert_eq!(
            decider.on_time(5000 * MS),
            Change::Same,
            "one trip per silence"
        );
        assert_eq!(decider.cause(), Some(StopCause::WatchdogSilent));
        // A stale release does not resume; a fresh one does.
        assert_eq!(
            decider.on_safety(&clear(1040 * MS), 5000 * MS),
            Change::Same
        );
        assert_eq!(decider.cause(), Some(StopCause::WatchdogSilent));
        assert_eq!(
            decider.on_safety(&clear(5001 * MS), 5001 * MS),
            Change::Cause
        );
        assert_eq!(decider.cause(), None);
    }

    #[test]
    fn a_withdrawal_allowed_while_latched_ends_with_a_stop() {
        let mut decider = running();
        let stop = latched(StopCause::ForceThreshold, 1010 * MS);
        assert!(matches!(
            decider.on_safety(&stop, 1010 * MS),
            Change::Trip(_)
        ));
        let allowed = SafetyState {
            withdraw_allowed: true,
            ..latched(StopCause::ForceThreshold, 1020 * MS)
        };
        assert_eq!(decider.on_safety(&allowed, 1020 * MS), Change::Cause);
        assert!(decider.withdraw());
        assert_eq!(decider.cause(), Some(StopCause::ForceThreshold));
        assert_eq!(decider.on_safety(&allowed, 1030 * MS), Change::Same);
        // The pull rose: the watchdog takes the allowance back.
        let ended = latched(StopCause::ForceThreshold, 1040 * MS);
        assert_eq!(
            decider.on_safety(&ended, 1040 * MS + 30_000),
            Change::Trip(Trip {
                cause: StopCause::ForceThreshold,
                trigger_ns: 1040 * MS,
                latched_ns: 1040 * MS,
                received_ns: 1040 * MS + 30_000,
            })
        );
        assert!(!decider.withdraw());
        assert_eq!(decider.on_safety(&ended, 1050 * MS), Change::Same);
        // Silence during a withdrawal is a STOP too, not just a new reason.
        let allowed = SafetyState {
            withdraw_allowed: true,
            ..latched(StopCause::ForceThreshold, 1070 * MS)
        };
        assert_eq!(decider.on_safety(&allowed, 1070 * MS), Change::Cause);
        assert!(matches!(
            decider.on_time(1070 * MS + TIMEOUT + 1),
            Change::Trip(Trip {
                cause: StopCause::WatchdogSilent,
                ..
            })
        ));
        assert!(!decider.withdraw());
    }

    #[test]
    fn silence_begins_one_nanosecond_after_the_newest_stamp_plus_the_timeout() {
        let mut decider = StopDecider::new(TIMEOUT);
        assert_eq!(decider.silent_from_ns(), None);
        decider.on_safety(&clear(1000 * MS), 1003 * MS);
        let from = decider.silent_from_ns().unwrap();
        assert_eq!(from, 1000 * MS + TIMEOUT + 1);
        assert_eq!(decider.on_time(from - 1), Change::Same);
        assert!(matches!(decider.on_time(from), Change::Trip(_)));
    }

    #[test]
    fn silence_counts_from_the_publication_not_the_arrival() {
        let mut decider = running();
        // Published at 1010 ms, read 49 ms later: fresh, but it proves the
        // watchdog alive only up to 1010 ms.
        assert_eq!(
            decider.on_safety(&clear(1010 * MS), 1059 * MS),
            Change::Same
        );
        assert_eq!(decider.on_time(1010 * MS + TIMEOUT), Change::Same);
        assert_eq!(
            decider.on_time(1010 * MS + TIMEOUT + 1),
            Change::Trip(Trip {
                cause: StopCause::WatchdogSilent,
                trigger_ns: 1010 * MS + TIMEOUT,
                latched_ns: 1010 * MS + TIMEOUT + 1,
                received_ns: 1010 * MS + TIMEOUT + 1,
            })
        );
        // An older state read after a newer one does not move the heartbeat back.
        let mut decider = running();
        assert_eq!(
            decider.on_safety(&clear(1030 * MS), 1031 * MS),
            Change::Same
        );
        assert_eq!(
            decider.on_safety(&clear(1020 * MS), 1032 * MS),
            Change::Same
        );
        assert_eq!(decider.on_time(1030 * MS + TIMEOUT), Change::Same);
        assert!(matches!(
            decider.on_time(1030 * MS + TIMEOUT + 1),
            Change::Trip(_)
        ));
    }

    #[test]
    fn a_watchdog_back_from_silence_and_latched_keeps_the_arm_stopped() {
        let mut decider = running();
        assert!(matches!(decider.on_time(2000 * MS), Change::Trip(_)));
        // A restarted watchdog starts latched: the arm is stopped already, so no byte.
        let startup = latched(StopCause::Startup, 2010 * MS);
        assert_eq!(decider.on_safety(&startup, 2010 * MS), Change::Cause);
        assert_eq!(decider.cause(), Some(StopCause::Startup));
    }

    #[test]
    fn silence_while_latched_changes_the_reason_but_writes_nothing() {
        let mut decider = running();
        let stop = latched(StopCause::ForceThreshold, 1010 * MS);
        assert!(matches!(
            decider.on_safety(&stop, 1010 * MS),
            Change::Trip(_)
        ));
        assert_eq!(decider.on_time(1010 * MS + TIMEOUT + 1), Change::Cause);
        assert_eq!(decider.cause(), Some(StopCause::WatchdogSilent));
    }
}
