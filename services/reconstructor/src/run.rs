use anyhow::{Context, Result};
use bus::{Bus, EventLoop, Flow, Wake};
use geometry::head::PtuHeadConfig;
use geometry::{HeadModel, StereoViews};
use messages::{EllipseTrack, Pose3d, PoseStatus, Stage, TargetId, TrackStatus, topics};
use nalgebra::Vector3;
use reconstructor_service::estimate::estimate;
use reconstructor_service::pairing::{Paired, Pairer};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(about = "Stereo reconstruction of the object's and the hand's axes")]
pub struct Args {
    #[arg(long, default_value = "config/reconstructor.toml")]
    pub config: PathBuf,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    head: PtuHeadConfig,
    pairing: RawPairing,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPairing {
    timeout_ms: u64,
}

pub struct Config {
    pub head: HeadModel,
    pub timeout_ns: u64,
}

impl Config {
    pub fn parse(text: &str, path: &Path) -> Result<Config> {
        let f = path.display();
        let raw: Raw = toml::from_str(text).map_err(|e| anyhow::anyhow!("{f}: {e}"))?;
        let head = raw
            .head
            .build()
            .map_err(|e| anyhow::anyhow!("{f}: head.{e}"))?;
        if !(1..=10_000).contains(&raw.pairing.timeout_ms) {
            anyhow::bail!(
                "{f}: pairing.timeout_ms = {}: must be 1..=10000",
                raw.pairing.timeout_ms
            );
        }
        Ok(Config {
            head,
            timeout_ns: raw.pairing.timeout_ms * 1_000_000,
        })
    }
}

/// One target's reconstruction state: the pairer and the previous axis, which orients
/// the next one so the axis does not flip sign from frame to frame.
struct Target {
    id: TargetId,
    pairer: Pairer,
    last_axis: Option<Vector3<f64>>,
}

impl Target {
    fn solve(&mut self, cfg: &Config, paired: Paired) -> Pose3d {
        let (l, r) = match paired {
            Paired::Both(l, r) => (l, r),
            Paired::MissingLeft(r) => return status_only(self.id, &r, PoseStatus::MissingLeft),
            Paired::MissingRight(l) => return status_only(self.id, &l, PoseStatus::MissingRight),
        };
        let mut pose = status_only(self.id, &l, PoseStatus::Lost);
        pose.stages = l.stages.merge_latest(&r.stages);
        if l.status != TrackStatus::Tracked.code() || r.status != TrackStatus::Tracked.code() {
            return pose;
        }
        let joints = &l.head_joints[..(l.head_joint_count as usize).min(l.head_joints.len())];
        let views = match StereoViews::from_head(&cfg.head, joints) {
            Ok(v) => v,
            Err(e) => {
                tracing::warn!(seq = l.stamp.seq, error = %e, "head joints refused");
                pose.status = PoseStatus::IllConditioned.code();
                return pose;
            }
        };
        let reference = self.last_axis.unwrap_or_else(Vector3::z);
        match estimate(&views, &l, &r, &reference) {
            Ok(e) => {
                self.last_axis = Some(e.axis.into_inner());
                pose.status = PoseStatus::Valid.code();
                pose.position = e.position.coords.into();
                pose.axis = e.axis.into_inner().into();
                pose.residual_px = e.residual_px;
                pose.pairing_margin_px = e.pairing_margin_px;
                pose.plane_angle_deg = e.plane_angle.to_degrees();
            }
            Err(err) => {
                tracing::debug!(seq = l.stamp.seq, error = %err, "reconstruction failed");
                pose.status = PoseStatus::IllConditioned.code();
            }
        }
        pose
    }
}

fn status_only(id: TargetId, t: &EllipseTrack, status: PoseStatus) -> Pose3d {
    Pose3d {
        stamp: t.stamp,
        stages: t.stages,
        target: id.code(),
        status: status.code(),
        ..Pose3d::default()
    }
}

pub fn run(a: &Args, cfg: Config) -> Result<()> {
    let bus = Bus::open(&a.bus.options(), "reconstructor")?;
    let subs = [
        bus.subscriber::<EllipseTrack>(topics::TRACK_LEFT_OBJECT)?,
        bus.subscriber::<EllipseTrack>(topics::TRACK_RIGHT_OBJECT)?,
        bus.subscriber::<EllipseTrack>(topics::TRACK_LEFT_HAND)?,
        bus.subscriber::<EllipseTrack>(topics::TRACK_RIGHT_HAND)?,
    ];
    let pubs = [
        bus.publisher::<Pose3d>(topics::POSE_OBJECT)?,
        bus.publisher::<Pose3d>(topics::POSE_HAND)?,
    ];
    let control = bus.control_listener()?;
    let mut targets = [
        Target {
            id: TargetId::Object,
            pairer: Pairer::default(),
            last_axis: None,
        },
        Target {
            id: TargetId::Hand,
            pairer: Pairer::default(),
            last_axis: None,
        },
    ];
    let mut out = Vec::new();
    let mut counts = [0u64; 2];
    let mut lp = EventLoop::new().control(&control);
    for s in &subs {
        lp = lp.input(s.listener(), None);
    }
    tracing::info!(
        timeout_ms = cfg.timeout_ns / 1_000_000,
        "reconstructor ready"
    );
    let exit = lp
        .tick(Duration::from_nanos(cfg.timeout_ns / 2))
        .run(|w| -> Result<Flow> {
            let now = bus::monotonic_ns();
            let handle = |k: usize,
                          out: &mut Vec<Paired>,
                          targets: &mut [Target; 2],
                          counts: &mut [u64; 2]|
             -> Result<()> {
                for p in out.drain(..) {
                    let mut pose = targets[k].solve(&cfg, p);
                    pose.stages.set(Stage::Reconstructor, bus::monotonic_ns());
                    pubs[k].send(pose).context("publish pose")?;
                    counts[k] += 1;
                }
                Ok(())
            };
            match w {
                Wake::Input(i) => {
                    let k = i / 2;
                    while let Some(t) = subs[i].receive()? {
                        targets[k].pairer.push(t, i % 2 == 0, now, &mut out);
                    }
                    handle(k, &mut out, &mut targets, &mut counts)?;
                }
                Wake::Tick => {
                    for k in 0..2 {
                        targets[k].pairer.expire(now, cfg.timeout_ns, &mut out);
                        handle(k, &mut out, &mut targets, &mut counts)?;
                    }
                }
                Wake::Missed(_) => {}
            }
            Ok(Flow::Continue)
        })?;
    tracing::info!(
        ?exit,
        object_poses = counts[0],
        hand_poses = counts[1],
        "reconstructor stopped"
    );
    Ok(())
}
