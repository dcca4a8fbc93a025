//! An injected hook (`LineFault::Hook`): a lock of hair caught on the
//! brush's tines as the brush moves across the hair in X, which the
//! entwined-helix model (it pulls only along the stroke) never does.
//!
//! A lock hooked on a tine is anchored at its root, on the head. Moved
//! sideways (in X) from where it hooked, the brush stretches it, and its
//! pull grows with the distance: `stiffness · |x − x_hooked|`, whichever
//! way the brush goes, as an elastic strand pulled from its anchor does.
//! Moving in Z slides the tines along the lock and changes nothing. It
//! does not let go by itself: a person frees the brush. It is what a motion
//! that sweeps the brush through the hair in X meets, and what makes the
//! speed of that sweep matter: after a STOP the brush runs on by the
//! firmware's stop distance, and each millimetre pulls harder.

/// A hook, armed or caught; none until one is injected.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub enum Hook {
    /// No hook.
    #[default]
    None,
    /// Waiting for the brush to move in X in the hair, pulling
    /// `n_per_mm` newtons per millimetre once caught.
    Armed {
        /// The lock's stiffness, newtons per millimetre.
        n_per_mm: f64,
    },
    /// Caught with the brush at `x_mm`.
    Caught {
        /// The lock's stiffness, newtons per millimetre.
        n_per_mm: f64,
        /// Where the brush was in X when the lock hooked, millimetres.
        x_mm: f64,
    },
}

impl Hook {
    /// A hook of `n_per_mm`, armed in place of any before; 0 or less
    /// removes it (a person freed the brush).
    pub fn armed(n_per_mm: f64) -> Hook {
        if n_per_mm > 0.0 {
            Hook::Armed { n_per_mm }
        } else {
            Hook::None
        }
    }

    /// True once the lock has hooked on the brush.
    pub fn is_caught(&self) -> bool {
        matches!(self, Hook::Caught { .. })
    }

    /// The brush moved in X from `last_x_mm` to `x_mm` with `in_hair` (it
    /// was in the hair at either end, between the free end and the root):
    /// an armed hook catches where the move began.
    pub fn follow(&mut self, last_x_mm: f64, x_mm: f64, in_hair: bool) {
        if let Hook::Armed { n_per_mm } = *self
            && in_hair
            && x_mm != last_x_mm
        {
            *self = Hook::Caught {
                n_per_mm,
                x_mm: last_x_mm,
            };
        }
    }

    /// The lock's pull with the brush at `x_mm`, newtons.
    pub fn pull_n(&self, x_mm: f64) -> f64 {
        match *self {
            Hook::Caught {
                n_per_mm,
                x_mm: hooked,
            } => n_per_mm * (x_mm - hooked).abs(),
            Hook::None | Hook::Armed { .. } => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_armed_hook_catches_on_the_first_move_in_x_in_the_hair() {
        let mut hook = Hook::armed(2.0);
        // Clear of the hair, or still in it: nothing catches.
        hook.follow(0.0, 5.0, false);
        hook.follow(30.0, 30.0, true);
        assert_eq!(hook.pull_n(30.0), 0.0);
        assert!(!hook.is_caught());
        hook.follow(30.0, 29.5, true);
        assert_eq!(
            hook,
            Hook::Caught {
                n_per_mm: 2.0,
                x_mm: 30.0
            }
        );
    }

    #[test]
    fn a_caught_hook_pulls_in_proportion_to_the_x_travel_either_way_and_holds() {
        let mut hook = Hook::Caught {
            n_per_mm: 1.5,
            x_mm: 30.0,
        };
        for (x, pull) in [(30.0, 0.0), (26.0, 6.0), (0.0, 45.0), (32.0, 3.0)] {
            assert!((hook.pull_n(x) - pull).abs() < 1e-12, "at {x}");
        }
        // Moving on, in or out of the hair, does not free it.
        hook.follow(30.0, 0.0, false);
        hook.follow(0.0, 30.0, true);
        assert!(hook.is_caught());
        assert_eq!(Hook::armed(0.0), Hook::None);
        assert_eq!(Hook::armed(-1.0).pull_n(0.0), 0.0);
    }
}
