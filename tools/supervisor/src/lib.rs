//! `grasp run`: starts the processes of a run config, each in its own process group
//! and pinned to its core, forwards their logs, restarts crashed ones with backoff and
//! stops everything with a ladder:
//!
//! 1. cooperative stop — the `stereograsp/control` event; services leave their loop
//!    and clean up their iceoryx2 ports (`supervisor.stop_timeout_ms`, default 2 s);
//! 2. SIGTERM to each remaining process group (`supervisor.term_timeout_ms`, 2 s);
//! 3. SIGKILL to whatever is left.
//!
//! A child that hangs (alive, but its loop no longer turns) is found by its heartbeat
//! (`bus::health`): silent for `supervisor.liveness_timeout_ms` (default 3 s), it is
//! killed with SIGKILL and restarted like a crash. So is one that never beats within
//! `supervisor.startup_timeout_ms` (default 30 s) of its start: stuck before its loop.
//!
//! Every child is reaped (a zombie still looks alive to iceoryx2) before the dead
//! nodes' resources are removed. Children get SIGTERM from the kernel if the supervisor
//! itself dies (PR_SET_PDEATHSIG), and the next `grasp` command cleans what was left.

mod config;
mod domain;
mod liveness;
pub mod pmqos;
pub mod progress;
mod run;
mod spawn;
mod stop;
pub mod trace_merge;
mod usage;

pub use config::{
    Host, ProcessSpec, Restart, RunConfig, allowed_cores, load, load_for_this_host, parse,
};
pub use domain::{
    ECHO_NODE, HZ_NODE, PROFILE_NODE, SPEC_NODE, TOOL_NODES, TOPICS_NODE, clean_domain, is_node_of,
};
pub use run::{backoff, run};
pub use spawn::spawn_helper;
pub use stop::signal_channel;
pub use usage::{ProcessUsage, usage_table};

use liveness::*;
use run::*;
use spawn::*;
use stop::*;
use usage::*;

use std::process::ExitStatus;
use std::time::{Duration, Instant};

pub(crate) enum Event {
    Exited {
        idx: usize,
        generation: u64,
        status: ExitStatus,
        /// User + system CPU seconds of the whole process (wait4's rusage).
        cpu_s: f64,
    },
    /// One read of the health channel: the slots that beat since the read before, and
    /// a time every beat sent before which this read has seen.
    Health { covered: Instant, slots: Vec<usize> },
}

/// The heartbeat slot of process `idx`'s instance number `generation`: two per
/// process, alternating, so a beat the previous instance sent just before it died, read
/// only after the restart, is not credited to the new instance.
pub(crate) fn heartbeat_slot(idx: usize, generation: u64) -> usize {
    2 * idx + (generation % 2) as usize
}

#[derive(Debug)]
pub(crate) enum State {
    Running {
        pid: i32,
        generation: u64,
        since: Instant,
    },
    Waiting {
        until: Instant,
    },
    Exited,
    Failed,
}

pub(crate) struct Proc {
    spec: ProcessSpec,
    state: State,
    restarts: u32,
    generation: u64,
    usage: profile::cpu::CpuUsage,
    /// Exits with a failure status while the run went on (not during the stop).
    failed_exits: u32,
    /// The running instance's last heartbeat; None until its loop first beats (until
    /// then it is judged on its start-up timeout instead).
    last_beat: Option<Instant>,
    /// The running instance was killed for silence; its exit says so.
    killed_hung: bool,
    /// Instances killed for silence over the run.
    hung_kills: u32,
}

/// What `run` leaves: how it ended and what each process used.
pub struct Outcome {
    pub ending: Ending,
    pub usage: Vec<ProcessUsage>,
}

/// How the run ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ending {
    Signal(i32),
    Timer,
    Finished { name: String, success: bool },
    GaveUp { name: String },
}

impl Ending {
    pub fn success(&self) -> bool {
        match self {
            Ending::Signal(_) | Ending::Timer => true,
            Ending::Finished { success, .. } => *success,
            Ending::GaveUp { .. } => false,
        }
    }
}

/// A process that ran stably this long gets its restart budget back.
pub(crate) const STABLE_AFTER: Duration = Duration::from_secs(30);

pub fn log(msg: impl std::fmt::Display) {
    progress::print(&format!("[grasp] {msg}"), true);
}

#[cfg(test)]
mod tests;
