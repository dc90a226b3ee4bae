//! The reconstructor stage: pairs a target's left and right tracks by frame and turns
//! each pair into its 3D axis pose.

pub mod estimate;
pub mod pairing;
mod stage;

pub use stage::ReconstructStage;

use crate::ConfigError;
use estimate::estimate;
use geometry::head::PtuHeadConfig;
use geometry::{HeadModel, StereoViews};
use messages::{EllipseTrack, Pose3d, PoseStatus, TargetId, TrackStatus};
use nalgebra::Vector3;
use pairing::{Paired, Pairer};
use serde::Deserialize;
use std::path::Path;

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
    /// A side still missing this long after the other arrived is reported missing.
    pub timeout_ns: u64,
}

impl Config {
    pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
        let f = path.display();
        let raw: Raw = toml::from_str(text).map_err(|e| ConfigError(format!("{f}: {e}")))?;
        let head = raw
            .head
            .build()
            .map_err(|e| ConfigError(format!("{f}: head.{e}")))?;
        if !(1..=10_000).contains(&raw.pairing.timeout_ms) {
            return Err(ConfigError(format!(
                "{f}: pairing.timeout_ms = {}: must be 1..=10000",
                raw.pairing.timeout_ms
            )));
        }
        Ok(Config {
            head,
            timeout_ns: raw.pairing.timeout_ms * 1_000_000,
        })
    }
}

/// One target's reconstruction state: the pairer and the previous axis, which orients
/// the next one so the axis does not flip sign from frame to frame.
pub struct Target {
    pub id: TargetId,
    pub pairer: Pairer,
    last_axis: Option<Vector3<f64>>,
}

impl Target {
    pub fn new(id: TargetId) -> Target {
        Target {
            id,
            pairer: Pairer::default(),
            last_axis: None,
        }
    }

    /// The pose of one paired (or half-missing) frame. The caller sets
    /// [`messages::Stage::Reconstructor`] when it publishes.
    pub fn solve(&mut self, cfg: &Config, paired: Paired) -> Pose3d {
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
        let Ok(views) = StereoViews::from_head(&cfg.head, joints) else {
            // Joint angles the head model refuses (count, limits): nothing to triangulate.
            pose.status = PoseStatus::IllConditioned.code();
            return pose;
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
            Err(_) => pose.status = PoseStatus::IllConditioned.code(),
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
