//! The baseline's stage threads. Each runs the stage's code from `stages` — the very
//! code its service runs — between crossbeam channels instead of the bus, and reads the
//! clock where its service does, so the two runs differ by the process boundary only.

use super::{Affinity, Frame, set_thread_fifo, thread_cpu_s};
use crate::pipeline::measure::Tally;
use anyhow::Result;
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender};
use messages::{ArmState, CameraId, EllipseTrack, Pose3d, Stage, TargetId};
use stages::reconstruct::ReconstructStage;
use stages::servo_step::{Options, ServoStage};
use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

/// Where a stage thread runs: its core (with `--pin-baseline`) and SCHED_FIFO priority.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Place {
    pub(crate) core: Option<usize>,
    pub(crate) rt: Option<i32>,
}

impl Place {
    fn enter(self) -> Result<Affinity> {
        let pinned = Affinity::pin(self.core)?;
        set_thread_fifo(self.rt)?;
        Ok(pinned)
    }
}

/// Which pairs each tracker reported (the observer's view of the track topics).
pub(crate) type SeenTracks = Arc<Mutex<[HashSet<u64>; 4]>>;

/// Tracker `i` (camera `i % 2`, target `i / 2`, the observer's topic order): the newest
/// frame, as the service takes it, to a track.
pub(crate) fn tracker(
    i: usize,
    loaded: stages::tracker_config::Loaded,
    frames: Receiver<Arc<Frame>>,
    out: Sender<(usize, EllipseTrack)>,
    place: Place,
) -> Result<JoinHandle<Result<f64>>> {
    let camera = if i.is_multiple_of(2) {
        CameraId::Left
    } else {
        CameraId::Right
    };
    let target = if i / 2 == 0 {
        TargetId::Object
    } else {
        TargetId::Hand
    };
    Ok(std::thread::Builder::new()
        .name(format!("tracker{i}"))
        .spawn(move || -> Result<f64> {
            let _pinned = place.enter()?;
            let mut tracker = vision::Tracker::new(loaded.model, loaded.tracker)?;
            while let Ok(mut f) = frames.recv() {
                while let Ok(n) = frames.try_recv() {
                    f = n;
                }
                // As the service: the frame is in hand, the work starts.
                let received_ns = bus::monotonic_ns();
                let h = f.header;
                let view = vision::RgbView::new(
                    &f.pixels,
                    h.width as usize,
                    h.height as usize,
                    h.stride as usize,
                )?;
                let outcome = tracker.step(view);
                let mut m = stages::track::message(&outcome, &h, camera, target);
                m.stages.set_received(Stage::Tracker, received_ns);
                m.stages.set(Stage::Tracker, bus::monotonic_ns());
                if out.send((i, m)).is_err() {
                    break;
                }
            }
            Ok(thread_cpu_s())
        })?)
}

/// The reconstructor: every track that is in before each pass, the pairing's tick at
/// the service's period, the poses of a pass announced once all are solved.
pub(crate) fn reconstructor(
    cfg: stages::reconstruct::Config,
    tracks: Receiver<(usize, EllipseTrack)>,
    poses: Sender<(usize, Pose3d)>,
    seen: SeenTracks,
    place: Place,
) -> Result<JoinHandle<Result<f64>>> {
    Ok(std::thread::Builder::new()
        .name("reconstructor".into())
        .spawn(move || -> Result<f64> {
            let _pinned = place.enter()?;
            let mut stage = ReconstructStage::new(cfg);
            let period = stage.tick_period();
            let mut next_tick = Instant::now() + period;
            let mut solved = Vec::new();
            loop {
                let msg = tracks.recv_deadline(next_tick);
                let now = bus::monotonic_ns();
                let done = matches!(msg, Err(RecvTimeoutError::Disconnected));
                let mut batch: Vec<(usize, EllipseTrack)> =
                    msg.into_iter().chain(tracks.try_iter()).collect();
                // Topic by topic, as the service's pass drains its inputs.
                batch.sort_by_key(|(i, _)| *i);
                for (i, t) in batch {
                    if let Ok(mut s) = seen.lock() {
                        s[i].insert(t.stamp.seq);
                    }
                    stage.on_track(i, t, now);
                }
                // The service's tick is an interval of its wait: after the inputs of
                // the same wake-up.
                if Instant::now() >= next_tick {
                    stage.on_tick(now);
                    while next_tick <= Instant::now() {
                        next_tick += period;
                    }
                }
                // The end of the stream (the service is stopped instead): report every
                // side still waiting.
                if done {
                    stage.on_tick(u64::MAX);
                }
                stage.solve(&mut bus::monotonic_ns, |k, p| solved.push((k, p)));
                for kp in solved.drain(..) {
                    if poses.send(kp).is_err() {
                        return Ok(thread_cpu_s());
                    }
                }
                if done {
                    return Ok(thread_cpu_s());
                }
            }
        })?)
}

/// The servo: the newest pose per target on each wake-up, one step per frame, the
/// watchdog when poses stop; with no arm process, what it would send counts as sent.
/// `done` tells a consumer-paced source which pair its last step came from.
pub(crate) fn servo(
    cfg: stages::servo_config::Config,
    arm_ee: Option<nalgebra::Isometry3<f64>>,
    poses: Receiver<(usize, Pose3d)>,
    done: Sender<u64>,
    warmup: u64,
    place: Place,
) -> Result<JoinHandle<Result<(Tally, f64)>>> {
    Ok(std::thread::Builder::new().name("servo".into()).spawn(
        move || -> Result<(Tally, f64)> {
            let _pinned = place.enter()?;
            let mut stage = ServoStage::new(cfg, Options::default())?;
            // As in the process run: with the simulator the arm reports its (home)
            // pose; a replay runs without an arm.
            stage.on_arm(arm_ee.map(|e| stages::servo_io::arm_at_rest(&e)));
            // The service's watchdog is an interval of its wait: it ticks whether or
            // not poses come.
            let watchdog = stage.watchdog_period();
            let mut next_tick = Instant::now() + watchdog;
            // The source numbers pairs from 0; the warm-up counts from there.
            let mut tally = Tally::from_first_pair(0);
            let mut newest_pose = [None::<u64>; 2];
            loop {
                let msg = poses.recv_deadline(next_tick);
                let ticked = Instant::now() >= next_tick;
                if ticked {
                    while next_tick <= Instant::now() {
                        next_tick += watchdog;
                    }
                }
                let received_ns = match msg {
                    Ok(first) => {
                        // Every pose that is in, on one wake-up; the newest per target
                        // goes to the stage, as the service's `latest()` reads it.
                        let mut newest: [Option<Pose3d>; 2] = [None, None];
                        for (k, q) in std::iter::once(first).chain(poses.try_iter()) {
                            tally.pose(k, &q, warmup);
                            newest_pose[k] =
                                Some(newest_pose[k].map_or(q.stamp.seq, |v| v.max(q.stamp.seq)));
                            newest[k] = Some(q);
                        }
                        let r = bus::monotonic_ns();
                        stage.on_poses(newest[0], newest[1]).then_some(r)
                    }
                    Err(RecvTimeoutError::Timeout) => None,
                    Err(RecvTimeoutError::Disconnected) => break,
                };
                // A pose-driven step, or the tick's, when poses stopped driving them.
                if received_ns.is_none() && !(ticked && stage.watchdog_due(bus::monotonic_ns())) {
                    continue;
                }
                let step = stage.step(bus::monotonic_ns(), received_ns);
                tally.servo_step(step.status.stamp.seq, warmup);
                if let Some(t) = step.pose_target {
                    stage.pose_target_sent();
                    if t.check_only != 0 {
                        // The arm at rest can make the grasp: answered at once, as the
                        // arm process answers the services' check.
                        stage.on_arm(arm_ee.map(|e| ArmState {
                            checked_seq: t.seq,
                            ..stages::servo_io::arm_at_rest(&e)
                        }));
                    }
                }
                if step.gripper.is_some() {
                    stage.gripper_sent();
                }
                if let Some(mut c) = step.velocity {
                    c.stages.set(Stage::Servo, bus::monotonic_ns());
                    tally.command(&c, warmup);
                }
                // `max`: a pair is done when both its poses are in and the servo stepped.
                if received_ns.is_some()
                    && let [Some(a), Some(b)] = newest_pose
                {
                    let _ = done.send(a.min(b));
                }
            }
            Ok((tally, thread_cpu_s()))
        },
    )?)
}
