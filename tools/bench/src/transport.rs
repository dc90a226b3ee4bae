//! `grasp bench transport`: one-way latency of a frame from one process to another,
//! over iceoryx2 (zero copy, subscriber woken by an Event in a WaitSet, as every
//! service is) and, in the same run, over a Unix stream socket (the copying baseline).
//!
//! Method, identical for both transports: the sender stamps CLOCK_MONOTONIC right
//! before handing the frame over; the receiver, blocked in the kernel until the frame
//! arrives, stamps again when the frame is usable (iceoryx2: the sample is received,
//! the payload is in place; socket: every byte has been read into its buffer) and
//! sends the stamp back. The sender waits for that acknowledgement before pacing the
//! next frame at `--rate-hz`, so no queue builds up and each figure is one transfer.
//! The payload is not touched by either side: what is measured is the cost of moving
//! it, not of producing or consuming it.
//!
//! Two more rows cross a network stack: a plain TCP copy on loopback (`tcp.rs`), and
//! the bridged path between two iceoryx2 domains (`bridged.rs`: iceoryx2 → `sg-bridge`
//! → Zenoh over TCP → `sg-bridge` → iceoryx2, and the acknowledgement back the same
//! way), which is what a tracker on another host pays. The stereo row (`stereo.rs`) sends
//! what such a host receives, a left and a right frame every tick without waiting for
//! answers, and counts the frames that never arrive.

mod bridged;
mod stereo;
mod tcp;

use anyhow::{Context, Result, bail};
use bus::{Bus, BusOptions, EventLoop, Flow, Wake};
use hdrhistogram::Histogram;
use messages::{FrameHeader, PixelFormat, Stamp, topics};
use serde::Serialize;
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::Child;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct TransportArgs {
    /// Payload sizes in bytes.
    #[arg(long, value_delimiter = ',', default_values_t = vec![8usize, 65_536, 921_600, 8_388_608])]
    sizes: Vec<usize>,
    /// Measured messages per size and transport.
    #[arg(long, default_value_t = 2000)]
    count: u64,
    /// Messages sent first and not measured.
    #[arg(long, default_value_t = 100)]
    warmup: u64,
    /// Send rate; the wake-up cost of an idle core depends on it, so it is reported.
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
    /// Transports measured, in this order.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = vec![Transport::Iceoryx2, Transport::UnixSocket, Transport::Tcp, Transport::ZenohBridge])]
    transports: Vec<Transport>,
    /// Write the results as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Pin sender and receiver to these cores, e.g. 0,1.
    #[arg(long, value_delimiter = ',')]
    cores: Option<Vec<usize>>,
    /// How the iceoryx2 receiver waits: `waitset` (as every service does) or `listener`
    /// (blocking on the topic's listener alone), to tell the WaitSet's share of a
    /// wake-up from the event's.
    #[arg(long, value_enum, default_value_t = PeerWait::Waitset)]
    peer_wait: PeerWait,
    /// Hold a CPU wake-up latency request (µs) while measuring, both transports alike
    /// (0 = idle cores poll instead of halting). Needs write access to
    /// /dev/cpu_dma_latency (root).
    #[arg(long, value_name = "US", value_parser = clap::value_parser!(u32).range(0..=2_000_000))]
    cpu_dma_latency: Option<u32>,
}

/// The transports measured.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
enum Transport {
    Iceoryx2,
    UnixSocket,
    /// A plain copy over TCP on loopback (TCP_NODELAY).
    Tcp,
    /// iceoryx2 in one domain → sg-bridge → Zenoh → sg-bridge → iceoryx2 in another.
    ZenohBridge,
    /// The stereo pair across the bridges: two frames a tick, not waiting for answers,
    /// drops counted.
    ZenohStereo,
}

impl Transport {
    fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::UnixSocket => "unix-socket",
            Transport::Tcp => "tcp",
            Transport::ZenohBridge => "zenoh-bridge",
            Transport::ZenohStereo => "zenoh-stereo",
        }
    }
}

/// How the iceoryx2 receiver waits.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
enum PeerWait {
    /// In a WaitSet, as every service does.
    Waitset,
    /// Blocking on the topic's listener alone.
    Listener,
}

#[derive(clap::Args, Debug)]
pub struct PeerArgs {
    #[arg(long, value_enum)]
    transport: Transport,
    #[arg(long)]
    size: usize,
    #[arg(long)]
    socket: Option<PathBuf>,
    /// The sender's address (tcp).
    #[arg(long)]
    addr: Option<String>,
    #[arg(long, value_enum, default_value_t = PeerWait::Waitset)]
    wait: PeerWait,
    #[command(flatten)]
    bus: bus::cli::BusArgs,
}

#[derive(Debug, Serialize)]
struct Row {
    transport: &'static str,
    size_bytes: usize,
    count: u64,
    p50_us: f64,
    p99_us: f64,
    max_us: f64,
    mean_us: f64,
    /// Payload bytes per second sender → receiver while measuring.
    out_bytes_per_s: f64,
    /// Acknowledgement bytes per second back (16 B each: sequence and stamp).
    back_bytes_per_s: f64,
    /// Messages sent while measuring and those never received (only the stereo row
    /// can lose any: the others wait for each answer).
    sent: u64,
    dropped: u64,
}

#[derive(Debug, Serialize)]
struct Report {
    rate_hz: f64,
    count: u64,
    warmup: u64,
    cpu_dma_latency_us: Option<u32>,
    method: &'static str,
    rows: Vec<Row>,
}

const ACK_TIMEOUT: Duration = Duration::from_secs(5);

pub fn transport(a: &TransportArgs) -> Result<()> {
    if a.sizes.is_empty() || a.sizes.contains(&0) {
        bail!("--sizes: give one or more sizes > 0 bytes");
    }
    if !(a.rate_hz.is_finite() && a.rate_hz > 0.0) {
        bail!("--rate-hz = {}: must be > 0", a.rate_hz);
    }
    if a.count == 0 {
        bail!("--count must be > 0");
    }
    if a.transports.is_empty() {
        bail!("--transports: give one or more");
    }
    if a.transports.contains(&Transport::ZenohBridge)
        || a.transports.contains(&Transport::ZenohStereo)
    {
        bridged::bridge_binary()?;
    }
    if let Some(c) = &a.cores {
        let allowed = supervisor::allowed_cores();
        if c.len() != 2 || c.iter().any(|x| !allowed.contains(x)) {
            bail!("--cores {c:?}: give two of the cores this process may run on, {allowed:?}");
        }
        pin_self(c[0])?;
    }
    let _latency = match a.cpu_dma_latency {
        Some(us) => Some(supervisor::pmqos::hold(us).context("--cpu-dma-latency")?),
        None => None,
    };
    let mut rows = Vec::new();
    for &size in &a.sizes {
        for &t in &a.transports {
            let (h, secs, sent) = match t {
                Transport::Iceoryx2 => with_count(a, run_iceoryx(a, size)?),
                Transport::UnixSocket => with_count(a, run_socket(a, size)?),
                Transport::Tcp => with_count(a, tcp::run(a, size)?),
                Transport::ZenohBridge => with_count(a, bridged::run(a, size)?),
                Transport::ZenohStereo => {
                    let s = stereo::run(a, size)?;
                    (s.hist, s.secs, s.sent)
                }
            };
            let us = |q: f64| h.value_at_quantile(q) as f64 / 1000.0;
            let per_s = h.len() as f64 / secs.max(1e-9);
            let row = Row {
                transport: t.name(),
                size_bytes: size,
                count: h.len(),
                p50_us: us(0.5),
                p99_us: us(0.99),
                max_us: h.max() as f64 / 1000.0,
                mean_us: h.mean() / 1000.0,
                out_bytes_per_s: per_s * size as f64,
                back_bytes_per_s: per_s * 16.0,
                sent,
                dropped: sent - h.len(),
            };
            eprintln!(
                "[bench] {:<12} {size:>9} B  p50 {:>9.1} us  p99 {:>9.1} us  {} of {} lost",
                t.name(),
                row.p50_us,
                row.p99_us,
                row.dropped,
                row.sent
            );
            rows.push(row);
        }
    }
    print_table(a, &rows);
    if let Some(path) = &a.json {
        let report = Report {
            rate_hz: a.rate_hz,
            count: a.count,
            warmup: a.warmup,
            cpu_dma_latency_us: a.cpu_dma_latency,
            method: "one-way CLOCK_MONOTONIC latency, sender stamps before send, receiver stamps when the frame is usable; acknowledged before the next send (zenoh-stereo: two frames a tick, not waiting; frames never answered are lost)",
            rows,
        };
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
        eprintln!("[bench] wrote {}", path.display());
    }
    Ok(())
}

fn print_table(a: &TransportArgs, rows: &[Row]) {
    println!(
        "transport latency, one way, {} messages per row at {} Hz (after {} warm-up){}",
        a.count,
        a.rate_hz,
        a.warmup,
        a.cpu_dma_latency
            .map_or(String::new(), |us| format!(", cpu_dma_latency {us} µs"))
    );
    println!(
        "{:>10} {:>13} | {:>10} {:>10} {:>10} | {:>8} {:>8} | {:>12} {:>10} | {:>9}",
        "size B", "transport", "p50", "p99", "max", "x p50", "x p99", "out B/s", "back B/s", "lost"
    );
    for r in rows {
        let ice = rows
            .iter()
            .find(|i| i.transport == "iceoryx2" && i.size_bytes == r.size_bytes);
        let (x50, x99) = ice.map_or((f64::NAN, f64::NAN), |i| {
            (r.p50_us / i.p50_us, r.p99_us / i.p99_us)
        });
        println!(
            "{:>10} {:>13} | {:>8.1}us {:>8.1}us {:>8.1}us | {:>7.1}x {:>7.1}x | {:>12.3e} {:>10.3e} | {:>9}",
            r.size_bytes,
            r.transport,
            r.p50_us,
            r.p99_us,
            r.max_us,
            x50,
            x99,
            r.out_bytes_per_s,
            r.back_bytes_per_s,
            format!("{}/{}", r.dropped, r.sent)
        );
    }
    println!("x = this transport's figure / iceoryx2's at the same size");
    if let (Some(small), Some(frame)) = (
        rows.iter()
            .find(|r| r.transport == "iceoryx2" && r.size_bytes == 8),
        rows.iter()
            .find(|r| r.transport == "iceoryx2" && r.size_bytes == 921_600),
    ) {
        println!(
            "iceoryx2 921600 B vs 8 B: p50 {:.2}x, p99 {:.2}x",
            frame.p50_us / small.p50_us,
            frame.p99_us / small.p99_us
        );
    }
}

/// A row that waits for every answer sent `--count` messages.
fn with_count(a: &TransportArgs, (h, secs): (Histogram<u64>, f64)) -> (Histogram<u64>, f64, u64) {
    (h, secs, a.count)
}

fn new_hist() -> Result<Histogram<u64>> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).context("histogram")
}

pub(crate) fn pin_self(core: usize) -> Result<()> {
    // SAFETY: sched_setaffinity on the calling thread with a zeroed, then filled set.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(core, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            bail!(
                "cannot pin to core {core}: {}",
                std::io::Error::last_os_error()
            );
        }
    }
    Ok(())
}

fn spawn_peer(a: &TransportArgs, extra: &[String]) -> Result<Child> {
    let mut args = vec!["bench-peer".to_string()];
    args.extend_from_slice(extra);
    supervisor::spawn_helper(
        &std::env::current_exe()?,
        &args,
        a.cores.as_ref().map(|c| c[1]),
        false,
    )
    .context("cannot start the benchmark peer process")
}

pub(super) struct Pacer {
    period: Duration,
    next: Instant,
}

impl Pacer {
    pub(super) fn new(rate_hz: f64) -> Pacer {
        Pacer {
            period: Duration::from_secs_f64(1.0 / rate_hz),
            next: Instant::now(),
        }
    }
    pub(super) fn wait(&mut self) {
        self.next += self.period;
        let now = Instant::now();
        if self.next > now {
            std::thread::sleep(self.next - now);
        } else {
            self.next = now;
        }
    }
}

fn run_iceoryx(a: &TransportArgs, size: usize) -> Result<(Histogram<u64>, f64)> {
    let prefix = format!("sgbench_{}_", std::process::id());
    let opts = BusOptions {
        config_file: None,
        prefix: Some(prefix.clone()),
        ..Default::default()
    };
    let cfg = bus::load_config(&opts)?;
    supervisor::clean_domain(&cfg, false)?;
    let hist = {
        let bus = Bus::with_config(&cfg, "bench-sender")?;
        let frames = bus.frame_publisher(topics::BENCH_FRAMES, size)?;
        let acks = bus.subscriber::<Stamp>(topics::BENCH_ACK)?;
        let mut child = spawn_peer(
            a,
            &[
                "--transport".into(),
                "iceoryx2".into(),
                "--size".into(),
                size.to_string(),
                "--bus-prefix".into(),
                prefix.clone(),
                "--wait".into(),
                match a.peer_wait {
                    PeerWait::Waitset => "waitset".into(),
                    PeerWait::Listener => "listener".into(),
                },
            ],
        )?;
        let result = (|| -> Result<(Histogram<u64>, f64)> {
            wait_ack(&acks, u64::MAX).context("peer did not report ready")?;
            paced_round_trips(a, |seq| {
                let t0 = send_bench_frame(&frames, seq, size)?;
                Ok((t0, wait_ack(&acks, seq)?))
            })
        })();
        let _ = child.kill();
        let _ = child.wait();
        result?
    };
    supervisor::clean_domain(&cfg, false)?;
    Ok(hist)
}

/// Sends bench frame `seq` of `size` untouched payload bytes; returns its send stamp.
fn send_bench_frame(frames: &bus::FramePublisher, seq: u64, size: usize) -> Result<u64> {
    let mut loan = frames.loan(size)?;
    let h = loan.header_mut();
    *h = FrameHeader {
        seq,
        width: size as u32,
        height: 1,
        stride: size as u32,
        pixel_format: PixelFormat::Raw.code(),
        ..FrameHeader::default()
    };
    let t0 = bus::monotonic_ns();
    h.publish_ns = t0;
    h.capture_ns = t0;
    loan.send()?;
    Ok(t0)
}

/// Blocks on the ack topic's event until the ack for `seq` arrives; returns the
/// receiver's stamp.
fn wait_ack(acks: &bus::Subscriber<Stamp>, seq: u64) -> Result<u64> {
    let deadline = Instant::now() + ACK_TIMEOUT;
    loop {
        while let Some(s) = acks.receive()? {
            if s.seq == seq {
                return Ok(s.capture_ns);
            }
        }
        let left = deadline.saturating_duration_since(Instant::now());
        // Under a microsecond too: the socket's timeout would round to 0, "block".
        if left.as_micros() == 0 {
            bail!("no acknowledgement for message {seq} within {ACK_TIMEOUT:?}");
        }
        acks.listener().wait(left)?;
    }
}

fn run_socket(a: &TransportArgs, size: usize) -> Result<(Histogram<u64>, f64)> {
    let dir = tempfile::Builder::new()
        .prefix("sgbench-")
        .tempdir()
        .context("cannot create a folder for the benchmark's socket")?;
    let path = dir.path().join(format!("{size}.sock"));
    let listener =
        UnixListener::bind(&path).with_context(|| format!("cannot bind {}", path.display()))?;
    let mut child = spawn_peer(
        a,
        &[
            "--transport".into(),
            "unix-socket".into(),
            "--size".into(),
            size.to_string(),
            "--socket".into(),
            path.display().to_string(),
        ],
    )?;
    let result = (|| -> Result<(Histogram<u64>, f64)> {
        let (mut s, _) = listener.accept()?;
        stream_round_trips(a, size, &mut s)
    })();
    let _ = child.kill();
    let _ = child.wait();
    let _ = std::fs::remove_file(&path);
    result
}

/// Round trips over a byte stream (Unix socket or TCP): sequence and stamp, then the
/// payload; the peer answers sequence and its stamp.
fn stream_round_trips(
    a: &TransportArgs,
    size: usize,
    s: &mut (impl Read + Write),
) -> Result<(Histogram<u64>, f64)> {
    let mut msg = vec![0u8; 16 + size];
    let mut ack = [0u8; 16];
    paced_round_trips(a, |seq| {
        msg[..8].copy_from_slice(&seq.to_le_bytes());
        let t0 = bus::monotonic_ns();
        msg[8..16].copy_from_slice(&t0.to_le_bytes());
        s.write_all(&msg)?;
        s.read_exact(&mut ack)?;
        let (aseq, t1) = split16(&ack);
        if aseq != seq {
            bail!("stream peer acknowledged {aseq}, expected {seq}");
        }
        Ok((t0, t1))
    })
}

/// The warm-up and the measured round trips at `--rate-hz`: `trip(seq)` sends message
/// `seq` and returns when it left and when the peer had it. Also returns the seconds the
/// measured part took.
fn paced_round_trips(
    a: &TransportArgs,
    mut trip: impl FnMut(u64) -> Result<(u64, u64)>,
) -> Result<(Histogram<u64>, f64)> {
    let mut hist = new_hist()?;
    let mut pace = Pacer::new(a.rate_hz);
    let mut start = Instant::now();
    for seq in 0..a.warmup + a.count {
        if seq == a.warmup {
            start = Instant::now();
        }
        let (t0, t1) = trip(seq)?;
        if seq >= a.warmup {
            hist.record(t1.saturating_sub(t0).max(1))?;
        }
        pace.wait();
    }
    Ok((hist, start.elapsed().as_secs_f64()))
}

/// The stream peer: reads each message whole, answers its sequence and the stamp.
fn answer_stream(mut s: impl Read + Write, size: usize) -> Result<()> {
    let mut buf = vec![0u8; 16 + size];
    loop {
        if s.read_exact(&mut buf).is_err() {
            return Ok(());
        }
        let t1 = bus::monotonic_ns();
        let mut ack = [0u8; 16];
        ack[..8].copy_from_slice(&buf[..8]);
        ack[8..].copy_from_slice(&t1.to_le_bytes());
        s.write_all(&ack)?;
    }
}

fn split16(b: &[u8]) -> (u64, u64) {
    let mut x = [0u8; 8];
    let mut y = [0u8; 8];
    x.copy_from_slice(&b[..8]);
    y.copy_from_slice(&b[8..16]);
    (u64::from_le_bytes(x), u64::from_le_bytes(y))
}

pub fn peer(a: &PeerArgs) -> Result<()> {
    match a.transport {
        Transport::Iceoryx2 => {
            let bus = Bus::open(&a.bus.options(), "bench-receiver")?;
            let frames = bus.frame_subscriber(topics::BENCH_FRAMES)?;
            let acks = bus.publisher::<Stamp>(topics::BENCH_ACK)?;
            acks.send(Stamp {
                seq: u64::MAX,
                capture_ns: 0,
            })?;
            let answer = || -> Result<()> {
                while let Some(sample) = frames.receive()? {
                    let t1 = bus::monotonic_ns();
                    let seq = sample.user_header().seq;
                    drop(sample);
                    acks.send(Stamp {
                        seq,
                        capture_ns: t1,
                    })?;
                }
                Ok(())
            };
            match a.wait {
                PeerWait::Waitset => {
                    EventLoop::new()
                        .input(frames.listener(), None)
                        .run(|w| -> Result<Flow> {
                            if let Wake::Input(_) = w {
                                answer()?;
                            }
                            Ok(Flow::Continue)
                        })?;
                }
                // Measurement only: the receiver is killed when the bench ends.
                PeerWait::Listener => loop {
                    frames.listener().wait_forever()?;
                    answer()?;
                },
            }
            Ok(())
        }
        Transport::UnixSocket => {
            let path = a
                .socket
                .as_ref()
                .context("--socket is required for unix-socket")?;
            answer_stream(UnixStream::connect(path)?, a.size)
        }
        Transport::Tcp => {
            let addr = a.addr.as_ref().context("--addr is required for tcp")?;
            let s = std::net::TcpStream::connect(addr)
                .with_context(|| format!("cannot connect to {addr}"))?;
            s.set_nodelay(true)?;
            answer_stream(s, a.size)
        }
        Transport::ZenohBridge => bail!("the bridged peer is an iceoryx2 peer in the far domain"),
        Transport::ZenohStereo => stereo::peer(&Bus::open(&a.bus.options(), "bench-tracker-host")?),
    }
}
