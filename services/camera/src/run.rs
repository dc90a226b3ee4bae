use crate::config::{CameraConfig, Initial, Source};
use anyhow::{Context, Result, bail};
use bus::{Bus, EventLoop, Flow, FramePublisher, Wake};
use geometry::CameraId as GeoCam;
use messages::{CameraId, FrameHeader, GroundTruth, HeadState, SimToolPose, TargetShape, topics};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(about = "Stereo head: cameras (simulated or from files) and pan/tilt units")]
pub struct Args {
    /// Camera/head config (TOML).
    #[arg(long, default_value = "config/camera.toml")]
    pub config: PathBuf,
    /// Override the config's rate_hz (benchmarks).
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// Stop after this many stereo pairs (default: run until stopped).
    #[arg(long)]
    pub frames: Option<u64>,
    /// Render this scene instead of the config's (a calibration scene with markers on
    /// the hand); with `source = "sim"` only.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

const CAMS: [(GeoCam, CameraId); 2] = [
    (GeoCam::Left, CameraId::Left),
    (GeoCam::Right, CameraId::Right),
];

/// Moves each joint toward its target by at most `max_step`; returns whether any moved.
pub fn step_joints(joints: &mut [f64; 4], target: &[f64; 4], max_step: f64) -> bool {
    let mut moving = false;
    for (j, t) in joints.iter_mut().zip(target) {
        let d = (t - *j).clamp(-max_step, max_step);
        if d != 0.0 {
            moving = true;
        }
        *j += d;
    }
    moving
}

struct FileSeq {
    left: Vec<PathBuf>,
    right: Vec<PathBuf>,
    joints: Vec<[f64; 4]>,
    repeat: bool,
}

fn pngs(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
        .collect();
    v.sort();
    Ok(v)
}

impl FileSeq {
    /// `dir/left/*.png`, `dir/right/*.png` (paired in file-name order) and
    /// `dir/joints.csv`: per frame one line of 4 head angles in radians
    /// (left_pan, left_tilt, right_pan, right_tilt); `#` starts a comment.
    fn open(dir: &Path, repeat: bool) -> Result<FileSeq> {
        let left = pngs(&dir.join("left"))?;
        let right = pngs(&dir.join("right"))?;
        if left.is_empty() || left.len() != right.len() {
            bail!(
                "{}: need the same non-zero number of PNGs in left/ ({}) and right/ ({})",
                dir.display(),
                left.len(),
                right.len()
            );
        }
        let jp = dir.join("joints.csv");
        let text = std::fs::read_to_string(&jp)
            .with_context(|| format!("cannot read {}", jp.display()))?;
        let mut joints = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let vals: Vec<f64> = line
                .split(',')
                .map(|s| s.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .with_context(|| {
                    format!(
                        "{}:{}: not a list of numbers: {line:?}",
                        jp.display(),
                        n + 1
                    )
                })?;
            let j: [f64; 4] = vals.try_into().map_err(|v: Vec<f64>| {
                anyhow::anyhow!(
                    "{}:{}: expected 4 angles, got {}",
                    jp.display(),
                    n + 1,
                    v.len()
                )
            })?;
            joints.push(j);
        }
        if joints.len() != left.len() {
            bail!(
                "{}: {} joint lines for {} frames",
                jp.display(),
                joints.len(),
                left.len()
            );
        }
        Ok(FileSeq {
            left,
            right,
            joints,
            repeat,
        })
    }
}

fn load_rgb(path: &Path, out: &mut [u8], w: u32, h: u32) -> Result<()> {
    let img = image::open(path)
        .with_context(|| format!("cannot read {}", path.display()))?
        .to_rgb8();
    if img.width() != w || img.height() != h {
        bail!(
            "{}: {}x{} but the head is configured for {w}x{h}",
            path.display(),
            img.width(),
            img.height()
        );
    }
    out.copy_from_slice(img.as_raw());
    Ok(())
}

fn iso(p: &SimToolPose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p.position[0], p.position[1], p.position[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(
            p.orientation[3],
            p.orientation[0],
            p.orientation[1],
            p.orientation[2],
        )),
    )
}

/// Where one image of a pair comes from.
enum Image<'a> {
    /// The scene rendered through camera `pose`, the hand where the arm really is.
    Render {
        scene: &'a scene::Scene,
        renderer: &'a mut scene::Renderer,
        tool: Option<&'a Isometry3<f64>>,
        pose: Isometry3<f64>,
        lens: &'a geometry::head::Radial,
        seed: u64,
    },
    /// A PNG of a recorded sequence.
    File(&'a Path),
}

impl Image<'_> {
    /// Writes the image into `out` (a frame loan: RGB, rows of 3 × width bytes).
    fn fill(self, cfg: &CameraConfig, out: &mut [u8]) -> Result<()> {
        let (w, h) = (cfg.intrinsics.width, cfg.intrinsics.height);
        match self {
            Image::Render {
                scene,
                renderer,
                tool,
                pose,
                lens,
                seed,
            } => renderer.render_through_lens(
                scene,
                tool,
                &pose,
                &cfg.intrinsics,
                lens,
                seed,
                out,
                w as usize * 3,
            )?,
            Image::File(p) => load_rgb(p, out, w, h)?,
        }
        Ok(())
    }
}

/// The head state announced with pair `seq`: its joints at capture.
fn head_state(seq: u64, capture_ns: u64, joints: &[f64; 4], moving: bool) -> HeadState {
    let mut hs = HeadState {
        seq,
        time_ns: capture_ns,
        joint_count: 4,
        moving: moving as u32,
        ..HeadState::default()
    };
    hs.joints[..4].copy_from_slice(joints);
    hs
}

/// Where the head starts: the configured angles, or fixating the scene's target.
fn initial_joints(cfg: &CameraConfig) -> Result<[f64; 4]> {
    Ok(match (&cfg.initial, &cfg.source) {
        (Initial::Joints(j), _) => *j,
        (Initial::Fixate(p), _) => {
            let sol = cfg.head.fixate(p, &[0.0; 4])?;
            let mut j = [0.0; 4];
            j.copy_from_slice(&sol.joints.as_slice()[..4]);
            j
        }
        (Initial::FixateTarget, Source::Sim { scene }) => {
            let t = scene
                .target_truth()
                .context("scene has no target to fixate")?;
            let sol = cfg.head.fixate(&t.centre, &[0.0; 4])?;
            let mut j = [0.0; 4];
            j.copy_from_slice(&sol.joints.as_slice()[..4]);
            j
        }
        (Initial::FixateTarget, _) => bail!("fixate-target needs the simulator"),
    })
}

/// The joint target a head command asks for, clamped to the units' limits; none (and
/// a warning) for a command this head cannot follow.
fn head_target(cfg: &CameraConfig, c: &messages::HeadCommand) -> Option<[f64; 4]> {
    let n = c.joint_count as usize;
    if n != 4 || !c.joints[..4].iter().all(|v| v.is_finite()) {
        tracing::warn!(
            joint_count = n,
            "head command refused: this head has 4 finite joints"
        );
        return None;
    }
    let mut t = [0.0; 4];
    for (i, (lo, hi)) in cfg.head.joint_limits().enumerate().take(4) {
        t[i] = c.joints[i].clamp(lo, hi);
    }
    Some(t)
}

/// The simulator's ground truth of pair `seq`: the target's and the hand's true axes.
fn truth(
    scene: &scene::Scene,
    seq: u64,
    capture_ns: u64,
    tool_pose: Option<&Isometry3<f64>>,
) -> GroundTruth {
    let mut gt = GroundTruth {
        seq,
        time_ns: capture_ns,
        ..GroundTruth::default()
    };
    if let Some(t) = scene.target_truth() {
        gt.target_position = t.centre.coords.into();
        gt.target_axis = t.axis.into_inner().into();
    }
    if let Some(o) = scene.target() {
        let q = o.world_from_object.rotation;
        gt.target_orientation = [q.i, q.j, q.k, q.w];
        gt.target_size = o.primitive.size.into();
        gt.target_shape = match o.primitive.shape {
            scene::Shape::Box => TargetShape::Box,
            scene::Shape::Cylinder => TargetShape::Cylinder,
            scene::Shape::Ellipsoid => TargetShape::Ellipsoid,
        }
        .code();
    }
    if let Some(hand) = tool_pose.and_then(|tp| scene.hand_truth(tp)) {
        gt.hand_position = hand.centre.coords.into();
        gt.hand_axis = hand.axis.into_inner().into();
    }
    gt
}

pub fn run(a: &Args, mut cfg: CameraConfig) -> Result<()> {
    if let Some(r) = a.rate_hz {
        if !(r.is_finite() && r > 0.0 && r <= 1000.0) {
            bail!("--rate-hz = {r}: must be in (0, 1000]");
        }
        cfg.rate_hz = r;
    }
    if a.frames == Some(0) {
        bail!("--frames = 0: nothing to capture");
    }
    let bus = Bus::open(&a.bus.options(), "camera")?;
    let w = cfg.intrinsics.width;
    let h = cfg.intrinsics.height;
    let stride = w * 3;
    let len = stride as usize * h as usize;
    let pubs: [FramePublisher; 2] = [
        bus.frame_publisher(topics::CAMERA_LEFT, len)?,
        bus.frame_publisher(topics::CAMERA_RIGHT, len)?,
    ];
    let head_cmd = bus.subscriber::<messages::HeadCommand>(topics::HEAD_COMMAND)?;
    let tool = bus.subscriber::<SimToolPose>(topics::SIM_TOOL_POSE)?;
    let head_pub = bus.publisher::<HeadState>(topics::HEAD_STATE)?;
    let truth_pub = bus.publisher::<GroundTruth>(topics::GROUND_TRUTH)?;
    let control = bus.control()?;

    let mut joints = initial_joints(&cfg)?;
    let mut target = joints;
    let files = match &cfg.source {
        Source::Files { dir, repeat } => Some(FileSeq::open(dir, *repeat)?),
        Source::Sim { .. } => None,
    };
    let mut renderer = scene::Renderer::new();
    let mut tool_pose: Option<Isometry3<f64>> = None;
    let dt = 1.0 / cfg.rate_hz;
    let mut seq = 0u64;
    tracing::info!(
        rate_hz = cfg.rate_hz,
        width = w,
        height = h,
        source = if files.is_some() { "files" } else { "sim" },
        "camera ready"
    );

    let exit = EventLoop::new()
        .control(&control)
        .input(head_cmd.listener(), None)
        .input(tool.listener(), None)
        .tick(Duration::from_secs_f64(dt))
        .run(|wake| -> Result<Flow> {
            match wake {
                Wake::Input(0) => {
                    if let Some(c) = head_cmd.latest()? {
                        target = head_target(&cfg, &c).unwrap_or(target);
                    }
                }
                Wake::Input(_) => {
                    if let Some(p) = tool.latest()? {
                        tool_pose = Some(iso(&p));
                    }
                }
                Wake::Missed(_) => {}
                Wake::Tick => {
                    if a.frames.is_some_and(|n| seq >= n) {
                        return Ok(Flow::Stop);
                    }
                    let moving = if files.is_none() {
                        step_joints(&mut joints, &target, cfg.max_speed * dt)
                    } else {
                        false
                    };
                    let capture_ns = bus::monotonic_ns();
                    let _span = tracing::trace_span!("capture_pair", seq).entered();
                    let frame_idx = match &files {
                        Some(fs) if !fs.repeat && seq as usize >= fs.left.len() => {
                            return Ok(Flow::Stop);
                        }
                        Some(fs) => Some(seq as usize % fs.left.len()),
                        None => None,
                    };
                    if let (Some(fs), Some(i)) = (&files, frame_idx) {
                        joints = fs.joints[i];
                    }
                    // The pair is announced once both images are out: a reader of the
                    // left image woken before the right one is rendered would take the
                    // core the camera renders on, and its partner would come late.
                    let mut wakes = Vec::with_capacity(CAMS.len());
                    for (k, (gcam, mcam)) in CAMS.iter().enumerate() {
                        let mut loan = pubs[k].loan(len)?;
                        let image = match (&cfg.source, &files, frame_idx) {
                            (Source::Sim { scene }, _, _) => Image::Render {
                                scene,
                                renderer: &mut renderer,
                                tool: tool_pose.as_ref(),
                                pose: cfg.head.camera_pose(*gcam, &joints)?,
                                lens: &cfg.lens[k],
                                seed: scene::frame_seed(cfg.seed, 2 * seq + k as u64),
                            },
                            (_, Some(fs), Some(i)) => {
                                Image::File(if k == 0 { &fs.left[i] } else { &fs.right[i] })
                            }
                            _ => bail!("no frame source"),
                        };
                        image.fill(&cfg, loan.payload_mut())?;
                        *loan.header_mut() = FrameHeader::rgb8(
                            *mcam,
                            seq,
                            capture_ns,
                            bus::monotonic_ns(),
                            w,
                            h,
                            stride,
                            &joints,
                        );
                        wakes.push(loan.send_deferred()?.1);
                    }
                    for w in wakes {
                        w.wake()?;
                    }
                    head_pub.send(head_state(seq, capture_ns, &joints, moving))?;
                    if let Source::Sim { scene } = &cfg.source {
                        truth_pub.send(truth(scene, seq, capture_ns, tool_pose.as_ref()))?;
                    }
                    seq += 1;
                }
            }
            Ok(Flow::Continue)
        })?;
    tracing::info!(?exit, frames = seq, "camera stopped");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joints_move_at_most_the_speed_limit_and_settle() {
        let mut j = [0.0; 4];
        let t = [0.1, -0.05, 0.0, 0.3];
        let mut n = 0;
        while step_joints(&mut j, &t, 0.01) {
            n += 1;
            assert!(n < 100);
        }
        assert_eq!(j, t);
        assert_eq!(n, 30);
    }
}
