use crate::config::{ProcessSpec, Restart, RunConfig};
use crate::*;
use anyhow::{Context, Result};
use crossbeam_channel::select;
use std::os::unix::process::ExitStatusExt;
use std::process::ExitStatus;
use std::time::{Duration, Instant};

/// The CPU wake-up latency request of `[supervisor] cpu_dma_latency_us`, held for the
/// run.
fn hold_latency(cfg: &RunConfig) -> Result<Option<crate::pmqos::LatencyRequest>> {
    let Some(us) = cfg.cpu_dma_latency_us else {
        return Ok(None);
    };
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
    Ok(Some(r))
}

impl Proc {
    fn new(spec: &ProcessSpec) -> Proc {
        Proc {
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
        }
    }

    /// What this process used over the run, all its instances together.
    fn usage(&self) -> ProcessUsage {
        ProcessUsage {
            name: self.spec.name.clone(),
            pinned_core: self.spec.core,
            starts: self.generation,
            cpu_s: self.usage.cpu_s,
            wall_s: self.usage.wall_s,
            cpu_percent: self.usage.percent(),
            cores_seen: self.usage.cores_seen.clone(),
            failed_exits: self.failed_exits,
            hung_kills: self.hung_kills,
        }
    }
}

pub fn run(cfg: &RunConfig) -> Result<Outcome> {
    let opts = bus::BusOptions {
        config_file: cfg.iceoryx_config.clone(),
        prefix: Some(cfg.prefix.clone()),
        ..Default::default()
    };
    // Before anything starts: a refused request ends the run with nothing running.
    let _latency = hold_latency(cfg)?;
    let icfg = bus::load_config(&opts)?;
    crate::clean_domain(&icfg, true)?;

    let signals = signal_channel()?;
    let (tx, rx) = crossbeam_channel::unbounded::<Event>();
    let supervisor_bus = bus::Bus::with_config_no_signals(&icfg, "grasp-supervisor")
        .context("cannot join the bus")?;
    let control = supervisor_bus.control_notifier()?;

    let mut procs: Vec<Proc> = cfg.processes.iter().map(Proc::new).collect();
    let health = match cfg.liveness_timeout {
        Some(_) => Some(watch_health(&icfg, tx.clone())?),
        None => None,
    };
    let bus_args = opts.to_args();
    let started = Instant::now();
    let mut ending: Option<Ending> = None;
    let mut next_sample = Instant::now() + SAMPLE_EVERY;
    let mut last_health_read: Option<Instant> = None;
    // Two reads of the beats further apart than the liveness timeout: the supervisor
    // itself was stopped or starved. Said once the children were judged on the read.
    let mut read_gap: Option<Duration> = None;

    while ending.is_none() {
        if Instant::now() >= next_sample {
            sample_cores(&mut procs);
            next_sample = Instant::now() + SAMPLE_EVERY;
        }
        let now = Instant::now();
        for (idx, p) in procs.iter_mut().enumerate() {
            if let State::Waiting { until } = p.state
                && until <= now
            {
                if p.generation > 0 {
                    // The previous instance is reaped; free its ports (a publisher slot
                    // held by a SIGKILLed camera would refuse the new one) before it
                    // starts again.
                    if let Err(e) = bus::cleanup_dead_nodes(&icfg) {
                        log(format!("dead-node cleanup failed: {e}"));
                    }
                }
                if let Err(e) = spawn(
                    p,
                    idx,
                    &bus_args,
                    health.is_some(),
                    cfg.trace_dir.as_deref(),
                    &tx,
                ) {
                    // A failed start (binary being replaced, EAGAIN under load) counts
                    // like a crash: retried with backoff, not fatal for the whole run.
                    log(format!("{e:#}"));
                    if let Some(end) = schedule_restart(p) {
                        ending = Some(end);
                    }
                }
            }
        }
        // Judged at each of the health reader's reads (about ten a second): its
        // events wake this loop, so liveness needs no deadline of its own here.
        if let (Some(limit), Some(read_at)) = (cfg.liveness_timeout, last_health_read) {
            kill_hung(&mut procs, limit, read_at, cfg);
            if let Some(gap) = read_gap.take() {
                log(format!(
                    "beats read again after a {} ms gap (the supervisor was stopped or starved): children judged on the beats since",
                    gap.as_millis()
                ));
            }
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
                    if let (Some(limit), Some(prev)) = (cfg.liveness_timeout, last_health_read)
                        && covered.saturating_duration_since(prev) > limit
                    {
                        read_gap = Some(covered.saturating_duration_since(prev));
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
    crate::clean_domain(&icfg, false)?;
    let ending = ending.unwrap_or(Ending::Timer);
    log(format!("run ended: {ending:?}"));
    let usage = procs.iter().map(Proc::usage).collect();
    Ok(Outcome { ending, usage })
}

pub(crate) fn on_exit(
    p: &mut Proc,
    generation: u64,
    status: ExitStatus,
    cpu_s: f64,
) -> Option<Ending> {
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
pub(crate) fn schedule_restart(p: &mut Proc) -> Option<Ending> {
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

pub(crate) fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => "unknown status".into(),
    }
}
