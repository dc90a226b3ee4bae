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
    Ok(z)
}

/// One exported topic: its subscriber and where it goes.
trait Export {
    fn listener(&self) -> &bus::Listener;
    /// Sends what is pending; returns how many messages.
    fn forward(&self, session: &zenoh::Session, schema: u32) -> Result<u64>;
}

struct TypedExport<T: bus::Payload + bytemuck::Pod> {
    sub: bus::Subscriber<T>,
    key: String,
    name: &'static str,
}

impl<T: bus::Payload + bytemuck::Pod> Export for TypedExport<T> {
    fn listener(&self) -> &bus::Listener {
        self.sub.listener()
    }
    fn forward(&self, session: &zenoh::Session, schema: u32) -> Result<u64> {
        let mut n = 0;
        let (type_name, size) = self.kind_type();
        while let Some(m) = self.sub.receive()? {
            put(
                session,
                &self.key,
                schema,
                type_name,
                size,
                bytemuck::bytes_of(&m),
            )?;
            n += 1;
        }
        Ok(n)
    }
}

impl<T: bus::Payload + bytemuck::Pod> TypedExport<T> {
    fn kind_type(&self) -> (&'static str, usize) {
        messages::topics::find(self.name).map_or(("?", 0), |t| t.kind.raw_type())
    }
}

/// Sends `raw` (whose first `size` bytes are a `type_name`) as an envelope on `key`.
fn put(
    session: &zenoh::Session,
    key: &str,
    schema: u32,
    type_name: &str,
    size: usize,
    raw: &[u8],
) -> Result<()> {
    let mut buf = Vec::new();
    bridge::encode(
        &mut buf,
        schema,
        bus::monotonic_ns(),
        type_name,
        size as u32,
        raw,
    );
    session
        .put(key, buf)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh put on {key}: {e}"))
}

struct FrameExport {
    sub: bus::FrameSubscriber,
    key: String,
}

impl Export for FrameExport {
    fn listener(&self) -> &bus::Listener {
        self.sub.listener()
    }
    fn forward(&self, session: &zenoh::Session, schema: u32) -> Result<u64> {
        let (type_name, size) = messages::topics::Kind::Frame.raw_type();
        let mut n = 0;
        while let Some(s) = self.sub.receive()? {
            let mut raw = Vec::with_capacity(size + s.payload().len());
            raw.extend_from_slice(bytemuck::bytes_of(s.user_header()));
            raw.extend_from_slice(s.payload());
            put(session, &self.key, schema, type_name, size, &raw)?;
            n += 1;
        }
        Ok(n)
    }
}

fn export(bus: &Bus, ns: &str, t: &'static Topic) -> Result<Box<dyn Export>> {
    let key = data_key(ns, t);
    Ok(messages::with_kind_type!(t.kind,
        frame => Box::new(FrameExport { sub: bus.frame_subscriber(t.name)?, key }) as Box<dyn Export>,
        T => Box::new(TypedExport::<T> { sub: bus.subscriber::<T>(t.name)?, key, name: t.name })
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
    let mut exported = 0u64;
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
    tracing::info!(?exit, "bridge done");
    drop(session.close().wait());
    import.join();
    Ok(())
}
