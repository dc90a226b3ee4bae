//! The rig's loop: frames, head and arm state in, head commands and arm pose targets
//! out, the sightings file at the end.

use crate::config::Rig;
use anyhow::{Context, Result, bail};
use bus::{Bus, EventLoop, Flow, Wake};
use geometry::CameraId;
use messages::{
    ArmPoseTarget, ArmState, CalibPoint, HeadCommand, HeadState, MAX_RIG_MARKERS, topics,
};
use nalgebra::Point2;
use stages::calib_rig::{Rig as Procedure, RigCommand, RigInput};
use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;
use vision::RgbView;
use vision::marker::find_dots;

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
    let point_pub = bus.publisher::<CalibPoint>(topics::CALIB_POINT)?;
    // Sightings published, and the point messages that carried them.
    let (mut published, mut sent) = (0usize, 0u64);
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
                    let pixels = if proc.wants_frames() {
                        find(&rig, i, &joints, last_arm.as_ref(), view)
                    } else {
                        Vec::new()
                    };
                    drop(sample);
                    proc.step(
                        now,
                        RigInput::Marker {
                            camera: i,
                            capture_ns: h.capture_ns,
                            joints,
                            pixels: &pixels,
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
                        max_linear_speed: rig.arm_speed,
                        max_angular_speed: 2.0,
                        gain: rig.arm_gain,
                        ..ArmPoseTarget::default()
                    })?;
                }
                None => {}
            }
            // Each point's sightings on the bus too, for recordings (`grasp calibrate
            // --recording`).
            while published < proc.sightings.len() {
                let (msg, next) = point_message(&proc, published, sent, now);
                point_pub.send(msg)?;
                sent += 1;
                published = next;
            }
            // Progress per point: a bar on the supervisor's terminal, plain lines
            // with the ETA when piped (`supervisor::progress`).
            let (done_pts, total) = proc.progress();
            if done_pts > shown {
                shown = done_pts;
                println!(
                    "@progress {done_pts}/{total} points, {} sightings so far",
                    proc.sightings.len()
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

/// Message `seq` (counted from 0, so a recording's gaps are messages lost): the point
/// whose sightings start at `from` (at most [`MAX_RIG_MARKERS`] of them, as the config
/// allows), and where the next point's start.
fn point_message(proc: &Procedure, from: usize, seq: u64, now: u64) -> (CalibPoint, usize) {
    let point = proc.taken[from].0;
    let mut m = CalibPoint {
        seq,
        time_ns: now,
        joints: proc.sightings[from].joints,
        ..CalibPoint::default()
    };
    let mut i = from;
    while i < proc.sightings.len() && proc.taken[i].0 == point {
        let (s, k) = (&proc.sightings[i], (i - from).min(MAX_RIG_MARKERS - 1));
        m.marker_m[k] = s.marker.coords.into();
        for (c, px) in s.pixels.iter().enumerate() {
            if let Some(p) = px {
                let at = if c == 0 {
                    &mut m.left_px
                } else {
                    &mut m.right_px
                };
                at[k] = [p.x, p.y];
                m.seen[k] |= 1 << c;
            }
        }
        m.marker_index[k] = proc.taken[i].1;
        m.markers = (k + 1) as u32;
        i += 1;
    }
    (m, i)
}

/// The markers in camera `c`'s image (the plan's order), searched around where the
/// design head and the arm's reported tool put them.
fn find(
    rig: &Rig,
    c: usize,
    joints: &[f64; 4],
    arm: Option<&ArmState>,
    view: RgbView<'_>,
) -> Vec<Option<Point2<f64>>> {
    let markers = &rig.plan.tool_from_markers;
    let none = vec![None; markers.len()];
    let cam = if c == 0 {
        CameraId::Left
    } else {
        CameraId::Right
    };
    let (Some(arm), Ok(v)) = (arm, rig.head.view(cam, joints)) else {
        return none;
    };
    let predicted: Option<Vec<Point2<f64>>> = markers
        .iter()
        .map(|m| v.project(&stages::calib_rig::reported_marker(arm, m)))
        .collect();
    let Some(predicted) = predicted else {
        return none;
    };
    let s = rig.search_px;
    let lo = predicted
        .iter()
        .fold(Point2::new(f64::MAX, f64::MAX), |a, p| {
            Point2::new(a.x.min(p.x), a.y.min(p.y))
        });
    let hi = predicted
        .iter()
        .fold(Point2::new(f64::MIN, f64::MIN), |a, p| {
            Point2::new(a.x.max(p.x), a.y.max(p.y))
        });
    let (x0, y0) = ((lo.x - s).max(0.0) as usize, (lo.y - s).max(0.0) as usize);
    let (x1, y1) = ((hi.x + s).max(0.0) as usize, (hi.y + s).max(0.0) as usize);
    let window = [x0, y0, x1.saturating_sub(x0), y1.saturating_sub(y0)];
    let found: Vec<Point2<f64>> = find_dots(view, &rig.dot, Some(window))
        .iter()
        .map(|d| Point2::new(d.x, d.y))
        .collect();
    // A third of the dots' spacing in the image; one dot: anywhere in the window.
    let spacing = predicted
        .iter()
        .enumerate()
        .flat_map(|(i, p)| predicted[i + 1..].iter().map(move |q| (p - q).norm()))
        .fold(f64::INFINITY, f64::min);
    let radius = if spacing.is_finite() {
        spacing / 3.0
    } else {
        2.0 * s
    };
    stages::calib_rig::match_dots(&predicted, &found, radius)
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
