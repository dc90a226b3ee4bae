//! The baseline: the same stages as threads of this process, crossbeam channels between them.

use anyhow::{Context, Result, bail};
use crossbeam_channel::{Sender, unbounded};
use messages::{EllipseTrack, FrameHeader, Pose3d};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::*;

mod pin;
mod source;
mod threads;

pub(crate) use pin::*;
pub(crate) use source::*;
use threads::*;

/// The stages' configs, read from the config folder as their services read them.
struct Configs {
    tracker_text: String,
    tracker_cfg: PathBuf,
    rec: stages::reconstruct::Config,
    servo: stages::servo_config::Config,
    /// The arm's pose as the process run's arm reports it at rest (believed base,
    /// home joints).
    arm_home: nalgebra::Isometry3<f64>,
}

impl Configs {
    fn read(dir: &Path) -> Result<Configs> {
        let tracker_cfg = dir.join("trackers.toml");
        let tracker_text = std::fs::read_to_string(&tracker_cfg)
            .with_context(|| format!("cannot read {}", tracker_cfg.display()))?;
        let rec_path = dir.join("reconstructor.toml");
        let rec = stages::reconstruct::Config::parse_with(
            &std::fs::read_to_string(&rec_path)?,
            &rec_path,
            &|p| std::fs::read_to_string(p),
        )?;
        let servo_path = dir.join("servo.toml");
        let servo =
            stages::servo_config::parse(&std::fs::read_to_string(&servo_path)?, &servo_path)?;
        let arm_path = dir.join("arm.toml");
        let mut arm_cfg: arm::ArmConfig = toml::from_str(&std::fs::read_to_string(&arm_path)?)
            .map_err(|e| anyhow::anyhow!("{}: {e}", arm_path.display()))?;
        stages::head_source::believed_arm_base(&mut arm_cfg, &arm_path, &|p| {
            std::fs::read_to_string(p)
        })?;
        let (_, believed, home) = arm_cfg
            .build()
            .map_err(|e| anyhow::anyhow!("{}: {e}", arm_path.display()))?;
        Ok(Configs {
            tracker_text,
            tracker_cfg,
            rec,
            servo,
            arm_home: believed.fk(&home),
        })
    }

    fn tracker(&self, target: &str) -> Result<stages::tracker_config::Loaded> {
        Ok(stages::tracker_config::parse(
            &self.tracker_text,
            &self.tracker_cfg,
            target,
            &|p: &Path| {
                let img = image::open(p).map_err(|e| e.to_string())?.to_rgb8();
                let (w, h) = (img.width() as usize, img.height() as usize);
                Ok((img.into_raw(), w, h))
            },
        )?)
    }
}

pub(crate) fn run_baseline(
    a: &PipelineArgs,
    rate: f64,
    source: &mut BaseSource,
) -> Result<Measured> {
    let cfgs = Configs::read(&abs(&a.config_dir)?)?;
    // As in the process run: with the simulator the arm reports its (home) pose; a
    // replay runs without an arm.
    let arm_ee = matches!(source, BaseSource::Sim(_)).then_some(cfgs.arm_home);
    // Where each thread goes with --pin-baseline: the processes' cores.
    let place = |c: usize| Place {
        core: a.pin_baseline.then_some(c),
        rt: a.rt_priority,
    };
    let (track_tx, track_rx) = unbounded::<(usize, EllipseTrack)>();
    let (pose_tx, pose_rx) = unbounded::<(usize, Pose3d)>();
    let mut frame_txs: Vec<Sender<Arc<Frame>>> = Vec::new();
    let mut handles = Vec::new();
    // Tracker i: camera i % 2, target i / 2 (the observer's topic order).
    for i in 0..4 {
        let (tx, rx) = unbounded::<Arc<Frame>>();
        frame_txs.push(tx);
        let tname = if i / 2 == 0 { "object" } else { "hand" };
        let side = if i % 2 == 0 { "left" } else { "right" };
        let core = if i % 2 == 0 { 1 } else { 0 };
        let t = tracker(i, cfgs.tracker(tname)?, rx, track_tx.clone(), place(core))?;
        handles.push((format!("tracker-{side}-{tname}"), t));
    }
    drop(track_tx);
    let seen_tracks: SeenTracks = Arc::default();
    let r = reconstructor(cfgs.rec, track_rx, pose_tx, seen_tracks.clone(), place(1))?;
    handles.push(("reconstructor".into(), r));
    // `max`: the servo tells the source which pair its last command came from.
    let (done_tx, done_rx) = unbounded::<u64>();
    let servo_thread = servo(cfgs.servo, arm_ee, pose_rx, done_tx, a.warmup, place(1))?;

    let Fed {
        pair_log,
        source_cpu,
        wall,
        probe,
    } = feed(
        a,
        rate,
        source,
        frame_txs,
        &done_rx,
        a.pin_baseline.then_some(0),
    )?;
    let mut cpu = vec![("source".to_string(), source_cpu)];
    for (name, h) in handles {
        let s = h
            .join()
            .map_err(|_| anyhow::anyhow!("{name} thread panicked"))??;
        cpu.push((name, s));
    }
    let (mut tally, servo_cpu) = servo_thread
        .join()
        .map_err(|_| anyhow::anyhow!("servo thread panicked"))??;
    cpu.push(("servo".into(), servo_cpu));
    if let Ok(s) = seen_tracks.lock() {
        for (i, set) in s.iter().enumerate() {
            tally.tracks[i] = set.iter().filter(|q| **q >= a.warmup).copied().collect();
        }
    }
    // The pairs, as the observer counts them from the camera's head state.
    for (seq, t) in pair_log {
        tally.pair(seq, t, a.warmup);
    }
    let mut m = tally.measured();
    probe.finish(&mut m);
    m.cpu = cpu
        .into_iter()
        .map(|(n, s)| (n, 100.0 * s / wall))
        .collect();
    m.cpu_total_percent = m.cpu.iter().map(|c| c.1).sum();
    Ok(m)
}

/// What the source did: the pairs it sent with their times, its CPU seconds, the wall
/// time, and the stall probe that watched it.
struct Fed {
    pair_log: Vec<(u64, u64)>,
    source_cpu: f64,
    wall: f64,
    probe: StallProbe,
}

/// The source, on this thread: pairs at `rate` (0: as fast as the servo steps), stamped
/// as the camera stamps them, handed to the trackers' channels. Returns the pairs sent
/// with their times, the source's CPU seconds, the wall time and the stall probe.
fn feed(
    a: &PipelineArgs,
    rate: f64,
    source: &mut BaseSource,
    frame_txs: Vec<Sender<Arc<Frame>>>,
    done_rx: &crossbeam_channel::Receiver<u64>,
    core: Option<usize>,
) -> Result<Fed> {
    let rt = a.rt_priority;
    // The source, on this thread: pairs at `rate`, stamped as the camera stamps them.
    let total = a.frames + a.warmup;
    let start = Instant::now();
    let mut pair_log: Vec<(u64, u64)> = Vec::with_capacity(total as usize);
    // The probe first: it must not inherit the stages' SCHED_FIFO.
    let probe = StallProbe::start(stall_limit(rate))?;
    // Before the pin: the first call starts the signal thread, which must not inherit it.
    let signals = supervisor::signal_channel()?;
    // The source on the processes' source core, for this run only.
    let _pinned = Affinity::pin(core)?;
    if rt.is_some() {
        set_thread_fifo(rt)?;
    }
    let cpu0 = thread_cpu_s();
    // Frame buffers are reused, like the camera's shared-memory samples: a fresh
    // allocation per frame would pay page faults the processes do not pay.
    const POOL: usize = 8;
    let mut pool: [Vec<Arc<Vec<u8>>>; 2] = [Vec::new(), Vec::new()];
    let mut newest_done: Option<u64> = None;
    let mut last_copy = Duration::ZERO;
    let send = |cam: usize, f: Frame| {
        let f = Arc::new(f);
        for (i, tx) in frame_txs.iter().enumerate() {
            if i % 2 == cam {
                let _ = tx.send(f.clone());
            }
        }
    };
    for n in 0..total {
        if let Ok(sig) = signals.try_recv() {
            bail!("interrupted by signal {sig}");
        }
        let due = (rate > 0.0).then(|| start + Duration::from_secs_f64(n as f64 / rate));
        // Recorded frames go into their buffers shortly before the pair's time, as the
        // replay process does with its shared-memory loans.
        if let Some(d) = due
            .and_then(|d| d.checked_sub(recording::schedule::stage_lead(last_copy)))
            .and_then(|at| at.checked_duration_since(Instant::now()))
        {
            std::thread::sleep(d);
        }
        let copy_start = Instant::now();
        let staged = match &*source {
            BaseSource::Pairs(p) => {
                let pair = &p[n as usize % p.len()];
                let slot = n as usize % POOL;
                let mut out = Vec::with_capacity(2);
                for (cam, (h, px)) in pair.iter().enumerate() {
                    let ring = &mut pool[cam];
                    if ring.len() < POOL {
                        ring.push(Arc::new(px.clone()));
                    }
                    match Arc::get_mut(&mut ring[slot]) {
                        Some(buf) if buf.len() == px.len() => buf.copy_from_slice(px),
                        _ => ring[slot] = Arc::new(px.clone()),
                    }
                    out.push((*h, ring[slot].clone()));
                }
                Some(out)
            }
            BaseSource::Sim(_) => None,
        };
        last_copy = copy_start.elapsed();
        if let Some(due) = due {
            if let Some(d) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        } else if n > 0 {
            let give_up = Instant::now() + Duration::from_secs(2);
            while newest_done.is_none_or(|d| d < n - 1) {
                match done_rx.recv_deadline(give_up) {
                    Ok(s) => newest_done = Some(newest_done.map_or(s, |d| d.max(s))),
                    Err(_) => break,
                }
            }
        }
        let frames = match (&mut *source, staged) {
            (_, Some(mut staged)) => {
                let capture_ns = bus::monotonic_ns();
                let mut mk = || -> Result<Frame> {
                    let (h, pixels) = staged.remove(0);
                    Ok(Frame {
                        header: FrameHeader {
                            seq: n,
                            capture_ns,
                            publish_ns: bus::monotonic_ns(),
                            ..h
                        },
                        pixels,
                    })
                };
                [mk()?, mk()?]
            }
            (BaseSource::Sim(s), None) => {
                s.pair(n, &send)?;
                pair_log.push((n, bus::monotonic_ns()));
                continue;
            }
            (BaseSource::Pairs(_), None) => bail!("recorded pair {n} was not staged"),
        };
        pair_log.push((n, bus::monotonic_ns()));
        for (cam, f) in frames.into_iter().enumerate() {
            send(cam, f);
        }
    }
    let source_cpu = thread_cpu_s() - cpu0;
    if rt.is_some() {
        set_thread_fifo(None)?;
    }
    let wall = start.elapsed().as_secs_f64();
    drop(frame_txs);
    Ok(Fed {
        pair_log,
        source_cpu,
        wall,
        probe,
    })
}
