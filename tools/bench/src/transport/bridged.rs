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
    out: &str,
    into: &str,
) -> Result<PathBuf> {
    let p = dir.join(format!("bridge-{host}.toml"));
    let text = format!(
        "host = {host:?}\n[zenoh]\nnamespace = {ns:?}\n{endpoint}\n[export]\ntopics = [{out:?}]\n\
         [import]\ntopics = [{into:?}]\nmax_age_ms = 1000\n[clock]\nping_period_ms = 100\n"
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

pub(super) fn run(a: &TransportArgs, size: usize) -> Result<(Histogram<u64>, f64)> {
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
    let (frames_t, acks_t) = ("bench/frames", "bench/ack");
    let conf_a = bridge_config(
        dir.path(),
        "a",
        &ns,
        &format!("listen = [\"tcp/127.0.0.1:{port}\"]"),
        frames_t,
        acks_t,
    )?;
    let conf_b = bridge_config(
        dir.path(),
        "b",
        &ns,
        &format!("connect = [\"tcp/127.0.0.1:{port}\"]"),
        acks_t,
        frames_t,
    )?;
    let mut children = Vec::new();
    let result = (|| -> Result<(Histogram<u64>, f64)> {
        let bus = Bus::with_config(&cfg_a, "bench-sender")?;
        let frames = bus.frame_publisher(topics::BENCH_FRAMES, size)?;
        let acks = bus.subscriber::<Stamp>(topics::BENCH_ACK)?;
        children.push(spawn_bridge(a, &conf_a, &pa, 0)?);
        children.push(spawn_bridge(a, &conf_b, &pb, 1)?);
        children.push(spawn_peer(
            a,
            &[
                "--transport".into(),
                "iceoryx2".into(),
                "--size".into(),
                size.to_string(),
                "--bus-prefix".into(),
                pb.clone(),
            ],
        )?);
        let end = Instant::now() + CONNECT_TIMEOUT;
        loop {
            send_bench_frame(&frames, PROBE, size)?;
            let answered = (|| -> Result<bool> {
                let until = Instant::now() + Duration::from_millis(200);
                while Instant::now() < until {
                    while let Some(s) = acks.receive()? {
                        if s.seq == PROBE {
                            return Ok(true);
                        }
                    }
                    acks.listener()
                        .wait(until.saturating_duration_since(Instant::now()))?;
                }
                Ok(false)
            })()?;
            if answered {
                break;
            }
            if Instant::now() > end {
                bail!("the bridged peer never answered within {CONNECT_TIMEOUT:?}");
            }
        }
        paced_round_trips(a, |seq| {
            let t0 = send_bench_frame(&frames, seq, size)?;
            Ok((t0, wait_ack(&acks, seq)?))
        })
    })();
    for mut c in children {
        let _ = c.kill();
        let _ = c.wait();
    }
    supervisor::clean_domain(&cfg_a, false)?;
    supervisor::clean_domain(&cfg_b, false)?;
    result
}
