//! The board's own settings, read with `$$` when the line opens, against
//! what the configuration asks of them: a board that would clamp a feed,
//! report positions detangle cannot read, or refuse every jog is refused
//! at start, with the setting named, rather than found out mid-session.

use std::collections::BTreeMap;

use detangle_shared::config::Config;

const AXES: [&str; 3] = ["X", "Y", "Z"];

/// What the configuration asks of the board, per axis X, Y, Z.
#[derive(Debug, Clone, PartialEq)]
pub struct Needs {
    /// The fastest feed each axis is asked for, mm/min, and the keys that ask it.
    feeds: [(f64, &'static str); 3],
    /// The farthest each axis is asked to go, millimetres, and the keys that ask it.
    reach: [(f64, &'static str); 3],
    /// The stroke's feed, mm/min, for the braking distance in the log.
    stroke_feed_mm_per_min: f64,
}

impl From<&Config> for Needs {
    fn from(config: &Config) -> Self {
        let travel = config.arm.travel_feed_mm_per_min;
        let stroke = config.controller.feed_mm_per_min;
        let sections = config.sections();
        let farthest_y = sections.iter().map(|s| s.y_mm).fold(0.0, f64::max);
        let longest = sections.iter().map(|s| s.length_mm).fold(0.0, f64::max);
        Needs {
            feeds: [
                (travel, "arm.travel_feed_mm_per_min"),
                (travel, "arm.travel_feed_mm_per_min"),
                (
                    travel.max(stroke),
                    "arm.travel_feed_mm_per_min and controller.feed_mm_per_min",
                ),
            ],
            reach: [
                (config.arm.engage_x_mm, "arm.engage_x_mm"),
                (farthest_y, "the sections' y_mm"),
                (
                    config.session.free_end_z_mm + longest,
                    "session.free_end_z_mm plus the longest section",
                ),
            ],
            stroke_feed_mm_per_min: stroke,
        }
    }
}

impl Needs {
    /// The fastest feed each axis X, Y, Z is asked for, mm/min, with the
    /// keys that ask it: what `$110`–`$112` must reach.
    pub fn feeds(&self) -> [(f64, &'static str); 3] {
        self.feeds
    }

    /// The farthest each axis X, Y, Z is asked to go, millimetres, with the
    /// keys that ask it: what `$130`–`$132` must cover.
    pub fn reach(&self) -> [(f64, &'static str); 3] {
        self.reach
    }
}

/// The settings that fit, for the log.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// `$110`–`$112`, mm/min.
    pub max_rate_mm_per_min: [f64; 3],
    /// `$120`–`$122`, mm/s².
    pub accel_mm_per_s2: [f64; 3],
    /// `$130`–`$132`, millimetres.
    pub travel_mm: [f64; 3],
    /// How far Z brakes from the stroke's feed at `$122`, millimetres.
    pub braking_mm: f64,
}

/// The `$$` report of one serial line, as it arrives.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Board {
    values: BTreeMap<u16, f64>,
    requested: bool,
}

impl Board {
    /// The line that asks GRBL for its settings.
    pub const QUERY: &'static str = "$$";

    /// `$$` was written.
    pub fn requested(&mut self) {
        self.requested = true;
    }

    /// True once `$$` was written on this line.
    pub fn is_requested(&self) -> bool {
        self.requested
    }

    /// True once a setting arrived.
    pub fn is_read(&self) -> bool {
        !self.values.is_empty()
    }

    /// True when the report lacks a setting the check needs (a line lost
    /// or garbled on the way): worth asking again rather than refusing.
    pub fn incomplete(&self) -> bool {
        let needed = [10, 20]
            .into_iter()
            .chain(110..113)
            .chain(120..123)
            .chain(130..133);
        needed.into_iter().any(|n| !self.values.contains_key(&n))
    }

    /// One `$N=value` line of the report.
    pub fn record(&mut self, number: u16, value: f64) {
        self.values.insert(number, value);
    }

    /// The value `$number` was reported with, if it was: for `detangle
    /// check`, which judges each setting on its own.
    pub fn setting(&self, number: u16) -> Option<f64> {
        self.values.get(&number).copied()
    }

    fn get(&self, number: u16) -> Result<f64, String> {
        self.setting(number)
            .ok_or_else(|| format!("GRBL's $$ did not report ${number}"))
    }

    fn axes(&self, first: u16) -> Result<[f64; 3], String> {
        Ok([self.get(first)?, self.get(first + 1)?, self.get(first + 2)?])
    }

    /// Checks the report against `needs`; the error names the setting, its
    /// value, what the configuration asks and what to change.
    pub fn check(&self, needs: &Needs) -> Result<Fit, String> {
        let mask = self.get(10)?;
        if (mask as u32) & 1 == 0 {
            return Err(format!(
                "$10={mask}: status reports give WPos, and the bridge reads MPos: set $10=1 (or 3, which adds the buffer state)"
            ));
        }
        if let Some(inches) = self.setting(13).filter(|&v| v != 0.0) {
            return Err(format!(
                "$13={inches}: status reports give inches, and the bridge reads millimetres: set $13=0"
            ));
        }
        let soft_limits = self.get(20)?;
        if soft_limits != 0.0 {
            return Err(format!(
                "$20={soft_limits}: GRBL's soft limits allow only machine positions at or below zero (from homing), and detangle jogs to positive ones: set $20=0"
            ));
        }
        let rates = self.axes(110)?;
        let accels = self.axes(120)?;
        let travels = self.axes(130)?;
        for axis in 0..3 {
            let number = 110 + axis as u16;
            let (feed, keys) = needs.feeds[axis];
            if rates[axis] < feed {
                return Err(format!(
                    "${number}={}: the {} axis's fastest rate is below the {feed} mm/min that {keys} ask: raise ${number} or lower them",
                    rates[axis], AXES[axis]
                ));
            }
            let number = 120 + axis as u16;
            if accels[axis] <= 0.0 {
                return Err(format!(
                    "${number}={}: the {} axis's acceleration must be positive",
                    accels[axis], AXES[axis]
                ));
            }
            let number = 130 + axis as u16;
            let (reach, keys) = needs.reach[axis];
            if travels[axis] < reach {
                return Err(format!(
                    "${number}={}: the {} axis travels less than the {reach} mm that {keys} reach: raise ${number} to the axis's length, or move the hair",
                    travels[axis], AXES[axis]
                ));
            }
        }
        let speed = needs.stroke_feed_mm_per_min / 60.0;
        Ok(Fit {
            max_rate_mm_per_min: rates,
            accel_mm_per_s2: accels,
            travel_mm: travels,
            braking_mm: speed * speed / (2.0 * accels[2]),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// GRBL 1.1h's `$$` on a fresh board, with feed, acceleration and
    /// travel set up for the rig.
    fn rig_board() -> Board {
        let mut board = Board::default();
        for (number, value) in [(10, 1.0), (20, 0.0), (22, 0.0)] {
            board.record(number, value);
        }
        for axis in 0..3 {
            board.record(110 + axis, 20_000.0);
            board.record(120 + axis, 2000.0);
            board.record(130 + axis, [200.0, 1000.0, 1000.0][usize::from(axis)]);
        }
        board
    }

    fn refusal(change: impl FnOnce(&mut Board)) -> String {
        let mut board = rig_board();
        change(&mut board);
        board
            .check(&Needs::from(&Config::default()))
            .expect_err("refused")
    }

    #[test]
    fn the_rig_boards_settings_fit_the_default_configuration() {
        let fit = rig_board().check(&Needs::from(&Config::default())).unwrap();
        // 100 mm/s at 2000 mm/s².
        assert!((fit.braking_mm - 2.5).abs() < 1e-9, "{fit:?}");
    }

    #[test]
    fn a_board_that_does_not_fit_is_refused_with_the_setting_named() {
        assert!(refusal(|b| b.record(10, 2.0)).starts_with("$10=2: status reports give WPos"));
        assert!(refusal(|b| b.record(20, 1.0)).starts_with("$20=1: GRBL's soft limits"));
        assert!(refusal(|b| b.record(13, 1.0)).starts_with("$13=1: status reports give inches"));
        // GRBL's default rate, 500 mm/min.
        let slow = refusal(|b| b.record(112, 500.0));
        assert!(
            slow.starts_with("$112=500: the Z axis's fastest rate is below the 15000 mm/min"),
            "{slow}"
        );
        assert!(slow.contains("controller.feed_mm_per_min"), "{slow}");
        assert!(refusal(|b| b.record(121, 0.0)).starts_with("$121=0: the Y axis's acceleration"));
        // GRBL's default travel, 200 mm, is short of the default hair's top.
        let short = refusal(|b| b.record(132, 200.0));
        assert!(
            short.starts_with("$132=200: the Z axis travels less than"),
            "{short}"
        );
        let missing = refusal(|b| *b = Board::default());
        assert_eq!(missing, "GRBL's $$ did not report $10");
        assert!(Board::default().incomplete() && !rig_board().incomplete());
        let mut garbled = rig_board();
        garbled.values.remove(&121);
        assert!(garbled.incomplete());
    }
}
