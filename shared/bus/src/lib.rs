//! The thin layer over iceoryx2 0.10 that every stereograsp process uses.
//!
//! What it is: node creation from the project's iceoryx2 config (with a per-run prefix so
//! tests and parallel runs are isolated domains), typed publishers/subscribers for the
//! contracts in `messages`, each paired with an Event service of the same name so a
//! subscriber blocks in a WaitSet instead of polling, the supervisor's channels (the
//! cooperative stop, and the heartbeats that tell it a service's loop still turns),
//! the monotonic clock that stamps messages, and dead-node cleanup.
//!
//! What it is not: no algorithms, no message definitions (those are in `messages`), no
//! process management (that is the supervisor in `services/grasp`). Quality-of-service
//! numbers live here, in one place, because iceoryx2 treats the creator's limits as the
//! minimum every opener must accept: if each service chose its own, the second one to
//! start would fail to open.

mod cleanup;
#[cfg(feature = "cli")]
pub mod cli;
mod clock;
mod event_loop;
pub mod health;
mod introspect;
mod ports;
mod signals;
#[cfg(feature = "cli")]
pub mod trace;

pub use cleanup::{CleanupReport, NodeInfo, cleanup_dead_nodes, list_nodes, remove_all_resources};
pub use clock::monotonic_ns;
pub use event_loop::{
    DEFAULT_IO_ERROR_BUDGET, EventLoop, Exit, Flow, IO_ERROR_WINDOW, Waited, Waiter, Waits, Wake,
};
pub use introspect::{TopicPorts, service_names};
pub use ports::{
    DeferredWake, FrameLoan, FramePublisher, FrameSample, FrameSubscriber, Listener, Publisher,
    QuietSubscriber, Subscriber,
};
pub use signals::termination_requested;

use iceoryx2::prelude::*;
use std::path::{Path, PathBuf};

/// A message type that can cross the bus: plain `#[repr(C)]` data with an explicit
/// type name (every type of `messages`). Generic code outside this crate (the recorder's
/// taps, the replay's publishers) names this bound instead of iceoryx2's own trait, so
/// that nothing but `bus` and `messages` depends on iceoryx2.
pub trait Payload: ZeroCopySend + std::fmt::Debug + Copy + 'static {}
impl<T: ZeroCopySend + std::fmt::Debug + Copy + 'static> Payload for T {}

/// An iceoryx2 domain: the config file and prefix every process of a run shares.
/// Opaque: the supervisor and the tools hand it back to this crate (nodes, clean-up,
/// introspection) and read only its prefix.
#[derive(Clone)]
pub struct Domain(pub(crate) Config);

impl Domain {
    /// The prefix of every file the domain makes in /dev/shm and its root folder.
    pub fn prefix(&self) -> String {
        self.0.global.prefix.to_string()
    }
}

impl std::fmt::Debug for Domain {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Domain")
            .field("prefix", &self.prefix())
            .finish()
    }
}

/// Everything that can go wrong on the bus, each naming the service or file involved.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("iceoryx2 config {path}: {reason}")]
    Config { path: PathBuf, reason: String },
    #[error("invalid iceoryx2 prefix {prefix:?}: {reason}")]
    Prefix { prefix: String, reason: String },
    #[error("invalid name {name:?}: {reason}")]
    Name { name: String, reason: String },
    #[error("cannot create iceoryx2 node {node:?}: {reason}")]
    Node { node: String, reason: String },
    #[error("cannot open service {service:?}: {reason}")]
    Service { service: String, reason: String },
    #[error("cannot create {port} on {service:?}: {reason}")]
    Port {
        service: String,
        port: &'static str,
        reason: String,
    },
    #[error("{op} on {service:?} failed: {reason}")]
    Io {
        service: String,
        op: &'static str,
        reason: String,
    },
    #[error("wait set: {0}")]
    WaitSet(String),
    #[error("frame on {service:?}: {reason}")]
    Frame { service: String, reason: String },
}

impl BusError {
    /// A send, receive, loan or wake-up that failed while running: the next one may
    /// succeed (a subscriber holding every sample, a peer being cleaned up). Opening
    /// ports, configs and names fail the same way every time and are not transient.
    pub fn is_transient(&self) -> bool {
        matches!(self, BusError::Io { .. })
    }
}

/// Whether `e`, or an error it wraps (context added on the way up), is a transient
/// [`BusError`].
pub fn is_transient(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cur = Some(e);
    while let Some(c) = cur {
        if let Some(b) = c.downcast_ref::<BusError>() {
            return b.is_transient();
        }
        cur = c.source();
    }
    false
}

pub type Result<T, E = BusError> = std::result::Result<T, E>;

/// Where a process finds its iceoryx2 domain: the config file and an optional prefix
/// that overrides the file's `global.prefix` (one prefix per test or per parallel run).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BusOptions {
    pub config_file: Option<PathBuf>,
    pub prefix: Option<String>,
    /// Under `grasp run`: this process's slot on the health channel (see [`health`]).
    pub heartbeat_slot: Option<usize>,
}

impl BusOptions {
    /// Command-line form handed by the supervisor to every child (see
    /// [`BusOptions::to_args`]), so a child joins exactly the supervisor's domain.
    pub fn to_args(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(c) = &self.config_file {
            v.push("--iceoryx-config".to_string());
            v.push(c.display().to_string());
        }
        if let Some(p) = &self.prefix {
            v.push("--bus-prefix".to_string());
            v.push(p.clone());
        }
        if let Some(n) = self.heartbeat_slot {
            v.push("--heartbeat-slot".to_string());
            v.push(n.to_string());
        }
        v
    }
}

/// iceoryx2 logs at its info level by default, which puts its start-up lines ("Using
/// config file at …") in every service's output: only its warnings and errors are ours
/// to show. Set once, before any iceoryx2 call.
pub(crate) fn quiet_iceoryx2() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| set_log_level(LogLevel::Warn));
}

/// Loads the iceoryx2 config: the given file, or iceoryx2's defaults when none is given,
/// then applies the prefix override.
pub fn load_config(opts: &BusOptions) -> Result<Domain> {
    quiet_iceoryx2();
    let mut cfg = match &opts.config_file {
        Some(path) => load_config_file(path)?,
        None => Config::default(),
    };
    if let Some(prefix) = &opts.prefix {
        validate_prefix(prefix)?;
        cfg.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| BusError::Prefix {
            prefix: prefix.clone(),
            reason: format!("{e:?}"),
        })?;
    }
    Ok(Domain(cfg))
}

fn load_config_file(path: &Path) -> Result<Config> {
    let err = |reason: String| BusError::Config {
        path: path.to_path_buf(),
        reason,
    };
    if !path.is_file() {
        return Err(err("no such file".into()));
    }
    let text = path
        .to_str()
        .ok_or_else(|| err("path is not UTF-8".into()))?;
    let fp = FilePath::new(text.as_bytes()).map_err(|e| err(format!("bad path: {e:?}")))?;
    Config::from_file(&fp).map_err(|e| err(format!("{e:?} (is it an iceoryx2 0.10 config?)")))
}

/// Prefixes become file-name parts in /dev/shm and /tmp/iceoryx2: keep them to a safe
/// alphabet so a typo cannot escape the directory or collide with another project.
pub fn validate_prefix(prefix: &str) -> Result<()> {
    let bad = |reason: &str| BusError::Prefix {
        prefix: prefix.to_string(),
        reason: reason.to_string(),
    };
    if prefix.is_empty() || prefix.len() > 32 {
        return Err(bad("must be 1 to 32 characters"));
    }
    if !prefix
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err(bad("only ASCII letters, digits, '_' and '-' are allowed"));
    }
    Ok(())
}

/// One process's membership of the bus: an iceoryx2 node plus the project's QoS.
pub struct Bus {
    node: Node<ipc::Service>,
    domain: Domain,
    name: String,
    heartbeat_slot: Option<usize>,
}

impl std::fmt::Debug for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bus").field("name", &self.name).finish()
    }
}

impl Bus {
    /// Joins the domain described by `opts` as node `name`. Creating a node also cleans
    /// up nodes of dead processes (iceoryx2's default), so a crashed peer does not leave
    /// its ports blocking ours.
    pub fn open(opts: &BusOptions, name: &str) -> Result<Bus> {
        let cfg = load_config(opts)?;
        let mut bus = Self::with_config(&cfg, name)?;
        bus.heartbeat_slot = opts.heartbeat_slot;
        Ok(bus)
    }

    pub fn with_config(cfg: &Domain, name: &str) -> Result<Bus> {
        Self::create(cfg, name, SignalHandlingMode::HandleTerminationRequests)
    }

    /// A node that leaves SIGINT/SIGTERM alone, for a process that handles signals
    /// itself (the supervisor runs its own stop ladder). Such a process must not run an
    /// `EventLoop` or a `Waiter`: their WaitSets handle termination requests whatever
    /// the node's mode, and iceoryx2 would install its handler over the process's own.
    pub fn with_config_no_signals(cfg: &Domain, name: &str) -> Result<Bus> {
        Self::create(cfg, name, SignalHandlingMode::Disabled)
    }

    fn create(cfg: &Domain, name: &str, mode: SignalHandlingMode) -> Result<Bus> {
        quiet_iceoryx2();
        if mode == SignalHandlingMode::HandleTerminationRequests {
            signals::install();
        }
        let node_name = NodeName::new(name).map_err(|e| BusError::Name {
            name: name.to_string(),
            reason: format!("{e:?}"),
        })?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(mode)
            .config(&cfg.0)
            .create::<ipc::Service>()
            .map_err(|e| BusError::Node {
                node: name.to_string(),
                reason: format!("{e:?}"),
            })?;
        Ok(Bus {
            node,
            domain: cfg.clone(),
            name: name.to_string(),
            heartbeat_slot: None,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub(crate) fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// The domain this node joined.
    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    /// Publisher of a fixed-size message.
    pub fn publisher<T: ZeroCopySend + std::fmt::Debug + Copy + 'static>(
        &self,
        topic: &str,
    ) -> Result<Publisher<T>> {
        ports::Publisher::create(&self.node, topic)
    }

    /// Subscriber of a fixed-size message.
    pub fn subscriber<T: ZeroCopySend + std::fmt::Debug + Copy + 'static>(
        &self,
        topic: &str,
    ) -> Result<Subscriber<T>> {
        ports::Subscriber::create(&self.node, topic)
    }

    /// Subscriber that is never woken by its topic (see [`QuietSubscriber`]).
    pub fn quiet_subscriber<T: ZeroCopySend + std::fmt::Debug + Copy + 'static>(
        &self,
        topic: &str,
    ) -> Result<QuietSubscriber<T>> {
        ports::QuietSubscriber::create(&self.node, topic)
    }

    /// Publisher of frames of at most `max_len` payload bytes, allocated once.
    pub fn frame_publisher(&self, topic: &str, max_len: usize) -> Result<FramePublisher> {
        ports::FramePublisher::create(&self.node, topic, max_len)
    }

    pub fn frame_subscriber(&self, topic: &str) -> Result<FrameSubscriber> {
        ports::FrameSubscriber::create(&self.node, topic)
    }

    /// This service's side of the supervisor's channels: the cooperative stop it
    /// listens for and, under `grasp run`, the heartbeat its loop sends.
    pub fn control(&self) -> Result<Control> {
        let svc = ports::open_event(&self.node, messages::topics::CONTROL)?;
        let listener = svc
            .listener_builder()
            .create()
            .map_err(|e| BusError::Port {
                service: messages::topics::CONTROL.into(),
                port: "listener",
                reason: format!("{e:?}"),
            })?;
        let heartbeat = match self.heartbeat_slot {
            Some(slot) => Some(health::Heartbeat::create(&self.node, slot)?),
            None => None,
        };
        Ok(Control {
            listener,
            heartbeat,
        })
    }

    /// Notifier on the control channel: the supervisor uses it to ask every service to
    /// stop before it resorts to signals.
    pub fn control_notifier(&self) -> Result<StopSender> {
        let svc = ports::open_event(&self.node, messages::topics::CONTROL)?;
        svc.notifier_builder()
            .default_event_id(EventId::new(messages::CONTROL_EVENT_STOP))
            .create()
            .map(StopSender)
            .map_err(|e| BusError::Port {
                service: messages::topics::CONTROL.into(),
                port: "notifier",
                reason: format!("{e:?}"),
            })
    }
}

/// The supervisor's sending side of the control channel.
pub struct StopSender(iceoryx2::port::notifier::Notifier<ipc::Service>);

impl StopSender {
    /// Asks every service of the domain to leave its loop; returns how many listeners
    /// were notified.
    pub fn request_stop(&self) -> Result<usize> {
        self.0.notify().map_err(|e| BusError::Io {
            service: messages::topics::CONTROL.into(),
            op: "notify",
            reason: format!("{e:?}"),
        })
    }
}

/// A service's link to the supervisor, handed to [`EventLoop::control`] or
/// [`Waits::attach`]: a stop request on it ends the loop, and the loop's waits beat on
/// it (when the service runs under `grasp run`).
#[derive(Debug)]
pub struct Control {
    pub(crate) listener: iceoryx2::port::listener::Listener<ipc::Service>,
    pub(crate) heartbeat: Option<health::Heartbeat>,
}

impl Control {
    /// Beats if a beat is due (and the service runs under `grasp run`). The loop's waits
    /// do this; call it from long work on the loop's own thread that does not wait (a
    /// replay decoding a recording of gigabytes before its loop starts), never from a
    /// thread of its own, which would beat for a loop that is stuck.
    pub fn beat(&self) {
        if let Some(hb) = &self.heartbeat {
            hb.beat_if_due(std::time::Instant::now());
        }
    }

    /// Whether the supervisor asked for a stop since the last look (non-blocking), for
    /// the same long work before a loop; the loop's waits see it themselves.
    pub fn stop_requested(&self) -> bool {
        event_loop::read_stop(&self.listener)
    }
}

#[cfg(test)]
mod tests;
