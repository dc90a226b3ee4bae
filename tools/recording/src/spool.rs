//! The recorder's hand-over to its writer thread: messages copied off the bus go into
//! a queue within a memory budget, and the thread writes them to the [`Sink`].

use crate::writer::Sink;
use anyhow::Result;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// A message taken off the bus (at `log_ns`), on its way to the writer thread.
pub enum Entry {
    Message {
        topic: &'static str,
        seq: u64,
        log_ns: u64,
        time_ns: u64,
        raw: Vec<u8>,
    },
    Frame {
        topic: &'static str,
        header: messages::FrameHeader,
        log_ns: u64,
        pixels: Vec<u8>,
    },
}

impl Entry {
    pub const OVERHEAD: usize = 64;
    /// What it holds in memory, for the spool's budget.
    pub fn bytes(&self) -> usize {
        Self::OVERHEAD
            + match self {
                Entry::Message { raw, .. } => raw.len(),
                Entry::Frame { pixels, .. } => pixels.len(),
            }
    }
}

/// The loop's side of the writer thread: messages go in as they are read off the bus,
/// within a memory budget; past it they are dropped and counted, never waited for (a
/// wait would leave them to be overwritten in shared memory, uncounted).
pub struct Spool {
    tx: crossbeam_channel::Sender<Entry>,
    in_flight: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    /// Set by the writer thread when it fails: its error is in its join.
    failed: std::sync::Arc<std::sync::atomic::AtomicBool>,
    budget: usize,
    dropped: BTreeMap<&'static str, u64>,
}

/// The writer thread is gone (it failed: its error is in its join).
pub struct WriterGone;

impl Spool {
    /// Starts the writer thread on `sink`; what this spool admits, within `budget`
    /// bytes in flight, it writes. `stall`: fault injection, the thread stalls once
    /// that long a second into the recording (a disk in writeback). Join the handle
    /// after dropping the spool to get the sink back, unfinished.
    pub fn start(
        sink: Sink,
        budget: usize,
        stall: Option<Duration>,
    ) -> std::io::Result<(Spool, std::thread::JoinHandle<Result<Sink>>)> {
        let (tx, rx) = crossbeam_channel::unbounded();
        let in_flight = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let failed = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let writer = {
            let (in_flight, failed) = (in_flight.clone(), failed.clone());
            std::thread::Builder::new()
                .name("mcap-writer".into())
                .spawn(move || {
                    let r = write_all(sink, rx, in_flight, stall);
                    if r.is_err() {
                        failed.store(true, std::sync::atomic::Ordering::Relaxed);
                    }
                    r
                })?
        };
        let spool = Spool {
            tx,
            in_flight,
            failed,
            budget,
            dropped: BTreeMap::new(),
        };
        Ok((spool, writer))
    }

    /// Whether the writer thread failed (its error is in its join).
    pub fn writer_failed(&self) -> bool {
        self.failed.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The messages dropped for the budget so far, per topic.
    pub fn take_dropped(&mut self) -> BTreeMap<&'static str, u64> {
        std::mem::take(&mut self.dropped)
    }

    /// Whether a message of `bytes` fits the budget, asked before it is copied; a
    /// refusal is counted. One message is always taken while nothing is in flight, so a
    /// budget smaller than a frame slows the recording down instead of emptying it.
    pub fn admit(&mut self, topic: &'static str, bytes: usize) -> Result<bool, WriterGone> {
        use std::sync::atomic::Ordering::Relaxed;
        if self.failed.load(Relaxed) {
            return Err(WriterGone);
        }
        let held = self.in_flight.load(Relaxed);
        if held == 0 || held + Entry::OVERHEAD + bytes <= self.budget {
            return Ok(true);
        }
        let d = self.dropped.entry(topic).or_default();
        *d += 1;
        if d.is_power_of_two() {
            tracing::warn!(
                topic,
                dropped = *d,
                budget_mib = self.budget >> 20,
                "the disk is not keeping up: dropping messages (--buffer-mib)"
            );
        }
        Ok(false)
    }

    pub fn send(&mut self, e: Entry) -> Result<(), WriterGone> {
        self.in_flight
            .fetch_add(e.bytes(), std::sync::atomic::Ordering::Relaxed);
        self.tx.send(e).map_err(|_| WriterGone)
    }
}

/// The writer thread: everything the spool hands over goes into the file, which gets
/// what was written at least every [`FLUSH_EVERY`]; ends with the sink, unfinished,
/// once the spool is dropped and drained.
fn write_all(
    mut sink: Sink,
    rx: crossbeam_channel::Receiver<Entry>,
    in_flight: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    mut stall: Option<Duration>,
) -> Result<Sink> {
    let start = Instant::now();
    loop {
        if let Some(d) = stall.filter(|_| start.elapsed() >= Duration::from_secs(1)) {
            tracing::warn!(ms = d.as_millis() as u64, "injected disk stall");
            std::thread::sleep(d);
            stall = None;
        }
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(e) => {
                sink.write_entry(&e)?;
                in_flight.fetch_sub(e.bytes(), std::sync::atomic::Ordering::Relaxed);
            }
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => return Ok(sink),
        }
        sink.flush_if_due()?;
    }
}
