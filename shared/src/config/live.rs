//! `[live]`: where the live view serves the bus to Foxglove.

use std::net::SocketAddr;

use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::invalid;

/// Where the live view (`detangle-live`) listens, and how far a slow
/// client may fall behind before it loses messages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiveConfig {
    /// Address and port of the Foxglove WebSocket server. The default,
    /// loopback only, lets nobody off the robot PC connect (use an ssh
    /// tunnel); `0.0.0.0:8765` opens it to the lab network.
    pub bind: String,
    /// Messages queued for each client; a client further behind loses its
    /// oldest ones, so a slow viewer never slows the live view down.
    pub client_backlog: usize,
}

impl Default for LiveConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:8765".into(),
            client_backlog: 1024,
        }
    }
}

impl LiveConfig {
    /// The address to bind, as `host:port`.
    pub fn address(&self) -> Result<SocketAddr, ConfigError> {
        self.bind.parse().or_else(|_| {
            invalid(
                "live.bind".into(),
                format!("{:?}", self.bind),
                "must be an IP address and port, such as \"127.0.0.1:8765\" or \"[::1]:8765\""
                    .into(),
            )
        })
    }

    /// Checks the section's keys: an address that parses, and a backlog
    /// neither empty nor large enough to hold a minute of force samples
    /// per client in memory.
    pub(super) fn check(&self) -> Result<(), ConfigError> {
        self.address()?;
        if !(16..=65_536).contains(&self.client_backlog) {
            return invalid(
                "live.client_backlog".into(),
                self.client_backlog.to_string(),
                "must be between 16 and 65536".into(),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Config, refused};

    #[test]
    fn the_live_view_listens_on_loopback_unless_told_otherwise() {
        let address = Config::default().live.address().unwrap();
        assert!(address.ip().is_loopback());
        assert_eq!(address.port(), 8765);
    }

    #[test]
    fn a_live_view_needs_an_address_and_a_sane_backlog() {
        assert_eq!(
            refused("[live]\nbind = \"localhost\"\n"),
            "live.bind = \"localhost\": must be an IP address and port, such as \
             \"127.0.0.1:8765\" or \"[::1]:8765\""
        );
        assert_eq!(
            refused("[live]\nclient_backlog = 4\n"),
            "live.client_backlog = 4: must be between 16 and 65536"
        );
    }
}
