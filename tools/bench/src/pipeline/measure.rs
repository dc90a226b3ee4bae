//! What a run measured: the tally of pairs, tracks, poses and commands seen, and the figures from it.

use anyhow::Result;
use messages::{ArmVelocityCommand, EllipseTrack, Pose3d, PoseStatus};
use profile::{LatencyProfile, LatencyReport, Span};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What one measurement found.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Measured {
    /// Pairs the source published after the warm-up.
    pub pairs: u64,
    pub sustained_hz: f64,
    pub latency: LatencyReport,
    /// Distribution points per span, for plots.
    pub curves: Vec<(String, Vec<(f64, f64)>)>,
    pub drops: Drops,
    pub zero_drops: bool,
    /// (process or thread, CPU % of one core).
    pub cpu: Vec<(String, f64)>,
    pub cpu_total_percent: f64,
    /// The machine's own scheduling stalls during the run: 1 ms sleeps of a probe
    /// thread that woke more than a pair period late (10 ms for `max`), and the worst.
    pub host_stalls: u64,
    pub host_worst_stall_ms: f64,
}

/// Sleeps 1 ms at a time until told to stop; counts wake-ups later than `limit`. A VM's
/// vCPU can be descheduled for tens of ms: such stalls, not the pipeline, explain drops
/// at low rates, so every measurement reports them.
pub(crate) struct StallProbe {
    stop: Arc<std::sync::atomic::AtomicBool>,
    handle: std::thread::JoinHandle<(u64, f64)>,
}

impl StallProbe {
    pub(crate) fn start(limit: Duration) -> Result<StallProbe> {
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let s = stop.clone();
        let handle = std::thread::Builder::new()
            .name("stall-probe".into())
            .spawn(move || {
                let (mut n, mut worst) = (0u64, Duration::ZERO);
                while !s.load(std::sync::atomic::Ordering::Relaxed) {
                    let t = Instant::now();
                    std::thread::sleep(Duration::from_millis(1));
                    let late = t.elapsed().saturating_sub(Duration::from_millis(1));
                    worst = worst.max(late);
                    if late > limit {
                        n += 1;
                    }
                }
                (n, worst.as_secs_f64() * 1e3)
            })?;
        Ok(StallProbe { stop, handle })
    }
    pub(crate) fn finish(self, m: &mut Measured) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Ok((n, w)) = self.handle.join() {
            m.host_stalls = n;
            m.host_worst_stall_ms = w;
        }
    }
}

pub(crate) fn stall_limit(rate: f64) -> Duration {
    if rate > 0.0 {
        Duration::from_secs_f64(1.0 / rate)
    } else {
        Duration::from_millis(10)
    }
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Drops {
    /// Per tracker (left/object, right/object, left/hand, right/hand): pairs it never
    /// reported (skipped because a newer frame was waiting, or lost in transport).
    pub tracker_skipped: [u64; 4],
    /// Per target: pairs without a pose.
    pub pose_missing: [u64; 2],
    /// Poses reported with one side missing (a track came too late to pair).
    pub pose_one_side: u64,
    /// Pairs the servo never stepped on (its status names the pair of every step;
    /// a step may rightly send no velocity command, e.g. while the hand is unseen).
    pub without_servo_step: u64,
}

impl Drops {
    pub(crate) fn total(&self) -> u64 {
        self.tracker_skipped.iter().sum::<u64>()
            + self.pose_missing.iter().sum::<u64>()
            + self.pose_one_side
            + self.without_servo_step
    }
}

/// Per-pair bookkeeping shared by the observer and the baseline's servo thread.
#[derive(Default)]
pub(crate) struct Tally {
    pairs: HashSet<u64>,
    first_pair: Option<u64>,
    pair_times: Vec<u64>,
    pub(crate) tracks: [HashSet<u64>; 4],
    poses: [HashSet<u64>; 2],
    one_side: u64,
    commanded: HashSet<u64>,
    pub(crate) stepped: HashSet<u64>,
    latency: LatencyProfile,
}

impl Tally {
    /// A tally whose pairs are numbered from `first` (a source of its own).
    pub(crate) fn from_first_pair(first: u64) -> Tally {
        Tally {
            first_pair: Some(first),
            ..Tally::default()
        }
    }
    pub(crate) fn counted(&self, seq: u64, warmup: u64) -> bool {
        self.first_pair.is_some_and(|f| seq >= f + warmup)
    }
    pub(crate) fn pair(&mut self, seq: u64, now: u64, warmup: u64) {
        self.first_pair.get_or_insert(seq);
        if self.counted(seq, warmup) {
            self.pairs.insert(seq);
            self.pair_times.push(now);
        }
    }
    pub(crate) fn track(&mut self, i: usize, t: &EllipseTrack, warmup: u64) {
        if self.counted(t.stamp.seq, warmup) {
            self.tracks[i].insert(t.stamp.seq);
        }
    }
    pub(crate) fn pose(&mut self, k: usize, p: &Pose3d, warmup: u64) {
        if self.counted(p.stamp.seq, warmup) {
            self.poses[k].insert(p.stamp.seq);
            if p.status == PoseStatus::MissingLeft.code()
                || p.status == PoseStatus::MissingRight.code()
            {
                self.one_side += 1;
            }
        }
    }
    pub(crate) fn command(&mut self, c: &ArmVelocityCommand, warmup: u64) {
        if self.counted(c.stamp.seq, warmup) && self.latency.record_command(c.stamp, &c.stages) {
            self.commanded.insert(c.stamp.seq);
        }
    }
    pub(crate) fn servo_step(&mut self, seq: u64, warmup: u64) {
        if self.counted(seq, warmup) {
            self.stepped.insert(seq);
        }
    }
    pub(crate) fn measured(&self) -> Measured {
        let missing =
            |s: &HashSet<u64>| self.pairs.iter().filter(|p| !s.contains(p)).count() as u64;
        let drops = Drops {
            tracker_skipped: [0, 1, 2, 3].map(|i| missing(&self.tracks[i])),
            pose_missing: [0, 1].map(|k| missing(&self.poses[k])),
            pose_one_side: self.one_side,
            without_servo_step: missing(&self.stepped),
        };
        let mut t = self.pair_times.clone();
        t.sort_unstable();
        let sustained_hz = match (t.first(), t.last()) {
            (Some(a), Some(b)) if b > a => (t.len() - 1) as f64 / ((b - a) as f64 * 1e-9),
            _ => 0.0,
        };
        Measured {
            pairs: self.pairs.len() as u64,
            sustained_hz,
            latency: self.latency.report(),
            curves: Span::ALL
                .iter()
                .map(|s| (s.name().to_string(), self.latency.curve(*s)))
                .collect(),
            zero_drops: drops.total() == 0 && !self.pairs.is_empty(),
            drops,
            cpu: Vec::new(),
            cpu_total_percent: 0.0,
            host_stalls: 0,
            host_worst_stall_ms: 0.0,
        }
    }
}
