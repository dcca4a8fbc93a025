//! `detangle check`'s items for a Franka FR3 (`arm.family = "franka"`):
//! the robot answers libfranka's `Connect` at its protocol version, sends
//! its state, and stands ready for a motion. Read only while the arm
//! bridge is not running: the robot takes one client at a time.

use std::time::Duration;

use detangle_franka::connection::Connection;
use detangle_franka::protocol::{self, RobotMode};
use detangle_shared::Config;

use super::{Device, Item};

/// Longest wait for the robot's first state.
const STATE_WAIT: Duration = Duration::from_millis(500);

/// The robot at `franka.hostname`: the session, its state, its mode.
pub fn items(config: &Config) -> Vec<Item> {
    let host = &config.franka.hostname;
    let mut link = match Connection::open(host) {
        Ok(link) => link,
        Err(e) => {
            return vec![Item::fail(
                Device::Franka,
                "connect",
                e.to_string(),
                "franka.hostname",
                "the control unit's address (172.16.0.2 by default), FCI activated in Desk",
                "the robot did not open libfranka's session on port 1337",
            )];
        }
    };
    let mut items = vec![Item::pass(
        Device::Franka,
        "connect",
        format!(
            "{host} speaks libfranka protocol version {}",
            protocol::VERSION
        ),
    )];
    let state = match link.next_state(STATE_WAIT) {
        Ok(Some(state)) => state,
        Ok(None) => {
            items.push(Item::fail(
                Device::Franka,
                "state",
                format!("no state within {STATE_WAIT:?}"),
                "the network",
                "UDP from the control unit to this PC let through",
                "the robot sends its state to the UDP port named at Connect",
            ));
            return items;
        }
        Err(e) => {
            items.push(Item::fail(
                Device::Franka,
                "state",
                e.to_string(),
                "the robot",
                "a robot speaking protocol version 10",
                "its state did not decode",
            ));
            return items;
        }
    };
    let [x, y, z] = state.position_m;
    let text = format!(
        "{:?}, TCP at ({x:.3}, {y:.3}, {z:.3}) m, external force {:.2} N",
        state.mode,
        state.force_n()
    );
    items.push(if state.mode == RobotMode::Idle {
        Item::pass(Device::Franka, "mode", text)
    } else {
        Item::fail(
            Device::Franka,
            "mode",
            text,
            "the robot",
            "Idle: joints unlocked and FCI activated in Desk, the user stop released",
            "a robot in any other mode takes no motion",
        )
    });
    items
}
