//! The reconstructor stage: pairs a target's left and right tracks by frame and turns
//! each pair into its 3D axis pose.

pub mod estimate;
pub mod pairing;
mod stage;

pub use stage::ReconstructStage;

use crate::ConfigError;
use estimate::estimate;
use geometry::axis_fusion::{AxisFilter, Constraint, FusionConfig, PlaneObservation, SupportPrior};
use geometry::head::{PtuHeadConfig, Radial};
use geometry::{HeadModel, StereoViews};
use messages::{AxisConstraint, EllipseTrack, Pose3d, PoseStatus, TargetId, TrackStatus};
use nalgebra::{Point3, Unit, Vector3};
use pairing::{Paired, Pairer};
use serde::Deserialize;
use std::path::Path;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    /// A calibration file (relative to this config) that replaces `[head]`'s design
    /// values; see `crate::head_source`.
    head_calibration: Option<String>,
    head: PtuHeadConfig,
    pairing: RawPairing,
    support: RawSupport,
    fusion: RawFusion,
    shape: RawShape,
}

/// What each target's silhouette is modelled as, for its centroid's bias.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawShape {
    object: Shape,
    hand: Shape,
}

/// The body a blob is the image of, for where its centroid falls (see
/// `geometry::silhouette`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Shape {
    /// A solid cylinder of the size the blobs show: the centroids are corrected for
    /// the nearer end showing larger and the end cap showing on one side.
    Cylinder,
    /// A box resting on a face of the support, lying or standing: fitted to both
    /// views' blobs (`geometry::box_fit`: a box's silhouette is not symmetric about its
    /// axis, so a short one's blob axis is turned off its long edge); where no such box
    /// fits (leaning, cut by something in front), as a cylinder.
    Box,
    /// No model: the blob centroids are triangulated as they are.
    None,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSupport {
    point_m: [f64; 3],
    normal: [f64; 3],
    flatness_std_deg: f64,
    lying_max_height_m: f64,
    upright_snap_deg: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFusion {
    object_memory_frames: u64,
    hand_memory_frames: u64,
    line_angle_std_deg: f64,
    gate_chi2: f64,
    reset_chi2: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPairing {
    timeout_ms: u64,
}

pub struct Config {
    pub head: HeadModel,
    /// Each camera's lens distortion: tracks are undistorted before they are solved.
    pub distortion: [Radial; 2],
    /// The calibration file the head came from, if any.
    pub calibration: Option<std::path::PathBuf>,
    /// A side still missing this long after the other arrived is reported missing.
    pub timeout_ns: u64,
    /// The surface the object rests on (the hand rests on nothing).
    pub support: SupportPrior,
    /// The object's and the hand's axis fusion.
    pub fusion: [FusionConfig; 2],
    /// A thin blob's axis line uncertainty (rad), see `estimate::line_std`.
    pub line_std: f64,
    /// The object's and the hand's silhouette model.
    pub shape: [Shape; 2],
}

impl Config {
    /// A config without `head_calibration` (nothing else to read).
    pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
        Self::parse_with(text, path, &|p| {
            Err(std::io::Error::other(format!(
                "{} is not read here (Config::parse_with reads calibrations)",
                p.display()
            )))
        })
    }

    /// The config, its `head_calibration` file read by `read`.
    pub fn parse_with(
        text: &str,
        path: &Path,
        read: &dyn Fn(&Path) -> std::io::Result<String>,
    ) -> Result<Config, ConfigError> {
        Self::parse_overriding(text, path, None, read)
    }

    /// As [`Config::parse_with`], with `calibration` (a command line's) in place of the
    /// config's `head_calibration`.
    pub fn parse_overriding(
        text: &str,
        path: &Path,
        calibration: Option<&Path>,
        read: &dyn Fn(&Path) -> std::io::Result<String>,
    ) -> Result<Config, ConfigError> {
        let f = path.display();
        let mut raw: Raw = toml::from_str(text).map_err(|e| ConfigError(format!("{f}: {e}")))?;
        if let Some(c) = calibration {
            raw.head_calibration = Some(c.display().to_string());
        }
        let believed = crate::head_source::believed_head(
            &raw.head,
            raw.head_calibration.as_deref(),
            path,
            read,
        )?;
        let head = believed.model;
        if !(1..=10_000).contains(&raw.pairing.timeout_ms) {
            return Err(ConfigError(format!(
                "{f}: pairing.timeout_ms = {}: must be 1..=10000",
                raw.pairing.timeout_ms
            )));
        }
        let (support, fusion, line_std) = fusion_config(&raw.support, &raw.fusion, &f.to_string())?;
        Ok(Config {
            head,
            distortion: believed.distortion,
            calibration: believed.calibration,
            timeout_ns: raw.pairing.timeout_ms * 1_000_000,
            support,
            fusion,
            line_std,
            shape: [raw.shape.object, raw.shape.hand],
        })
    }
}

/// `[support]` and `[fusion]`, validated.
fn fusion_config(
    s: &RawSupport,
    f: &RawFusion,
    file: &str,
) -> Result<(SupportPrior, [FusionConfig; 2], f64), ConfigError> {
    let bad = |k: &str, v: String, m: &str| ConfigError(format!("{file}: {k} = {v}: {m}"));
    let normal = Unit::try_new(Vector3::from(s.normal), 1e-9)
        .filter(|_| s.normal.iter().all(|x| x.is_finite()))
        .ok_or_else(|| {
            bad(
                "support.normal",
                format!("{:?}", s.normal),
                "needs a non-zero finite [x, y, z]",
            )
        })?;
    if !s.point_m.iter().all(|x| x.is_finite()) {
        return Err(bad(
            "support.point_m",
            format!("{:?}", s.point_m),
            "must be finite",
        ));
    }
    let angle = |k: &str, v: f64, max: f64| {
        if v.is_finite() && v > 0.0 && v <= max {
            Ok(v.to_radians())
        } else {
            Err(bad(
                k,
                v.to_string(),
                &format!("must be in (0, {max}] degrees"),
            ))
        }
    };
    let positive = |k: &str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(bad(k, v.to_string(), "must be a positive number"))
        }
    };
    let support = SupportPrior {
        point: Point3::from(s.point_m),
        normal,
        std: angle("support.flatness_std_deg", s.flatness_std_deg, 10.0)?,
        lying_max_height: positive("support.lying_max_height_m", s.lying_max_height_m)?,
        upright_snap: angle("support.upright_snap_deg", s.upright_snap_deg, 10.0)?,
    };
    let tc = |k: &str, n: u64| {
        if n <= 10_000 {
            Ok(n)
        } else {
            Err(bad(k, n.to_string(), "must be 0..=10000"))
        }
    };
    let fc = |t: u64| FusionConfig {
        memory_frames: t,
        gate_chi2: f.gate_chi2,
        reset_chi2: f.reset_chi2,
    };
    positive("fusion.gate_chi2", f.gate_chi2)?;
    positive("fusion.reset_chi2", f.reset_chi2)?;
    let fusion = [
        fc(tc("fusion.object_memory_frames", f.object_memory_frames)?),
        fc(tc("fusion.hand_memory_frames", f.hand_memory_frames)?),
    ];
    let line = angle("fusion.line_angle_std_deg", f.line_angle_std_deg, 10.0)?;
    Ok((support, fusion, line))
}

/// The longest a pose is held while the hand hides the target (ns): longer than a
/// grasp's final approach, short against what a held object does after it.
pub const MAX_HOLD_NS: u64 = 10_000_000_000;

/// One target's reconstruction state: the pairer and the previous axis, which orients
/// the next one so the axis does not flip sign from frame to frame.
pub struct Target {
    pub id: TargetId,
    pub pairer: Pairer,
    last_axis: Option<Vector3<f64>>,
    /// The last pose measured in full view (what a hidden frame publishes again).
    pub(super) last_seen: Option<Pose3d>,
    /// The head's joints at the last paired frame, and the paired frames since they
    /// last moved: a frame while the trackers settle after a head move is no full view
    /// to keep and does not enter the fusion's memory (see [`HEAD_MOVE_RAD`]).
    last_joints: Option<[f64; messages::MAX_HEAD_JOINTS]>,
    since_move: u32,
    filter: AxisFilter,
}

/// A frame whose head joints differ from the previous pair's by more than this (rad,
/// any joint) comes right after a head move. The trackers' windows lag a gaze
/// saccade (3-5 deg, 25-45 px in one frame): measured in the whole-space eval (seed
/// 11 scene 29), the first pose after one was 14-17 cm off and the second 5 cm, the
/// third right again. Kept as the full view, the first was what the object was held
/// at while the hand closed in; fused, it restarted the axis fusion, whose next poses
/// drifted in from 3 cm.
pub const HEAD_MOVE_RAD: f64 = 0.0087; // 0.5 degrees

/// The frames, from the one a head move shows in, that the trackers settle in.
pub const HEAD_SETTLE_FRAMES: u32 = 2;

/// The largest change of any joint between two joint vectors (rad; a head's unused
/// slots are zero in both).
fn joints_moved(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

impl Target {
    pub fn new(id: TargetId) -> Target {
        Target {
            id,
            pairer: Pairer::default(),
            last_axis: None,
            last_seen: None,
            last_joints: None,
            since_move: HEAD_SETTLE_FRAMES,
            filter: AxisFilter::new(),
        }
    }

    /// The pose of one paired (or half-missing) frame. The caller sets
    /// [`messages::Stage::Reconstructor`] when it publishes.
    pub fn solve(&mut self, cfg: &Config, paired: Paired) -> Pose3d {
        self.solve_hidden(cfg, paired, 0)
    }

    /// As [`Target::solve`], the target's blob overlapped by the hand's in the images
    /// of `hidden` (bit 0 left, bit 1 right): then the last pose measured in full view
    /// is published again for this frame, marked so (a partly hidden blob pulls the
    /// axis and centre; the target does not move while the hand closes in). The frame
    /// is measured (and marked) when there is no full view yet, or when the last is
    /// older than [`MAX_HOLD_NS`] (a grasped object moves with the hand). A frame while
    /// the trackers settle after a head move ([`HEAD_SETTLE_FRAMES`]) is measured and
    /// published, but neither kept as the full view nor fused into the axis memory.
    pub fn solve_hidden(&mut self, cfg: &Config, paired: Paired, hidden: u32) -> Pose3d {
        if let Paired::Both(l, _) = &paired {
            let j = l.head_joints;
            let moved = self
                .last_joints
                .is_some_and(|last| joints_moved(&last, &j) > HEAD_MOVE_RAD);
            self.since_move = if moved {
                0
            } else {
                self.since_move.saturating_add(1)
            };
            self.last_joints = Some(j);
        }
        let settling = self.since_move < HEAD_SETTLE_FRAMES;
        if hidden != 0
            && let (Paired::Both(l, r), Some(last)) = (&paired, self.last_seen)
            && l.status == TrackStatus::Tracked.code()
            && r.status == TrackStatus::Tracked.code()
            && l.stamp.capture_ns.saturating_sub(last.stamp.capture_ns) <= MAX_HOLD_NS
        {
            return Pose3d {
                stamp: l.stamp,
                stages: l.stages.merge_latest(&r.stages),
                hidden,
                ..last
            };
        }
        let mut pose = self.measure(cfg, paired, settling);
        if pose.status == PoseStatus::Valid.code() {
            if hidden == 0 && !settling {
                self.last_seen = Some(pose);
            } else {
                // Measured though overlapped (no full view yet, or held too long):
                // said so. Settling after a head move: published, not kept.
                pose.hidden = hidden;
            }
        }
        pose
    }

    fn measure(&mut self, cfg: &Config, paired: Paired, settling: bool) -> Pose3d {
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
        let (l, r) = (
            undistorted(&l, &views.left.intrinsics, &cfg.distortion[0]),
            undistorted(&r, &views.right.intrinsics, &cfg.distortion[1]),
        );
        let reference = self.last_axis.unwrap_or_else(Vector3::z);
        let k = usize::from(self.id != TargetId::Object);
        match estimate(&views, &l, &r, &reference, cfg.line_std) {
            Ok(e) => {
                let (mut axis, std, mut constraint, frames) =
                    self.fuse(cfg, &e, l.stamp.seq, &reference, settling);
                // The object a box resting on the table (lying or standing): the box
                // fitted to the blobs decides its axis and centre.
                let lying_box = (cfg.shape[k] == Shape::Box && self.id == TargetId::Object)
                    .then(|| estimate::fit_box(&views, (&l, &r), &e.position, &axis, &cfg.support))
                    .flatten();
                if let Some(b) = &lying_box {
                    axis = if b.axis.dot(&reference) < 0.0 {
                        -b.axis
                    } else {
                        b.axis
                    };
                    constraint = if b.standing {
                        AxisConstraint::Upright
                    } else {
                        AxisConstraint::Lying
                    };
                }
                self.last_axis = Some(axis.into_inner());
                let position = match cfg.shape[k] {
                    _ if lying_box.is_some() => lying_box.map_or(e.position, |b| b.centre),
                    Shape::Cylinder | Shape::Box => {
                        let refined = estimate::refine_position(&views, &l, &r, &e.position, &axis);
                        // The object's blob cut short by something in front of it in
                        // one view or both: the centre of the views' united extent.
                        let cut = (self.id == TargetId::Object)
                            .then(|| {
                                estimate::unhidden_centre(
                                    &views,
                                    (&l, &r),
                                    &e,
                                    &refined,
                                    &axis,
                                    constraint,
                                    &cfg.support,
                                )
                            })
                            .flatten();
                        cut.map_or(refined, |(c, _)| c)
                    }
                    Shape::None => e.position,
                };
                pose.status = PoseStatus::Valid.code();
                pose.position = position.coords.into();
                pose.axis = axis.into_inner().into();
                pose.residual_px = e.residual_px;
                pose.pairing_margin_px = e.pairing_margin_px;
                pose.plane_angle_deg = e.plane_angle.to_degrees();
                pose.axis_std_deg = std.to_degrees();
                pose.position_std_m = position_std(&views, &e.position);
                pose.axis_constraint = constraint.code();
                pose.fused_frames = frames;
            }
            Err(_) => pose.status = PoseStatus::IllConditioned.code(),
        }
        pose
    }

    /// The frame's planes into the target's fusion: the published axis, its std (rad),
    /// the constraint that fixed it and the frames fused. Unconstrained and
    /// ill-conditioned, the per-frame endpoint axis is published (it is the better
    /// guess), with the fusion's honest std. `settling`: the frame is fused into a
    /// copy, the memory stays as it was.
    fn fuse(
        &mut self,
        cfg: &Config,
        e: &estimate::Estimate,
        seq: u64,
        reference: &Vector3<f64>,
        settling: bool,
    ) -> (Unit<Vector3<f64>>, f64, AxisConstraint, u32) {
        let planes: Vec<PlaneObservation> = e.planes.iter().flatten().copied().collect();
        let object = self.id == TargetId::Object;
        let support = object.then_some(&cfg.support);
        let k = usize::from(!object);
        let mut scratch;
        let filter = if settling {
            scratch = self.filter.clone();
            &mut scratch
        } else {
            &mut self.filter
        };
        let Some(f) = filter.update(
            seq,
            &planes,
            &e.position,
            support,
            &cfg.fusion[k],
            reference,
        ) else {
            return (e.axis, f64::INFINITY, AxisConstraint::None, 0);
        };
        let constraint = match f.constraint {
            Constraint::None => AxisConstraint::None,
            Constraint::Lying => AxisConstraint::Lying,
            Constraint::Upright => AxisConstraint::Upright,
        };
        let axis = if f.constraint == Constraint::None && !e.from_planes {
            e.axis
        } else {
            f.axis
        };
        (axis, f.std, constraint, f.frames.round() as u32)
    }
}

/// A track in the pinhole image: its points undistorted, its box scaled by the lens's
/// local magnification at the centroid (to first order: a blob is small against the
/// distortion's scale).
fn undistorted(t: &EllipseTrack, k: &geometry::Intrinsics, d: &Radial) -> EllipseTrack {
    if d.is_none() {
        return *t;
    }
    let u = |p: [f64; 2]| {
        let q = d.undistort(k, nalgebra::Point2::new(p[0], p[1]));
        [q.x, q.y]
    };
    let c = u(t.centroid);
    let (x, y) = ((c[0] - k.cx) / k.fx, (c[1] - k.cy) / k.fy);
    let m = d.factor(x * x + y * y);
    EllipseTrack {
        center: u(t.center),
        centroid: c,
        p1: u(t.p1),
        p2: u(t.p2),
        q1: u(t.q1),
        q2: u(t.q2),
        axis_p1: u(t.axis_p1),
        axis_p2: u(t.axis_p2),
        size: [t.size[0] / m, t.size[1] / m],
        ..*t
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

/// Standard deviation (m) of a triangulated point along the worst (depth) direction for
/// half a pixel of disparity noise: `z² σ_d / (f b)`.
fn position_std(views: &StereoViews, p: &Point3<f64>) -> f64 {
    let (cl, cr) = (views.left.centre(), views.right.centre());
    let baseline = (cl - cr).norm();
    let z = (p - nalgebra::center(&cl, &cr)).norm();
    let f = views.left.intrinsics.fx;
    if baseline > 0.0 && f > 0.0 {
        z * z * 0.5 / (f * baseline)
    } else {
        f64::INFINITY
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod config_tests;
