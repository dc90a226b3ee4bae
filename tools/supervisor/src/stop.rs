use crate::config::RunConfig;
use crate::*;
use anyhow::{Context, Result};
use crossbeam_channel::Receiver;
use std::time::{Duration, Instant};

pub(crate) fn running(procs: &[Proc]) -> Vec<(usize, i32)> {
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
pub(crate) fn await_exits(procs: &mut [Proc], rx: &Receiver<Event>, deadline: Instant) {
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

pub(crate) fn signal_groups(procs: &[Proc], sig: i32) {
    for (_, pid) in running(procs) {
        // SAFETY: kill(2) with a negative pid signals the child's process group,
        // which the child leads (process_group(0) at spawn).
        unsafe {
            libc::kill(-pid, sig);
        }
    }
}

pub(crate) fn stop_all(
    cfg: &RunConfig,
    procs: &mut [Proc],
    control: &bus::StopSender,
    rx: &Receiver<Event>,
) {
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

pub(crate) fn install_signal_channel() -> Result<Receiver<i32>> {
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
