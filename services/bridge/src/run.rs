//! The bridge's main loop: exported topics drained into Zenoh when their subscribers
//! wake it, pings to the peer on the loop's tick, and the import thread watched.

use crate::config::BridgeConfig;
use crate::import::{Counters, ImportThread};
use anyhow::{Context, Result, bail};
use bus::{Bus, EventLoop, Flow, Wake};
use messages::bridge::{self, SCHEMA_VERSION};
use messages::topics::Topic;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use zenoh::Wait;

#[derive(clap::Parser, Debug)]
#[command(about = "Bridges bus topics between two hosts over Zenoh")]
pub struct Args {
    /// Bridge config (TOML): host name, Zenoh endpoints, topics out and in.
    #[arg(long)]
    pub config: PathBuf,
    #[arg(long, default_value = "info")]
    pub log: String,
    /// Fault fixture: the schema version this bridge claims, as a build with changed
    /// message layouts would (the peer must refuse its messages by name).
    #[arg(long, hide = true, default_value_t = SCHEMA_VERSION)]
    pub schema_version: u32,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

/// The Zenoh key of a topic's data: `<namespace>/data/<topic>`.
pub fn data_key(ns: &str, t: &Topic) -> String {
    format!("{ns}/data/{}", t.name)
}

fn zenoh_config(cfg: &BridgeConfig) -> Result<zenoh::Config> {
    let mut z = zenoh::Config::default();
    let set = |z: &mut zenoh::Config, key: &str, value: String| {
        z.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("zenoh config {key} = {value}: {e}"))
    };
    set(&mut z, "mode", "\"peer\"".into())?;
    set(&mut z, "scouting/multicast/enabled", "false".into())?;
    set(
        &mut z,
        "listen/endpoints",
        serde_json::to_string(&cfg.listen)?,
    )?;
    set(
        &mut z,
        "connect/endpoints",
        serde_json::to_string(&cfg.connect)?,
    )?;
    if let Some(t) = &cfg.tls {
        let tls = "transport/link/tls";
        let file = serde_json::to_string;
        set(
            &mut z,
            &format!("{tls}/root_ca_certificate"),
            file(&t.root_ca)?,
        )?;
        // The same certificate whichever side this host is on.
        for side in ["listen", "connect"] {
            set(
                &mut z,
                &format!("{tls}/{side}_certificate"),
                file(&t.certificate)?,
            )?;
            set(
                &mut z,
                &format!("{tls}/{side}_private_key"),
                file(&t.private_key)?,
            )?;
        }
        set(&mut z, &format!("{tls}/enable_mtls"), t.mutual.to_string())?;
    }
    Ok(z)
}

/// One exported topic: its subscriber and where it goes.
trait Export {
    fn listener(&self) -> &bus::Listener;
    /// Sends what is pending; returns how many messages.
    fn forward(&self, session: &zenoh::Session, schema: u32) -> Result<u64>;
}

/// Where an exported topic goes and what its envelope says of it.
struct Target {
    key: String,
    type_name: &'static str,
    size: usize,
}

impl Target {
    fn new(ns: &str, t: &'static Topic) -> Self {
        let (type_name, size) = t.kind.raw_type();
        Target {
            key: data_key(ns, t),
            type_name,
            size,
        }
    }

    /// Sends `parts` (the fixed part first) as one envelope.
    fn put(&self, session: &zenoh::Session, schema: u32, parts: &[&[u8]]) -> Result<()> {
        let mut buf = Vec::new();
        let (now, size) = (bus::monotonic_ns(), self.size as u32);
        bridge::encode(&mut buf, schema, now, self.type_name, size, parts);
        session
            .put(&self.key, buf)
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh put on {}: {e}", self.key))
    }
}

struct TypedExport<T: bus::Payload + bytemuck::Pod> {
    sub: bus::Subscriber<T>,
    to: Target,
}

impl<T: bus::Payload + bytemuck::Pod> Export for TypedExport<T> {
    fn listener(&self) -> &bus::Listener {
        self.sub.listener()
    }
    fn forward(&self, session: &zenoh::Session, schema: u32) -> Result<u64> {
        let mut n = 0;
        while let Some(m) = self.sub.receive()? {
            self.to.put(session, schema, &[bytemuck::bytes_of(&m)])?;
            n += 1;
        }
        Ok(n)
    }
}

struct FrameExport {
    sub: bus::FrameSubscriber,
    to: Target,
}

impl Export for FrameExport {
    fn listener(&self) -> &bus::Listener {
        self.sub.listener()
    }
    fn forward(&self, session: &zenoh::Session, schema: u32) -> Result<u64> {
        let mut n = 0;
        while let Some(s) = self.sub.receive()? {
            let header = bytemuck::bytes_of(s.user_header());
            self.to.put(session, schema, &[header, s.payload()])?;
            n += 1;
        }
        Ok(n)
    }
}

fn export(bus: &Bus, ns: &str, t: &'static Topic) -> Result<Box<dyn Export>> {
    let to = Target::new(ns, t);
    Ok(messages::with_kind_type!(t.kind,
        frame => Box::new(FrameExport { sub: bus.frame_subscriber(t.name)?, to }) as Box<dyn Export>,
        T => Box::new(TypedExport::<T> { sub: bus.subscriber::<T>(t.name)?, to })
    ))
}

pub fn run(a: &Args, cfg: BridgeConfig) -> Result<()> {
    let bus = Bus::open(&a.bus.options(), "bridge")?;
    let exports = cfg
        .export
        .iter()
        .map(|t| export(&bus, &cfg.namespace, t))
        .collect::<Result<Vec<_>>>()?;
    let control = bus.control()?;
    let status_pub = bus.publisher::<messages::BridgeStatus>(messages::topics::BRIDGE_STATUS)?;
    let session = zenoh::open(zenoh_config(&cfg)?)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot open the Zenoh session: {e}"))?;
    let counters = Arc::new(Counters::default());
    let import = ImportThread::start(
        &a.bus.options(),
        &session,
        &cfg,
        a.schema_version,
        &counters,
    )
    .context("starting the import thread")?;
    let ping_key = format!("{}/clock/ping/{}", cfg.namespace, cfg.host);
    tracing::info!(
        host = %cfg.host,
        listen = ?cfg.listen,
        connect = ?cfg.connect,
        export = ?cfg.export.iter().map(|t| t.name).collect::<Vec<_>>(),
        import = ?cfg.import.iter().map(|t| t.name).collect::<Vec<_>>(),
        schema = a.schema_version,
        "bridge ready"
    );
    let (mut exported, mut status_seq) = (0u64, 0u64);
    let mut last_report = bus::monotonic_ns();
    let mut lp = EventLoop::new()
        .control(&control)
        .tick(Duration::from_millis(cfg.ping_period_ms));
    for e in &exports {
        lp = lp.input(e.listener(), None);
    }
    let exit = lp.run(|w| -> Result<Flow> {
        match w {
            Wake::Input(i) => exported += exports[i].forward(&session, a.schema_version)?,
            Wake::Tick => {
                if import.finished() {
                    bail!("the import thread ended");
                }
                let t1 = bus::monotonic_ns();
                session
                    .put(&ping_key, t1.to_le_bytes().to_vec())
                    .wait()
                    .map_err(|e| anyhow::anyhow!("zenoh put on {ping_key}: {e}"))?;
                // A diagnostic: a failed send must not end the bridge.
                if let Err(e) = status_pub.send(counters.status(&cfg.host, exported, status_seq)) {
                    tracing::warn!(error = %e, "bridge status not sent");
                }
                status_seq += 1;
                let now = bus::monotonic_ns();
                if now - last_report > 5_000_000_000 {
                    last_report = now;
                    counters.log(&cfg.host, exported, "bridge");
                }
            }
            _ => {}
        }
        Ok(Flow::Continue)
    })?;
    counters.log(&cfg.host, exported, "bridge stopped");
    if let Err(e) = status_pub.send(counters.status(&cfg.host, exported, status_seq)) {
        tracing::warn!(error = %e, "last bridge status not sent");
    }
    tracing::info!(?exit, "bridge done");
    drop(session.close().wait());
    import.join();
    Ok(())
}
