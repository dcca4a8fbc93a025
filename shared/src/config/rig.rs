//! `[rig]`: the simulated wig and hardware that stand in for the robot,
//! and [`Config::check_rig`], the rules that hold only where the rig runs.

use serde::{Deserialize, Serialize};

use super::check::{invalid, range};
use super::wigs::DEFAULT_WIG;
use super::{ArmFamily, Config, ConfigError};

/// The simulated wig and hardware.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigConfig {
    /// Name of the wig in the library that hangs in the live rig.
    pub wig: String,
    /// What plays the arm's controller: the rig's model or the real firmware.
    pub arm: RigArm,
    /// Share of the removable link a stroke removes from the hair it passes.
    pub removal: f64,
    /// Standard deviation of the load cell's noise, newtons.
    pub noise_n: f64,
    /// Digits the simulated board prints after the decimal point in the
    /// number, CSV and labelled-newton formats, 0 to 6: a real HX711 board
    /// prints few, so that at rest its readings repeat exactly (labelled
    /// grams and kilograms keep their boards' fixed 2 and 5).
    pub decimals: u32,
    /// Seed of the noise, so a run is reproducible.
    pub seed: u64,
    /// Creep of the load cell's zero, newtons per second, as a bridge
    /// amplifier warming up shows; 0 for none.
    pub drift_n_per_s: f64,
    /// Acceleration of each arm axis, millimetres per second squared (GRBL `$120`…).
    pub accel_mm_per_s2: f64,
    /// Fastest feed the arm accepts, millimetres per minute (GRBL `$110`…).
    pub max_feed_mm_per_min: f64,
    /// Where the rig writes its record of arm positions and realtime bytes. Empty: none.
    pub record: String,
    /// How the simulated board ends its text lines.
    pub line_ending: LineEnding,
    /// The simulated board resets when its port is opened (DTR), as most
    /// Arduino-style boards do: the line in progress is cut, and its banner
    /// comes before the readings.
    pub reset_on_open: bool,
    /// The simulated ADC's count at no load.
    pub adc_zero_counts: f64,
    /// The simulated ADC's counts per newton.
    pub adc_counts_per_newton: f64,
    /// The arm's board has limit switches and is set up for homing as
    /// detangle needs it: hard limits `$21=1`, homing `$22=1` and `$23=7`
    /// stored in its EEPROM, so that it powers up in Alarm; the model then
    /// plays a build with `HOMING_FORCE_SET_ORIGIN`, its switches at the
    /// low end of each axis (grbl-sim has none).
    pub homing: bool,
    /// Blocks the rig's GRBL model holds in its planner, as an idle `Bf:`
    /// reports them (its `BLOCK_BUFFER_SIZE` less the slot the ring keeps
    /// free): 15 for GRBL 1.1h on an Uno, 35 for Grbl-Mega. A build
    /// option of the board's firmware, not a `$` setting. The real
    /// firmware (`arm = "grbl-1.1h"`, built for an Uno) holds 15 only.
    pub planner_blocks: u32,
    /// The Python with franky-sim installed that runs the FR3's
    /// simulator (`rig.arm = "franky-sim"`).
    pub python: String,
}

/// Blocks GRBL 1.1h's planner holds on an Uno (`BLOCK_BUFFER_SIZE` 16).
pub const UNO_PLANNER_BLOCKS: u32 = 15;

impl Default for RigConfig {
    fn default() -> Self {
        Self {
            wig: DEFAULT_WIG.to_string(),
            arm: RigArm::Model,
            removal: 0.5,
            noise_n: 0.03,
            decimals: 4,
            seed: 1,
            drift_n_per_s: 0.0,
            accel_mm_per_s2: 2000.0,
            max_feed_mm_per_min: 20_000.0,
            record: String::new(),
            line_ending: LineEnding::Crlf,
            reset_on_open: true,
            adc_zero_counts: 8_000.0,
            adc_counts_per_newton: 42_000.0,
            homing: false,
            planner_blocks: UNO_PLANNER_BLOCKS,
            python: "python3".into(),
        }
    }
}

/// What plays the arm's GRBL controller in the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RigArm {
    /// The rig's own model of GRBL 1.1, stepped in simulated time: fast,
    /// and checked against the firmware by the rig's differential test.
    #[serde(rename = "model")]
    Model,
    /// The real GRBL 1.1h firmware (grbl-sim, built from
    /// `../shared/peers/grbl-1.1h`), which the rig relays the line to and
    /// whose step trace moves the brush.
    #[serde(rename = "grbl-1.1h")]
    Grbl11h,
    /// A Franka FR3 in franky-sim's MuJoCo simulator, serving libfranka's
    /// protocol at `franka.hostname`; the hair's pull acts on its brush
    /// (docs/franka.md). Needs `arm.family = "franka"`.
    #[serde(rename = "franky-sim")]
    FrankySim,
}

/// How the simulated board ends each text line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LineEnding {
    /// `\n`.
    Lf,
    /// `\r\n`, as Arduino's `println` sends.
    Crlf,
    /// A lone `\r`.
    Cr,
}

impl LineEnding {
    /// The bytes that end a line.
    pub fn as_str(self) -> &'static str {
        match self {
            LineEnding::Lf => "\n",
            LineEnding::Crlf => "\r\n",
            LineEnding::Cr => "\r",
        }
    }
}

impl RigConfig {
    /// Checks the section's keys against their ranges (the wig against the
    /// library, and the ADC's span against the sensor's range, are checked
    /// with those sections, in [`Config::check_rig`]).
    fn check(&self) -> Result<(), ConfigError> {
        range("rig.removal", self.removal, 0.01, 1.0)?;
        range("rig.noise_n", self.noise_n, 0.0, 2.0)?;
        range("rig.decimals", f64::from(self.decimals), 0.0, 6.0)?;
        range("rig.drift_n_per_s", self.drift_n_per_s, -1.0, 1.0)?;
        range(
            "rig.adc_counts_per_newton",
            self.adc_counts_per_newton,
            1.0,
            1e6,
        )?;
        range("rig.accel_mm_per_s2", self.accel_mm_per_s2, 10.0, 50_000.0)?;
        // A status report prints the free blocks as one byte.
        range(
            "rig.planner_blocks",
            f64::from(self.planner_blocks),
            2.0,
            254.0,
        )?;
        if self.arm == RigArm::Grbl11h && self.planner_blocks != UNO_PLANNER_BLOCKS {
            return invalid(
                "rig.planner_blocks".into(),
                self.planner_blocks.to_string(),
                format!(
                    "the real firmware (rig.arm = \"grbl-1.1h\") is built for an Uno and holds {UNO_PLANNER_BLOCKS}; a bigger planner is the model's (rig.arm = \"model\")"
                ),
            );
        }
        if self.python.trim().is_empty() {
            return invalid(
                "rig.python".into(),
                "\"\"".into(),
                "must name a Python with franky-sim installed, such as python3".into(),
            );
        }
        range(
            "rig.max_feed_mm_per_min",
            self.max_feed_mm_per_min,
            60.0,
            60_000.0,
        )
    }
}

impl Config {
    /// Checks what only the simulated rig needs, on top of
    /// [`Config::validate`]: the `[rig]` section's keys, the wig library,
    /// `rig.wig` and each section's wig in it and as long as its hair
    /// (`session.hair_length_mm`, `sections[i].length_mm`), the simulated
    /// ADC's span, and the rig arm's fastest feed against the feeds asked.
    /// Whatever runs the rig calls it (the rig process, the launcher of the
    /// demo, the benches and the tests, the experiments); a robot's
    /// processes never do, so a robot's hair may be any valid length.
    pub fn check_rig(&self) -> Result<(), ConfigError> {
        self.check_rig_values().map_err(|e| self.in_file(e))
    }

    /// [`Config::check_rig`]'s checks, before the error is given the file.
    fn check_rig_values(&self) -> Result<(), ConfigError> {
        let (session, sensor, rig) = (&self.session, &self.sensor, &self.rig);
        rig.check()?;
        let franka_rig = rig.arm == RigArm::FrankySim;
        if franka_rig != (self.arm.family == ArmFamily::Franka) {
            return invalid(
                "rig.arm".into(),
                match rig.arm {
                    RigArm::Model => "\"model\"",
                    RigArm::Grbl11h => "\"grbl-1.1h\"",
                    RigArm::FrankySim => "\"franky-sim\"",
                }
                .into(),
                "must be \"franky-sim\" exactly when arm.family = \"franka\": the rig plays the arm the bridge drives".into(),
            );
        }
        self.wigs.check()?;
        let wig = self.library_wig("rig.wig".into(), Some(&rig.wig))?;
        if (wig.length_mm - session.hair_length_mm).abs() > 1e-9 {
            return invalid(
                "session.hair_length_mm".into(),
                session.hair_length_mm.to_string(),
                format!(
                    "must be the length of the wig in the rig (rig.wig = {:?} is {} mm long)",
                    wig.name, wig.length_mm
                ),
            );
        }
        for (i, section) in self.sections.iter().enumerate() {
            let wig = self.library_wig(format!("sections[{i}].wig"), section.wig.as_deref())?;
            if (wig.length_mm - section.length_mm).abs() > 1e-9 {
                return invalid(
                    format!("sections[{i}].length_mm"),
                    section.length_mm.to_string(),
                    format!(
                        "must be the length of its wig ({:?} is {} mm long)",
                        wig.name, wig.length_mm
                    ),
                );
            }
        }

        let full_scale = crate::wire::ADC_FULL_SCALE as f64;
        let widest = rig.adc_zero_counts.abs() + rig.adc_counts_per_newton * sensor.range_n;
        if !rig.adc_zero_counts.is_finite() || widest >= full_scale {
            return invalid(
                "rig.adc_zero_counts".into(),
                rig.adc_zero_counts.to_string(),
                format!(
                    "with rig.adc_counts_per_newton over sensor.range_n, must stay within the 24-bit ADC's {full_scale} counts"
                ),
            );
        }
        for (key, feed) in [
            (
                "controller.feed_mm_per_min",
                self.controller.feed_mm_per_min,
            ),
            (
                "arm.travel_feed_mm_per_min",
                self.arm.travel_feed_mm_per_min,
            ),
        ] {
            if feed > rig.max_feed_mm_per_min {
                return invalid(
                    key.into(),
                    feed.to_string(),
                    format!(
                        "must not exceed rig.max_feed_mm_per_min ({})",
                        rig.max_feed_mm_per_min
                    ),
                );
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Config, rig_refused};

    #[test]
    fn a_quiet_board_printing_few_decimals_is_accepted_and_too_many_refused() {
        let config = Config::parse("[rig]\ndecimals = 2\nnoise_n = 0.002\n", "test").unwrap();
        config.check_rig().unwrap();
        assert_eq!((config.rig.decimals, config.rig.noise_n), (2, 0.002));
        assert_eq!(
            rig_refused("[rig]\ndecimals = 7\n"),
            "rig.decimals = 7: must be between 0 and 6"
        );
    }

    #[test]
    fn every_rig_file_passes_the_rigs_check() {
        for (name, text) in [
            (
                "rig-model.toml",
                include_str!("../../../deploy/rig-model.toml"),
            ),
            (
                "rig-grbl-1.1h.toml",
                include_str!("../../../deploy/rig-grbl-1.1h.toml"),
            ),
        ] {
            let config = Config::parse(text, name).unwrap();
            config.check_rig().unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }

    #[test]
    fn a_bigger_planner_is_the_models_only() {
        let config = Config::parse("[rig]\nplanner_blocks = 35\n", "test").unwrap();
        config.check_rig().unwrap();
        assert_eq!(
            rig_refused("[rig]\narm = \"grbl-1.1h\"\nplanner_blocks = 35\n"),
            "rig.planner_blocks = 35: the real firmware (rig.arm = \"grbl-1.1h\") is built for an Uno and holds 15; a bigger planner is the model's (rig.arm = \"model\")"
        );
        assert_eq!(
            rig_refused("[rig]\nplanner_blocks = 1\n"),
            "rig.planner_blocks = 1: must be between 2 and 254"
        );
    }

    #[test]
    fn an_adc_span_beyond_24_bits_is_refused() {
        assert_eq!(
            rig_refused("[rig]\nadc_zero_counts = 1e8\n"),
            "rig.adc_zero_counts = 100000000: with rig.adc_counts_per_newton over sensor.range_n, must stay within the 24-bit ADC's 8388607 counts"
        );
    }
}
