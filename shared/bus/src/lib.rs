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

/// The type name a payload declares (`#[type_name]`), which iceoryx2 matches across
/// processes and a recording's schema carries.
pub fn type_name<T: Payload>() -> &'static str {
    // SAFETY: only reads the name the type declares; the layout promise is the
    // messages crate's, whose derives checked it.
    unsafe { <T as ZeroCopySend>::type_name() }
}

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

/// Loads the iceoryx2 config: the given file, or iceoryx2's defaults when none is given,
/// then applies the prefix override.
pub fn load_config(opts: &BusOptions) -> Result<Domain> {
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
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn prefix_alphabet_is_enforced() {
        assert!(validate_prefix("sg_test-1").is_ok());
        assert!(validate_prefix("").is_err());
        assert!(validate_prefix("../etc").is_err());
        assert!(validate_prefix("a b").is_err());
    }

    #[test]
    fn missing_config_file_names_the_path() {
        let opts = BusOptions {
            config_file: Some("/nonexistent/iceoryx2.toml".into()),
            prefix: None,
            ..Default::default()
        };
        let e = load_config(&opts).unwrap_err().to_string();
        assert!(e.contains("/nonexistent/iceoryx2.toml"), "{e}");
    }

    /// Skipping to the newest of several pending frames holds two samples at once; this
    /// once exceeded the subscriber's borrow limit and killed the tracker.
    #[test]
    fn latest_frame_skips_older_ones() {
        let opts = BusOptions {
            config_file: None,
            prefix: Some(format!("sgut{}_", std::process::id())),
            ..Default::default()
        };
        let bus = Bus::open(&opts, "unit").unwrap();
        let publ = bus.frame_publisher("stereograsp/unit/frames", 64).unwrap();
        let sub = bus.frame_subscriber("stereograsp/unit/frames").unwrap();
        for seq in 0..3 {
            let mut l = publ.loan(64).unwrap();
            l.header_mut().seq = seq;
            l.payload_mut().fill(seq as u8);
            l.send().unwrap();
        }
        let (s, skipped) = sub.latest().unwrap().unwrap();
        // The buffer keeps the newest two (safe overflow dropped frame 0): one skipped.
        assert_eq!((s.user_header().seq, skipped), (2, 1));
        assert!(s.payload().iter().all(|&b| b == 2));
        drop(s);
        assert!(sub.latest().unwrap().is_none());
        drop((sub, publ, bus));
        let cfg = load_config(&opts).unwrap();
        remove_all_resources(&cfg).unwrap();
    }

    fn unit_bus(tag: &str) -> (Bus, BusOptions) {
        let opts = BusOptions {
            config_file: None,
            prefix: Some(format!("sgut{}{tag}_", std::process::id())),
            ..Default::default()
        };
        (Bus::open(&opts, "unit").unwrap(), opts)
    }

    fn pending(l: &Listener) -> usize {
        let mut n = 0;
        l.inner.try_wait(|_| n += 1).unwrap();
        n
    }

    /// A deferred send puts the message in the queue but wakes nobody until `wake`.
    #[test]
    fn deferred_send_wakes_only_when_told() {
        let (bus, opts) = unit_bus("d");
        let a = bus.publisher::<u64>("stereograsp/unit/a").unwrap();
        let b = bus.publisher::<u64>("stereograsp/unit/b").unwrap();
        let sa = bus.subscriber::<u64>("stereograsp/unit/a").unwrap();
        let sb = bus.subscriber::<u64>("stereograsp/unit/b").unwrap();
        let (_, wa) = a.send_deferred(1).unwrap();
        let (_, wb) = b.send_deferred(2).unwrap();
        assert_eq!((pending(sa.listener()), pending(sb.listener())), (0, 0));
        // Both messages are readable before either wake-up: a consumer woken by the
        // first finds the second too.
        wa.wake().unwrap();
        assert_eq!(pending(sa.listener()), 1);
        assert_eq!(
            (sa.receive().unwrap(), sb.receive().unwrap()),
            (Some(1), Some(2))
        );
        wb.wake().unwrap();
        assert_eq!(pending(sb.listener()), 1);
        drop((sa, sb, a, b, bus));
        remove_all_resources(&load_config(&opts).unwrap()).unwrap();
    }

    /// One WaitSet serves many waits: a timeout, an input, the supervisor's stop.
    #[test]
    fn a_waiter_reports_timeouts_inputs_and_stop() {
        let (bus, opts) = unit_bus("w");
        let p = bus.publisher::<u64>("stereograsp/unit/w").unwrap();
        let s = bus.subscriber::<u64>("stereograsp/unit/w").unwrap();
        let control = bus.control().unwrap();
        let stop = bus.control_notifier().unwrap();
        let waits = Waits::new().unwrap();
        let w = waits.attach(Some(&control), &[s.listener()]).unwrap();
        let t = std::time::Instant::now();
        assert_eq!(w.wait(Duration::from_millis(20)).unwrap(), Waited::TimedOut);
        assert!(
            t.elapsed() >= Duration::from_millis(15),
            "{:?}",
            t.elapsed()
        );
        for v in 0..3 {
            p.send(v).unwrap();
            assert_eq!(w.wait(Duration::from_secs(5)).unwrap(), Waited::Woken);
            assert_eq!(s.receive().unwrap(), Some(v));
            // The wake-up was drained: the next wait does not fire again for it.
            assert_eq!(w.wait(Duration::from_millis(5)).unwrap(), Waited::TimedOut);
        }
        stop.request_stop().unwrap();
        assert_eq!(
            w.wait(Duration::from_secs(5)).unwrap(),
            Waited::Stop(Exit::StopRequested)
        );
        drop(w);
        drop((waits, stop, control, s, p, bus));
        remove_all_resources(&load_config(&opts).unwrap()).unwrap();
    }

    /// A supervised loop beats on its slot while it idles (no input at all), and a
    /// Waiter's long wait still lasts its whole timeout though the heartbeat's interval
    /// wakes it on the way. Without a slot nothing beats.
    #[test]
    fn idle_loops_and_waits_beat_on_their_slot() {
        let opts = BusOptions {
            config_file: None,
            prefix: Some(format!("sgut{}hb_", std::process::id())),
            heartbeat_slot: Some(5),
        };
        let bus = Bus::open(&opts, "unit").unwrap();
        let health = health::HealthListener::create(&bus).unwrap();
        let control = bus.control().unwrap();
        let mut slots = Vec::new();
        let mut ticks = 0;
        // Ticks are read-outs only: every 100 ms, what beat since the last one.
        let exit = EventLoop::new()
            .control(&control)
            .tick(Duration::from_millis(100))
            .run(|_| {
                health.wait(Duration::ZERO, |s| slots.push(s))?;
                ticks += 1;
                Ok::<_, anyhow::Error>(if ticks == 12 {
                    Flow::Stop
                } else {
                    Flow::Continue
                })
            })
            .unwrap();
        assert_eq!(exit, Exit::Finished);
        // 1.2 s of idling at one beat per 250 ms: 4 or 5, each seen at one read-out.
        assert!(slots.len() >= 3, "{slots:?}");
        assert!(slots.iter().all(|&s| s == 5), "{slots:?}");

        let waits = Waits::new().unwrap();
        let w = waits.attach(Some(&control), &[]).unwrap();
        health.wait(Duration::ZERO, |_| {}).unwrap();
        let t = std::time::Instant::now();
        assert_eq!(
            w.wait(Duration::from_millis(700)).unwrap(),
            Waited::TimedOut
        );
        assert!(
            t.elapsed() >= Duration::from_millis(690),
            "{:?}",
            t.elapsed()
        );
        let mut seen = Vec::new();
        health.wait(Duration::ZERO, |s| seen.push(s)).unwrap();
        assert_eq!(seen, vec![5]);
        drop(w);
        drop((waits, control));

        let (quiet, quiet_opts) = unit_bus("hq");
        let health_q = health::HealthListener::create(&quiet).unwrap();
        let control_q = quiet.control().unwrap();
        let waits = Waits::new().unwrap();
        let w = waits.attach(Some(&control_q), &[]).unwrap();
        assert_eq!(
            w.wait(Duration::from_millis(300)).unwrap(),
            Waited::TimedOut
        );
        let mut none = Vec::new();
        health_q.wait(Duration::ZERO, |s| none.push(s)).unwrap();
        assert!(none.is_empty(), "{none:?}");
        drop(w);
        drop((waits, control_q, health_q, quiet));
        drop((health, bus));
        remove_all_resources(&load_config(&opts).unwrap()).unwrap();
        remove_all_resources(&load_config(&quiet_opts).unwrap()).unwrap();
    }

    /// A handler for SIGUSR1 without SA_RESTART, so the signal makes a blocked
    /// epoll_wait fail with EINTR, as a stop and continue does.
    fn interrupting_handler() {
        extern "C" fn nothing(_: libc::c_int) {}
        // SAFETY: a zeroed sigaction with an async-signal-safe handler that does nothing.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = nothing as *const () as usize;
            libc::sigemptyset(&mut sa.sa_mask);
            assert_eq!(libc::sigaction(libc::SIGUSR1, &sa, std::ptr::null_mut()), 0);
        }
    }

    /// From another thread, interrupts the calling thread with SIGUSR1 every 10 ms for
    /// `for_` (so some land while it is blocked, however slow the machine), then runs
    /// `then` there.
    fn interrupt_me(
        for_: Duration,
        then: impl FnOnce() + Send + 'static,
    ) -> std::thread::JoinHandle<()> {
        interrupting_handler();
        // SAFETY: pthread_self has no preconditions.
        let me = unsafe { libc::pthread_self() } as usize;
        std::thread::spawn(move || {
            let end = std::time::Instant::now() + for_;
            while std::time::Instant::now() < end {
                std::thread::sleep(Duration::from_millis(10));
                // SAFETY: the test thread outlives the wait this interrupts (it joins us).
                unsafe { libc::pthread_kill(me as libc::pthread_t, libc::SIGUSR1) };
            }
            then();
        })
    }

    /// Sends `v` on `topic` from a node of its own (ports stay on their thread), and
    /// keeps the publisher until `done`: a subscriber loses what a gone publisher sent.
    fn send_from_elsewhere(
        opts: &BusOptions,
        topic: &'static str,
        v: u64,
        done: std::sync::mpsc::Receiver<()>,
    ) -> impl FnOnce() + Send + 'static {
        let opts = opts.clone();
        move || {
            let bus = Bus::open(&opts, "unit-sender").unwrap();
            let p = bus.publisher::<u64>(topic).unwrap();
            p.send(v).unwrap();
            let _ = done.recv_timeout(Duration::from_secs(10));
            drop((p, bus));
        }
    }

    /// A signal that asks for no stop interrupts a wait; the wait goes on.
    #[test]
    fn an_interrupted_wait_is_not_a_stop() {
        const TOPIC: &str = "stereograsp/unit/i";
        let (bus, opts) = unit_bus("i");
        let s = bus.subscriber::<u64>(TOPIC).unwrap();
        let waits = Waits::new().unwrap();
        let w = waits.attach(None, &[s.listener()]).unwrap();
        let t = std::time::Instant::now();
        let quiet = interrupt_me(Duration::from_millis(200), || {});
        // Interrupted every 10 ms; the wait still lasts its whole timeout.
        assert_eq!(
            w.wait(Duration::from_millis(300)).unwrap(),
            Waited::TimedOut
        );
        assert!(
            t.elapsed() >= Duration::from_millis(280),
            "{:?}",
            t.elapsed()
        );
        quiet.join().unwrap();

        let (done, rx) = std::sync::mpsc::channel();
        let sender = interrupt_me(
            Duration::from_millis(200),
            send_from_elsewhere(&opts, TOPIC, 7, rx),
        );
        assert_eq!(w.wait(Duration::from_secs(5)).unwrap(), Waited::Woken);
        assert_eq!(s.receive().unwrap(), Some(7));
        drop(done);
        sender.join().unwrap();
        drop(w);

        // The event loop too: interrupted, then woken by the input.
        let (done, rx) = std::sync::mpsc::channel();
        let sender = interrupt_me(
            Duration::from_millis(200),
            send_from_elsewhere(&opts, TOPIC, 8, rx),
        );
        let mut got = None;
        let t = std::time::Instant::now();
        let exit = EventLoop::new()
            .input(s.listener(), None)
            // Gives up rather than hang if the sender never sends.
            .tick(Duration::from_millis(500))
            .run(|w| -> anyhow::Result<Flow> {
                got = s.receive()?;
                let give_up = w == Wake::Tick && t.elapsed() > Duration::from_secs(10);
                Ok(if got.is_some() || give_up {
                    Flow::Stop
                } else {
                    Flow::Continue
                })
            })
            .unwrap();
        assert_eq!((exit, got), (Exit::Finished, Some(8)));
        drop(done);
        sender.join().unwrap();
        drop((waits, s, bus));
        remove_all_resources(&load_config(&opts).unwrap()).unwrap();
    }

    /// Two inputs notified before the loop waits come in one pass, in input order.
    #[test]
    fn a_pass_brings_every_input_of_the_wake_up() {
        let (bus, opts) = unit_bus("p");
        let pubs = ["stereograsp/unit/p0", "stereograsp/unit/p1"]
            .map(|t| bus.publisher::<u64>(t).unwrap());
        let subs = ["stereograsp/unit/p0", "stereograsp/unit/p1"]
            .map(|t| bus.subscriber::<u64>(t).unwrap());
        pubs[1].send(11).unwrap();
        pubs[0].send(10).unwrap();
        let mut passes = Vec::new();
        let exit = EventLoop::new()
            .input(subs[0].listener(), None)
            .input(subs[1].listener(), None)
            .tick(Duration::from_secs(5))
            .run_passes(|w| -> anyhow::Result<Flow> {
                passes.push(w.to_vec());
                Ok(Flow::Stop)
            })
            .unwrap();
        assert_eq!(exit, Exit::Finished);
        assert_eq!(passes, vec![vec![Wake::Input(0), Wake::Input(1)]]);
        assert_eq!(
            (subs[0].receive().unwrap(), subs[1].receive().unwrap()),
            (Some(10), Some(11))
        );
        drop((subs, pubs, bus));
        remove_all_resources(&load_config(&opts).unwrap()).unwrap();
    }

    #[test]
    fn options_round_trip_to_args() {
        let o = BusOptions {
            config_file: Some("config/iceoryx2.toml".into()),
            prefix: Some("sgx".into()),
            ..Default::default()
        };
        assert_eq!(
            o.to_args(),
            vec![
                "--iceoryx-config",
                "config/iceoryx2.toml",
                "--bus-prefix",
                "sgx"
            ]
        );
    }
}
