use anyhow::{Context, Result, bail};
use bus::{Bus, EventLoop, Flow, Wake};
use geometry::head::PtuHeadConfig;
use geometry::{CameraId, HeadModel};
use messages::{HeadCommand, HeadState, MAX_HEAD_JOINTS, Pose3d, PoseStatus, topics};
use nalgebra::{Point3, Vector3};
use stages::gaze_search::{Search, SearchConfig};
use std::path::{Path, PathBuf};

#[derive(clap::Parser, Debug)]
#[command(about = "Gaze control: keep the target and the hand in view")]
pub struct Args {
    /// Any TOML file with the head's calibrated [head] table (the reconstructor's).
    #[arg(long, default_value = "config/reconstructor.toml")]
    pub head_config: PathBuf,
    /// A head calibration file (`grasp calibrate`) in place of the head config's
    /// `head_calibration`.
    #[arg(long)]
    pub head_calibration: Option<PathBuf>,
    /// The search for a target out of view ([search]).
    #[arg(long, default_value = "config/gaze.toml")]
    pub config: PathBuf,
    /// Re-aim only when the fixation point is this far off the optical axes (deg).
    #[arg(long, default_value_t = 3.0)]
    pub deadband_deg: f64,
    /// At most one head command per this many milliseconds.
    #[arg(long, default_value_t = 250)]
    pub min_interval_ms: u64,
    /// Poses older than this are not followed (ms).
    #[arg(long, default_value_t = 300)]
    pub pose_deadline_ms: u64,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

/// The believed head of a config with the head's `[head]` table (the
/// reconstructor's), or its `head_calibration` file built on it. The lens's distortion
/// is not needed here: fixation centres a point, where distortion vanishes.
pub fn load_head(path: &Path, calibration_override: Option<&Path>) -> Result<HeadModel> {
    let f = path.display();
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read head config {f}"))?;
    let v: toml::Value = toml::from_str(&text).map_err(|e| anyhow::anyhow!("{f}: {e}"))?;
    let Some(h) = v.get("head") else {
        bail!("{f}: no [head] table")
    };
    let cfg: PtuHeadConfig = h
        .clone()
        .try_into()
        .map_err(|e| anyhow::anyhow!("{f}: head: {e}"))?;
    let given = calibration_override.map(|c| {
        std::path::absolute(c)
            .unwrap_or_else(|_| c.to_path_buf())
            .display()
            .to_string()
    });
    let calibration = match (&given, v.get("head_calibration")) {
        (Some(c), _) => Some(c.as_str()),
        (None, None) => None,
        (None, Some(toml::Value::String(s))) => Some(s.as_str()),
        (None, Some(other)) => bail!("{f}: head_calibration = {other}: must be a file name"),
    };
    let believed = stages::head_source::believed_head(&cfg, calibration, path, &|p| {
        std::fs::read_to_string(p)
    })?;
    Ok(believed.model)
}

/// Largest angle between a camera's optical axis and the ray to `p` (rad).
fn off_axis(head: &HeadModel, joints: &[f64], p: &Point3<f64>) -> Result<f64> {
    let mut worst = 0.0f64;
    for cam in CameraId::BOTH {
        let pose = head.camera_pose(cam, joints)?;
        let ray = pose.inverse() * p;
        let a = ray
            .coords
            .normalize()
            .dot(&Vector3::z())
            .clamp(-1.0, 1.0)
            .acos();
        worst = worst.max(a);
    }
    Ok(worst)
}

fn fresh(p: &Option<Pose3d>, now: u64, deadline_ns: u64) -> Option<Point3<f64>> {
    p.filter(|p| {
        p.status == PoseStatus::Valid.code() && now.saturating_sub(p.stamp.capture_ns) < deadline_ns
    })
    .map(|p| Point3::from(Vector3::from(p.position)))
}

pub fn load_search(path: &Path) -> Result<SearchConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the gaze config {}", path.display()))?;
    Ok(SearchConfig::parse(&text, path)?)
}

/// A head command fixating `point` from the state `st`.
fn fixate_command(
    head: &HeadModel,
    st: &HeadState,
    point: &Point3<f64>,
    seq: u64,
    now: u64,
) -> Result<HeadCommand> {
    let joints = &st.joints[..(st.joint_count as usize).min(MAX_HEAD_JOINTS)];
    let sol = head.fixate(point, joints)?;
    let mut c = HeadCommand {
        seq,
        time_ns: now,
        joint_count: st.joint_count,
        ..HeadCommand::default()
    };
    let n = (st.joint_count as usize).min(MAX_HEAD_JOINTS);
    c.joints[..n].copy_from_slice(&sol.joints.as_slice()[..n]);
    Ok(c)
}

pub fn run(a: &Args, head: HeadModel, search: SearchConfig) -> Result<()> {
    let bus = Bus::open(&a.bus.options(), "gaze")?;
    let obj = bus.subscriber::<Pose3d>(topics::POSE_OBJECT)?;
    let hand = bus.subscriber::<Pose3d>(topics::POSE_HAND)?;
    let state = bus.subscriber::<HeadState>(topics::HEAD_STATE)?;
    let cmd = bus.publisher::<HeadCommand>(topics::HEAD_COMMAND)?;
    let control = bus.control()?;
    let (mut o, mut h, mut s): (Option<Pose3d>, Option<Pose3d>, Option<HeadState>) =
        (None, None, None);
    let mut last_cmd_ns = 0u64;
    let mut seq = 0u64;
    let deadline = a.pose_deadline_ms * 1_000_000;
    let mut search = Search::new(search, bus::monotonic_ns());
    tracing::info!(deadband_deg = a.deadband_deg, "gaze ready");
    let exit = EventLoop::new()
        .control(&control)
        .input(obj.listener(), None)
        .input(hand.listener(), None)
        .input(state.listener(), None)
        .tick(std::time::Duration::from_millis(100))
        .run(|w| -> Result<Flow> {
            let _span = tracing::trace_span!("gaze", wake = ?w).entered();
            match w {
                Wake::Input(0) => o = obj.latest()?.or(o),
                Wake::Input(1) => h = hand.latest()?.or(h),
                Wake::Input(_) => {
                    s = state.latest()?.or(s);
                    return Ok(Flow::Continue);
                }
                Wake::Tick => {}
                _ => return Ok(Flow::Continue),
            }
            let now = bus::monotonic_ns();
            let Some(st) = s else {
                return Ok(Flow::Continue);
            };
            let Some(target) = fresh(&o, now, deadline) else {
                // Not in view (of both cameras): scan the table.
                if let Some(p) = search.next(now) {
                    cmd.send(fixate_command(&head, &st, &p, seq, now)?)?;
                    tracing::info!(point = ?p.coords.as_slice(), "target not in view: searching");
                    last_cmd_ns = now;
                    seq += 1;
                }
                return Ok(Flow::Continue);
            };
            if search.searching() {
                tracing::info!("target found");
            }
            search.seen(now);
            if st.moving != 0 || now.saturating_sub(last_cmd_ns) < a.min_interval_ms * 1_000_000 {
                return Ok(Flow::Continue);
            }
            // Both in view: look between them; the target alone otherwise.
            let point = match fresh(&h, now, deadline) {
                Some(hp) => Point3::from((target.coords + hp.coords) * 0.5),
                None => target,
            };
            let joints = &st.joints[..(st.joint_count as usize).min(MAX_HEAD_JOINTS)];
            if off_axis(&head, joints, &point)? < a.deadband_deg.to_radians() {
                return Ok(Flow::Continue);
            }
            cmd.send(fixate_command(&head, &st, &point, seq, now)?)?;
            tracing::debug!(point = ?point.coords.as_slice(), "re-aiming the head");
            last_cmd_ns = now;
            seq += 1;
            Ok(Flow::Continue)
        })?;
    tracing::info!(?exit, commands = seq, "gaze stopped");
    Ok(())
}
