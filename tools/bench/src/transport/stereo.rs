//! The stereo row: what a tracker host receives — a left and a right frame per tick at
//! `--rate-hz`, on `camera/left` and `camera/right`, across the bridges as the
//! two-host run sends them. Unlike the other rows the sender does not wait for an
//! answer before the next tick: the camera does not either. The peer answers every
//! frame (its receive stamp, moved onto the sender's clock by the bridges); a frame
//! never answered within the drain time is a drop — lost in a queue, dropped as stale
//! by a bridge, or overwritten in a subscriber's buffer.

use super::bridged::{Bridged, until_answered};
use super::{Pacer, TransportArgs, new_hist, send_bench_frame as send};
use anyhow::Result;
use bus::Bus;
use hdrhistogram::Histogram;
use messages::{Stamp, topics};
use std::time::{Duration, Instant};

/// A frame sequence above any the run sends: the connection probe.
const PROBE: u64 = 1 << 40;
/// How long the sender waits for the last answers after the last tick.
const DRAIN: Duration = Duration::from_secs(3);

/// The answer's sequence for frame `seq` of side `side` (0 left, 1 right).
pub(super) fn answer_seq(seq: u64, side: usize) -> u64 {
    seq * 2 + side as u64
}

/// What the stereo row measured.
pub(super) struct Stereo {
    /// One-way latency of each measured frame that arrived (ns).
    pub hist: Histogram<u64>,
    /// Seconds from the first measured tick to the last.
    pub secs: f64,
    /// Frames sent in the measured ticks (two a tick); those never answered are the
    /// ones missing from `hist`.
    pub sent: u64,
}

pub(super) fn run(a: &TransportArgs, size: usize) -> Result<Stereo> {
    let mut bridged = Bridged::new(&["camera/left", "camera/right"], &["bench/ack"])?;
    let bus = Bus::with_config(&bridged.cfg_a, "bench-camera")?;
    let sides = [
        bus.frame_publisher(topics::CAMERA_LEFT, size)?,
        bus.frame_publisher(topics::CAMERA_RIGHT, size)?,
    ];
    let acks = bus.subscriber::<Stamp>(topics::BENCH_ACK)?;
    let peer = [
        "--transport".to_string(),
        "zenoh-stereo".into(),
        "--size".into(),
        size.to_string(),
    ];
    bridged.spawn(a, &peer)?;
    until_answered(
        &acks,
        || send(&sides[0], PROBE, size).map(drop),
        answer_seq(PROBE, 0),
    )?;
    let ticks = a.warmup + a.count;
    let mut got = Answers {
        sent_at: vec![[0u64; 2]; ticks as usize],
        warmup: a.warmup,
        hist: new_hist()?,
        answered: 0,
    };
    let mut pace = Pacer::new(a.rate_hz);
    let mut start = Instant::now();
    for seq in 0..ticks {
        if seq == a.warmup {
            start = Instant::now();
        }
        let left = send(&sides[0], seq, size)?;
        let right = send(&sides[1], seq, size)?;
        // Recorded after both sends: no answer is read before this.
        got.sent_at[seq as usize] = [left, right];
        while let Some(s) = acks.receive()? {
            got.take(s)?;
        }
        pace.wait();
    }
    let secs = start.elapsed().as_secs_f64();
    let sent = 2 * a.count;
    let end = Instant::now() + DRAIN;
    while got.answered < sent && Instant::now() < end {
        acks.listener()
            .wait(end.saturating_duration_since(Instant::now()))?;
        while let Some(s) = acks.receive()? {
            got.take(s)?;
        }
    }
    Ok(Stereo {
        secs,
        sent,
        hist: got.hist,
    })
}

/// The answers so far: send stamps by tick and side (zero once answered).
struct Answers {
    sent_at: Vec<[u64; 2]>,
    warmup: u64,
    hist: Histogram<u64>,
    /// Measured frames answered.
    answered: u64,
}

impl Answers {
    fn take(&mut self, s: Stamp) -> Result<()> {
        let (seq, side) = (s.seq / 2, (s.seq % 2) as usize);
        // A late answer to the probe has no slot.
        let Some(slot) = self.sent_at.get_mut(seq as usize).map(|t| &mut t[side]) else {
            return Ok(());
        };
        if *slot != 0 && seq >= self.warmup {
            self.hist
                .record(s.capture_ns.saturating_sub(*slot).max(1))?;
            self.answered += 1;
        }
        *slot = 0;
        Ok(())
    }
}

/// The peer: answers every frame of both sides with its receive stamp.
pub(super) fn peer(bus: &Bus) -> Result<()> {
    let sides = [
        bus.frame_subscriber(topics::CAMERA_LEFT)?,
        bus.frame_subscriber(topics::CAMERA_RIGHT)?,
    ];
    let acks = bus.publisher::<Stamp>(topics::BENCH_ACK)?;
    bus::EventLoop::new()
        .input(sides[0].listener(), None)
        .input(sides[1].listener(), None)
        .run(|w| -> Result<bus::Flow> {
            if let bus::Wake::Input(side) = w {
                while let Some(sample) = sides[side].receive()? {
                    let t1 = bus::monotonic_ns();
                    let seq = sample.user_header().seq;
                    drop(sample);
                    acks.send(Stamp {
                        seq: answer_seq(seq, side),
                        capture_ns: t1,
                    })?;
                }
            }
            Ok(bus::Flow::Continue)
        })?;
    Ok(())
}
