//! The import side: one thread blocked on the Zenoh subscriber of this namespace (no
//! polling), answering the peer's pings, estimating the peer's clock from the answers to
//! ours, and publishing imported messages on the local bus, restamped onto the local
//! clock; a message older than `max_age_ms` or arriving before the clock is known is
//! dropped and counted, one from a build with another layout refused by name.

use crate::config::BridgeConfig;
use crate::run::data_key;
use anyhow::{Context, Result, bail};
use messages::bridge::{self, Envelope, EnvelopeError};
use messages::topics::Topic;
use stages::bridge::{ClockEstimator, Exchange, Offset, Restamp};
use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::thread::JoinHandle;
use zenoh::Wait;

/// What the import thread has done, read by the main loop's reports.
#[derive(Debug, Default)]
pub struct Counters {
    pub imported: AtomicU64,
    pub stale: AtomicU64,
    pub awaiting_clock: AtomicU64,
    pub refused: AtomicU64,
    pub offset_ns: AtomicI64,
    pub uncertainty_ns: AtomicU64,
    pub exchanges: AtomicU64,
}

impl Counters {
    /// The status message of this bridge now: what the monitor puts in the summary.
    pub fn status(&self, host: &str, exported: u64, seq: u64) -> messages::BridgeStatus {
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let exchanges = self.exchanges.load(Ordering::Acquire);
        let mut s = messages::BridgeStatus {
            seq,
            time_ns: bus::monotonic_ns(),
            peer_clock_offset_ns: self.offset_ns.load(Ordering::Relaxed),
            offset_uncertainty_ns: get(&self.uncertainty_ns),
            clock_exchanges: exchanges,
            exported,
            imported: get(&self.imported),
            stale_dropped: get(&self.stale),
            dropped_before_clock: get(&self.awaiting_clock),
            refused: get(&self.refused),
            clock_known: u32::from(exchanges > 0),
            ..Default::default()
        };
        s.set_host(host);
        s
    }

    pub fn log(&self, host: &str, exported: u64, what: &str) {
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        tracing::info!(
            host,
            exported,
            imported = get(&self.imported),
            stale_dropped = get(&self.stale),
            dropped_before_clock = get(&self.awaiting_clock),
            refused = get(&self.refused),
            peer_clock_offset_us = self.offset_ns.load(Ordering::Relaxed) as f64 / 1e3,
            offset_uncertainty_us = get(&self.uncertainty_ns) as f64 / 1e3,
            clock_exchanges = get(&self.exchanges),
            "{what}"
        );
    }
}

pub struct ImportThread {
    handle: Option<JoinHandle<Result<()>>>,
    done: Arc<AtomicBool>,
}

impl ImportThread {
    pub fn start(
        opts: &bus::BusOptions,
        session: &zenoh::Session,
        cfg: &BridgeConfig,
        schema: u32,
        counters: &Arc<Counters>,
    ) -> Result<Self> {
        let sub = session
            .declare_subscriber(format!("{}/**", cfg.namespace))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh subscriber on {}/**: {e}", cfg.namespace))?;
        let (opts, session, cfg) = (opts.clone(), session.clone(), cfg.clone());
        let (counters, done) = (counters.clone(), Arc::new(AtomicBool::new(false)));
        let flag = done.clone();
        let handle = std::thread::Builder::new()
            .name("import".into())
            .spawn(move || {
                let r = Importer::new(&opts, session, &cfg, schema, counters).and_then(|mut im| {
                    while let Ok(sample) = sub.recv() {
                        im.on_sample(&sample)?;
                    }
                    Ok(())
                });
                if let Err(e) = &r {
                    tracing::error!("import thread: {e:#}");
                }
                flag.store(true, Ordering::Release);
                r
            })
            .context("spawning the import thread")?;
        Ok(Self {
            handle: Some(handle),
            done,
        })
    }

    pub fn finished(&self) -> bool {
        self.done.load(Ordering::Acquire)
    }

    pub fn join(mut self) {
        if let Some(h) = self.handle.take() {
            drop(h.join());
        }
    }
}

/// Publishes one imported topic's envelopes on the local bus.
trait Deliver {
    fn deliver(&mut self, env: &Envelope<'_>, offset_ns: i64) -> Result<()>;
}

struct TypedDeliver<T: bus::Payload + bytemuck::Pod + Restamp> {
    publisher: bus::Publisher<T>,
}

impl<T: bus::Payload + bytemuck::Pod + Restamp> Deliver for TypedDeliver<T> {
    fn deliver(&mut self, env: &Envelope<'_>, offset_ns: i64) -> Result<()> {
        let mut v: T = bytemuck::pod_read_unaligned(&env.payload[..size_of::<T>()]);
        v.restamp(offset_ns);
        self.publisher.send(v)?;
        Ok(())
    }
}

struct FrameDeliver {
    bus: Arc<bus::Bus>,
    topic: &'static str,
    publisher: Option<bus::FramePublisher>,
}

impl Deliver for FrameDeliver {
    fn deliver(&mut self, env: &Envelope<'_>, offset_ns: i64) -> Result<()> {
        let hsize = size_of::<messages::FrameHeader>();
        let mut header: messages::FrameHeader = bytemuck::pod_read_unaligned(&env.payload[..hsize]);
        let pixels = &env.payload[hsize..];
        if pixels.len() != header.payload_len() {
            bail!(
                "{}: frame of {} bytes, its header says {}",
                self.topic,
                pixels.len(),
                header.payload_len()
            );
        }
        header.restamp(offset_ns);
        if self
            .publisher
            .as_ref()
            .is_none_or(|p| p.max_len() < pixels.len())
        {
            // Sized by the first frame, as the camera sizes its own; a larger frame
            // later reopens it.
            self.publisher = None;
            self.publisher = Some(self.bus.frame_publisher(self.topic, pixels.len())?);
        }
        let Some(p) = &self.publisher else {
            return Ok(());
        };
        let mut loan = p.loan(pixels.len())?;
        *loan.header_mut() = header;
        loan.payload_mut().copy_from_slice(pixels);
        loan.send()?;
        Ok(())
    }
}

struct Route {
    topic: &'static Topic,
    expected: (&'static str, usize),
    deliver: Box<dyn Deliver>,
    refused_once: bool,
}

struct Importer {
    session: zenoh::Session,
    host: String,
    ns: String,
    /// `<ns>/clock/`, the keys of the ping exchanges.
    clock_prefix: String,
    schema: u32,
    max_age_ns: u64,
    routes: HashMap<String, Route>,
    clock: ClockEstimator,
    offset: Option<Offset>,
    counters: Arc<Counters>,
    _bus: Arc<bus::Bus>,
}

impl Importer {
    fn new(
        opts: &bus::BusOptions,
        session: zenoh::Session,
        cfg: &BridgeConfig,
        schema: u32,
        counters: Arc<Counters>,
    ) -> Result<Self> {
        let bus = Arc::new(bus::Bus::open(opts, "bridge-import")?);
        let mut routes = HashMap::new();
        for &t in &cfg.import {
            let deliver: Box<dyn Deliver> = messages::with_kind_type!(t.kind,
                frame => Box::new(FrameDeliver { bus: bus.clone(), topic: t.name, publisher: None }),
                T => Box::new(TypedDeliver::<T> { publisher: bus.publisher::<T>(t.name)? })
            );
            routes.insert(
                data_key(&cfg.namespace, t),
                Route {
                    topic: t,
                    expected: t.kind.raw_type(),
                    deliver,
                    refused_once: false,
                },
            );
        }
        Ok(Self {
            session,
            host: cfg.host.clone(),
            ns: cfg.namespace.clone(),
            clock_prefix: format!("{}/clock/", cfg.namespace),
            schema,
            max_age_ns: cfg.max_age_ns,
            routes,
            clock: ClockEstimator::new(),
            offset: None,
            counters,
            _bus: bus,
        })
    }

    fn on_sample(&mut self, sample: &zenoh::sample::Sample) -> Result<()> {
        let now = bus::monotonic_ns();
        let key = sample.key_expr().as_str();
        let bytes = sample.payload().to_bytes();
        if let Some(rest) = key.strip_prefix(&self.clock_prefix) {
            return self.on_clock(rest, &bytes, now);
        }
        let Some(route) = self.routes.get_mut(key) else {
            return Ok(());
        };
        let (name, size) = route.expected;
        let env = match bridge::decode(&bytes, self.schema, name, size) {
            Ok(env) => env,
            Err(e) => {
                self.counters.refused.fetch_add(1, Ordering::Relaxed);
                if !route.refused_once {
                    route.refused_once = true;
                    refuse(route.topic.name, &e);
                }
                return Ok(());
            }
        };
        let Some(offset) = self.offset else {
            self.counters.awaiting_clock.fetch_add(1, Ordering::Relaxed);
            return Ok(());
        };
        let sent = stages::bridge::to_local(env.sent_ns, offset.offset_ns);
        if now.saturating_sub(sent) > self.max_age_ns {
            self.counters.stale.fetch_add(1, Ordering::Relaxed);
            return Ok(());
        }
        route
            .deliver
            .deliver(&env, offset.offset_ns)
            .with_context(|| format!("publishing {} locally", route.topic.name))?;
        self.counters.imported.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// `ping/<from>` (answer it) or `pong/<to>/<from>` (an answer to ours).
    fn on_clock(&mut self, rest: &str, bytes: &[u8], now: u64) -> Result<()> {
        let word = |i: usize| -> Option<u64> {
            let b = bytes.get(8 * i..8 * i + 8)?;
            Some(u64::from_le_bytes(b.try_into().ok()?))
        };
        if let Some(from) = rest.strip_prefix("ping/") {
            if from == self.host {
                return Ok(());
            }
            let Some(t1) = word(0) else {
                return Ok(());
            };
            let key = format!("{}/clock/pong/{from}/{}", self.ns, self.host);
            let mut reply = Vec::with_capacity(24);
            for w in [t1, now, bus::monotonic_ns()] {
                reply.extend_from_slice(&w.to_le_bytes());
            }
            return self
                .session
                .put(&key, reply)
                .wait()
                .map_err(|e| anyhow::anyhow!("zenoh put on {key}: {e}"));
        }
        let mine = format!("pong/{}/", self.host);
        if rest.starts_with(&mine)
            && let (Some(t1), Some(t2), Some(t3)) = (word(0), word(1), word(2))
        {
            self.clock.add(Exchange {
                t1,
                t2,
                t3,
                t4: now,
            });
            if let Some(o) = self.clock.estimate() {
                if self.offset.is_none() {
                    tracing::info!(
                        offset_us = o.offset_ns as f64 / 1e3,
                        uncertainty_us = o.uncertainty_ns as f64 / 1e3,
                        "peer clock known"
                    );
                }
                self.offset = Some(o);
                self.counters
                    .offset_ns
                    .store(o.offset_ns, Ordering::Relaxed);
                self.counters
                    .uncertainty_ns
                    .store(o.uncertainty_ns, Ordering::Relaxed);
                // Last, with Release: a reader that sees the count sees the offset.
                self.counters
                    .exchanges
                    .store(o.exchanges, Ordering::Release);
            }
        }
        Ok(())
    }
}

fn refuse(topic: &str, e: &EnvelopeError) {
    tracing::error!("refusing {topic} from the peer: {e}");
}
