//! The operator's commands on a running instance: the configuration they
//! read, the node they open, and the topics they reach, opened as the
//! services made them and never created. `detangle status` only listens;
//! `detangle session`, `stop` and `clear` also send requests.
//!
//! iceoryx2 keeps an instance's files to the services' user, so every
//! command runs as that user (`sudo -u detangle detangle …`, allowed to
//! group `detangle` without a password for exactly these commands), and a
//! refusal says so.

use std::path::{Path, PathBuf};

use detangle_shared::Config;
use detangle_shared::config::{ConfigError, IpcConfig};
use detangle_shared::ipc::{self, Event, Service, Topic};
use detangle_shared::messages::Role;
use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

/// The configuration `deploy/install.sh` installs and the systemd units
/// read: what the operator's commands read when no `--config` is given
/// and it exists.
pub const INSTALLED_CONFIG: &str = "/etc/detangle/detangle.toml";

/// Exit code: a process the command needs is missing or not ready.
pub const EXIT_MISSING: u8 = 3;
/// Exit code: no instance runs (no heartbeat within the window).
pub const EXIT_NO_INSTANCE: u8 = 4;
/// Exit code: the channels (or the configuration) may not be opened.
pub const EXIT_PERMISSION: u8 = 5;

/// Why an operator's command could not reach the instance.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The configuration could not be read or is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// This user may not open the configuration or the channels.
    #[error(
        "permission denied on {what}: iceoryx2 keeps the channels to their owner, the services' \
         user `detangle`, whatever the umask; a member of group `detangle` runs the operator's \
         commands as that user, `sudo -u detangle detangle COMMAND` (allowed without a \
         password by /etc/sudoers.d/detangle); ask to join group `detangle` if you are not a \
         member"
    )]
    PermissionDenied {
        /// The file, directory or channel refused.
        what: String,
    },
    /// Nothing runs on the instance the configuration names.
    #[error(
        "no detangle instance runs with ipc.prefix {prefix:?} and ipc.root_path {root_path:?} \
         ({config}): {why}"
    )]
    NoInstance {
        /// `ipc.prefix` looked at (`/dev/shm/<prefix>…`).
        prefix: String,
        /// `ipc.root_path` looked at.
        root_path: String,
        /// Which configuration named them.
        config: String,
        /// What was missing.
        why: String,
    },
    /// A process the command talks to is not running: the channel it
    /// makes does not exist.
    #[error("detangle-{} is not running: its channel {topic} does not exist", role.name())]
    NotRunning {
        /// The process.
        role: Role,
        /// The channel looked for.
        topic: String,
    },
    /// Every seat of the command's kind is taken, or the seats could not be opened.
    #[error(transparent)]
    Seat(#[from] ipc::SeatError),
    /// iceoryx2 refused for another reason.
    #[error("cannot open {what}: {error}")]
    Open {
        /// The node or channel.
        what: String,
        /// What iceoryx2 said.
        error: String,
    },
}

impl BusError {
    /// The exit code the help documents for this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            BusError::PermissionDenied { .. } => EXIT_PERMISSION,
            BusError::NoInstance { .. } => EXIT_NO_INSTANCE,
            BusError::NotRunning { .. } => EXIT_MISSING,
            BusError::Config(_) | BusError::Seat(_) | BusError::Open { .. } => 1,
        }
    }
}

/// Which configuration was used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ConfigSource {
    /// The file given with `--config`.
    Given(PathBuf),
    /// The installed file, found without `--config`.
    Installed(PathBuf),
    /// No file: the built-in defaults.
    Defaults,
}

impl ConfigSource {
    /// `given` if there is one, else `installed` if it exists, else the defaults.
    pub fn choose(given: Option<&Path>, installed: &Path) -> ConfigSource {
        match given {
            Some(path) => ConfigSource::Given(path.to_path_buf()),
            None if installed.exists() => ConfigSource::Installed(installed.to_path_buf()),
            None => ConfigSource::Defaults,
        }
    }

    /// The file, if any.
    pub fn path(&self) -> Option<&Path> {
        match self {
            ConfigSource::Given(p) | ConfigSource::Installed(p) => Some(p),
            ConfigSource::Defaults => None,
        }
    }

    /// How the screen names it.
    pub fn describe(&self) -> String {
        match self {
            ConfigSource::Given(p) => format!("configuration {}", p.display()),
            ConfigSource::Installed(p) => format!("configuration {} (installed)", p.display()),
            ConfigSource::Defaults => format!("built-in defaults ({INSTALLED_CONFIG} not found)"),
        }
    }

    /// Loads it; a file this user may not read is a permission error.
    pub fn load(&self) -> Result<Config, BusError> {
        Config::load(self.path()).map_err(|e| match &e {
            ConfigError::Read { path, source }
                if source.kind() == std::io::ErrorKind::PermissionDenied =>
            {
                BusError::PermissionDenied {
                    what: format!("the configuration {}", path.display()),
                }
            }
            _ => BusError::Config(e),
        })
    }
}

/// A subscriber of `T` on the instance, if its topic exists.
type Port<T> = Option<Subscriber<Service, T, ()>>;

/// The service of `topic` if it exists, opened with its settings as they
/// are: an operator's command never creates a topic.
fn open_existing<T>(
    node: &Node<Service>,
    topic: &Topic<T>,
    prefix: &str,
) -> Result<Option<PortFactory<Service, T, ()>>, BusError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let name = ServiceName::new(topic.name).map_err(|e| BusError::Open {
        what: topic.name.into(),
        error: format!("{e:?}"),
    })?;
    match node.service_builder(&name).publish_subscribe::<T>().open() {
        Ok(service) => Ok(Some(service)),
        Err(PublishSubscribeOpenError::DoesNotExist) => Ok(None),
        Err(PublishSubscribeOpenError::InsufficientPermissions) => {
            Err(BusError::PermissionDenied {
                what: format!("the channel {} (/dev/shm/{prefix}…)", topic.name),
            })
        }
        Err(e) => Err(BusError::Open {
            what: format!("the channel {}", topic.name),
            error: format!("{e:?}"),
        }),
    }
}

/// Subscribes to `topic` if it exists, taking its settings as they are:
/// an operator's command never creates a topic.
pub fn subscribe<T>(
    node: &Node<Service>,
    topic: &Topic<T>,
    prefix: &str,
) -> Result<Port<T>, BusError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let Some(service) = open_existing(node, topic, prefix)? else {
        return Ok(None);
    };
    let buffer = topic
        .buffer
        .min(service.static_config().subscriber_max_buffer_size());
    service
        .subscriber_builder()
        .buffer_size(buffer)
        .create()
        .map(Some)
        .map_err(|e| BusError::Open {
            what: format!("a subscriber of {}", topic.name),
            error: format!("{e:?}"),
        })
}

/// Takes what waits on `port`.
pub fn take<T>(port: &Port<T>, each: impl FnMut(&T))
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    if let Some(port) = port {
        ipc::drain(port, each);
    }
}

/// True when this process may create its node's files under `root`.
fn writable(root: &Path) -> bool {
    use nix::unistd::{AccessFlags, access};
    access(root, AccessFlags::W_OK | AccessFlags::X_OK).is_ok()
}

/// This process's node on an instance, with the seat it holds while it
/// runs: without a seat no command gets on the bus, so that however many
/// run at once they never take the ports a restarted service needs (see
/// [`ipc::VIEWER_SEAT`]). It stands for its node wherever one is asked.
pub struct BusNode {
    node: Node<Service>,
    _seat: ipc::Seat,
}

impl std::ops::Deref for BusNode {
    type Target = Node<Service>;

    fn deref(&self) -> &Node<Service> {
        &self.node
    }
}

/// Opens this process's node, named `name`, on the instance `ipc` names
/// (`config_name` says which configuration named it), and takes one of
/// `seats` there ([`ipc::VIEWER_SEAT`] for a command that only looks,
/// [`ipc::OPERATOR_SEAT`] for one that sends a request), creating nothing
/// but the node and its seat.
pub fn node(
    ipc: &IpcConfig,
    name: &str,
    config_name: &str,
    seats: &ipc::Event,
) -> Result<BusNode, BusError> {
    let no_instance = |why: String| BusError::NoInstance {
        prefix: ipc.prefix.clone(),
        root_path: ipc.root_path.clone(),
        config: config_name.into(),
        why,
    };
    let root = Path::new(&ipc.root_path);
    match std::fs::metadata(root) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(no_instance(format!(
                "{} does not exist, so no process has started there",
                root.display()
            )));
        }
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {
            return Err(BusError::PermissionDenied {
                what: format!("the iceoryx2 root path {}", root.display()),
            });
        }
        _ => {}
    }
    set_log_level(LogLevel::Fatal);
    let config = ipc::iceoryx_config(ipc).map_err(|e| BusError::Open {
        what: "the iceoryx2 configuration".into(),
        error: e.to_string(),
    })?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(name).expect("a valid node name"))
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Service>()
        .map_err(|e| match e {
            // iceoryx2 may call a directory it cannot write an internal error.
            _ if e == NodeCreationFailure::InsufficientPermissions || !writable(root) => {
                BusError::PermissionDenied {
                    what: format!("the iceoryx2 root path {}", root.display()),
                }
            }
            other => BusError::Open {
                what: format!("a node in {}", root.display()),
                error: format!("{other:?}"),
            },
        })?;
    let seat = ipc::take_seat(&node, seats)?;
    Ok(BusNode { node, _seat: seat })
}

/// A publisher on `topic`, which `owner` makes: a missing topic means
/// that process is not running.
pub fn publisher<T>(
    node: &Node<Service>,
    topic: &Topic<T>,
    prefix: &str,
    owner: Role,
) -> Result<Publisher<Service, T, ()>, BusError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let service = open_existing(node, topic, prefix)?.ok_or(BusError::NotRunning {
        role: owner,
        topic: topic.name.into(),
    })?;
    service
        .publisher_builder()
        .create()
        .map_err(|e| BusError::Open {
            what: format!("a publisher of {}", topic.name),
            error: format!("{e:?}"),
        })
}

/// A notifier of `event`, which `owner` listens to: a missing event
/// means that process is not running.
pub fn notifier(
    node: &Node<Service>,
    event: &Event,
    owner: Role,
) -> Result<Notifier<Service>, BusError> {
    let open_failed = |error: String| BusError::Open {
        what: format!("the event {}", event.name),
        error,
    };
    let name = ServiceName::new(event.name).map_err(|e| open_failed(format!("{e:?}")))?;
    let service = match node.service_builder(&name).event().open() {
        Ok(service) => service,
        Err(EventOpenError::DoesNotExist) => {
            return Err(BusError::NotRunning {
                role: owner,
                topic: event.name.into(),
            });
        }
        Err(e) => return Err(open_failed(format!("{e:?}"))),
    };
    service
        .notifier_builder()
        .create()
        .map_err(|e| open_failed(format!("{e:?}")))
}
