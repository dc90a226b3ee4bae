use crate::config::RunConfig;
use crate::*;
use anyhow::{Context, Result};
use crossbeam_channel::Sender;
use std::time::{Duration, Instant};

/// Why a running child is taken for stuck, and for how long it had been silent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Silence {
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
pub(crate) fn silence(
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

/// SIGKILLs every running child that has been silent longer than `limit`; its exit
/// then goes the way of a crash (restart with backoff, or the run's end).
pub(crate) fn kill_hung(procs: &mut [Proc], limit: Duration, read_at: Instant, cfg: &RunConfig) {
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
pub(crate) struct HealthWatch {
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
pub(crate) const HEALTH_BATCH: Duration = Duration::from_millis(100);

pub(crate) fn watch_health(icfg: &bus::Domain, tx: Sender<Event>) -> Result<HealthWatch> {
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
