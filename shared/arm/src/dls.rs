//! Damped-least-squares velocity resolution with joint velocity and position limits.

use nalgebra::{Matrix6, Vector6};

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
    let mut mu2 = params.mu * params.mu;
    if let Some(a) = params.adaptive {
        let sigma_min = jac.singular_values().min();
        if sigma_min < a.sigma_threshold && a.sigma_threshold > 0.0 {
            let r = sigma_min / a.sigma_threshold;
            mu2 += (1.0 - r * r) * a.mu_max * a.mu_max;
        }
    }
    let a = jac * jac.transpose() + Matrix6::identity() * mu2;
    if let Some(ch) = a.cholesky() {
        return jac.transpose() * ch.solve(xdot);
    }
    // Undamped and singular: fall back to the minimum-norm pseudo-inverse solution.
    let svd = jac.svd(true, true);
    svd.solve(xdot, 1e-12).unwrap_or_else(|_| Vector6::zeros())
}

/// What limiting did during one resolved step.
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
    let jac = model.jacobian(&q0);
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
        qd = dls_solve(&jf, &rest, params);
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
