//! The rig's loop: frames, head and arm state in, head commands and arm pose targets
//! out, the sightings file at the end.

use crate::config::Rig;
use anyhow::{Context, Result, bail};
use bus::{Bus, EventLoop, Flow, Wake};
use geometry::CameraId;
use messages::{ArmPoseTarget, ArmState, HeadCommand, HeadState, topics};
use stages::calib_rig::{Rig as Procedure, RigCommand, RigInput};
use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;
use vision::RgbView;
use vision::marker::{DotOutcome, find_dot};

#[derive(clap::Parser, Debug)]
#[command(about = "The calibration rig: marker sightings at several head poses")]
pub struct Args {
    #[arg(long, default_value = "config/calibrator.toml")]
    pub config: PathBuf,
    /// Any TOML file with the head's [head] design table (the plan's head poses and
    /// the search windows come from it).
    #[arg(long, default_value = "config/reconstructor.toml")]
    pub head_config: PathBuf,
    /// The arm's config (the base it reports its tool through).
    #[arg(long, default_value = "config/arm.toml")]
    pub arm_config: PathBuf,
    /// Where the sightings go (JSON, `grasp calibrate --sightings`); never overwritten.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

pub fn run(a: &Args, rig: Rig) -> Result<()> {
    if a.out.exists() {
        bail!(
            "--out {}: exists; sightings are never overwritten",
            a.out.display()
        );
    }
    let bus = Bus::open(&a.bus.options(), "calibrator")?;
    let frames = [
        bus.frame_subscriber(topics::camera(messages::CameraId::Left))?,
        bus.frame_subscriber(topics::camera(messages::CameraId::Right))?,
    ];
    let head_state = bus.subscriber::<HeadState>(topics::HEAD_STATE)?;
    let arm_state = bus.subscriber::<ArmState>(topics::ARM_STATE)?;
    let head_cmd = bus.publisher::<HeadCommand>(topics::HEAD_COMMAND)?;
    let arm_cmd = bus.publisher::<ArmPoseTarget>(topics::ARM_POSE_TARGET)?;
    let control = bus.control()?;
    let mut proc = Procedure::new(rig.plan.clone(), 1_000_000);
    let mut last_arm: Option<ArmState> = None;
    let (mut head_seq, started) = (0u64, bus::monotonic_ns());
    let mut shown = 0usize;
    tracing::info!(stations = rig.plan.stations.len(), "calibration rig ready");
    let exit = EventLoop::new()
        .control(&control)
        .input(frames[0].listener(), None)
        .input(frames[1].listener(), None)
        .input(head_state.listener(), None)
        .input(arm_state.listener(), None)
        .tick(Duration::from_millis(20))
        .run(|w| -> Result<Flow> {
            let now = bus::monotonic_ns();
            let cmd = match w {
                Wake::Input(i @ (0 | 1)) => {
                    let Some((sample, _)) = frames[i].latest()? else {
                        return Ok(Flow::Continue);
                    };
                    let h = *sample.user_header();
                    let view = RgbView::new(
                        sample.payload(),
                        h.width as usize,
                        h.height as usize,
                        h.stride as usize,
                    )?;
                    let mut joints = [0.0; 4];
                    joints.copy_from_slice(&h.head_joints[..4]);
                    let pixel = find(&rig, i, &joints, last_arm.as_ref(), view);
                    drop(sample);
                    proc.step(
                        now,
                        RigInput::Marker {
                            camera: i,
                            capture_ns: h.capture_ns,
                            joints,
                            pixel,
                        },
                    )
                }
                Wake::Input(2) => match head_state.latest()? {
                    Some(s) => proc.step(now, RigInput::Head(&s)),
                    None => None,
                },
                Wake::Input(_) => match arm_state.latest()? {
                    Some(s) => {
                        last_arm = Some(s);
                        proc.step(now, RigInput::Arm(&s))
                    }
                    None => None,
                },
                _ => proc.step(now, RigInput::Tick),
            };
            match cmd {
                Some(RigCommand::Head(j)) => {
                    head_seq += 1;
                    let mut c = HeadCommand {
                        seq: head_seq,
                        time_ns: now,
                        joint_count: 4,
                        ..HeadCommand::default()
                    };
                    c.joints[..4].copy_from_slice(&j);
                    head_cmd.send(c)?;
                    tracing::info!(joints_deg = ?j.map(f64::to_degrees), "head to the next pose");
                }
                Some(RigCommand::Arm {
                    seq,
                    position,
                    orientation,
                }) => {
                    let q = orientation;
                    arm_cmd.send(ArmPoseTarget {
                        seq,
                        position: position.coords.into(),
                        orientation: [q.i, q.j, q.k, q.w],
                        max_linear_speed: 0.6,
                        max_angular_speed: 2.0,
                        ..ArmPoseTarget::default()
                    })?;
                }
                None => {}
            }
            let (done_pts, total) = proc.progress();
            if done_pts >= shown + 10 || (proc.done() && done_pts > shown) {
                shown = done_pts;
                tracing::info!(
                    points = done_pts,
                    total,
                    sightings = proc.sightings.len(),
                    "calibration rig"
                );
            }
            Ok(if proc.done() {
                Flow::Stop
            } else {
                Flow::Continue
            })
        })?;
    let secs = (bus::monotonic_ns() - started) as f64 * 1e-9;
    if !proc.done() {
        tracing::info!(
            ?exit,
            "calibration rig stopped before its end: no sightings written"
        );
        return Ok(());
    }
    let c = proc.counts;
    tracing::info!(
        sightings = proc.sightings.len(),
        unreachable = c.unreachable,
        timed_out = c.timed_out,
        not_seen = ?c.not_seen,
        seconds = secs,
        "calibration rig done"
    );
    if proc.sightings.is_empty() {
        bail!(
            "the marker was never seen: no sightings written (is it on the hand, in view, of the marker's colour?)"
        );
    }
    write(&a.out, &proc.sightings)
}

/// The marker in camera `c`'s image, searched around where the design head and the
/// arm's reported tool put it.
fn find(
    rig: &Rig,
    c: usize,
    joints: &[f64; 4],
    arm: Option<&ArmState>,
    view: RgbView<'_>,
) -> Option<nalgebra::Point2<f64>> {
    let arm = arm?;
    let at = stages::calib_rig::reported_marker(arm, &rig.plan.tool_from_marker);
    let cam = if c == 0 {
        CameraId::Left
    } else {
        CameraId::Right
    };
    let p = rig.head.view(cam, joints).ok()?.project(&at)?;
    let s = rig.search_px;
    let (x0, y0) = ((p.x - s).max(0.0) as usize, (p.y - s).max(0.0) as usize);
    let side = (2.0 * s) as usize;
    match find_dot(view, &rig.dot, Some([x0, y0, side, side])) {
        DotOutcome::Found(d) => Some(nalgebra::Point2::new(d.x, d.y)),
        _ => None,
    }
}

fn write(path: &std::path::Path, s: &[calib::ptu::Sighting]) -> Result<()> {
    let file = calib::sightings::SightingsFile {
        version: calib::sightings::SIGHTINGS_VERSION,
        sightings: s
            .iter()
            .map(calib::sightings::SightingRecord::from)
            .collect(),
    };
    let text = serde_json::to_string_pretty(&file)?;
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    let mut tmp = tempfile::NamedTempFile::new_in(dir)
        .with_context(|| format!("cannot write in {}", dir.display()))?;
    tmp.write_all(text.as_bytes())?;
    tmp.persist_noclobber(path)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {}", path.display(), e.error))?;
    tracing::info!(file = %path.display(), "sightings written");
    Ok(())
}
