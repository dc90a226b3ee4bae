//! The bridged row: the sender in one iceoryx2 domain, the receiver in another, each
//! domain with its `sg-bridge`, the two bridges joined over Zenoh on loopback TCP —
//! the path of a frame to a tracker on another host, and of its answer back. The
//! receiver's stamp comes back restamped onto the sender's clock by the bridge's
//! offset estimate, so on one machine (true offset 0) the estimate's error, tens of µs,
//! is inside the one-way figure.

use super::{TransportArgs, paced_round_trips, send_bench_frame, spawn_peer, wait_ack};
use anyhow::{Context, Result, bail};
use bus::{Bus, BusOptions};
use hdrhistogram::Histogram;
use messages::{Stamp, topics};
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

/// A frame the sender repeats until it is answered: both bridges connected and each
/// knowing the other's clock.
const PROBE: u64 = u64::MAX - 1;
const CONNECT_TIMEOUT: Duration = Duration::from_secs(30);

/// `sg-bridge` beside this executable.
pub(super) fn bridge_binary() -> Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let p = exe.with_file_name("sg-bridge");
    if !p.is_file() {
        bail!(
            "--transports zenoh-bridge needs sg-bridge beside {} (cargo build --workspace --bins), \
             or leave zenoh-bridge out of --transports",
            exe.display()
        );
    }
    Ok(p)
}

fn domain(prefix: &str) -> Result<bus::Domain> {
    let opts = BusOptions {
        config_file: None,
        prefix: Some(prefix.to_string()),
        ..Default::default()
    };
    let cfg = bus::load_config(&opts)?;
    supervisor::clean_domain(&cfg, false)?;
    Ok(cfg)
}

fn bridge_config(
    dir: &Path,
    host: &str,
    ns: &str,
    endpoint: &str,
    out: &[&str],
    into: &[&str],
) -> Result<PathBuf> {
    let p = dir.join(format!("bridge-{host}.toml"));
    let list = |t: &[&str]| {
        t.iter()
            .map(|x| format!("{x:?}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let text = format!(
        "host = {host:?}\n[zenoh]\nnamespace = {ns:?}\n{endpoint}\n[export]\ntopics = [{}]\n\
         [import]\ntopics = [{}]\nmax_age_ms = 1000\n[clock]\nping_period_ms = 100\n",
        list(out),
        list(into)
    );
    std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
    Ok(p)
}

fn spawn_bridge(a: &TransportArgs, config: &Path, prefix: &str, core: usize) -> Result<Child> {
    let args = [
        "--config".to_string(),
        config.display().to_string(),
        "--bus-prefix".into(),
        prefix.into(),
        "--log".into(),
        "warn".into(),
    ];
    supervisor::spawn_helper(
        &bridge_binary()?,
        &args,
        a.cores.as_ref().map(|c| c[core]),
        false,
    )
    .context("cannot start sg-bridge")
}

/// Two iceoryx2 domains (the sender's A, the peer's B), each with its bridge, the two
/// joined over Zenoh on loopback: `out` exported A → B, `back` B → A. Its processes are
/// killed and both domains cleaned when it is dropped.
pub(super) struct Bridged {
    pub(super) cfg_a: bus::Domain,
    cfg_b: bus::Domain,
    prefix_b: String,
    conf: [PathBuf; 2],
    children: Vec<Child>,
    _dir: tempfile::TempDir,
}

impl Bridged {
    /// The domains and the bridges' configs; nothing runs yet (the sender opens its
    /// ports in domain A first, then [`Bridged::spawn`]).
    pub(super) fn new(out: &[&str], back: &[&str]) -> Result<Bridged> {
        let pid = std::process::id();
        let (pa, pb) = (format!("sgbench_{pid}_a_"), format!("sgbench_{pid}_b_"));
        let (cfg_a, cfg_b) = (domain(&pa)?, domain(&pb)?);
        let dir = tempfile::Builder::new()
            .prefix("sgbench-bridge-")
            .tempdir()?;
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let ns = format!("sgbench{pid}");
        let conf_a = bridge_config(
            dir.path(),
            "a",
            &ns,
            &format!("listen = [\"tcp/127.0.0.1:{port}\"]"),
            out,
            back,
        )?;
        let conf_b = bridge_config(
            dir.path(),
            "b",
            &ns,
            &format!("connect = [\"tcp/127.0.0.1:{port}\"]"),
            back,
            out,
        )?;
        Ok(Bridged {
            cfg_a,
            cfg_b,
            prefix_b: pb,
            conf: [conf_a, conf_b],
            children: Vec::new(),
            _dir: dir,
        })
    }

    /// Both bridges and the peer (`bench-peer ARGS --bus-prefix <B>`) in domain B.
    pub(super) fn spawn(&mut self, a: &TransportArgs, peer: &[String]) -> Result<()> {
        let pa = self.cfg_a.prefix();
        self.children.push(spawn_bridge(a, &self.conf[0], &pa, 0)?);
        self.children
            .push(spawn_bridge(a, &self.conf[1], &self.prefix_b, 1)?);
        let mut args = peer.to_vec();
        args.extend(["--bus-prefix".to_string(), self.prefix_b.clone()]);
        self.children.push(spawn_peer(a, &args)?);
        Ok(())
    }
}

impl Drop for Bridged {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = supervisor::clean_domain(&self.cfg_a, false);
        let _ = supervisor::clean_domain(&self.cfg_b, false);
    }
}

/// Sends `probe` frames with `send` until `answered` sees its answer: both bridges
/// connected and each knowing the other's clock.
pub(super) fn until_answered(
    acks: &bus::Subscriber<Stamp>,
    mut send: impl FnMut() -> Result<()>,
    answer: u64,
) -> Result<()> {
    let end = Instant::now() + CONNECT_TIMEOUT;
    loop {
        send()?;
        let until = Instant::now() + Duration::from_millis(200);
        while Instant::now() < until {
            while let Some(s) = acks.receive()? {
                if s.seq == answer {
                    return Ok(());
                }
            }
            acks.listener()
                .wait(until.saturating_duration_since(Instant::now()))?;
        }
        if Instant::now() > end {
            bail!("the bridged peer never answered within {CONNECT_TIMEOUT:?}");
        }
    }
}

pub(super) fn run(a: &TransportArgs, size: usize) -> Result<(Histogram<u64>, f64)> {
    let mut bridged = Bridged::new(&["bench/frames"], &["bench/ack"])?;
    let bus = Bus::with_config(&bridged.cfg_a, "bench-sender")?;
    let frames = bus.frame_publisher(topics::BENCH_FRAMES, size)?;
    let acks = bus.subscriber::<Stamp>(topics::BENCH_ACK)?;
    let peer = [
        "--transport".to_string(),
        "iceoryx2".into(),
        "--size".into(),
        size.to_string(),
    ];
    bridged.spawn(a, &peer)?;
    until_answered(
        &acks,
        || send_bench_frame(&frames, PROBE, size).map(drop),
        PROBE,
    )?;
    paced_round_trips(a, |seq| {
        let t0 = send_bench_frame(&frames, seq, size)?;
        Ok((t0, wait_ack(&acks, seq)?))
    })
}
