//! Kinematic model: standard DH chain, limits, tool offset, base pose.

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::ArmError;

/// Number of joints; the solver and the config assume exactly this many.
pub const DOF: usize = 6;

/// Joint-space vector (positions in rad, velocities in rad/s).
pub type JointVector = Vector6<f64>;

/// One revolute joint in standard DH form, link transform
/// `Rz(q + theta_offset) · Tz(d) · Tx(a) · Rx(alpha)`, plus its limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Joint {
    /// Link length along the new x axis, m.
    pub a: f64,
    /// Link twist about the new x axis, rad.
    pub alpha: f64,
    /// Link offset along the previous z axis, m.
    pub d: f64,
    /// Added to the joint position before the z rotation, rad.
    pub theta_offset: f64,
    /// Lower position limit, rad.
    pub q_min: f64,
    /// Upper position limit, rad.
    pub q_max: f64,
    /// Speed limit (symmetric), rad/s.
    pub qd_max: f64,
}

impl Joint {
    /// `prev_from_this` link transform for joint position `q`.
    pub fn link(&self, q: f64) -> Isometry3<f64> {
        let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q + self.theta_offset);
        let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), self.alpha);
        // Rz·Tz(d)·Tx(a)·Rx: the translation (a, 0, d) is expressed after the z rotation.
        let t = rz * Vector3::new(self.a, 0.0, self.d);
        Isometry3::from_parts(Translation3::from(t), rz * rx)
    }
}

/// A 6-DOF serial arm placed in the world.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    joints: [Joint; DOF],
    /// Flange (last DH frame) to tool centre point.
    flange_from_tool: Isometry3<f64>,
    world_from_base: Isometry3<f64>,
}

impl ArmModel {
    /// Builds a model, rejecting empty or non-finite limits.
    pub fn new(
        joints: [Joint; DOF],
        flange_from_tool: Isometry3<f64>,
        world_from_base: Isometry3<f64>,
    ) -> Result<Self, ArmError> {
        for (i, j) in joints.iter().enumerate() {
            let vals = [
                j.a,
                j.alpha,
                j.d,
                j.theta_offset,
                j.q_min,
                j.q_max,
                j.qd_max,
            ];
            if vals.iter().any(|v| !v.is_finite()) {
                return Err(ArmError::NonFinite { joint: i });
            }
            if j.q_min >= j.q_max {
                return Err(ArmError::EmptyRange {
                    joint: i,
                    min: j.q_min,
                    max: j.q_max,
                });
            }
            if j.qd_max <= 0.0 {
                return Err(ArmError::BadSpeedLimit {
                    joint: i,
                    value: j.qd_max,
                });
            }
        }
        if !iso_is_finite(&flange_from_tool) || !iso_is_finite(&world_from_base) {
            return Err(ArmError::NonFinitePose);
        }
        Ok(Self {
            joints,
            flange_from_tool,
            world_from_base,
        })
    }

    /// UR5-like default (the published UR5 DH table, reach ≈ 0.85 m from the shoulder),
    /// a 0.10 m tool along the flange z axis, and the base at `world_from_base`.
    ///
    /// Limits: base ±270°; the wrists ±360° as on the real UR5 (with ±270° a long servo
    /// from the home pose ran wrist 1 into its stop for some target orientations, seen in
    /// `grasp eval`); shoulder [−180°, 0°] (keeps the upper arm above the mounting
    /// surface), elbow ±160° (self-collision margin). Speeds: 90°/s for the three big
    /// joints, 180°/s for the wrists.
    pub fn ur5_default(world_from_base: Isometry3<f64>) -> Self {
        use std::f64::consts::FRAC_PI_2 as H;
        let deg = |x: f64| x.to_radians();
        let big = deg(90.0);
        let wrist = deg(180.0);
        let j = |a, alpha, d, q_min, q_max, qd_max| Joint {
            a,
            alpha,
            d,
            theta_offset: 0.0,
            q_min,
            q_max,
            qd_max,
        };
        let joints = [
            j(0.0, H, 0.089159, deg(-270.0), deg(270.0), big),
            j(-0.425, 0.0, 0.0, deg(-180.0), deg(0.0), big),
            j(-0.39225, 0.0, 0.0, deg(-160.0), deg(160.0), big),
            j(0.0, H, 0.10915, deg(-360.0), deg(360.0), wrist),
            j(0.0, -H, 0.09465, deg(-360.0), deg(360.0), wrist),
            j(0.0, 0.0, 0.0823, deg(-360.0), deg(360.0), wrist),
        ];
        Self {
            joints,
            flange_from_tool: Isometry3::translation(0.0, 0.0, 0.10),
            world_from_base,
        }
    }

    pub fn joints(&self) -> &[Joint; DOF] {
        &self.joints
    }

    pub fn flange_from_tool(&self) -> &Isometry3<f64> {
        &self.flange_from_tool
    }

    pub fn world_from_base(&self) -> &Isometry3<f64> {
        &self.world_from_base
    }

    /// Same arm, different base placement (e.g. the believed base of a miscalibrated model).
    pub fn with_base(&self, world_from_base: Isometry3<f64>) -> Self {
        Self {
            world_from_base,
            ..self.clone()
        }
    }

    /// `world_from_frame_k` for k = 0 (base) ..= 6 (flange).
    pub fn frames(&self, q: &JointVector) -> [Isometry3<f64>; DOF + 1] {
        let mut out = [self.world_from_base; DOF + 1];
        for i in 0..DOF {
            out[i + 1] = out[i] * self.joints[i].link(q[i]);
        }
        out
    }

    /// `world_from_tool` (tool centre point pose in the world).
    pub fn fk(&self, q: &JointVector) -> Isometry3<f64> {
        self.frames(q)[DOF] * self.flange_from_tool
    }

    /// Geometric Jacobian of the TCP in WORLD coordinates: rows 0..3 map q̇ to the linear
    /// velocity of the TCP point, rows 3..6 to the angular velocity.
    pub fn jacobian(&self, q: &JointVector) -> Matrix6<f64> {
        let frames = self.frames(q);
        let p = (frames[DOF] * self.flange_from_tool).translation.vector;
        let mut jac = Matrix6::zeros();
        for (i, f) in frames.iter().take(DOF).enumerate() {
            // Joint i turns about the z axis of the frame before it.
            let z = f.rotation * Vector3::z();
            let lin = z.cross(&(p - f.translation.vector));
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        jac
    }

    /// Generous upper bound on the distance from the shoulder (base origin raised by d₁) to
    /// any TCP position; beyond it a target is certainly out of reach.
    pub fn reach_bound(&self) -> f64 {
        let links: f64 = self
            .joints
            .iter()
            .skip(1)
            .map(|j| j.a.abs() + j.d.abs())
            .sum();
        links + self.joints[0].a.abs() + self.flange_from_tool.translation.vector.norm()
    }

    /// Shoulder point in the world, the centre used by [`Self::reach_bound`].
    pub fn shoulder(&self) -> Vector3<f64> {
        (self.world_from_base * Isometry3::translation(0.0, 0.0, self.joints[0].d))
            .translation
            .vector
    }

    /// `q` clamped into the position limits.
    pub fn clamp(&self, q: &JointVector) -> JointVector {
        JointVector::from_fn(|i, _| q[i].clamp(self.joints[i].q_min, self.joints[i].q_max))
    }

    pub fn within_limits(&self, q: &JointVector) -> bool {
        (0..DOF).all(|i| q[i] >= self.joints[i].q_min && q[i] <= self.joints[i].q_max)
    }
}

fn iso_is_finite(p: &Isometry3<f64>) -> bool {
    p.translation.vector.iter().all(|v| v.is_finite())
        && p.rotation.coords.iter().all(|v| v.is_finite())
}

/// A pose in config files: position in metres, orientation as roll/pitch/yaw in degrees,
/// applied as `R = Rz(yaw)·Ry(pitch)·Rx(roll)` (rotations about the fixed parent axes x,
/// then y, then z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    pub position_m: [f64; 3],
    #[serde(default)]
    pub rpy_deg: [f64; 3],
}

impl PoseConfig {
    pub fn to_isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.position_m;
        let [r, p, yw] = self.rpy_deg;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r.to_radians(), p.to_radians(), yw.to_radians()),
        )
    }
}

/// One joint in config files (degrees, as documented in `config/arm.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    pub a_m: f64,
    pub alpha_deg: f64,
    pub d_m: f64,
    #[serde(default)]
    pub theta_offset_deg: f64,
    pub min_deg: f64,
    pub max_deg: f64,
    pub max_speed_deg_s: f64,
}

/// Arm description as read from `config/arm.toml` (the service does the file IO).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// Exactly six joints, base first.
    pub joints: Vec<JointConfig>,
    /// `flange_from_tool`.
    pub tool: PoseConfig,
    /// TRUE `world_from_base` (where the simulated arm physically stands).
    pub base: PoseConfig,
    /// BELIEVED `world_from_base` (the controller's model); defaults to `base`.
    #[serde(default)]
    pub believed_base: Option<PoseConfig>,
    /// A head calibration file (relative to the config) whose T_wm is the BELIEVED
    /// base, instead of `believed_base`; the service reads it.
    #[serde(default)]
    pub believed_base_calibration: Option<String>,
    /// Initial joint positions, degrees.
    pub home_deg: [f64; DOF],
}

impl ArmConfig {
    /// (true model, believed model, home joint positions in rad).
    pub fn build(&self) -> Result<(ArmModel, ArmModel, JointVector), ArmError> {
        if self.joints.len() != DOF {
            return Err(ArmError::JointCount(self.joints.len()));
        }
        let mut joints = [Joint {
            a: 0.0,
            alpha: 0.0,
            d: 0.0,
            theta_offset: 0.0,
            q_min: 0.0,
            q_max: 0.0,
            qd_max: 0.0,
        }; DOF];
        for (dst, src) in joints.iter_mut().zip(&self.joints) {
            *dst = Joint {
                a: src.a_m,
                alpha: src.alpha_deg.to_radians(),
                d: src.d_m,
                theta_offset: src.theta_offset_deg.to_radians(),
                q_min: src.min_deg.to_radians(),
                q_max: src.max_deg.to_radians(),
                qd_max: src.max_speed_deg_s.to_radians(),
            };
        }
        let truth = ArmModel::new(joints, self.tool.to_isometry(), self.base.to_isometry())?;
        let believed = truth.with_base(self.believed_base.unwrap_or(self.base).to_isometry());
        let home = JointVector::from_fn(|i, _| self.home_deg[i].to_radians());
        if !truth.within_limits(&home) {
            return Err(ArmError::HomeOutsideLimits);
        }
        Ok((truth, believed, home))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::Lcg;

    fn model() -> ArmModel {
        ArmModel::ur5_default(Isometry3::from_parts(
            Translation3::new(0.3, 1.6, -0.3),
            UnitQuaternion::from_euler_angles(0.1, -0.05, 1.2),
        ))
    }

    fn random_q(rng: &mut Lcg, m: &ArmModel) -> JointVector {
        JointVector::from_fn(|i, _| {
            let j = m.joints()[i];
            rng.range(j.q_min, j.q_max)
        })
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let m = model();
        let mut rng = Lcg::new(7);
        let h = 1e-6;
        for _ in 0..50 {
            let q = random_q(&mut rng, &m);
            let jac = m.jacobian(&q);
            for i in 0..DOF {
                let mut qp = q;
                let mut qm = q;
                qp[i] += h;
                qm[i] -= h;
                let tp = m.fk(&qp);
                let tm = m.fk(&qm);
                let lin = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
                // R(q+h)·R(q−h)ᵀ = exp([ω]× · 2h) in the world frame.
                let ang = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
                let col = jac.column(i);
                for k in 0..3 {
                    assert!((col[k] - lin[k]).abs() < 1e-6, "lin {i} {k}");
                    assert!((col[k + 3] - ang[k]).abs() < 1e-6, "ang {i} {k}");
                }
            }
        }
    }

    #[test]
    fn ur5_zero_pose_matches_published_geometry() {
        // At q = 0 the UR5 lies stretched along base −x: x = a2 + a3, y = −(d4 + d6 + tool)
        // (alpha rotations flip the wrist offsets), z = d1 − d5.
        let m = ArmModel::ur5_default(Isometry3::identity());
        let p = m.fk(&JointVector::zeros()).translation.vector;
        assert!((p.x - (-0.425 - 0.39225)).abs() < 1e-12, "{p}");
        assert!((p.y - (-(0.10915 + 0.0823 + 0.10))).abs() < 1e-12, "{p}");
        assert!((p.z - (0.089159 - 0.09465)).abs() < 1e-12, "{p}");
        assert!((m.shoulder() - Vector3::new(0.0, 0.0, 0.089159)).norm() < 1e-12);
        // Every stretched pose is within the bound.
        assert!((p - m.shoulder()).norm() < m.reach_bound());
    }

    #[test]
    fn base_pose_moves_tcp_rigidly() {
        let m0 = ArmModel::ur5_default(Isometry3::identity());
        let base = Isometry3::from_parts(
            Translation3::new(1.0, -2.0, 0.5),
            UnitQuaternion::from_euler_angles(0.3, 0.2, -0.7),
        );
        let m1 = m0.with_base(base);
        let q = JointVector::new(0.3, -1.0, 1.2, -0.4, 0.8, 0.1);
        let d = (base * m0.fk(&q)).inverse() * m1.fk(&q);
        assert!(d.translation.vector.norm() < 1e-12);
        assert!(d.rotation.angle() < 1e-12);
    }

    #[test]
    fn new_rejects_bad_limits() {
        let m = ArmModel::ur5_default(Isometry3::identity());
        let mut joints = *m.joints();
        joints[2].q_min = 1.0;
        joints[2].q_max = 0.5;
        assert!(matches!(
            ArmModel::new(joints, Isometry3::identity(), Isometry3::identity()),
            Err(ArmError::EmptyRange { joint: 2, .. })
        ));
        let mut joints = *m.joints();
        joints[4].qd_max = 0.0;
        assert!(matches!(
            ArmModel::new(joints, Isometry3::identity(), Isometry3::identity()),
            Err(ArmError::BadSpeedLimit { joint: 4, .. })
        ));
        let mut joints = *m.joints();
        joints[0].a = f64::NAN;
        assert!(matches!(
            ArmModel::new(joints, Isometry3::identity(), Isometry3::identity()),
            Err(ArmError::NonFinite { joint: 0 })
        ));
    }

    #[test]
    fn pose_config_rpy_convention() {
        let p = PoseConfig {
            position_m: [0.0; 3],
            rpy_deg: [0.0, 0.0, 90.0],
        };
        let x = p.to_isometry() * nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!((x.coords - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
        // Roll applied first, then yaw: x-roll leaves x alone, then yaw turns x to y;
        // y goes to z under roll 90, stays z under yaw.
        let p = PoseConfig {
            position_m: [0.0; 3],
            rpy_deg: [90.0, 0.0, 90.0],
        };
        let y = p.to_isometry().rotation * Vector3::y();
        assert!((y - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn config_file_matches_default_model() {
        let text = include_str!("../../../config/arm.toml");
        let cfg: ArmConfig = toml::from_str(text).expect("config/arm.toml parses");
        let (truth, believed, home) = cfg.build().expect("valid");
        let reference = ArmModel::ur5_default(*truth.world_from_base());
        for (a, b) in truth.joints().iter().zip(reference.joints()) {
            assert!((a.a - b.a).abs() < 1e-12 && (a.d - b.d).abs() < 1e-12);
            assert!((a.alpha - b.alpha).abs() < 1e-9);
            assert!((a.q_min - b.q_min).abs() < 1e-9 && (a.q_max - b.q_max).abs() < 1e-9);
            assert!((a.qd_max - b.qd_max).abs() < 1e-9);
        }
        assert_eq!(truth.flange_from_tool(), reference.flange_from_tool());
        assert!(truth.within_limits(&home));
        // The shipped config is calibrated: believed == true.
        assert_eq!(truth, believed);
    }

    #[test]
    fn config_rejects_wrong_joint_count_and_bad_home() {
        let text = include_str!("../../../config/arm.toml");
        let mut cfg: ArmConfig = toml::from_str(text).expect("parses");
        cfg.home_deg[1] = 45.0; // shoulder limit is [−180, 0]
        assert!(matches!(cfg.build(), Err(ArmError::HomeOutsideLimits)));
        cfg.joints.pop();
        assert!(matches!(cfg.build(), Err(ArmError::JointCount(5))));
        let bad = text.replace("a_m", "a_mm");
        assert!(toml::from_str::<ArmConfig>(&bad).is_err());
    }
}
