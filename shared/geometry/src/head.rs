//! Head kinematics: each camera's pose is a chain of fixed transforms and revolute joints
//! applied from the world outward, `world_from_camera = L0 · L1 · … · Ln`.
//!
//! Default PTU head (the interactive-grasp paper's chain, eq. 2 `T_wc = T_wp T_pg T_gc`),
//! per camera, with s = −1 for the left and +1 for the right unit:
//! 1. `T_wp`: pure translation (s · baseline/2, 0, 0);
//! 2. pan: revolute about the unit's vertical axis (+z);
//! 3. tilt: revolute about the unit's horizontal axis (+x) *after* pan;
//! 4. `T_gc`: optical-centre offset (default 4 cm forward, 3 cm up, in gaze axes) and the
//!    fixed rotation gaze → camera axes (camera x = gaze x, y = −gaze z, z = gaze y,
//!    i.e. Rx(−90°)), so at pan = tilt = 0 the camera looks along world +y.
//!
//! Joint signs follow the right-hand rule about those axes: **positive pan turns the
//! camera to the left (toward −x), positive tilt looks up.**
//!
//! Head joint vector layout (at most [`MAX_HEAD_JOINTS`]; messages carry `[f64; 6]` plus a
//! count, see [`HeadJoints`]):
//! * PTU head (`ptu_default`): `[left_pan, left_tilt, right_pan, right_tilt]`.
//! * Shared-neck head (`neck_default`, Baltazar/iCub style):
//!   `[neck_pan, neck_tilt, left_eye_pan, right_eye_pan]`.
//!
//! Forward kinematics does not enforce joint limits: encoders report what the head did.
//! The gaze solver clamps its answer and says so.

use crate::GeometryError;
use crate::camera::{CameraView, Intrinsics};
use nalgebra::{Isometry3, Matrix3x4, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

mod calibrated;
mod params;
pub use calibrated::*;
pub use params::*;

/// Largest supported head joint vector (fixed by the message layout).
pub const MAX_HEAD_JOINTS: usize = 6;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraId {
    Left,
    Right,
}

impl CameraId {
    pub const BOTH: [CameraId; 2] = [CameraId::Left, CameraId::Right];

    pub fn index(self) -> usize {
        match self {
            CameraId::Left => 0,
            CameraId::Right => 1,
        }
    }
}

/// A fixed-capacity head joint vector matching the message layout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadJoints {
    pub values: [f64; MAX_HEAD_JOINTS],
    pub count: usize,
}

impl HeadJoints {
    pub fn from_slice(joints: &[f64]) -> Result<Self, GeometryError> {
        if joints.len() > MAX_HEAD_JOINTS {
            return Err(GeometryError::TooManyJoints {
                max: MAX_HEAD_JOINTS,
                got: joints.len(),
            });
        }
        let mut values = [0.0; MAX_HEAD_JOINTS];
        values[..joints.len()].copy_from_slice(joints);
        Ok(Self {
            values,
            count: joints.len(),
        })
    }

    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.count.min(MAX_HEAD_JOINTS)]
    }
}

/// One link of a camera chain, as configured (serde-friendly: plain arrays, radians).
/// In TOML: `{ type = "fixed", translation = [x, y, z], rotation_vector = [rx, ry, rz] }`
/// or `{ type = "revolute", axis = [0, 0, 1], joint = 0, offset = 0.0 }`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum LinkParams {
    /// `parent_from_child` = translation · rotation (rotation vector = axis · angle).
    Fixed {
        translation: [f64; 3],
        #[serde(default)]
        rotation_vector: [f64; 3],
    },
    /// Rotation by `joints[joint] + offset` about `axis` (in the parent link's axes,
    /// through its origin).
    Revolute {
        axis: [f64; 3],
        joint: usize,
        #[serde(default)]
        offset: f64,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointParams {
    pub name: String,
    /// Radians.
    pub min: f64,
    /// Radians.
    pub max: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraChainParams {
    pub intrinsics: Intrinsics,
    /// Applied from the world outward.
    pub links: Vec<LinkParams>,
    /// The joints the gaze solver moves to centre a point in this camera: [pan, tilt].
    pub gaze_joints: [usize; 2],
}

/// Everything needed to build a [`HeadModel`]; a service fills it from TOML.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeadParams {
    pub joints: Vec<JointParams>,
    pub left: CameraChainParams,
    pub right: CameraChainParams,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Link {
    Fixed(Isometry3<f64>),
    Revolute {
        axis: Unit<Vector3<f64>>,
        joint: usize,
        offset: f64,
    },
}

/// A validated head model.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadModel {
    params: HeadParams,
    chains: [Vec<Link>; 2],
}

/// Result of the gaze solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GazeSolution {
    /// Full joint vector: the input with the gaze joints replaced (and clamped to limits).
    pub joints: HeadJoints,
    /// Remaining angular offset of the point from the optical axis (rad, root-sum-square
    /// over the cameras involved), after clamping.
    pub residual_rad: f64,
    /// A gaze joint hit its limit: the point is not centred.
    pub clamped: bool,
    /// Gauss–Newton reached its tolerance before clamping.
    pub converged: bool,
    pub iterations: usize,
}

impl HeadModel {
    /// The default PTU head ([`PtuHeadSpec::default`]).
    pub fn ptu_default() -> Self {
        Self::ptu(&PtuHeadSpec::default())
    }

    pub fn ptu(spec: &PtuHeadSpec) -> Self {
        Self::from_trusted(HeadParams::ptu(spec))
    }

    /// The example shared-neck head ([`HeadParams::neck`]) with baseline 0.07 m (iCub-like).
    pub fn neck_default() -> Self {
        Self::from_trusted(HeadParams::neck(0.07, Intrinsics::DEFAULT_VGA))
    }

    /// Built-in parameter sets are valid by construction; a failure here would be a bug in
    /// this file, caught by the tests, so fall back to an empty-chain model rather than panic.
    fn from_trusted(params: HeadParams) -> Self {
        Self::from_params(params.clone()).unwrap_or(HeadModel {
            params,
            chains: [Vec::new(), Vec::new()],
        })
    }

    pub fn from_params(params: HeadParams) -> Result<Self, GeometryError> {
        let count = params.joints.len();
        if count > MAX_HEAD_JOINTS {
            return Err(GeometryError::TooManyJoints {
                max: MAX_HEAD_JOINTS,
                got: count,
            });
        }
        for (i, j) in params.joints.iter().enumerate() {
            if !(j.min.is_finite() && j.max.is_finite()) || j.min > j.max {
                return Err(GeometryError::InvalidJointLimits {
                    joint: i,
                    min: j.min,
                    max: j.max,
                });
            }
        }
        let mut chains: [Vec<Link>; 2] = [Vec::new(), Vec::new()];
        for cam in CameraId::BOTH {
            let chain = match cam {
                CameraId::Left => &params.left,
                CameraId::Right => &params.right,
            };
            let k = &chain.intrinsics;
            let ok =
                [k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) && k.fx > 0.0 && k.fy > 0.0;
            if !ok {
                return Err(GeometryError::InvalidParameter { what: "intrinsics" });
            }
            for &joint in &chain.gaze_joints {
                if joint >= count {
                    return Err(GeometryError::JointIndexOutOfRange {
                        camera: cam,
                        link: usize::MAX,
                        joint,
                        count,
                    });
                }
            }
            for (li, link) in chain.links.iter().enumerate() {
                let built = match link {
                    LinkParams::Fixed {
                        translation,
                        rotation_vector,
                    } => {
                        if !finite3(translation) || !finite3(rotation_vector) {
                            return Err(GeometryError::InvalidParameter { what: "fixed link" });
                        }
                        Link::Fixed(Isometry3::from_parts(
                            Translation3::from(Vector3::from(*translation)),
                            UnitQuaternion::from_scaled_axis(Vector3::from(*rotation_vector)),
                        ))
                    }
                    LinkParams::Revolute {
                        axis,
                        joint,
                        offset,
                    } => {
                        if *joint >= count {
                            return Err(GeometryError::JointIndexOutOfRange {
                                camera: cam,
                                link: li,
                                joint: *joint,
                                count,
                            });
                        }
                        let v = Vector3::from(*axis);
                        let axis = Unit::try_new(v, 1e-12)
                            .filter(|_| finite3(axis) && offset.is_finite())
                            .ok_or(GeometryError::InvalidParameter {
                                what: "revolute axis",
                            })?;
                        Link::Revolute {
                            axis,
                            joint: *joint,
                            offset: *offset,
                        }
                    }
                };
                chains[cam.index()].push(built);
            }
        }
        Ok(Self { params, chains })
    }

    pub fn params(&self) -> &HeadParams {
        &self.params
    }

    pub fn joint_count(&self) -> usize {
        self.params.joints.len()
    }

    /// Per-joint limits (radians), indexed like the joint vector.
    pub fn joint_limits(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.params.joints.iter().map(|j| (j.min, j.max))
    }

    pub fn within_limits(&self, joints: &[f64]) -> bool {
        joints.len() == self.joint_count()
            && self
                .params
                .joints
                .iter()
                .zip(joints)
                .all(|(l, &q)| q >= l.min && q <= l.max)
    }

    pub fn intrinsics(&self, cam: CameraId) -> &Intrinsics {
        match cam {
            CameraId::Left => &self.params.left.intrinsics,
            CameraId::Right => &self.params.right.intrinsics,
        }
    }

    fn check(&self, joints: &[f64]) -> Result<(), GeometryError> {
        if joints.len() != self.joint_count() {
            return Err(GeometryError::JointCountMismatch {
                expected: self.joint_count(),
                got: joints.len(),
            });
        }
        if joints.iter().any(|q| !q.is_finite()) {
            return Err(GeometryError::NonFinite {
                what: "head joints",
            });
        }
        Ok(())
    }

    fn pose_unchecked(&self, cam: CameraId, joints: &[f64]) -> Isometry3<f64> {
        let mut pose = Isometry3::identity();
        for link in &self.chains[cam.index()] {
            match link {
                Link::Fixed(t) => pose *= t,
                Link::Revolute {
                    axis,
                    joint,
                    offset,
                } => {
                    // Indices were validated against the joint count in `from_params`.
                    let q = joints.get(*joint).copied().unwrap_or(0.0) + offset;
                    pose *= UnitQuaternion::from_axis_angle(axis, q);
                }
            }
        }
        pose
    }

    /// `world_from_camera` for the given head joints.
    pub fn camera_pose(
        &self,
        cam: CameraId,
        joints: &[f64],
    ) -> Result<Isometry3<f64>, GeometryError> {
        self.check(joints)?;
        Ok(self.pose_unchecked(cam, joints))
    }

    /// Intrinsics and pose together.
    pub fn view(&self, cam: CameraId, joints: &[f64]) -> Result<CameraView, GeometryError> {
        Ok(CameraView {
            intrinsics: *self.intrinsics(cam),
            world_from_camera: self.camera_pose(cam, joints)?,
        })
    }

    /// A = K [I|0] T_cw (the interactive-grasp paper's eq. 4, `A = cP T_cg T_gp T_pw`).
    pub fn projection(
        &self,
        cam: CameraId,
        joints: &[f64],
    ) -> Result<Matrix3x4<f64>, GeometryError> {
        Ok(self.view(cam, joints)?.projection())
    }

    /// Pan/tilt (the camera's configured gaze joints) that put `point` on the optical axis
    /// of `cam`, starting from `joints`; other joints are left unchanged.
    pub fn gaze(
        &self,
        cam: CameraId,
        point: &Point3<f64>,
        joints: &[f64],
    ) -> Result<GazeSolution, GeometryError> {
        let g = self.gaze_joints(cam);
        self.solve_gaze(&[cam], &g, point, joints)
    }

    /// Both cameras fixate `point`, moving the union of both cameras' gaze joints (least
    /// squares when the head cannot centre it in both, e.g. a shared tilt).
    pub fn fixate(
        &self,
        point: &Point3<f64>,
        joints: &[f64],
    ) -> Result<GazeSolution, GeometryError> {
        let mut free: Vec<usize> = Vec::with_capacity(4);
        for cam in CameraId::BOTH {
            for j in self.gaze_joints(cam) {
                if !free.contains(&j) {
                    free.push(j);
                }
            }
        }
        self.solve_gaze(&CameraId::BOTH, &free, point, joints)
    }

    pub fn gaze_joints(&self, cam: CameraId) -> [usize; 2] {
        match cam {
            CameraId::Left => self.params.left.gaze_joints,
            CameraId::Right => self.params.right.gaze_joints,
        }
    }

    /// Angular offsets of the point from the optical axis: (atan2(x, z), atan2(y, √(x²+z²)))
    /// in camera coordinates. Unlike pixel offsets these stay defined (and nearly linear in
    /// pan/tilt) even for points beside or behind the camera, so Gauss–Newton converges
    /// from far-off starts.
    fn gaze_residual(&self, cams: &[CameraId], point: &Point3<f64>, q: &[f64], out: &mut [f64]) {
        for (i, &cam) in cams.iter().enumerate() {
            let p = self.pose_unchecked(cam, q).inverse_transform_point(point);
            out[2 * i] = p.x.atan2(p.z);
            out[2 * i + 1] = p.y.atan2(p.x.hypot(p.z));
        }
    }

    fn solve_gaze(
        &self,
        cams: &[CameraId],
        free: &[usize],
        point: &Point3<f64>,
        joints: &[f64],
    ) -> Result<GazeSolution, GeometryError> {
        self.check(joints)?;
        if !(point.x.is_finite() && point.y.is_finite() && point.z.is_finite()) {
            return Err(GeometryError::NonFinite { what: "gaze point" });
        }
        let n = free.len();
        let m = 2 * cams.len();
        let mut q = [0.0; MAX_HEAD_JOINTS];
        q[..joints.len()].copy_from_slice(joints);
        let nq = joints.len();
        let mut r = [0.0; 4];
        let mut rp = [0.0; 4];
        let mut rm = [0.0; 4];
        let mut converged = false;
        let mut iterations = 0;
        const H: f64 = 1e-7;
        for it in 0..50 {
            iterations = it;
            self.gaze_residual(cams, point, &q[..nq], &mut r[..m]);
            let norm: f64 = r[..m].iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm < 1e-12 {
                converged = true;
                break;
            }
            let mut jac = nalgebra::DMatrix::<f64>::zeros(m, n);
            for (c, &j) in free.iter().enumerate() {
                let q0 = q[j];
                q[j] = q0 + H;
                self.gaze_residual(cams, point, &q[..nq], &mut rp[..m]);
                q[j] = q0 - H;
                self.gaze_residual(cams, point, &q[..nq], &mut rm[..m]);
                q[j] = q0;
                for row in 0..m {
                    jac[(row, c)] = (rp[row] - rm[row]) / (2.0 * H);
                }
            }
            let rv = nalgebra::DVector::from_column_slice(&r[..m]);
            let jt = jac.transpose();
            let mut normal = &jt * &jac;
            for d in 0..n {
                normal[(d, d)] += 1e-12;
            }
            let Some(step) = normal.cholesky().map(|c| c.solve(&(-(&jt * rv)))) else {
                break;
            };
            let biggest = step.amax();
            // Limit the step so a far-off start cannot jump across a residual branch cut.
            let scale = if biggest > 0.5 { 0.5 / biggest } else { 1.0 };
            for (c, &j) in free.iter().enumerate() {
                q[j] += scale * step[c];
            }
            if biggest * scale < 1e-13 {
                converged = true;
                break;
            }
        }
        let mut clamped = false;
        for &j in free {
            let l = &self.params.joints[j];
            // Wrap first: the solver may settle on an equivalent angle off by 2π.
            let wrapped = (q[j] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            let c = wrapped.clamp(l.min, l.max);
            if c != wrapped {
                clamped = true;
            }
            q[j] = c;
        }
        self.gaze_residual(cams, point, &q[..nq], &mut r[..m]);
        let residual_rad = r[..m].iter().map(|x| x * x).sum::<f64>().sqrt();
        Ok(GazeSolution {
            joints: HeadJoints::from_slice(&q[..nq])?,
            residual_rad,
            clamped,
            converged,
            iterations,
        })
    }
}

#[cfg(test)]
mod tests;
