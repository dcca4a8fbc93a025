//! `[franka]`: a Franka FR3 arm reached through libfranka's network
//! protocol, for `arm.family = "franka"` (docs/franka.md).

use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::{invalid, range};

/// How the arm bridge reaches and drives a Franka FR3.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrankaConfig {
    /// The robot's control unit (FCI enabled in Desk), or the simulator's
    /// address; libfranka's command port, 1337, is fixed.
    pub hostname: String,
    /// Where machine zero lies in the robot's base frame, metres: the
    /// brush's TCP at machine X = Y = Z = 0. Machine X, Y and Z run along
    /// the base's x, y and z, so a stroke's millimetres map one to one.
    pub origin_m: [f64; 3],
    /// The Cartesian acceleration every motion ramps its velocity with,
    /// metres per second squared (the FR3 allows 13).
    pub accel_m_per_s2: f64,
    /// Franka's own collision threshold on the external force, newtons
    /// (`setCollisionBehavior`, upper, nominal and acceleration alike): a
    /// second layer under the watchdog's, so with `arm.family = "franka"`
    /// it must stay below `session.pain_threshold_n`.
    pub collision_force_n: f64,
    /// The largest difference allowed between Franka's wrench estimate
    /// and the load cell before the watchdog takes one of them for a liar,
    /// newtons.
    pub disagreement_n: f64,
    /// Real-time priority (SCHED_FIFO) of the 1 kHz command loop, 1 to 99;
    /// 0 runs it at normal priority. Where the priority cannot be set the
    /// bridge says so and measures its loop instead.
    pub realtime_priority: i32,
}

impl Default for FrankaConfig {
    fn default() -> Self {
        FrankaConfig {
            hostname: "172.16.0.2".into(),
            origin_m: [0.45, -0.1, 0.35],
            accel_m_per_s2: 2.0,
            collision_force_n: 9.0,
            disagreement_n: 4.0,
            realtime_priority: 80,
        }
    }
}

impl FrankaConfig {
    /// Checks the section's keys against their ranges (the collision
    /// threshold against F_T is checked in `Config::validate`).
    pub(super) fn check(&self) -> Result<(), ConfigError> {
        if self.hostname.trim().is_empty() {
            return invalid(
                "franka.hostname".into(),
                "\"\"".into(),
                "must name the robot's control unit, such as 172.16.0.2".into(),
            );
        }
        for (axis, value) in ["x", "y", "z"].iter().zip(self.origin_m) {
            range(&format!("franka.origin_m.{axis}"), value, -1.0, 1.2)?;
        }
        range("franka.accel_m_per_s2", self.accel_m_per_s2, 0.1, 13.0)?;
        range(
            "franka.collision_force_n",
            self.collision_force_n,
            1.0,
            100.0,
        )?;
        range("franka.disagreement_n", self.disagreement_n, 0.5, 50.0)?;
        range(
            "franka.realtime_priority",
            self.realtime_priority as f64,
            0.0,
            99.0,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Config, refused};

    #[test]
    fn an_empty_hostname_is_refused_with_an_example() {
        assert_eq!(
            refused("[franka]\nhostname = \" \"\n"),
            "franka.hostname = \"\": must name the robot's control unit, such as 172.16.0.2"
        );
    }

    #[test]
    fn an_origin_out_of_the_arms_reach_names_its_axis() {
        assert_eq!(
            refused("[franka]\norigin_m = [0.4, 0.0, 3.0]\n"),
            "franka.origin_m.z = 3: must be between -1 and 1.2"
        );
    }

    #[test]
    fn a_gantry_is_not_held_to_the_frankas_threshold() {
        let config = Config::parse("[session]\npain_threshold_n = 8.0\n", "test").unwrap();
        assert_eq!(config.franka.collision_force_n, 9.0);
    }

    #[test]
    fn a_collision_threshold_at_the_pain_threshold_is_refused() {
        assert_eq!(
            refused("[arm]\nfamily = \"franka\"\n[franka]\ncollision_force_n = 10\n"),
            "franka.collision_force_n = 10: must stay below session.pain_threshold_n (10), or Franka's reflex would not be a second layer under the watchdog"
        );
    }
}
