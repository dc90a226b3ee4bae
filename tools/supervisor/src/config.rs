//! The run config of `grasp run`: TOML parsed into a raw struct, then validated into a
//! typed [`RunConfig`] before anything starts. Every error names the file and the key.

use anyhow::{Context, Result, bail};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRun {
    #[serde(default)]
    bus: RawBus,
    #[serde(default)]
    supervisor: RawSupervisor,
    #[serde(default)]
    process: Vec<RawProcess>,
    /// `{name}` placeholders in process args and their defaults (`grasp run --var`).
    #[serde(default)]
    vars: std::collections::BTreeMap<String, String>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawBus {
    iceoryx_config: Option<String>,
    prefix: Option<String>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawSupervisor {
    stop_timeout_ms: Option<u64>,
    term_timeout_ms: Option<u64>,
    run_for_s: Option<f64>,
    cpu_dma_latency_us: Option<i64>,
    liveness_timeout_ms: Option<i64>,
    startup_timeout_ms: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawProcess {
    name: String,
    binary: String,
    #[serde(default)]
    args: Vec<String>,
    core: Option<i64>,
    rt_priority: Option<i64>,
    restart: Option<String>,
    max_restarts: Option<u32>,
    startup_timeout_ms: Option<i64>,
    backoff_ms: Option<u64>,
    backoff_max_ms: Option<u64>,
    #[serde(default)]
    ends_run: bool,
}

/// When a process that exited is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Restart {
    Never,
    OnFailure,
    Always,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ProcessSpec {
    pub name: String,
    pub binary: PathBuf,
    pub args: Vec<String>,
    pub core: Option<usize>,
    /// SCHED_FIFO priority (1..=99): the process preempts ordinary work the moment its
    /// input arrives. Needs CAP_SYS_NICE (root, or an rtprio limit); refused at start
    /// otherwise, naming the process.
    pub rt_priority: Option<i32>,
    pub restart: Restart,
    pub max_restarts: u32,
    pub backoff: Duration,
    pub backoff_max: Duration,
    /// The run ends (everything is stopped) when this process exits on its own.
    pub ends_run: bool,
    /// An instance that has sent no heartbeat this long after it was started is taken
    /// for stuck in its start-up: killed and restarted like a crash. None: its start is
    /// not judged. Only with heartbeats on (`liveness_timeout`).
    pub startup_timeout: Option<Duration>,
    /// The key that set `startup_timeout`, for the log line of a kill.
    pub startup_key: String,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RunConfig {
    pub file: PathBuf,
    pub iceoryx_config: Option<PathBuf>,
    pub prefix: String,
    /// Time the services get to stop after the cooperative stop event.
    pub stop_timeout: Duration,
    /// Time after SIGTERM before SIGKILL.
    pub term_timeout: Duration,
    pub run_for: Option<Duration>,
    /// Held for the run: no CPU enters an idle state slower to leave than this (µs).
    /// See `pmqos` for why and what it costs.
    pub cpu_dma_latency_us: Option<u32>,
    /// A child whose loop sent no heartbeat for this long is taken for hung: killed and
    /// restarted like a crash (`bus::health`). None: never (`liveness_timeout_ms = 0`,
    /// for a debugger that stops processes at breakpoints).
    pub liveness_timeout: Option<Duration>,
    pub processes: Vec<ProcessSpec>,
    /// Defaults of the `{name}` placeholders in process args.
    pub vars: std::collections::BTreeMap<String, String>,
    /// With `grasp run --trace`: the folder where each child writes its trace file.
    pub trace_dir: Option<PathBuf>,
}

impl RunConfig {
    /// `grasp run --liveness-timeout-ms`: the same rules as the config key (0 = off,
    /// for a debugger that holds processes at breakpoints, without editing the config).
    pub fn set_liveness_timeout_ms(&mut self, v: i64) -> Result<()> {
        self.liveness_timeout = liveness(v, "--liveness-timeout-ms")?;
        self.check_slots("--liveness-timeout-ms")
    }

    /// Two heartbeat slots per process (see `bus::health::MAX_SLOTS`).
    fn check_slots(&self, what: &str) -> Result<()> {
        if self.liveness_timeout.is_some() && self.processes.len() > bus::health::MAX_SLOTS / 2 {
            bail!(
                "{}: {} [[process]] entries, but the health channel has slots for {} ({what} = 0 runs them without liveness checks)",
                self.file.display(),
                self.processes.len(),
                bus::health::MAX_SLOTS / 2
            );
        }
        Ok(())
    }

    /// Replaces `{name}` in every process argument: `summary` and the config's `[vars]`,
    /// the latter overridden by `overrides` ("name=value"). An override naming no
    /// declared variable, or a placeholder left unfilled, is an error naming it.
    pub fn substitute(&mut self, summary: &str, overrides: &[String]) -> Result<()> {
        let file = self.file.display().to_string();
        let mut vars = self.vars.clone();
        for o in overrides {
            let Some((k, v)) = o.split_once('=') else {
                bail!("--var {o:?}: expected NAME=VALUE");
            };
            if !vars.contains_key(k) {
                let known: Vec<&str> = vars.keys().map(|k| k.as_str()).collect();
                bail!(
                    "--var {k}: {file} declares no such variable in [vars] (it has: {})",
                    if known.is_empty() {
                        "none".into()
                    } else {
                        known.join(", ")
                    }
                );
            }
            vars.insert(k.to_string(), v.to_string());
        }
        vars.insert("summary".into(), summary.to_string());
        for p in &mut self.processes {
            for a in &mut p.args {
                for (k, v) in &vars {
                    *a = a.replace(&format!("{{{k}}}"), v);
                }
                // Every `{identifier}` left is an error, wherever it came from.
                let mut rest = a.as_str();
                while let Some(open) = rest.find('{') {
                    let tail = &rest[open + 1..];
                    let Some(close) = tail.find('}') else { break };
                    let name = &tail[..close];
                    if !name.is_empty()
                        && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                    {
                        bail!(
                            "{file}: process {:?} argument {a:?} uses {{{name}}}, which is neither `summary` nor in [vars] (nor filled by a --var value)",
                            p.name
                        );
                    }
                    rest = &tail[close + 1..];
                }
            }
        }
        Ok(())
    }
}

pub const DEFAULT_PREFIX: &str = "stereograsp_";

/// What validation needs to know about the machine and the file system, passed in so
/// the rules can be tested without depending on the host.
pub struct Host<'a> {
    /// The cores this process may run on (its affinity mask): a child pinned
    /// elsewhere would fail to start.
    pub cores: Vec<usize>,
    /// Directories searched for a binary named without a path (the directory of the
    /// `grasp` executable first, so a workspace build finds its siblings).
    pub search_dirs: &'a [PathBuf],
}

/// [`load`] on this machine, binaries looked up beside the running `grasp` first.
pub fn load_for_this_host(path: &Path) -> Result<RunConfig> {
    let exe_dir = std::env::current_exe()?
        .parent()
        .map(|p| p.to_path_buf())
        .unwrap_or_default();
    let dirs = [exe_dir];
    let host = Host {
        cores: allowed_cores(),
        search_dirs: &dirs,
    };
    load(path, &host)
}

pub fn load(path: &Path, host: &Host<'_>) -> Result<RunConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read run config {}", path.display()))?;
    parse(&text, path, host)
}

pub fn parse(text: &str, path: &Path, host: &Host<'_>) -> Result<RunConfig> {
    let file = path.display();
    let raw: RawRun = toml::from_str(text).map_err(|e| anyhow::anyhow!("{file}: {e}"))?;
    let base = path.parent().unwrap_or_else(|| Path::new("."));

    let iceoryx_config = match raw.bus.iceoryx_config {
        Some(p) => {
            let p = resolve_relative(base, &p);
            if !p.is_file() {
                bail!(
                    "{file}: bus.iceoryx_config = {:?}: no such file",
                    p.display()
                );
            }
            Some(p)
        }
        None => None,
    };
    let prefix = raw.bus.prefix.unwrap_or_else(|| DEFAULT_PREFIX.to_string());
    bus::validate_prefix(&prefix).map_err(|e| anyhow::anyhow!("{file}: bus.prefix: {e}"))?;

    let ms = |v: Option<u64>, d: u64| Duration::from_millis(v.unwrap_or(d));
    let run_for = match raw.supervisor.run_for_s {
        None => None,
        Some(s) if s.is_finite() && s > 0.0 => Some(Duration::from_secs_f64(s)),
        Some(0.0) => None,
        Some(s) => bail!(
            "{file}: supervisor.run_for_s = {s}: must be a positive number of seconds (0 = until stopped)"
        ),
    };

    let cpu_dma_latency_us = match raw.supervisor.cpu_dma_latency_us {
        None => None,
        Some(v) if (0..=MAX_CPU_LATENCY_US).contains(&v) => Some(v as u32),
        Some(v) => bail!(
            "{file}: supervisor.cpu_dma_latency_us = {v}: must be 0..={MAX_CPU_LATENCY_US} µs (0 = cores never sleep deeper than polling)"
        ),
    };

    let liveness_timeout = match raw.supervisor.liveness_timeout_ms {
        None => Some(Duration::from_millis(DEFAULT_LIVENESS_MS)),
        Some(v) => liveness(v, &format!("{file}: supervisor.liveness_timeout_ms"))?,
    };
    let startup_default = match raw.supervisor.startup_timeout_ms {
        None => Some(Duration::from_millis(DEFAULT_STARTUP_MS)),
        Some(v) => startup(v, &format!("{file}: supervisor.startup_timeout_ms"))?,
    };

    if raw.process.is_empty() {
        bail!("{file}: no [[process]] entries: nothing to run");
    }
    let mut processes = Vec::with_capacity(raw.process.len());
    for (i, p) in raw.process.into_iter().enumerate() {
        let spec = process(
            i,
            p,
            &file.to_string(),
            base,
            host,
            startup_default,
            &processes,
        )?;
        processes.push(spec);
    }
    let cfg = RunConfig {
        file: path.to_path_buf(),
        iceoryx_config,
        prefix,
        stop_timeout: ms(raw.supervisor.stop_timeout_ms, 2000),
        term_timeout: ms(raw.supervisor.term_timeout_ms, 2000),
        run_for,
        cpu_dma_latency_us,
        liveness_timeout,
        processes,
        vars: raw.vars,
        trace_dir: None,
    };
    cfg.check_slots("supervisor.liveness_timeout_ms")?;
    Ok(cfg)
}

/// `[[process]]` number `i` of `file`, checked: its name unique among `earlier`, its
/// binary found, its core one this process may run on.
fn process(
    i: usize,
    p: RawProcess,
    file: &str,
    base: &Path,
    host: &Host<'_>,
    startup_default: Option<Duration>,
    earlier: &[ProcessSpec],
) -> Result<ProcessSpec> {
    let ms = |v: Option<u64>, d: u64| Duration::from_millis(v.unwrap_or(d));
    let key = |k: &str| format!("{file}: process[{i}].{k}");
    if p.name.is_empty()
        || !p
            .name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        bail!(
            "{} = {:?}: use letters, digits, '-' and '_'",
            key("name"),
            p.name
        );
    }
    if earlier.iter().any(|q: &ProcessSpec| q.name == p.name) {
        bail!(
            "{} = {:?}: another process has this name",
            key("name"),
            p.name
        );
    }
    let binary = resolve_binary(base, &p.binary, host.search_dirs).ok_or_else(|| {
        anyhow::anyhow!(
            "{} = {:?}: no such executable (searched {}{})",
            key("binary"),
            p.binary,
            host.search_dirs
                .iter()
                .map(|d| d.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            if p.binary.contains('/') {
                ""
            } else {
                " and PATH"
            }
        )
    })?;
    let core = match p.core {
        None => None,
        Some(c) if c >= 0 && host.cores.contains(&(c as usize)) => Some(c as usize),
        Some(c) => bail!(
            "{} = {c}: this process may run on cores {:?} only (its CPU affinity)",
            key("core"),
            host.cores
        ),
    };
    let rt_priority = match p.rt_priority {
        None => None,
        Some(v @ 1..=99) => Some(v as i32),
        Some(v) => bail!(
            "{} = {v}: SCHED_FIFO priorities are 1..=99",
            key("rt_priority")
        ),
    };
    let restart = match p.restart.as_deref() {
        None | Some("on-failure") => Restart::OnFailure,
        Some("never") => Restart::Never,
        Some("always") => Restart::Always,
        Some(other) => bail!(
            "{} = {other:?}: expected \"never\", \"on-failure\" or \"always\"",
            key("restart")
        ),
    };
    let backoff = ms(p.backoff_ms, 200);
    let backoff_max = ms(p.backoff_max_ms, 5000);
    if backoff.is_zero() || backoff_max < backoff {
        bail!(
            "{}: backoff_ms ({}) must be > 0 and <= backoff_max_ms ({})",
            key("backoff_ms"),
            backoff.as_millis(),
            backoff_max.as_millis()
        );
    }
    let (startup_timeout, startup_key) = match p.startup_timeout_ms {
        Some(v) => (
            startup(v, &key("startup_timeout_ms"))?,
            format!("process[{i}].startup_timeout_ms"),
        ),
        None => (startup_default, "supervisor.startup_timeout_ms".to_string()),
    };
    Ok(ProcessSpec {
        startup_timeout,
        startup_key,
        rt_priority,
        name: p.name,
        binary,
        args: p.args,
        core,
        restart,
        max_restarts: p.max_restarts.unwrap_or(5),
        backoff,
        backoff_max,
        ends_run: p.ends_run,
    })
}

/// A liveness timeout of `v` ms, as `what` (the key or flag that set it) gave it: 0 is
/// off, else at least four heartbeats.
fn liveness(v: i64, what: &str) -> Result<Option<Duration>> {
    let min = 4 * bus::health::HEARTBEAT_EVERY.as_millis() as i64;
    match v {
        0 => Ok(None),
        v if (min..=MAX_LIVENESS_MS).contains(&v) => Ok(Some(Duration::from_millis(v as u64))),
        v => bail!(
            "{what} = {v}: must be 0 (off) or {min}..={MAX_LIVENESS_MS} ms (at least four heartbeats of {} ms)",
            bus::health::HEARTBEAT_EVERY.as_millis()
        ),
    }
}

/// A start-up timeout of `v` ms, as `what` gave it: 0 is off.
fn startup(v: i64, what: &str) -> Result<Option<Duration>> {
    match v {
        0 => Ok(None),
        v if (MIN_STARTUP_MS..=MAX_LIVENESS_MS).contains(&v) => {
            Ok(Some(Duration::from_millis(v as u64)))
        }
        v => bail!(
            "{what} = {v}: must be 0 (off) or {MIN_STARTUP_MS}..={MAX_LIVENESS_MS} ms (the time from a process's start to its first heartbeat)"
        ),
    }
}

/// Long enough for every start-up here — a debug build loading the CAMSHIFT models, the
/// replay decoding a recording of several hundred MB, a camera scene loaded — with a
/// wide margin on a loaded 2-core machine; short enough that a stage stuck before its
/// loop (a device that never opens, a deadlock in its set-up) is retried within the
/// minute instead of holding the run for good.
const DEFAULT_STARTUP_MS: u64 = 30_000;
const MIN_STARTUP_MS: i64 = 1000;

/// Twelve missed heartbeats: well above this VM's longest stalls (~0.1 s) and a debug
/// build's slowest step, short enough that a hung stage is back within seconds.
const DEFAULT_LIVENESS_MS: u64 = 3000;
const MAX_LIVENESS_MS: i64 = 3_600_000;

/// The kernel's own ceiling for a PM QoS CPU latency request is 2000 s; a request over
/// a few seconds is surely a unit mistake.
const MAX_CPU_LATENCY_US: i64 = 2_000_000;

fn resolve_relative(base: &Path, p: &str) -> PathBuf {
    let p = Path::new(p);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

fn is_executable(p: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    p.metadata()
        .map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        .unwrap_or(false)
}

/// A name with a '/' is a path relative to the config file; a bare name is looked up
/// beside the `grasp` executable, then on PATH.
fn resolve_binary(base: &Path, name: &str, search_dirs: &[PathBuf]) -> Option<PathBuf> {
    if name.is_empty() {
        return None;
    }
    if name.contains('/') {
        let p = resolve_relative(base, name);
        return is_executable(&p).then_some(p);
    }
    let path_dirs = std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .unwrap_or_default();
    search_dirs
        .iter()
        .chain(path_dirs.iter())
        .map(|d| d.join(name))
        .find(|p| is_executable(p))
}

/// The cores this process may run on: its affinity mask (what `taskset`, a cgroup's
/// cpuset or a container leaves it), not every online CPU. Where the mask cannot be
/// read (more CPUs than a `cpu_set_t` holds), every CPU up to the available count.
pub fn allowed_cores() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is an empty set for sched_getaffinity to fill; pid 0
    // is the calling thread.
    let mask = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        (libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0).then(
            || {
                (0..libc::CPU_SETSIZE as usize)
                    .filter(|&c| libc::CPU_ISSET(c, &set))
                    .collect::<Vec<_>>()
            },
        )
    };
    mask.filter(|m| !m.is_empty()).unwrap_or_else(|| {
        (0..std::thread::available_parallelism().map_or(1, |n| n.get())).collect()
    })
}

#[cfg(test)]
mod tests;
