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

use crate::config::{ProcessSpec, Restart, RunConfig};
use anyhow::{Context, Result};
use crossbeam_channel::{Receiver, Sender, select};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

enum Event {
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
fn heartbeat_slot(idx: usize, generation: u64) -> usize {
    2 * idx + (generation % 2) as usize
}

#[derive(Debug)]
enum State {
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

struct Proc {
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

/// Why a running child is taken for stuck, and for how long it had been silent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Silence {
    /// It beat, then stopped for longer than the liveness timeout.
    Hung(Duration),
    /// It never beat, for longer than its start-up timeout after it was started.
    NeverStarted(Duration),
}

/// Judges a running child at the health reader's last read (`read_at`). Silence is
/// counted up to the last read, not up to now, so a supervisor that was itself stopped
/// (Ctrl-Z on `grasp run`) or starved does not take the beats it has not read yet for
/// silence. Until its first beat a child is judged on `startup` from its start
/// (`since`) instead: loading models and opening devices take longer than one loop
/// turn, and a child stuck there would otherwise never be judged.
fn silence(
    last_beat: Option<Instant>,
    since: Instant,
    read_at: Instant,
    limit: Duration,
    startup: Option<Duration>,
) -> Option<Silence> {
    match last_beat {
        Some(b) => {
            let silent = read_at.saturating_duration_since(b);
            (silent > limit).then_some(Silence::Hung(silent))
        }
        None => {
            let waited = read_at.saturating_duration_since(since);
            (waited > startup?).then_some(Silence::NeverStarted(waited))
        }
    }
}

/// CPU time of one configured process over the run (all its restarts), and the cores
/// it was seen running on (sampled from /proc every second).
#[derive(Debug, Clone, serde::Serialize)]
pub struct ProcessUsage {
    pub name: String,
    pub pinned_core: Option<usize>,
    pub starts: u64,
    pub cpu_s: f64,
    pub wall_s: f64,
    pub cpu_percent: f64,
    pub cores_seen: std::collections::BTreeMap<String, u64>,
    /// Exits with a failure status during the run (crashes, errors; hung kills too).
    pub failed_exits: u32,
    /// Instances killed because their heartbeat stopped (`liveness_timeout_ms`).
    pub hung_kills: u32,
}

/// What `run` leaves: how it ended and what each process used.
pub struct Outcome {
    pub ending: Ending,
    pub usage: Vec<ProcessUsage>,
}

/// Seconds between the /proc samples of where each child runs.
const SAMPLE_EVERY: Duration = Duration::from_secs(1);

fn sample_cores(procs: &mut [Proc]) {
    for p in procs.iter_mut() {
        if let State::Running { pid, .. } = p.state
            && let Ok(text) = std::fs::read_to_string(format!("/proc/{pid}/stat"))
            && let Ok(st) = profile::ProcStat::parse(&text)
        {
            p.usage.see_core(st.processor);
        }
    }
}

/// Books a reaped instance's CPU and wall time on its process.
fn account(p: &mut Proc, since: Instant, cpu_s: f64) {
    p.usage.cpu_s += cpu_s;
    p.usage.wall_s += since.elapsed().as_secs_f64();
}

pub fn usage_table(usage: &[ProcessUsage]) -> String {
    let mut out = format!(
        "{:<22} {:>6} {:>6} {:>5} {:>9} {:>7}  {}\n",
        "process", "pinned", "starts", "hung", "cpu s", "cpu %", "cores seen (samples)"
    );
    for u in usage {
        let cores: Vec<String> = u
            .cores_seen
            .iter()
            .map(|(c, n)| format!("{c}:{n}"))
            .collect();
        out.push_str(&format!(
            "{:<22} {:>6} {:>6} {:>5} {:>9.3} {:>7.1}  {}\n",
            u.name,
            u.pinned_core
                .map(|c| c.to_string())
                .unwrap_or_else(|| "-".into()),
            u.starts,
            u.hung_kills,
            u.cpu_s,
            u.cpu_percent,
            cores.join(" ")
        ));
    }
    out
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
const STABLE_AFTER: Duration = Duration::from_secs(30);

pub fn log(msg: impl std::fmt::Display) {
    let mut e = std::io::stderr().lock();
    let _ = writeln!(e, "[grasp] {msg}");
}

pub fn run(cfg: &RunConfig) -> Result<Outcome> {
    let opts = bus::BusOptions {
        config_file: cfg.iceoryx_config.clone(),
        prefix: Some(cfg.prefix.clone()),
        ..Default::default()
    };
    // Before anything starts: a refused request ends the run with nothing running.
    let _latency = match cfg.cpu_dma_latency_us {
        Some(us) => {
            let r = crate::pmqos::hold(us).with_context(|| {
                format!(
                    "{}: supervisor.cpu_dma_latency_us = {us}",
                    cfg.file.display()
                )
            })?;
            log(format!(
                "holding CPU wake-up latency at {} µs for the run",
                r.us
            ));
            Some(r)
        }
        None => None,
    };
    let icfg = bus::load_config(&opts)?;
    crate::tools::clean_domain(&icfg, true)?;

    let signals = signal_channel()?;
    let (tx, rx) = crossbeam_channel::unbounded::<Event>();
    let supervisor_bus = bus::Bus::with_config_no_signals(&icfg, "grasp-supervisor")
        .context("cannot join the bus")?;
    let control = supervisor_bus.control_notifier()?;

    let mut procs: Vec<Proc> = cfg
        .processes
        .iter()
        .map(|spec| Proc {
            spec: spec.clone(),
            state: State::Waiting {
                until: Instant::now(),
            },
            restarts: 0,
            generation: 0,
            usage: Default::default(),
            failed_exits: 0,
            last_beat: None,
            killed_hung: false,
            hung_kills: 0,
        })
        .collect();
    let health = match cfg.liveness_timeout {
        Some(_) => Some(watch_health(&icfg, tx.clone())?),
        None => None,
    };
    let bus_args = opts.to_args();
    let started = Instant::now();
    let mut ending: Option<Ending> = None;
    let mut next_sample = Instant::now() + SAMPLE_EVERY;
    let mut last_health_read: Option<Instant> = None;

    while ending.is_none() {
        if Instant::now() >= next_sample {
            sample_cores(&mut procs);
            next_sample = Instant::now() + SAMPLE_EVERY;
        }
        let now = Instant::now();
        for idx in 0..procs.len() {
            if let State::Waiting { until } = procs[idx].state
                && until <= now
            {
                if procs[idx].generation > 0 {
                    // The previous instance is reaped; free its ports (a publisher slot
                    // held by a SIGKILLed camera would refuse the new one) before it
                    // starts again.
                    if let Err(e) = bus::cleanup_dead_nodes(&icfg) {
                        log(format!("dead-node cleanup failed: {e}"));
                    }
                }
                if let Err(e) = spawn(
                    &mut procs[idx],
                    idx,
                    &bus_args,
                    health.is_some(),
                    cfg.trace_dir.as_deref(),
                    &tx,
                ) {
                    // A failed start (binary being replaced, EAGAIN under load) counts
                    // like a crash: retried with backoff, not fatal for the whole run.
                    log(format!("{e:#}"));
                    if let Some(end) = schedule_restart(&mut procs[idx]) {
                        ending = Some(end);
                    }
                }
            }
        }
        // Judged at each of the health reader's reads (about ten a second): its
        // events wake this loop, so liveness needs no deadline of its own here.
        if let (Some(limit), Some(read_at)) = (cfg.liveness_timeout, last_health_read) {
            kill_hung(&mut procs, limit, read_at, cfg);
        }
        let mut next = cfg.run_for.map(|d| started + d);
        for p in &procs {
            if let State::Waiting { until } = p.state {
                next = Some(next.map_or(until, |n: Instant| n.min(until)));
            }
        }
        let next = Some(next.map_or(next_sample, |n: Instant| n.min(next_sample)));
        let timeout = next.map_or(Duration::from_secs(3600), |n| {
            n.saturating_duration_since(Instant::now())
        });
        select! {
            recv(signals) -> sig => {
                let sig = sig.unwrap_or(libc::SIGTERM);
                log(format!("received signal {sig}: stopping"));
                ending = Some(Ending::Signal(sig));
            }
            recv(rx) -> ev => match ev {
                Ok(Event::Exited { idx, generation, status, cpu_s }) => {
                    ending = on_exit(&mut procs[idx], generation, status, cpu_s);
                }
                Ok(Event::Health { covered, slots }) => {
                    let now = Instant::now();
                    for slot in slots {
                        if let Some(p) = procs.get_mut(slot / 2)
                            && let State::Running { generation, .. } = p.state
                            && heartbeat_slot(slot / 2, generation) == slot
                        {
                            p.last_beat = Some(now);
                        }
                    }
                    last_health_read = Some(covered);
                }
                Err(_) => {}
            },
            default(timeout) => {
                if let Some(d) = cfg.run_for && started.elapsed() >= d {
                    log(format!("run_for_s = {:.1} reached: stopping", d.as_secs_f64()));
                    ending = Some(Ending::Timer);
                }
            }
        }
    }

    sample_cores(&mut procs);
    stop_all(cfg, &mut procs, &control, &rx);
    drop(health);
    drop(control);
    drop(supervisor_bus);
    crate::tools::clean_domain(&icfg, false)?;
    let ending = ending.unwrap_or(Ending::Timer);
    log(format!("run ended: {ending:?}"));
    let usage = procs
        .iter()
        .map(|p| ProcessUsage {
            name: p.spec.name.clone(),
            pinned_core: p.spec.core,
            starts: p.generation,
            cpu_s: p.usage.cpu_s,
            wall_s: p.usage.wall_s,
            cpu_percent: p.usage.percent(),
            cores_seen: p.usage.cores_seen.clone(),
            failed_exits: p.failed_exits,
            hung_kills: p.hung_kills,
        })
        .collect();
    Ok(Outcome { ending, usage })
}

fn on_exit(p: &mut Proc, generation: u64, status: ExitStatus, cpu_s: f64) -> Option<Ending> {
    let since = match p.state {
        State::Running {
            generation: g,
            since,
            ..
        } if g == generation => since,
        _ => return None,
    };
    account(p, since, cpu_s);
    let success = status.success();
    if !success {
        p.failed_exits += 1;
    }
    let hung = std::mem::take(&mut p.killed_hung);
    log(format!(
        "{} exited ({}{})",
        p.spec.name,
        describe(status),
        if hung { ", killed as hung" } else { "" }
    ));
    if p.spec.ends_run && (success || p.spec.restart == Restart::Never) {
        p.state = State::Exited;
        return Some(Ending::Finished {
            name: p.spec.name.clone(),
            success,
        });
    }
    let again = match p.spec.restart {
        Restart::Never => false,
        Restart::OnFailure => !success,
        Restart::Always => true,
    };
    if !again {
        p.state = State::Exited;
        return None;
    }
    if since.elapsed() >= STABLE_AFTER {
        p.restarts = 0;
    }
    schedule_restart(p)
}

/// Puts a process that stopped (or failed to start) back in line after its backoff, or
/// gives up on it after `max_restarts` consecutive failures.
fn schedule_restart(p: &mut Proc) -> Option<Ending> {
    if p.restarts >= p.spec.max_restarts {
        log(format!(
            "{} failed {} times in a row: giving up and stopping the run",
            p.spec.name,
            p.restarts + 1
        ));
        p.state = State::Failed;
        return Some(Ending::GaveUp {
            name: p.spec.name.clone(),
        });
    }
    let delay = backoff(&p.spec, p.restarts);
    p.restarts += 1;
    log(format!(
        "restarting {} in {} ms (restart {} of {})",
        p.spec.name,
        delay.as_millis(),
        p.restarts,
        p.spec.max_restarts
    ));
    p.state = State::Waiting {
        until: Instant::now() + delay,
    };
    None
}

/// Exponential backoff from `backoff_ms`, doubling per consecutive restart, capped.
pub fn backoff(spec: &ProcessSpec, restarts: u32) -> Duration {
    let factor = 1u32 << restarts.min(16);
    (spec.backoff * factor).min(spec.backoff_max)
}

fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => "unknown status".into(),
    }
}

/// SIGKILLs every running child that has been silent longer than `limit`; its exit
/// then goes the way of a crash (restart with backoff, or the run's end).
fn kill_hung(procs: &mut [Proc], limit: Duration, read_at: Instant, cfg: &RunConfig) {
    for p in procs.iter_mut() {
        let State::Running { pid, since, .. } = p.state else {
            continue;
        };
        if p.killed_hung {
            continue;
        }
        let verdict = silence(p.last_beat, since, read_at, limit, p.spec.startup_timeout);
        if let Some(v) = verdict {
            log(match v {
                Silence::Hung(silent) => format!(
                    "{} (pid {pid}) is hung: no heartbeat for {} ms ({}: supervisor.liveness_timeout_ms = {}; 0 turns the check off): killing it",
                    p.spec.name,
                    silent.as_millis(),
                    cfg.file.display(),
                    limit.as_millis()
                ),
                Silence::NeverStarted(waited) => format!(
                    "{} (pid {pid}) is stuck starting: no heartbeat {} ms after it was started ({}: {} = {}; 0 turns the check off): killing it",
                    p.spec.name,
                    waited.as_millis(),
                    cfg.file.display(),
                    p.spec.startup_key,
                    p.spec.startup_timeout.map_or(0, |d| d.as_millis())
                ),
            });
            // SAFETY: kill(2) on the child's own process group (process_group(0)).
            unsafe {
                libc::kill(-pid, libc::SIGKILL);
            }
            p.killed_hung = true;
            p.hung_kills += 1;
        }
    }
}

/// The heartbeats of the children, read by a thread of their own into the main loop's
/// channel; the thread ends when this is dropped.
struct HealthWatch {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for HealthWatch {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// How long the health thread lets beats gather before it reads them: a read covers
/// every slot that beat meanwhile and reaches the main loop as one event, so the
/// supervisor wakes at most ~10 times a second however many children beat.
const HEALTH_BATCH: Duration = Duration::from_millis(100);

fn watch_health(icfg: &bus::Domain, tx: Sender<Event>) -> Result<HealthWatch> {
    let (ready_tx, ready_rx) = crossbeam_channel::bounded::<Result<(), bus::BusError>>(1);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stopped = stop.clone();
    let icfg = icfg.clone();
    let thread = std::thread::Builder::new()
        .name("health".into())
        .spawn(move || {
            // The node lives on this thread: iceoryx2's ipc ports stay where they
            // were made.
            let opened = bus::Bus::with_config_no_signals(&icfg, "grasp-health").and_then(|b| {
                let l = bus::health::HealthListener::create(&b)?;
                Ok((b, l))
            });
            let (_bus, listener) = match opened {
                Ok(x) => {
                    let _ = ready_tx.send(Ok(()));
                    x
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return;
                }
            };
            let mut failures = 0u32;
            while !stopped.load(std::sync::atomic::Ordering::Relaxed) {
                // Every beat sent before `covered` is pending now, so this read sees
                // it. The time after the read would not do: stopped between the read
                // and the clock, it would vouch for beats it never saw.
                let covered = Instant::now();
                let mut slots = Vec::new();
                match listener.wait(HEALTH_BATCH, |slot| slots.push(slot)) {
                    Ok(true) => {
                        let _ = tx.send(Event::Health { covered, slots });
                    }
                    // Cut short by a signal before it read: it vouches for nothing,
                    // so no child is judged on it.
                    Ok(false) => {}
                    // Nor on a failed read: children are judged only on reads that
                    // happened, so a broken listener kills no one (it also finds
                    // no hung child, which the log says).
                    Err(e) => {
                        failures += 1;
                        if failures.is_power_of_two() {
                            log(format!(
                                "reading heartbeats failed ({failures} times), hung children go unnoticed meanwhile: {e}"
                            ));
                        }
                    }
                }
                std::thread::sleep(HEALTH_BATCH);
            }
        })
        .context("cannot start the heartbeat reader")?;
    let watch = HealthWatch {
        stop,
        thread: Some(thread),
    };
    match ready_rx.recv() {
        Ok(Ok(())) => Ok(watch),
        Ok(Err(e)) => Err(anyhow::Error::new(e).context("cannot listen for heartbeats")),
        Err(_) => Err(anyhow::anyhow!(
            "the heartbeat reader ended before it listened"
        )),
    }
}

fn spawn(
    p: &mut Proc,
    idx: usize,
    bus_args: &[String],
    heartbeat: bool,
    trace_dir: Option<&std::path::Path>,
    tx: &Sender<Event>,
) -> Result<()> {
    p.last_beat = None;
    p.killed_hung = false;
    let spec = &p.spec;
    let mut cmd = Command::new(&spec.binary);
    cmd.args(&spec.args).args(bus_args);
    if heartbeat {
        // The instance about to start is number generation + 1.
        cmd.arg("--heartbeat-slot")
            .arg(heartbeat_slot(idx, p.generation + 1).to_string());
    }
    if let Some(dir) = trace_dir {
        // One file per instance: a restarted process must not truncate its
        // predecessor's trace.
        let file = match p.generation {
            0 => format!("{}.trace.json", spec.name),
            g => format!("{}~{}.trace.json", spec.name, g + 1),
        };
        cmd.arg("--trace").arg(dir.join(file));
    }
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        // Own process group: a Ctrl-C in the terminal reaches only the supervisor,
        // which then runs the stop ladder instead of every child dying at once.
        .process_group(0);
    let core = spec.core;
    let rt = spec.rt_priority;
    // SAFETY: only async-signal-safe syscalls (prctl, getppid, sched_setscheduler,
    // sched_setaffinity)
    // run between fork and exec, and they touch no memory shared with the parent.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() == 1 {
                // The supervisor died between fork and prctl: do not run orphaned.
                return Err(std::io::Error::other("supervisor exited"));
            }
            if let Some(prio) = rt {
                let param = libc::sched_param {
                    sched_priority: prio,
                };
                if libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
            }
            if let Some(core) = core {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(core, &mut set);
                if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
            }
            Ok(())
        });
    }
    let mut child: Child = cmd.spawn().with_context(|| {
        format!(
            "cannot start {} ({}){}",
            spec.name,
            spec.binary.display(),
            match (spec.rt_priority, spec.core) {
                (Some(p), _) => format!(
                    " — rt_priority = {p} needs SCHED_FIFO rights (CAP_SYS_NICE or an rtprio limit)"
                ),
                (None, Some(c)) => format!(" — core = {c} may be outside this process's CPU set"),
                _ => String::new(),
            }
        )
    })?;
    let pid = child.id() as i32;
    p.generation += 1;
    let generation = p.generation;
    log(format!(
        "started {} pid {pid}{}",
        spec.name,
        core.map(|c| format!(" on core {c}")).unwrap_or_default()
    ));
    if let Some(out) = child.stdout.take() {
        forward(spec.name.clone(), out, false);
    }
    if let Some(err) = child.stderr.take() {
        forward(spec.name.clone(), err, true);
    }
    let tx = tx.clone();
    std::thread::Builder::new()
        .name(format!("wait-{}", spec.name))
        .spawn(move || {
            // wait4() reaps the child, so it never lingers as a zombie that iceoryx2
            // would still count as alive, and reports the CPU its threads used.
            let _keep = child;
            let mut raw = 0i32;
            // SAFETY: plain syscall on our own child; `ru` is written by the kernel.
            let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
            let r = loop {
                let r = unsafe { libc::wait4(pid, &mut raw, 0, &mut ru) };
                if r < 0
                    && std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted
                {
                    continue;
                }
                break r;
            };
            if r == pid {
                let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
                let _ = tx.send(Event::Exited {
                    idx,
                    generation,
                    status: ExitStatus::from_raw(raw),
                    cpu_s: tv(ru.ru_utime) + tv(ru.ru_stime),
                });
            }
        })?;
    p.state = State::Running {
        pid,
        generation,
        since: Instant::now(),
    };
    Ok(())
}

fn forward(name: String, stream: impl std::io::Read + Send + 'static, is_err: bool) {
    let _ = std::thread::Builder::new()
        .name(format!("log-{name}"))
        .spawn(move || {
            let reader = BufReader::new(stream);
            for line in reader.split(b'\n') {
                let Ok(line) = line else { break };
                let text = String::from_utf8_lossy(&line);
                if is_err {
                    let _ = writeln!(std::io::stderr().lock(), "[{name}] {text}");
                } else {
                    let _ = writeln!(std::io::stdout().lock(), "[{name}] {text}");
                }
            }
        });
}

fn running(procs: &[Proc]) -> Vec<(usize, i32)> {
    procs
        .iter()
        .enumerate()
        .filter_map(|(i, p)| match p.state {
            State::Running { pid, .. } => Some((i, pid)),
            _ => None,
        })
        .collect()
}

/// Waits until no process is running or `deadline` passes, recording exits.
fn await_exits(procs: &mut [Proc], rx: &Receiver<Event>, deadline: Instant) {
    while !running(procs).is_empty() {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return;
        }
        match rx.recv_timeout(left) {
            Ok(Event::Exited {
                idx,
                generation,
                status,
                cpu_s,
            }) => {
                if let State::Running {
                    generation: g,
                    since,
                    ..
                } = procs[idx].state
                    && g == generation
                {
                    account(&mut procs[idx], since, cpu_s);
                    log(format!(
                        "{} stopped ({})",
                        procs[idx].spec.name,
                        describe(status)
                    ));
                    procs[idx].state = State::Exited;
                }
            }
            Ok(Event::Health { .. }) => {}
            Err(_) => return,
        }
    }
}

fn signal_groups(procs: &[Proc], sig: i32) {
    for (_, pid) in running(procs) {
        // SAFETY: kill(2) with a negative pid signals the child's process group,
        // which the child leads (process_group(0) at spawn).
        unsafe {
            libc::kill(-pid, sig);
        }
    }
}

fn stop_all(cfg: &RunConfig, procs: &mut [Proc], control: &bus::StopSender, rx: &Receiver<Event>) {
    for p in procs.iter_mut() {
        if let State::Waiting { .. } = p.state {
            p.state = State::Failed;
        }
    }
    if running(procs).is_empty() {
        return;
    }
    log(format!(
        "stop 1/3: cooperative stop (up to {} ms)",
        cfg.stop_timeout.as_millis()
    ));
    if let Err(e) = control.request_stop() {
        log(format!(
            "cannot send the stop event ({e:?}); going on with SIGTERM"
        ));
    } else {
        await_exits(procs, rx, Instant::now() + cfg.stop_timeout);
    }
    if running(procs).is_empty() {
        return;
    }
    log(format!(
        "stop 2/3: SIGTERM (up to {} ms)",
        cfg.term_timeout.as_millis()
    ));
    signal_groups(procs, libc::SIGTERM);
    await_exits(procs, rx, Instant::now() + cfg.term_timeout);
    if running(procs).is_empty() {
        return;
    }
    log("stop 3/3: SIGKILL");
    signal_groups(procs, libc::SIGKILL);
    // SIGKILL cannot be ignored; the wait threads reap the children promptly.
    await_exits(procs, rx, Instant::now() + Duration::from_secs(10));
}

/// SIGINT, SIGTERM and SIGHUP as channel messages, so the main loop waits on one select.
///
/// Installed once per process and shared: `grasp bench pipeline` runs the supervisor
/// several times, and a second installation would leave the first one's (dropped)
/// handler swallowing the signals.
pub fn signal_channel() -> Result<Receiver<i32>> {
    static CHANNEL: std::sync::OnceLock<Receiver<i32>> = std::sync::OnceLock::new();
    if let Some(rx) = CHANNEL.get() {
        return Ok(rx.clone());
    }
    let rx = install_signal_channel()?;
    Ok(CHANNEL.get_or_init(|| rx).clone())
}

fn install_signal_channel() -> Result<Receiver<i32>> {
    let (tx, rx) = crossbeam_channel::bounded(8);
    let mut signals =
        signal_hook::iterator::Signals::new([libc::SIGINT, libc::SIGTERM, libc::SIGHUP])
            .context("cannot install signal handlers")?;
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            for sig in signals.forever() {
                if tx.send(sig).is_err() {
                    break;
                }
            }
        })?;
    Ok(rx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_and_caps() {
        let spec = ProcessSpec {
            name: "x".into(),
            binary: "/bin/true".into(),
            args: vec![],
            core: None,
            rt_priority: None,
            restart: Restart::Always,
            max_restarts: 5,
            backoff: Duration::from_millis(100),
            backoff_max: Duration::from_millis(1000),
            ends_run: false,
            startup_timeout: None,
            startup_key: String::new(),
        };
        let ms: Vec<u128> = (0..6).map(|r| backoff(&spec, r).as_millis()).collect();
        assert_eq!(ms, vec![100, 200, 400, 800, 1000, 1000]);
    }

    #[test]
    fn a_restarted_instance_beats_on_the_other_slot_of_its_process() {
        assert_ne!(heartbeat_slot(3, 1), heartbeat_slot(3, 2));
        assert_eq!(heartbeat_slot(3, 1), heartbeat_slot(3, 3));
        let all: std::collections::HashSet<usize> = (0..32)
            .flat_map(|i| [heartbeat_slot(i, 1), heartbeat_slot(i, 2)])
            .collect();
        assert_eq!(all.len(), 64);
        assert!(all.iter().all(|&s| s < bus::health::MAX_SLOTS));
    }

    #[test]
    fn a_child_is_hung_only_once_it_was_silent_longer_than_the_limit() {
        let t0 = Instant::now();
        let limit = Duration::from_secs(3);
        let at = |ms| t0 + Duration::from_millis(ms);
        let hung = |beat, read| silence(beat, t0, read, limit, None);
        assert_eq!(hung(Some(t0), at(2_999)), None);
        assert_eq!(hung(Some(t0), at(3_000)), None);
        assert_eq!(
            hung(Some(t0), at(3_001)),
            Some(Silence::Hung(Duration::from_millis(3_001)))
        );
        // A beat newer than the read (counted as it came in): not silent at all.
        assert_eq!(hung(Some(at(10)), t0), None);
        // Silence counts up to the last read, not up to now: a supervisor that was
        // stopped for a minute has not read the beats of that minute yet.
        // (The caller passes the read's time, whatever the clock says now.)
        assert_eq!(hung(Some(t0), at(500)), None);
    }

    #[test]
    fn a_child_that_never_beat_is_judged_on_its_start_up_timeout() {
        let t0 = Instant::now();
        let limit = Duration::from_secs(3);
        let at = |ms| t0 + Duration::from_millis(ms);
        let startup = Some(Duration::from_secs(30));
        // Started at t0, no beat yet: the liveness limit does not apply, the start-up
        // timeout does.
        assert_eq!(silence(None, t0, at(29_000), limit, startup), None);
        assert_eq!(silence(None, t0, at(30_000), limit, startup), None);
        assert_eq!(
            silence(None, t0, at(30_001), limit, startup),
            Some(Silence::NeverStarted(Duration::from_millis(30_001)))
        );
        // Off for this process: never judged before its first beat.
        assert_eq!(silence(None, t0, at(3_600_000), limit, None), None);
        // Once it beat, the start-up timeout is out of the picture.
        assert_eq!(silence(Some(at(100)), t0, at(2_000), limit, startup), None);
        assert_eq!(
            silence(Some(at(100)), t0, at(3_200), limit, startup),
            Some(Silence::Hung(Duration::from_millis(3_100)))
        );
        // A read taken before the start (a restarted instance, the reader's batch
        // still in flight) is not silence.
        assert_eq!(silence(None, at(500), t0, limit, startup), None);
    }
}
