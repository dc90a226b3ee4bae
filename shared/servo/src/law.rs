//! The PBVS law (stereo-ellipses paper eq. 1–2) with saturation and convergence tests.

use crate::ServoError;
use nalgebra::{Point3, Unit, Vector3};

/// A reconstructed object or hand: a point and a line direction (sign irrelevant).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisPose {
    pub position: Point3<f64>,
    pub axis: Unit<Vector3<f64>>,
}

/// Linear and angular velocity in world coordinates. Which point `linear` refers to is
/// stated wherever a twist is produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Twist {
    pub linear: Vector3<f64>,
    pub angular: Vector3<f64>,
}

impl Twist {
    pub fn zero() -> Self {
        Self {
            linear: Vector3::zeros(),
            angular: Vector3::zeros(),
        }
    }

    pub fn scaled(&self, s: f64) -> Self {
        Self {
            linear: self.linear * s,
            angular: self.angular * s,
        }
    }

    /// Same rigid motion, linear part re-referenced from point `from` to point `to`:
    /// `v_to = v_from + ω × (to − from)`.
    pub fn shifted(&self, from: &Point3<f64>, to: &Point3<f64>) -> Self {
        Self {
            linear: self.linear + self.angular.cross(&(to - from)),
            angular: self.angular,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.linear
            .iter()
            .chain(self.angular.iter())
            .all(|x| x.is_finite())
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PbvsGains {
    /// 1/s; the error decays as exp(−λt) (or (1 − λΔt)^k with Euler steps).
    pub lambda: f64,
    /// m/s limit on the hand-point linear speed (`f64::INFINITY` for none).
    pub max_linear: f64,
    /// rad/s limit on the angular speed (`f64::INFINITY` for none).
    pub max_angular: f64,
}

impl PbvsGains {
    pub fn validate(&self) -> Result<(), ServoError> {
        let ok = self.lambda.is_finite()
            && self.lambda > 0.0
            && self.max_linear > 0.0
            && self.max_angular > 0.0;
        if ok {
            Ok(())
        } else {
            Err(ServoError::InvalidParameter { what: "PBVS gains" })
        }
    }
}

impl Default for PbvsGains {
    fn default() -> Self {
        Self {
            lambda: 1.0,
            max_linear: 0.10,
            max_angular: 0.5,
        }
    }
}

/// When the hand counts as aligned with the target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Convergence {
    /// m.
    pub position: f64,
    /// rad.
    pub angle: f64,
    /// Consecutive fresh steps within both thresholds before declaring convergence.
    pub dwell_steps: u32,
}

impl Default for Convergence {
    /// 5 mm and 2°: the scale of the stereo reconstruction's own error at 1.5 m (ViSP's
    /// encoder-based example uses 0.5 mm / 0.5°, which vision cannot resolve here).
    fn default() -> Self {
        Self {
            position: 0.005,
            angle: 2f64.to_radians(),
            dwell_steps: 10,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PbvsOutput {
    /// Spatial twist (linear part = velocity of the body point at the world origin),
    /// saturated.
    pub twist_spatial: Twist,
    /// Twist with the linear part at the hand point `t_h`, saturated. This is what an arm
    /// taking end-effector-point velocities needs when the hand point is the EE point.
    pub twist_point: Twist,
    /// Alignment angle, [0, π/2].
    pub theta: f64,
    /// Eq. 2's `u = o_t × o_h` (norm sin θ), with the flipped hand axis.
    pub u: Vector3<f64>,
    /// Unit rotation axis û, `None` when the axes are parallel (θ = 0).
    pub axis: Option<Unit<Vector3<f64>>>,
    /// `e = t_h − t_t`.
    pub position_error: Vector3<f64>,
    /// The hand axis actually used (sign chosen so `o_t · o_h ≥ 0`).
    pub hand_axis: Unit<Vector3<f64>>,
    pub hand_axis_flipped: bool,
    /// Factor (≤ 1) applied to the unsaturated twist.
    pub saturation_scale: f64,
}

impl PbvsOutput {
    pub fn within(&self, c: &Convergence) -> bool {
        self.position_error.norm() <= c.position && self.theta <= c.angle
    }
}

/// Scales the whole twist by one factor so that ‖linear‖ ≤ max_linear and
/// ‖angular‖ ≤ max_angular: the direction of motion (and the ratio of translation to
/// rotation) is kept. Returns the scaled twist and the factor.
pub fn saturate(t: &Twist, max_linear: f64, max_angular: f64) -> (Twist, f64) {
    let (nl, na) = (t.linear.norm(), t.angular.norm());
    let mut s: f64 = 1.0;
    if nl > max_linear {
        s = s.min(max_linear / nl);
    }
    if na > max_angular {
        s = s.min(max_angular / na);
    }
    (t.scaled(s), s)
}

fn finite_pose(p: &AxisPose) -> bool {
    p.position
        .iter()
        .chain(p.axis.iter())
        .all(|x| x.is_finite())
}

/// Eq. 1–2 in the crate's sign convention (see the crate doc).
pub fn pbvs_law(
    target: &AxisPose,
    hand: &AxisPose,
    gains: &PbvsGains,
) -> Result<PbvsOutput, ServoError> {
    gains.validate()?;
    if !finite_pose(target) {
        return Err(ServoError::NonFinite { what: "target" });
    }
    if !finite_pose(hand) {
        return Err(ServoError::NonFinite { what: "hand" });
    }
    let o_t = target.axis;
    let flipped = o_t.dot(&hand.axis) < 0.0;
    let o_h = if flipped { -hand.axis } else { hand.axis };
    let u = o_t.cross(&o_h);
    let sin = u.norm();
    let theta = sin.atan2(o_t.dot(&o_h));
    // Below ~1e-12 the cross product is rounding noise: treat as aligned.
    let axis = Unit::try_new(u, 1e-12);
    let theta_u = axis.map_or(Vector3::zeros(), |a| a.into_inner() * theta);
    let t_h = hand.position.coords;
    let e = hand.position - target.position;
    let lambda = gains.lambda;
    let omega = -lambda * theta_u;
    let spatial = Twist {
        linear: -lambda * (e + t_h.cross(&theta_u)),
        angular: omega,
    };
    let point = Twist {
        linear: -lambda * e,
        angular: omega,
    };
    let (point, scale) = saturate(&point, gains.max_linear, gains.max_angular);
    Ok(PbvsOutput {
        twist_spatial: spatial.scaled(scale),
        twist_point: point,
        theta,
        u,
        axis,
        position_error: e,
        hand_axis: o_h,
        hand_axis_flipped: flipped,
        saturation_scale: scale,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    pub(crate) fn unit(x: f64, y: f64, z: f64) -> Unit<Vector3<f64>> {
        Unit::new_normalize(Vector3::new(x, y, z))
    }

    pub(crate) fn pose(p: [f64; 3], a: Unit<Vector3<f64>>) -> AxisPose {
        AxisPose {
            position: Point3::from(p),
            axis: a,
        }
    }

    fn no_sat(lambda: f64) -> PbvsGains {
        PbvsGains {
            lambda,
            max_linear: f64::INFINITY,
            max_angular: f64::INFINITY,
        }
    }

    /// Euler integration of the hand with the point twist (what an arm does per tick).
    pub(crate) fn integrate(hand: &AxisPose, t: &Twist, dt: f64) -> AxisPose {
        let rot = UnitQuaternion::from_scaled_axis(t.angular * dt);
        AxisPose {
            position: hand.position + t.linear * dt,
            axis: rot * hand.axis,
        }
    }

    fn angle(a: &Unit<Vector3<f64>>, b: &Unit<Vector3<f64>>) -> f64 {
        let c = a.dot(b).abs();
        a.cross(b).norm().atan2(c)
    }

    fn closed_loop(lambda: f64, steps: usize) -> Vec<(f64, f64)> {
        let target = pose([0.05, 1.45, -0.20], unit(0.1, 0.2, 1.0));
        let mut hand = pose([0.25, 1.20, -0.05], unit(1.0, 0.3, 0.4));
        let e0 = (hand.position - target.position).norm();
        let a0 = angle(&hand.axis, &target.axis);
        let mut out = vec![(1.0, 1.0)];
        for _ in 0..steps {
            let Ok(o) = pbvs_law(&target, &hand, &no_sat(lambda)) else {
                panic!()
            };
            hand = integrate(&hand, &o.twist_point, 0.01);
            out.push((
                (hand.position - target.position).norm() / e0,
                angle(&hand.axis, &target.axis) / a0,
            ));
        }
        out
    }

    #[test]
    fn closed_loop_decays_as_one_minus_lambda_dt_power_k() {
        let traj = closed_loop(1.0, 300);
        let reference = [0.605, 0.366, 0.221, 0.134, 0.081, 0.049];
        for (i, want) in reference.iter().enumerate() {
            let k = 50 * (i + 1);
            let exact = 0.99f64.powi(k as i32);
            let (pos, ang) = traj[k];
            assert!(
                (pos - exact).abs() < 1e-12,
                "position at {k}: {pos} vs {exact}"
            );
            assert!((ang - exact).abs() < 1e-9, "angle at {k}: {ang} vs {exact}");
            assert!(
                (pos - want).abs() < 5e-4,
                "reference figure at t = {} s",
                k as f64 * 0.01
            );
        }
    }

    #[test]
    fn doubling_lambda_halves_the_time_constant() {
        let steps_to = |lambda: f64| {
            closed_loop(lambda, 300)
                .iter()
                .position(|(p, _)| *p < (-1.0f64).exp())
                .unwrap_or(usize::MAX)
        };
        let (k1, k2) = (steps_to(1.0), steps_to(2.0));
        assert_eq!((k1, k2), (100, 50));
        let traj = closed_loop(2.0, 100);
        assert!((traj[25].0 - 0.98f64.powi(25)).abs() < 1e-12);
        assert!((traj[25].1 - 0.98f64.powi(25)).abs() < 1e-9);
    }

    #[test]
    fn signs_move_toward_target_and_alignment() {
        let target = pose([0.0, 1.5, -0.2], unit(0.0, 0.0, 1.0));
        let hand = pose([0.2, 1.3, 0.0], unit(0.5, 0.0, 1.0));
        let Ok(o) = pbvs_law(&target, &hand, &no_sat(1.0)) else {
            panic!()
        };
        let to_target = target.position - hand.position;
        let v = o.twist_point.linear;
        assert!(
            (v.normalize() - to_target.normalize()).norm() < 1e-12,
            "straight at the target"
        );
        assert!((v - to_target).norm() < 1e-12, "rate λ");
        // d/dt (o_h · o_t) = (ω × o_h) · o_t > 0: the axes close up.
        let rate = o.twist_point.angular.cross(&o.hand_axis).dot(&target.axis);
        assert!(rate > 0.0);
        // Spatial vs point twist: v_point = v_s + ω × t_h, and the explicit eq. 1 form.
        let t_h = hand.position.coords;
        let s = o.twist_spatial;
        assert!((s.linear + s.angular.cross(&t_h) - v).norm() < 1e-12);
        let theta_u = o
            .axis
            .map_or(Vector3::zeros(), |a| a.into_inner() * o.theta);
        let eq1 = -(o.position_error + t_h.cross(&theta_u));
        assert!((s.linear - eq1).norm() < 1e-12);
        assert!((s.angular + theta_u).norm() < 1e-12);
        let shifted = o.twist_point.shifted(&hand.position, &Point3::origin());
        assert!((shifted.linear - s.linear).norm() < 1e-12);
    }

    #[test]
    fn paper_printed_sign_diverges() {
        let target = pose([0.0, 1.5, -0.2], unit(0.0, 0.0, 1.0));
        let mut hand = pose([0.2, 1.3, 0.0], unit(0.3, 0.0, 1.0));
        let e0 = (hand.position - target.position).norm();
        for _ in 0..100 {
            let Ok(o) = pbvs_law(&target, &hand, &no_sat(1.0)) else {
                panic!()
            };
            let theta_u = o
                .axis
                .map_or(Vector3::zeros(), |a| a.into_inner() * o.theta);
            let t_h = hand.position.coords;
            // Printed: v = −λ((t_t − t_h) + [t_h]× θu), read as a spatial world twist.
            let v_s = -((target.position - hand.position) + t_h.cross(&theta_u));
            let paper = Twist {
                linear: v_s,
                angular: -theta_u,
            }
            .shifted(&Point3::origin(), &hand.position);
            hand = integrate(&hand, &paper, 0.01);
        }
        let e = (hand.position - target.position).norm();
        assert!(
            e > 2.5 * e0,
            "printed sign moves the hand away: {e} vs {e0}"
        );
    }

    #[test]
    fn saturation_keeps_direction() {
        let target = pose([0.0, 1.5, -0.2], unit(0.0, 0.0, 1.0));
        let hand = pose([0.6, 0.9, 0.3], unit(1.0, 0.0, 0.3));
        let gains = PbvsGains {
            lambda: 1.0,
            max_linear: 0.1,
            max_angular: 0.3,
        };
        let (Ok(free), Ok(sat)) = (
            pbvs_law(&target, &hand, &no_sat(1.0)),
            pbvs_law(&target, &hand, &gains),
        ) else {
            panic!()
        };
        assert!(sat.saturation_scale < 1.0);
        assert!(sat.twist_point.linear.norm() <= 0.1 + 1e-12);
        assert!(sat.twist_point.angular.norm() <= 0.3 + 1e-12);
        let dir = |v: &Vector3<f64>| v.normalize();
        assert!((dir(&sat.twist_point.linear) - dir(&free.twist_point.linear)).norm() < 1e-12);
        assert!((dir(&sat.twist_point.angular) - dir(&free.twist_point.angular)).norm() < 1e-12);
        let ratio = |t: &Twist| t.linear.norm() / t.angular.norm();
        assert!((ratio(&sat.twist_point) - ratio(&free.twist_point)).abs() < 1e-9);
        // Either limit may bind: here angular 0.3 vs linear 0.1.
        let bound =
            (0.1 / free.twist_point.linear.norm()).min(0.3 / free.twist_point.angular.norm());
        assert!((sat.saturation_scale - bound).abs() < 1e-12);
        // Small errors are untouched.
        let near = pose([0.01, 1.5, -0.2], unit(0.0, 0.05, 1.0));
        let Ok(o) = pbvs_law(&target, &near, &gains) else {
            panic!()
        };
        assert_eq!(o.saturation_scale, 1.0);
    }

    #[test]
    fn parallel_antiparallel_and_orthogonal_axes() {
        let target = pose([0.0, 1.5, 0.0], unit(0.0, 0.0, 1.0));
        let same = pose([0.1, 1.5, 0.0], unit(0.0, 0.0, 1.0));
        let Ok(o) = pbvs_law(&target, &same, &no_sat(1.0)) else {
            panic!()
        };
        assert_eq!(o.theta, 0.0);
        assert!(o.axis.is_none() && o.twist_point.angular == Vector3::zeros());
        assert!(o.twist_point.is_finite() && o.twist_spatial.is_finite());
        let anti = pose([0.1, 1.5, 0.0], unit(0.0, 0.0, -1.0));
        let Ok(o) = pbvs_law(&target, &anti, &no_sat(1.0)) else {
            panic!()
        };
        assert!(o.hand_axis_flipped && o.theta == 0.0 && o.twist_point.angular.norm() == 0.0);
        // Nearly antiparallel: flipped, small angle, still turning toward alignment.
        let near_anti = pose([0.0, 1.5, 0.0], unit(0.05, 0.0, -1.0));
        let Ok(o) = pbvs_law(&target, &near_anti, &no_sat(1.0)) else {
            panic!()
        };
        assert!(o.hand_axis_flipped);
        assert!((o.theta - 0.05f64.atan()).abs() < 1e-12);
        assert!(o.twist_point.angular.cross(&o.hand_axis).dot(&target.axis) > 0.0);
        let ortho = pose([0.0, 1.5, 0.0], unit(1.0, 0.0, 0.0));
        let Ok(o) = pbvs_law(&target, &ortho, &no_sat(1.0)) else {
            panic!()
        };
        assert!((o.theta - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let bad = AxisPose {
            position: Point3::new(f64::NAN, 0.0, 0.0),
            axis: Vector3::z_axis(),
        };
        assert!(pbvs_law(&target, &bad, &no_sat(1.0)).is_err());
        assert!(pbvs_law(&target, &same, &no_sat(0.0)).is_err());
    }

    /// The paper's Fig. 4 cases, from synthetic axes at the true angles.
    #[test]
    fn paper_theta_cases() {
        let o_t = unit(0.2, -0.1, 1.0);
        let perp = Unit::new_normalize(o_t.cross(&Vector3::x()));
        for deg in [4.285f64, 49.413, 87.408, 90.0, 0.0] {
            let rot = UnitQuaternion::from_axis_angle(&perp, deg.to_radians());
            for sign in [1.0, -1.0] {
                let o_h = Unit::new_unchecked(rot * o_t.into_inner() * sign);
                let Ok(o) = pbvs_law(
                    &pose([0.0, 1.0, 0.0], o_t),
                    &pose([0.0, 1.0, 0.0], o_h),
                    &no_sat(1.0),
                ) else {
                    panic!()
                };
                assert!(
                    (o.theta.to_degrees() - deg).abs() < 1e-9,
                    "{deg}: {}",
                    o.theta.to_degrees()
                );
                assert!((o.u.norm() - deg.to_radians().sin()).abs() < 1e-12);
                if deg < 80.0 {
                    // eq. 2 literally: θ = asin‖u‖.
                    assert!((o.u.norm().asin() - o.theta).abs() < 1e-12);
                }
            }
        }
        // The printed u vectors reproduce the printed θ within their 3-decimal rounding.
        let printed = [
            ([-0.006, -0.062, -0.041], 4.285),
            ([-0.129, 0.737, -0.129], 49.413),
            ([-0.146, 0.919, 0.362], 87.408),
        ];
        for (u, deg) in printed {
            let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
            for corner in 0..8 {
                let c: Vec<f64> = (0..3)
                    .map(|i| {
                        u[i] + if corner >> i & 1 == 1 {
                            0.0005
                        } else {
                            -0.0005
                        }
                    })
                    .collect();
                let n = Vector3::new(c[0], c[1], c[2]).norm().min(1.0);
                let a = n.asin().to_degrees();
                lo = lo.min(a);
                hi = hi.max(a);
            }
            assert!(
                lo <= deg + 0.01 && deg - 0.01 <= hi,
                "{deg} not in [{lo}, {hi}]"
            );
        }
    }
}
