//! The network link to the robot: libfranka's TCP session on port 1337 and
//! the UDP socket the state arrives on and the commands leave from.
//!
//! [`Connection::open`] connects and shakes hands (`Connect`, with the
//! version checked). After that the TCP stream is read without blocking,
//! and [`Connection::next_state`] waits for the robot's next state, the
//! pulse of the 1 kHz loop.

use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::protocol::{self, Answer, Command, RobotState, WireError};

/// Longest wait for the TCP connection and for the answer to `Connect`.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);

/// Why the link to the robot failed.
#[derive(Debug, Error)]
pub enum LinkError {
    /// The hostname does not resolve.
    #[error("franka.hostname {host}: {source}")]
    Resolve {
        /// The name.
        host: String,
        /// Why.
        source: io::Error,
    },
    /// A socket failed.
    #[error("{what} {host}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The robot's address.
        host: String,
        /// Why.
        source: io::Error,
    },
    /// The robot sent what the protocol does not allow.
    #[error("robot {host}: {source}")]
    Wire {
        /// The robot's address.
        host: String,
        /// What was wrong.
        source: WireError,
    },
    /// The robot speaks another version of the protocol.
    #[error(
        "robot {host} speaks libfranka protocol version {robot}; detangle speaks {}",
        protocol::VERSION
    )]
    Version {
        /// The robot's address.
        host: String,
        /// Its version.
        robot: u16,
    },
    /// The robot refused the session (status byte).
    #[error("robot {host} refused Connect (status {status}: 1 is an incompatible library version)")]
    Refused {
        /// The robot's address.
        host: String,
        /// Its answer.
        status: u8,
    },
    /// The robot sent nothing for too long.
    #[error("robot {host} sent no state for {ms} ms")]
    Silent {
        /// The robot's address.
        host: String,
        /// How long, milliseconds.
        ms: u128,
    },
}

/// An open session with the robot.
#[derive(Debug)]
pub struct Connection {
    host: String,
    tcp: TcpStream,
    udp: UdpSocket,
    robot_udp: Option<SocketAddr>,
    inbox: Vec<u8>,
    next_id: u32,
}

impl Connection {
    /// Connects to `host`'s command port and shakes hands.
    pub fn open(host: &str) -> Result<Connection, LinkError> {
        let io = |what| {
            let host = host.to_string();
            move |source| LinkError::Io { what, host, source }
        };
        let address = (host, protocol::COMMAND_PORT)
            .to_socket_addrs()
            .and_then(|mut a| a.next().ok_or_else(|| io::Error::other("no address")))
            .map_err(|source| LinkError::Resolve {
                host: host.to_string(),
                source,
            })?;
        let tcp =
            TcpStream::connect_timeout(&address, CONNECT_TIMEOUT).map_err(io("connecting to"))?;
        tcp.set_nodelay(true).map_err(io("setting up"))?;
        let udp = UdpSocket::bind(("0.0.0.0", 0)).map_err(io("binding UDP for"))?;
        let udp_port = udp.local_addr().map_err(io("binding UDP for"))?.port();
        let mut link = Connection {
            host: host.to_string(),
            tcp,
            udp,
            robot_udp: None,
            inbox: Vec::new(),
            next_id: 1,
        };
        let id = link.send_with(|id| protocol::connect(id, udp_port))?;
        let answer = link.await_answer(Command::Connect, id, CONNECT_TIMEOUT)?;
        if answer.status != 0 {
            return Err(LinkError::Refused {
                host: link.host,
                status: answer.status,
            });
        }
        let version = protocol::connect_version(&answer).map_err(|source| LinkError::Wire {
            host: link.host.clone(),
            source,
        })?;
        if version != protocol::VERSION {
            return Err(LinkError::Version {
                host: link.host,
                robot: version,
            });
        }
        link.tcp.set_nonblocking(true).map_err(io("setting up"))?;
        Ok(link)
    }

    /// The robot's address, as configured.
    pub fn host(&self) -> &str {
        &self.host
    }

    /// Sends the request `build` makes with the next command id; returns the id.
    pub fn send_with(&mut self, build: impl FnOnce(u32) -> Vec<u8>) -> Result<u32, LinkError> {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1).max(1);
        let bytes = build(id);
        let deadline = Instant::now() + CONNECT_TIMEOUT;
        let mut written = 0;
        while written < bytes.len() {
            match self.tcp.write(&bytes[written..]) {
                Ok(0) => return Err(self.io_error("writing to", io::ErrorKind::WriteZero.into())),
                Ok(n) => written += n,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock && Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_micros(100));
                }
                Err(e) => return Err(self.io_error("writing to", e)),
            }
        }
        Ok(id)
    }

    /// Every answer that has arrived whole.
    pub fn answers(&mut self) -> Result<Vec<Answer>, LinkError> {
        let mut chunk = [0u8; 4096];
        loop {
            match self.tcp.read(&mut chunk) {
                Ok(0) => {
                    return Err(self.io_error(
                        "reading from",
                        io::Error::new(
                            io::ErrorKind::UnexpectedEof,
                            "the robot closed the session",
                        ),
                    ));
                }
                Ok(n) => self.inbox.extend_from_slice(&chunk[..n]),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) => return Err(self.io_error("reading from", e)),
            }
        }
        let mut answers = Vec::new();
        while let Some(answer) =
            protocol::take_answer(&mut self.inbox).map_err(|source| LinkError::Wire {
                host: self.host.clone(),
                source,
            })?
        {
            answers.push(answer);
        }
        Ok(answers)
    }

    /// Waits, blocking, for the answer to request `id`.
    fn await_answer(
        &mut self,
        command: Command,
        id: u32,
        timeout: Duration,
    ) -> Result<Answer, LinkError> {
        self.tcp
            .set_read_timeout(Some(timeout))
            .map_err(|e| self.io_error("setting up", e))?;
        let deadline = Instant::now() + timeout;
        let mut chunk = [0u8; 256];
        loop {
            if let Some(answer) =
                protocol::take_answer(&mut self.inbox).map_err(|source| LinkError::Wire {
                    host: self.host.clone(),
                    source,
                })?
                && answer.command == command
                && answer.command_id == id
            {
                return Ok(answer);
            }
            if Instant::now() >= deadline {
                return Err(self.io_error("waiting for", io::ErrorKind::TimedOut.into()));
            }
            match self.tcp.read(&mut chunk) {
                Ok(0) => {
                    return Err(self.io_error("reading from", io::ErrorKind::UnexpectedEof.into()));
                }
                Ok(n) => self.inbox.extend_from_slice(&chunk[..n]),
                Err(e) => return Err(self.io_error("reading from", e)),
            }
        }
    }

    /// Waits up to `timeout` for the robot's next state; of several queued,
    /// the newest. `None` when none came in time.
    pub fn next_state(&mut self, timeout: Duration) -> Result<Option<RobotState>, LinkError> {
        let mut datagram = [0u8; 2048];
        self.udp
            .set_nonblocking(false)
            .and_then(|()| self.udp.set_read_timeout(Some(timeout)))
            .map_err(|e| self.io_error("setting up", e))?;
        let (mut size, mut from) = match self.udp.recv_from(&mut datagram) {
            Ok(got) => got,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                ) =>
            {
                return Ok(None);
            }
            Err(e) => return Err(self.io_error("receiving the state of", e)),
        };
        self.udp
            .set_nonblocking(true)
            .map_err(|e| self.io_error("setting up", e))?;
        let mut newer = [0u8; 2048];
        while let Ok((n, f)) = self.udp.recv_from(&mut newer) {
            datagram[..n].copy_from_slice(&newer[..n]);
            (size, from) = (n, f);
        }
        self.robot_udp = Some(from);
        RobotState::decode(&datagram[..size])
            .map(Some)
            .map_err(|source| LinkError::Wire {
                host: self.host.clone(),
                source,
            })
    }

    /// Sends a motion command to where the state came from.
    pub fn send_command(&mut self, command: &[u8]) -> Result<(), LinkError> {
        let Some(to) = self.robot_udp else {
            return Ok(());
        };
        self.udp
            .send_to(command, to)
            .map(|_| ())
            .map_err(|e| self.io_error("sending a command to", e))
    }

    fn io_error(&self, what: &'static str, source: io::Error) -> LinkError {
        LinkError::Io {
            what,
            host: self.host.clone(),
            source,
        }
    }
}
