//! `grasp bench pipeline`: the perception-to-command pipeline for a fixed number of
//! stereo pairs at a given rate, as separate processes under the supervisor (the
//! product) and, in the same invocation, as its baseline: the same stages (the
//! `stages` crate, the same tracker/reconstructor/servo code) on the same frames in one
//! process, threads passing data over crossbeam channels. The ratio of the two is the
//! measured cost of the process boundary.
//!
//! Sources: `replay` (a recording: bit-identical frames for both, the renderer's cost
//! out of the measure; no arm process, and the baseline's servo has no arm pose either)
//! or `sim` (the simulator renders in the loop with the arm and gaze processes; the
//! baseline renders the same scene through the same head with the hand held at the
//! arm's home pose).
//!
//! The observer process reads tracks and poses without being woken by them (quiet
//! subscribers), so measuring adds no wake-up to the pipeline's hops.
//!
//! Measured per pair from the stamps (capture → camera publish → tracker → reconstructor
//! → servo command), drops per stage against the pairs the source published, the
//! sustained pair rate, and CPU per process (baseline: per thread).

mod baseline;
mod measure;
mod observer;
mod processes;
mod report;

pub use observer::{ObserveArgs, observe};
pub use report::run;

use baseline::*;
use measure::*;
use processes::*;

use std::path::PathBuf;

/// Where the pairs come from.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// A recording: bit-identical frames for both sides, the renderer's cost out of
    /// the measure.
    Replay,
    /// The simulator renders in the loop.
    Sim,
}

impl Source {
    pub fn name(self) -> &'static str {
        match self {
            Source::Replay => "replay",
            Source::Sim => "sim",
        }
    }
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(clap::Args, Debug)]
pub struct PipelineArgs {
    /// Frame source: a recording (see --recording) or the simulator.
    #[arg(long, value_enum, default_value_t = Source::Replay)]
    pub source: Source,
    /// Recording for --source replay (make one with `grasp run config/record-sim.toml`).
    #[arg(long, default_value = "target/recordings/sim.mcap")]
    pub recording: PathBuf,
    /// Stereo pairs per measurement.
    #[arg(long, default_value_t = 300)]
    pub frames: u64,
    /// Pair rates (Hz) to measure, comma separated; `max` (replay only): each pair is
    /// sent when the servo has stepped on the previous one, so nothing can be dropped and
    /// the rate reached is the pipeline's zero-drop capacity.
    #[arg(long, value_delimiter = ',', default_value = "30")]
    pub rates: Vec<String>,
    /// Pairs at the start left out of the figures (acquisition, page faults).
    #[arg(long, default_value_t = 10)]
    pub warmup: u64,
    /// Measure each rate this many times, processes and baseline in turn, and report
    /// the ratio of their median p50s: on a shared host one run of either side can be
    /// off by a third, and alternating spreads slow drifts of the host's load over both.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=20))]
    pub rounds: u32,
    /// Skip the one-process baseline.
    #[arg(long)]
    pub no_baseline: bool,
    /// Leave the processes unpinned (default: pinned as in config/grasp.toml — source
    /// and right trackers on core 0; left trackers, reconstructor, servo on core 1). The
    /// baseline's threads are unpinned unless `--pin-baseline`.
    #[arg(long)]
    pub no_pin: bool,
    /// Pin the baseline's threads as the processes are pinned (source and right
    /// trackers on core 0; left trackers, reconstructor, servo on core 1), so that the
    /// two sides differ in the process boundary alone.
    #[arg(long, conflicts_with = "no_pin")]
    pub pin_baseline: bool,
    /// Run every pipeline process (and, in the baseline, every stage thread) under
    /// SCHED_FIFO at this priority (1..=99; needs CAP_SYS_NICE).
    #[arg(long)]
    pub rt_priority: Option<i32>,
    /// Hold a CPU wake-up latency request (µs) for the whole bench, both sides: no
    /// core enters an idle state slower to leave (0 = idle cores poll). Needs write
    /// access to /dev/cpu_dma_latency (root).
    #[arg(long, value_name = "US", value_parser = clap::value_parser!(u32).range(0..=2_000_000))]
    pub cpu_dma_latency: Option<u32>,
    /// The supervisor's `liveness_timeout_ms` for the processes' run (its default when
    /// absent); 0 turns heartbeats off, to measure what they cost.
    #[arg(long, value_name = "MS")]
    pub liveness_timeout_ms: Option<u64>,
    /// Folder of the stage configs (trackers.toml, reconstructor.toml, …).
    #[arg(long, default_value = "config")]
    pub config_dir: PathBuf,
    /// Write the figures as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the latency distributions (capture → command, both ways) as SVG here.
    #[arg(long)]
    pub svg: Option<PathBuf>,
}
