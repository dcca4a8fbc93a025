//! Leases: the controller's permission to go on with a motion, renewed while
//! the motion runs. Without a valid lease the bridge streams nothing, and
//! when the lease runs out (or none arrives in time) the motion is
//! cancelled, so a controller that died or hung never leaves the arm moving.
//!
//! A lease is never believed for longer than `controller.lease_ms` from the
//! moment the bridge received it ([`capped`]): a controller whose clock or
//! arithmetic is wrong (a `valid_until_ns` far ahead) cannot grant more
//! motion than a live one renewing at its rate.

use detangle_shared::messages::Lease;

/// `lease` as the bridge holds it: valid until the controller said, but no
/// longer than `lease_ns` after `received_ns`, the bridge's clock when it
/// arrived; and whether it was cut, for the log.
pub fn capped(lease: &Lease, received_ns: u64, lease_ns: u64) -> (Lease, bool) {
    let cap = received_ns.saturating_add(lease_ns);
    let capped = Lease {
        valid_until_ns: lease.valid_until_ns.min(cap),
        ..*lease
    };
    (capped, lease.valid_until_ns > cap)
}

/// The lease standing for one motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Permit {
    stroke: u32,
    /// A lease for the motion has arrived.
    granted: bool,
    /// Until when the lease is valid; before one arrives, until when it may still come.
    until_ns: u64,
}

impl Permit {
    /// A motion accepted at `now_ns` with no lease yet: one must arrive within `grace_ns`.
    pub fn awaiting(stroke: u32, now_ns: u64, grace_ns: u64) -> Permit {
        Permit {
            stroke,
            granted: false,
            until_ns: now_ns.saturating_add(grace_ns),
        }
    }

    /// Takes in a lease. A lease for another motion, or one that has
    /// already run out at `now_ns`, changes nothing; a renewal never
    /// shortens the lease.
    pub fn renew(&mut self, lease: &Lease, now_ns: u64) {
        if lease.stroke != self.stroke || lease.valid_until_ns <= now_ns {
            return;
        }
        self.until_ns = if self.granted {
            self.until_ns.max(lease.valid_until_ns)
        } else {
            lease.valid_until_ns
        };
        self.granted = true;
    }

    /// True while jog lines may be streamed: a lease is held and valid.
    pub fn allows(&self, now_ns: u64) -> bool {
        self.granted && now_ns < self.until_ns
    }

    /// True once the lease ran out, or the grace for the first one did.
    pub fn expired(&self, now_ns: u64) -> bool {
        now_ns >= self.until_ns
    }

    /// True once a lease for the motion has arrived.
    pub fn granted(&self) -> bool {
        self.granted
    }
}

#[cfg(test)]
mod tests {
    use detangle_shared::messages::Stamper;

    use super::*;

    fn lease(stroke: u32, valid_until_ns: u64) -> Lease {
        Lease {
            stamp: Stamper::default().stamp_at(1),
            stroke,
            valid_until_ns,
        }
    }

    #[test]
    fn nothing_is_allowed_before_a_lease_and_the_grace_runs_out() {
        let permit = Permit::awaiting(3, 1000, 100);
        assert!(!permit.allows(1000));
        assert!(!permit.expired(1099));
        assert!(permit.expired(1100));
        assert!(!permit.granted());
    }

    #[test]
    fn a_lease_allows_streaming_until_it_runs_out() {
        let mut permit = Permit::awaiting(3, 1000, 100);
        permit.renew(&lease(3, 1050), 1010);
        assert!(permit.granted());
        assert!(permit.allows(1049));
        assert!(!permit.allows(1050));
        assert!(
            permit.expired(1050),
            "the lease, not the grace, now decides"
        );
        permit.renew(&lease(3, 1200), 1040);
        assert!(permit.allows(1150) && !permit.expired(1199));
        // An older lease arriving late does not shorten it.
        permit.renew(&lease(3, 1100), 1045);
        assert!(permit.allows(1150));
    }

    #[test]
    fn a_lease_is_never_held_longer_than_lease_ms_from_its_receipt() {
        // `controller.lease_ms` = 100 ms by default.
        let lease_ns = 100_000_000;
        let (held, cut) = capped(&lease(3, u64::MAX), 5_000, lease_ns);
        assert_eq!((held.valid_until_ns, cut), (5_000 + lease_ns, true));
        assert_eq!(held.stroke, 3);
        let (held, cut) = capped(&lease(3, 60_000_000), 5_000, lease_ns);
        assert_eq!((held.valid_until_ns, cut), (60_000_000, false));
        // A permit renewed with a lease far ahead runs out one lease after it came.
        let mut permit = Permit::awaiting(3, 1000, lease_ns);
        permit.renew(&capped(&lease(3, u64::MAX), 2000, lease_ns).0, 2000);
        assert!(permit.allows(2000 + lease_ns - 1));
        assert!(permit.expired(2000 + lease_ns));
    }

    #[test]
    fn leases_for_other_motions_or_already_run_out_grant_nothing() {
        let mut permit = Permit::awaiting(3, 1000, 100);
        permit.renew(&lease(2, 5000), 1010);
        assert!(!permit.granted());
        permit.renew(&lease(3, 1010), 1010);
        assert!(!permit.granted());
        assert!(!permit.allows(1010));
    }
}
