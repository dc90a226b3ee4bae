//! Damped-least-squares velocity resolution with joint velocity and position limits.

use nalgebra::{Matrix3, Matrix6, Unit, Vector3, Vector6};

use crate::model::{ArmModel, DOF, JointVector};

/// Damping of q̇ = Jᵀ(JJᵀ + μ²I)⁻¹ẋ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DlsParams {
    /// Constant damping μ (units of J's singular values: m for the linear rows).
    pub mu: f64,
    /// Extra damping that fades in near singularities; `None` = constant μ only.
    pub adaptive: Option<AdaptiveDamping>,
}

/// Nakamura/Maciejewski-style adaptive damping: with σ_min the smallest singular value of J,
/// μ² += (1 − (σ_min/ε)²)·μ_max² when σ_min < ε.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveDamping {
    pub sigma_threshold: f64,
    pub mu_max: f64,
}

impl Default for DlsParams {
    /// μ = 0.01 keeps tracking error below ~1% where σ_min ≳ 0.1; the adaptive term bounds
    /// joint speeds through wrist/elbow/shoulder singularities.
    fn default() -> Self {
        Self {
            mu: 0.01,
            adaptive: Some(AdaptiveDamping {
                sigma_threshold: 0.04,
                mu_max: 0.08,
            }),
        }
    }
}

/// Solves q̇ = Jᵀ(JJᵀ + μ²I)⁻¹ẋ with `params`' damping.
pub fn dls_solve(jac: &Matrix6<f64>, xdot: &Vector6<f64>, params: &DlsParams) -> Vector6<f64> {
    dls_solve_rank(jac, xdot, params, 0)
}

/// DLS where `structural_zeros` rows of `jac` are zero by construction (a dropped task
/// row): those singular values are not a singularity and must not raise the damping.
fn dls_solve_rank(
    jac: &Matrix6<f64>,
    xdot: &Vector6<f64>,
    params: &DlsParams,
    structural_zeros: usize,
) -> Vector6<f64> {
    let mut mu2 = params.mu * params.mu;
    if let Some(a) = params.adaptive {
        let mut sv: Vec<f64> = jac.singular_values().iter().copied().collect();
        sv.sort_by(|x, y| x.total_cmp(y));
        let sigma_min = sv.get(structural_zeros).copied().unwrap_or(0.0);
        if sigma_min < a.sigma_threshold && a.sigma_threshold > 0.0 {
            let r = sigma_min / a.sigma_threshold;
            mu2 += (1.0 - r * r) * a.mu_max * a.mu_max;
        }
    }
    let a = jac * jac.transpose() + Matrix6::identity() * mu2;
    if let Some(ch) = a.cholesky() {
        return jac.transpose() * ch.solve(xdot);
    }
    let svd = jac.svd(true, true);
    svd.solve(xdot, 1e-12).unwrap_or_else(|_| Vector6::zeros())
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// Joint velocity actually applied over the step, rad/s.
    pub qd: JointVector,
    /// Uniform factor (≤ 1) applied to keep every joint under its speed limit.
    pub speed_scale: f64,
    /// Joints stopped at a position limit during this step.
    pub at_limit: [bool; DOF],
}

/// Resolves the world-frame twist `xdot` = (v, ω) through `model`'s Jacobian at `q`, applies
/// the speed limits (uniform scaling, so the Cartesian direction is kept) and the position
/// limits (a joint that would pass its limit is stopped on it and the remaining joints are
/// re-solved for the rest of the motion), then integrates `q` over `dt`.
pub fn resolve_step(
    model: &ArmModel,
    q: &mut JointVector,
    xdot: &Vector6<f64>,
    dt: f64,
    params: &DlsParams,
) -> StepOutcome {
    resolve_step_with_free_axis(model, q, xdot, None, dt, params)
}

/// Gain (1/s) of the null-space motion toward mid-range used with a free axis.
const CENTERING_GAIN: f64 = 0.5;

/// The task as the solver sees it: with a free axis `a`, the angular rows are expressed
/// in a basis (b1, b2, a) and the row along `a` is dropped (zeroed), so rotation about
/// `a` is left to the solver — a 5-DOF task (aligning a line needs only two rotations).
fn task(
    jac: &Matrix6<f64>,
    xdot: &Vector6<f64>,
    free_axis: Option<Unit<Vector3<f64>>>,
) -> (Matrix6<f64>, Vector6<f64>) {
    let Some(a) = free_axis else {
        return (*jac, *xdot);
    };
    let a = a.into_inner();
    let helper = if a.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let b1 = a.cross(&helper).normalize();
    let b2 = a.cross(&b1);
    let r = Matrix3::from_rows(&[b1.transpose(), b2.transpose(), a.transpose()]);
    let mut rot = Matrix6::identity();
    rot.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    let mut j = rot * jac;
    let mut x = rot * xdot;
    j.row_mut(5).fill(0.0);
    x[5] = 0.0;
    (j, x)
}

/// [`resolve_step`] with an optional free rotation axis (world frame): the twist's
/// angular component along it is not enforced, and the freed degree of freedom moves
/// the joints toward the middle of their ranges (in the null space of the task), which
/// keeps a long servo from winding a wrist into its limit.
pub fn resolve_step_with_free_axis(
    model: &ArmModel,
    q: &mut JointVector,
    xdot: &Vector6<f64>,
    free_axis: Option<Unit<Vector3<f64>>>,
    dt: f64,
    params: &DlsParams,
) -> StepOutcome {
    let joints = model.joints();
    let q0 = model.clamp(q);
    if dt <= 0.0 || !xdot.iter().all(|v| v.is_finite()) {
        *q = q0;
        return StepOutcome {
            qd: JointVector::zeros(),
            speed_scale: 1.0,
            at_limit: [false; DOF],
        };
    }
    let (jac, xdot) = task(&model.jacobian(&q0), xdot, free_axis);
    let xdot = &xdot;
    let centering = free_axis.map(|_| {
        JointVector::from_fn(|i, _| {
            let (lo, hi) = (joints[i].q_min, joints[i].q_max);
            // Cubic in the normalised offset: joints near a limit dominate, joints near
            // the middle are left alone.
            let x = ((lo + hi) * 0.5 - q0[i]) / ((hi - lo) * 0.5).max(1e-6);
            CENTERING_GAIN * x * x * x * joints[i].qd_max
        })
    });
    let mut locked = [false; DOF];
    let mut locked_qd = JointVector::zeros();
    let mut qd = JointVector::zeros();
    let mut scale = 1.0;
    // Each pass locks at least one more joint, so DOF + 1 passes always terminate.
    for _ in 0..=DOF {
        let mut jf = jac;
        let mut rest = *xdot;
        for i in 0..DOF {
            if locked[i] {
                rest -= jac.column(i) * locked_qd[i];
                jf.column_mut(i).fill(0.0);
            }
        }
        qd = dls_solve_rank(&jf, &rest, params, usize::from(free_axis.is_some()));
        if let Some(c) = centering {
            // Project the centering motion onto the task's null space (of the joints
            // still free) with the exact pseudo-inverse: N = I - J+ J is a projector
            // (norm <= 1) even near a singularity, and an exact one leaks nothing of the
            // centering into the task, which damped inverses would.
            let mut c = c;
            for i in 0..DOF {
                if locked[i] {
                    c[i] = 0.0;
                }
            }
            if let Ok(pinv) = jf.pseudo_inverse(1e-6) {
                qd += c - pinv * (jf * c);
            }
        }
        for i in 0..DOF {
            if locked[i] {
                qd[i] = locked_qd[i];
            }
        }
        scale = 1.0;
        for i in 0..DOF {
            let r = qd[i].abs() / joints[i].qd_max;
            if r > 1.0 / scale {
                scale = 1.0 / r;
            }
        }
        qd *= scale;
        let mut newly = false;
        for i in 0..DOF {
            if locked[i] {
                continue;
            }
            let next = q0[i] + qd[i] * dt;
            let limit = if next > joints[i].q_max {
                Some(joints[i].q_max)
            } else if next < joints[i].q_min {
                Some(joints[i].q_min)
            } else {
                None
            };
            if let Some(l) = limit {
                locked[i] = true;
                locked_qd[i] = (l - q0[i]) / dt;
                newly = true;
            }
        }
        if !newly {
            break;
        }
    }
    // Scaling after locking can only shrink motion toward a limit, but clamp regardless so a
    // limit is never crossed by rounding.
    let next = model.clamp(&(q0 + qd * dt));
    let applied = (next - q0) / dt;
    *q = next;
    StepOutcome {
        qd: applied,
        speed_scale: scale,
        at_limit: locked,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::Lcg;
    use nalgebra::Isometry3;

    fn undamped() -> DlsParams {
        DlsParams {
            mu: 0.0,
            adaptive: None,
        }
    }

    #[test]
    fn a_free_axis_leaves_rotation_about_it_open_and_centres_the_joints() {
        let m = ArmModel::ur5_default(Isometry3::identity());
        // Wrist 1 far off its mid-range.
        let q_start = JointVector::new(0.2, -1.1, 1.4, -5.6, -1.2, 0.3);
        let axis = Unit::new_normalize(Vector3::new(0.2, 0.3, 1.0));
        let xdot = Vector6::new(0.02, 0.0, -0.01, 0.0, 0.0, 0.0);
        let (mut q, mut q_free) = (q_start, q_start);
        for _ in 0..200 {
            resolve_step(&m, &mut q, &xdot, 0.01, &DlsParams::default());
            resolve_step_with_free_axis(
                &m,
                &mut q_free,
                &xdot,
                Some(axis),
                0.01,
                &DlsParams::default(),
            );
        }
        // Both move the tool point the same way...
        let moved =
            |q: &JointVector| m.fk(q).translation.vector - m.fk(&q_start).translation.vector;
        assert!(
            (moved(&q) - moved(&q_free)).norm() < 2e-3,
            "{:?} vs {:?}",
            moved(&q),
            moved(&q_free)
        );
        // ...and the free one keeps the tool axis direction it had about everything but `axis`.
        let r0 = m.fk(&q_start).rotation;
        let r1 = m.fk(&q_free).rotation;
        let rel = (r1 * r0.inverse()).scaled_axis();
        let off_axis = rel - axis.into_inner() * rel.dot(&axis);
        assert!(
            off_axis.norm() < 0.02,
            "rotated off the free axis by {off_axis:?}"
        );
        // The freed degree of freedom brought wrist 1 toward the middle of its range.
        assert!(
            q_free[3] > q[3] + 0.05,
            "wrist 1: {} (free) vs {} (fixed)",
            q_free[3],
            q[3]
        );
    }

    #[test]
    fn undamped_dls_inverts_a_regular_jacobian() {
        let m = ArmModel::ur5_default(Isometry3::identity());
        let q = JointVector::new(0.2, -1.1, 1.4, -1.6, -1.2, 0.3);
        let jac = m.jacobian(&q);
        let xdot = Vector6::new(0.05, -0.02, 0.03, 0.1, -0.2, 0.05);
        let qd = dls_solve(&jac, &xdot, &undamped());
        assert!((jac * qd - xdot).norm() < 1e-9);
    }

    #[test]
    fn damping_shortens_the_solution_near_a_singularity() {
        let m = ArmModel::ur5_default(Isometry3::identity());
        // q5 = 0 aligns wrist axes 4 and 6: a wrist singularity.
        let q = JointVector::new(0.2, -1.1, 1.4, -1.6, 1e-4, 0.3);
        let jac = m.jacobian(&q);
        let xdot = Vector6::new(0.0, 0.0, 0.0, 0.3, 0.2, -0.1);
        let fast = dls_solve(&jac, &xdot, &undamped());
        let damped = dls_solve(&jac, &xdot, &DlsParams::default());
        assert!(fast.norm() > 10.0 * damped.norm(), "{fast} vs {damped}");
        assert!(damped.iter().all(|v| v.is_finite()));
        // Damped least squares never moves against the command.
        assert!((jac * damped).dot(&xdot) > 0.0);
    }

    #[test]
    fn adaptive_term_only_near_singularity() {
        let m = ArmModel::ur5_default(Isometry3::identity());
        let q = JointVector::new(0.2, -1.1, 1.4, -1.6, -1.2, 0.3);
        let jac = m.jacobian(&q);
        assert!(jac.singular_values().min() > 0.04);
        let xdot = Vector6::new(0.05, -0.02, 0.03, 0.1, -0.2, 0.05);
        let constant = DlsParams {
            mu: 0.01,
            adaptive: None,
        };
        let a = dls_solve(&jac, &xdot, &constant);
        let b = dls_solve(&jac, &xdot, &DlsParams::default());
        assert!((a - b).norm() < 1e-15);
    }

    #[test]
    fn speed_scaling_keeps_direction() {
        let m = ArmModel::ur5_default(Isometry3::identity());
        let mut q = JointVector::new(0.2, -1.1, 1.4, -1.6, -1.2, 0.3);
        let q_start = q;
        let jac = m.jacobian(&q);
        // Far too fast: 5 m/s.
        let xdot = Vector6::new(3.0, -4.0, 0.0, 0.0, 0.0, 0.0);
        let out = resolve_step(&m, &mut q, &xdot, 1e-3, &DlsParams::default());
        assert!(out.speed_scale < 1.0);
        let peak = (0..DOF)
            .map(|i| out.qd[i].abs() / m.joints()[i].qd_max)
            .fold(0.0, f64::max);
        assert!(
            (peak - 1.0).abs() < 1e-9,
            "one joint runs at its limit: {peak}"
        );
        let achieved = jac * out.qd;
        let cos = achieved.dot(&xdot) / (achieved.norm() * xdot.norm());
        assert!(cos > 0.999, "{cos}");
        assert!((q - q_start - out.qd * 1e-3).norm() < 1e-12);
    }

    #[test]
    fn joint_stops_on_its_limit() {
        let m = ArmModel::ur5_default(Isometry3::identity());
        // Elbow 0.5 mrad below its +160° limit; a pure elbow motion drives it across.
        let lim = m.joints()[2].q_max;
        let mut q = JointVector::new(0.2, -1.1, lim - 5e-4, -1.6, -1.2, 0.3);
        let jac = m.jacobian(&q);
        let xdot = jac.column(2) * 0.5;
        for _ in 0..50 {
            let out = resolve_step(&m, &mut q, &xdot, 0.01, &DlsParams::default());
            assert!(q[2] <= lim);
            assert!(out.qd.iter().all(|v| v.is_finite()));
        }
        assert_eq!(q[2], lim);
    }

    #[test]
    fn random_commands_respect_all_limits() {
        let m = ArmModel::ur5_default(Isometry3::identity());
        let mut rng = Lcg::new(99);
        let mut q = JointVector::new(0.2, -1.1, 1.4, -1.6, -1.2, 0.3);
        let mut hits = 0;
        let mut xdot = Vector6::zeros();
        for k in 0..20_000 {
            if k % 50 == 0 {
                xdot = Vector6::from_fn(|_, _| rng.range(-1.5, 1.5));
            }
            let before = q;
            let out = resolve_step(&m, &mut q, &xdot, 0.004, &DlsParams::default());
            for i in 0..DOF {
                let j = m.joints()[i];
                assert!(q[i] >= j.q_min && q[i] <= j.q_max, "joint {i} at step {k}");
                let speed = (q[i] - before[i]).abs() / 0.004;
                assert!(speed <= j.qd_max * (1.0 + 1e-9), "joint {i} speed {speed}");
            }
            if out.at_limit.iter().any(|&b| b) {
                hits += 1;
            }
        }
        // The sequence must actually exercise the limits for the test to mean anything.
        assert!(hits > 100, "limits hit in {hits} steps");
    }
}
