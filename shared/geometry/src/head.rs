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

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Parameters for the default-shaped PTU head (two independent pan/tilt units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PtuHeadSpec {
    pub baseline: f64,
    /// Optical centre relative to the pan/tilt rotation point, in gaze axes
    /// (x right, y forward, z up), metres.
    pub optical_offset: [f64; 3],
    pub intrinsics: Intrinsics,
    pub pan_limits: (f64, f64),
    pub tilt_limits: (f64, f64),
}

impl Default for PtuHeadSpec {
    /// Baseline 0.32 m (the interactive-grasp paper), optical centre 4 cm forward and 3 cm
    /// above the rotation point, 640x480 f = 600 px, pan ±100°, tilt −60°…+30°.
    fn default() -> Self {
        Self {
            baseline: 0.32,
            optical_offset: [0.0, 0.04, 0.03],
            intrinsics: Intrinsics::DEFAULT_VGA,
            pan_limits: (-100f64.to_radians(), 100f64.to_radians()),
            tilt_limits: (-60f64.to_radians(), 30f64.to_radians()),
        }
    }
}

/// Gaze axes (x right, y forward, z up) to camera axes (x right, y down, z forward).
const GAZE_TO_CAMERA_ROTVEC: [f64; 3] = [-std::f64::consts::FRAC_PI_2, 0.0, 0.0];

impl HeadParams {
    /// Two independent pan/tilt units; joints `[left_pan, left_tilt, right_pan, right_tilt]`.
    pub fn ptu(spec: &PtuHeadSpec) -> Self {
        let chain = |sign: f64, pan: usize, tilt: usize| CameraChainParams {
            intrinsics: spec.intrinsics,
            links: vec![
                LinkParams::Fixed {
                    translation: [sign * spec.baseline / 2.0, 0.0, 0.0],
                    rotation_vector: [0.0; 3],
                },
                LinkParams::Revolute {
                    axis: [0.0, 0.0, 1.0],
                    joint: pan,
                    offset: 0.0,
                },
                LinkParams::Revolute {
                    axis: [1.0, 0.0, 0.0],
                    joint: tilt,
                    offset: 0.0,
                },
                LinkParams::Fixed {
                    translation: spec.optical_offset,
                    rotation_vector: GAZE_TO_CAMERA_ROTVEC,
                },
            ],
            gaze_joints: [pan, tilt],
        };
        let joint = |name: &str, (min, max): (f64, f64)| JointParams {
            name: name.to_owned(),
            min,
            max,
        };
        HeadParams {
            joints: vec![
                joint("left_pan", spec.pan_limits),
                joint("left_tilt", spec.tilt_limits),
                joint("right_pan", spec.pan_limits),
                joint("right_tilt", spec.tilt_limits),
            ],
            left: chain(-1.0, 0, 1),
            right: chain(1.0, 2, 3),
        }
    }

    /// Shared neck (pan then tilt at the world origin) carrying two eyes that each pan;
    /// joints `[neck_pan, neck_tilt, left_eye_pan, right_eye_pan]`. Eyes sit ±baseline/2
    /// along x, 6 cm forward and 10 cm above the neck tilt axis; the optical centre is
    /// 1 cm in front of each eye's pan axis. The gaze solver uses the eye pan and the
    /// (shared) neck tilt.
    pub fn neck(baseline: f64, intrinsics: Intrinsics) -> Self {
        let chain = |sign: f64, eye: usize| CameraChainParams {
            intrinsics,
            links: vec![
                LinkParams::Revolute {
                    axis: [0.0, 0.0, 1.0],
                    joint: 0,
                    offset: 0.0,
                },
                LinkParams::Revolute {
                    axis: [1.0, 0.0, 0.0],
                    joint: 1,
                    offset: 0.0,
                },
                LinkParams::Fixed {
                    translation: [sign * baseline / 2.0, 0.06, 0.10],
                    rotation_vector: [0.0; 3],
                },
                LinkParams::Revolute {
                    axis: [0.0, 0.0, 1.0],
                    joint: eye,
                    offset: 0.0,
                },
                LinkParams::Fixed {
                    translation: [0.0, 0.01, 0.0],
                    rotation_vector: GAZE_TO_CAMERA_ROTVEC,
                },
            ],
            gaze_joints: [eye, 1],
        };
        let joint = |name: &str, deg: (f64, f64)| JointParams {
            name: name.to_owned(),
            min: deg.0.to_radians(),
            max: deg.1.to_radians(),
        };
        HeadParams {
            joints: vec![
                joint("neck_pan", (-90.0, 90.0)),
                joint("neck_tilt", (-60.0, 30.0)),
                joint("left_eye_pan", (-40.0, 40.0)),
                joint("right_eye_pan", (-40.0, 40.0)),
            ],
            left: chain(-1.0, 2),
            right: chain(1.0, 3),
        }
    }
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
mod tests {
    use super::*;
    use nalgebra::Point2;

    fn approx(a: &Vector3<f64>, b: &Vector3<f64>, tol: f64) -> bool {
        (a - b).norm() < tol
    }

    #[test]
    fn zero_joints_cameras_look_forward_and_sit_on_the_baseline() {
        let head = HeadModel::ptu_default();
        let q = [0.0; 4];
        for (cam, sx) in [(CameraId::Left, -0.16), (CameraId::Right, 0.16)] {
            let Ok(p) = head.camera_pose(cam, &q) else {
                panic!("valid joints")
            };
            assert!(approx(
                &p.translation.vector,
                &Vector3::new(sx, 0.04, 0.03),
                1e-12
            ));
            let r = p.rotation;
            assert!(
                approx(&(r * Vector3::z()), &Vector3::y(), 1e-12),
                "optical axis"
            );
            assert!(
                approx(&(r * Vector3::x()), &Vector3::x(), 1e-12),
                "image right"
            );
            assert!(
                approx(&(r * Vector3::y()), &-Vector3::z(), 1e-12),
                "image down"
            );
        }
    }

    #[test]
    fn pan_and_tilt_signs() {
        let head = HeadModel::ptu_default();
        let pan = 0.3;
        let Ok(p) = head.camera_pose(CameraId::Left, &[pan, 0.0, 0.0, 0.0]) else {
            panic!()
        };
        let axis = p.rotation * Vector3::z();
        // Positive pan turns left (toward −x) about world up.
        assert!(approx(
            &axis,
            &Vector3::new(-pan.sin(), pan.cos(), 0.0),
            1e-12
        ));
        let Ok(p) = head.camera_pose(CameraId::Right, &[0.0, 0.0, 0.0, 0.2]) else {
            panic!()
        };
        let axis = p.rotation * Vector3::z();
        assert!(axis.z > 0.0, "positive tilt looks up");
        // Tilt about the horizontal axis *after* pan: the tilt axis is the panned x axis.
        let (pan, tilt) = (0.5, -0.4);
        let Ok(p) = head.camera_pose(CameraId::Right, &[0.0, 0.0, pan, tilt]) else {
            panic!()
        };
        let expect = Vector3::new(-pan.sin() * tilt.cos(), pan.cos() * tilt.cos(), tilt.sin());
        assert!(approx(&(p.rotation * Vector3::z()), &expect, 1e-12));
        // The optical centre moves with the rotation about the PTU point (0.16, 0, 0).
        let off = p.translation.vector - Vector3::new(0.16, 0.0, 0.0);
        assert!((off.norm() - 0.05).abs() < 1e-12);
    }

    #[test]
    fn projection_is_k_times_camera_from_world() {
        let head = HeadModel::ptu_default();
        let q = [0.1, -0.2, -0.05, -0.25];
        let x = Point3::new(0.05, 1.4, -0.3);
        for cam in CameraId::BOTH {
            let (Ok(a), Ok(view)) = (head.projection(cam, &q), head.view(cam, &q)) else {
                panic!()
            };
            let h = a * x.to_homogeneous();
            let Some(px) = view.project(&x) else { panic!() };
            assert!((Point2::new(h.x / h.z, h.y / h.z) - px).norm() < 1e-9);
        }
    }

    #[test]
    fn joint_vector_is_validated() {
        let head = HeadModel::ptu_default();
        assert_eq!(
            head.camera_pose(CameraId::Left, &[0.0; 3]),
            Err(GeometryError::JointCountMismatch {
                expected: 4,
                got: 3
            })
        );
        assert!(
            head.camera_pose(CameraId::Left, &[0.0, f64::NAN, 0.0, 0.0])
                .is_err()
        );
        let mut bad = HeadParams::ptu(&PtuHeadSpec::default());
        bad.left.links.push(LinkParams::Revolute {
            axis: [0.0, 0.0, 1.0],
            joint: 4,
            offset: 0.0,
        });
        assert!(matches!(
            HeadModel::from_params(bad),
            Err(GeometryError::JointIndexOutOfRange { joint: 4, .. })
        ));
        let mut bad = HeadParams::ptu(&PtuHeadSpec::default());
        bad.joints[1].min = 1.0;
        assert!(HeadModel::from_params(bad).is_err());
        let mut bad = HeadParams::ptu(&PtuHeadSpec::default());
        for i in 0..3 {
            bad.joints.push(JointParams {
                name: format!("extra{i}"),
                min: 0.0,
                max: 0.0,
            });
        }
        assert!(matches!(
            HeadModel::from_params(bad),
            Err(GeometryError::TooManyJoints { .. })
        ));
        assert!(HeadJoints::from_slice(&[0.0; 7]).is_err());
    }

    #[test]
    fn built_in_models_are_valid() {
        assert!(HeadModel::from_params(HeadParams::ptu(&PtuHeadSpec::default())).is_ok());
        assert!(HeadModel::from_params(HeadParams::neck(0.07, Intrinsics::DEFAULT_VGA)).is_ok());
    }

    #[test]
    fn params_round_trip_through_toml() {
        let params = HeadParams::ptu(&PtuHeadSpec::default());
        let Ok(text) = toml::to_string(&params) else {
            panic!("serialise")
        };
        assert!(text.contains("type = \"revolute\""), "{text}");
        let Ok(back) = toml::from_str::<HeadParams>(&text) else {
            panic!("parse back: {text}")
        };
        assert_eq!(back, params);
        // A hand-written fixed link may omit the rotation.
        let Ok(link) = toml::from_str::<LinkParams>("type = \"fixed\"\ntranslation = [0.1, 0, 0]")
        else {
            panic!("hand-written link")
        };
        assert_eq!(
            link,
            LinkParams::Fixed {
                translation: [0.1, 0.0, 0.0],
                rotation_vector: [0.0; 3]
            }
        );
    }

    #[test]
    fn neck_head_moves_both_eyes_with_the_neck() {
        let head = HeadModel::neck_default();
        let Ok(l0) = head.camera_pose(CameraId::Left, &[0.0; 4]) else {
            panic!()
        };
        let Ok(r0) = head.camera_pose(CameraId::Right, &[0.0; 4]) else {
            panic!()
        };
        assert!(((r0.translation.vector - l0.translation.vector).norm() - 0.07).abs() < 1e-12);
        assert!(approx(&(l0.rotation * Vector3::z()), &Vector3::y(), 1e-12));
        let q = [0.4, 0.0, 0.0, 0.0];
        let (Ok(l), Ok(r)) = (
            head.camera_pose(CameraId::Left, &q),
            head.camera_pose(CameraId::Right, &q),
        ) else {
            panic!()
        };
        let expect = Vector3::new(-0.4f64.sin(), 0.4f64.cos(), 0.0);
        assert!(approx(&(l.rotation * Vector3::z()), &expect, 1e-12));
        assert!(approx(&(r.rotation * Vector3::z()), &expect, 1e-12));
        // Eye pan moves only its own eye.
        let Ok(r2) = head.camera_pose(CameraId::Right, &[0.0, 0.0, 0.3, 0.0]) else {
            panic!()
        };
        assert!(approx(
            &r2.translation.vector,
            &r0.translation.vector,
            1e-12
        ));
    }

    fn centred(head: &HeadModel, cam: CameraId, q: &[f64], x: &Point3<f64>) -> f64 {
        let Ok(view) = head.view(cam, q) else {
            panic!()
        };
        let Some(px) = view.project(x) else {
            return f64::INFINITY;
        };
        (px - Point2::new(view.intrinsics.cx, view.intrinsics.cy)).norm()
    }

    #[test]
    fn gaze_centres_points_in_each_camera() {
        let head = HeadModel::ptu_default();
        let start = [0.0; 4];
        for x in [
            Point3::new(0.0, 1.5, -0.4),
            Point3::new(0.5, 0.8, 0.2),
            Point3::new(-0.9, 0.3, -0.5),
            Point3::new(-0.05, 0.6, 0.0),
        ] {
            for cam in CameraId::BOTH {
                let Ok(sol) = head.gaze(cam, &x, &start) else {
                    panic!()
                };
                assert!(sol.converged && !sol.clamped, "{x} {cam:?} {sol:?}");
                assert!(sol.iterations < 15, "{sol:?}");
                let err = centred(&head, cam, sol.joints.as_slice(), &x);
                assert!(err < 1e-6, "{x} {cam:?} off by {err} px");
                // Only that camera's pan/tilt changed.
                let other = match cam {
                    CameraId::Left => [2, 3],
                    CameraId::Right => [0, 1],
                };
                for j in other {
                    assert_eq!(sol.joints.values[j], 0.0);
                }
            }
            let Ok(both) = head.fixate(&x, &start) else {
                panic!()
            };
            for cam in CameraId::BOTH {
                assert!(centred(&head, cam, both.joints.as_slice(), &x) < 1e-6);
            }
        }
    }

    #[test]
    fn gaze_reports_clamping() {
        let head = HeadModel::ptu_default();
        // Straight above: needs tilt near +90°, beyond the +30° limit.
        let x = Point3::new(-0.16, 0.1, 2.0);
        let Ok(sol) = head.gaze(CameraId::Left, &x, &[0.0; 4]) else {
            panic!()
        };
        assert!(sol.clamped);
        assert!((sol.joints.values[1] - 30f64.to_radians()).abs() < 1e-12);
        assert!(sol.residual_rad > 0.5);
        // Behind the head: the solver turns around, then pan is clamped.
        let Ok(sol) = head.gaze(CameraId::Right, &Point3::new(0.16, -2.0, 0.0), &[0.0; 4]) else {
            panic!()
        };
        assert!(sol.clamped && head.within_limits(sol.joints.as_slice()));
    }

    #[test]
    fn neck_head_fixates_with_shared_tilt() {
        let head = HeadModel::neck_default();
        let x = Point3::new(0.1, 0.9, -0.3);
        let Ok(sol) = head.fixate(&x, &[0.0; 4]) else {
            panic!()
        };
        // Eye pans + shared tilt: 3 joints for 4 residuals; a point in front of both eyes at
        // equal height is reachable exactly.
        for cam in CameraId::BOTH {
            let err = centred(&head, cam, sol.joints.as_slice(), &x);
            assert!(err < 1e-5, "{cam:?} {err} {sol:?}");
        }
        assert_eq!(sol.joints.values[0], 0.0, "neck pan is not a gaze joint");
    }
}

/// The TOML-facing description of a two-pan/tilt-unit head (degrees, metres, pixels),
/// shared by the simulated camera (true parameters) and the reconstructor (calibrated
/// ones) so both read the same format.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PtuHeadConfig {
    pub baseline_m: f64,
    pub optical_offset_m: [f64; 3],
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
    pub pan_limits_deg: [f64; 2],
    pub tilt_limits_deg: [f64; 2],
}

/// A bad value in a [`PtuHeadConfig`], naming its key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value}: {reason}")]
pub struct HeadConfigError {
    pub key: &'static str,
    pub value: String,
    pub reason: &'static str,
}

impl PtuHeadConfig {
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            width: self.width,
            height: self.height,
        }
    }

    pub fn build(&self) -> Result<HeadModel, HeadConfigError> {
        let bad = |key, value: String, reason| Err(HeadConfigError { key, value, reason });
        if !(self.fx.is_finite() && self.fy.is_finite() && self.fx > 0.0 && self.fy > 0.0) {
            return bad(
                "fx/fy",
                format!("{}/{}", self.fx, self.fy),
                "must be positive",
            );
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return bad(
                "cx/cy",
                format!("{}/{}", self.cx, self.cy),
                "must be finite",
            );
        }
        if self.width == 0 || self.height == 0 || self.width > 4096 || self.height > 4096 {
            return bad(
                "width/height",
                format!("{}x{}", self.width, self.height),
                "must be 1..=4096",
            );
        }
        if !(self.baseline_m > 0.0 && self.baseline_m < 5.0) {
            return bad(
                "baseline_m",
                self.baseline_m.to_string(),
                "must be in (0, 5) m",
            );
        }
        if !self
            .optical_offset_m
            .iter()
            .all(|v| v.is_finite() && v.abs() < 1.0)
        {
            return bad(
                "optical_offset_m",
                format!("{:?}", self.optical_offset_m),
                "must be finite, below 1 m",
            );
        }
        for (key, l) in [
            ("pan_limits_deg", self.pan_limits_deg),
            ("tilt_limits_deg", self.tilt_limits_deg),
        ] {
            if !(l[0] < l[1] && l[0] >= -180.0 && l[1] <= 180.0) {
                return bad(key, format!("{l:?}"), "need min < max within [-180, 180]");
            }
        }
        Ok(HeadModel::ptu(&PtuHeadSpec {
            baseline: self.baseline_m,
            optical_offset: self.optical_offset_m,
            intrinsics: self.intrinsics(),
            pan_limits: (
                self.pan_limits_deg[0].to_radians(),
                self.pan_limits_deg[1].to_radians(),
            ),
            tilt_limits: (
                self.tilt_limits_deg[0].to_radians(),
                self.tilt_limits_deg[1].to_radians(),
            ),
        }))
    }
}
