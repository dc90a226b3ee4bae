//! Dense Levenberg–Marquardt for small nonlinear least-squares problems: minimise
//! Σ rᵢ(x)² from a starting point, the step from `(JᵀJ + λ·diag(JᵀJ)) δ = −Jᵀr`
//! (Marquardt's scaling, so parameters of different units are damped alike), λ divided
//! by 10 on a step that lowers the cost and multiplied by 10 on one that does not.
//! Jacobian by central differences. At the solution, each parameter's standard
//! deviation from `σ² (JᵀJ)⁺` with `σ² = Σr² / (m − n)`.

use crate::CalibError;
use nalgebra::{DMatrix, DVector};

/// When to stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    pub max_iterations: usize,
    pub initial_lambda: f64,
    /// Stop when an accepted step lowers the cost by less than this share of it.
    pub cost_tolerance: f64,
    /// Stop when a step is shorter than this share of |x| (plus this, absolutely).
    pub step_tolerance: f64,
    /// Stop when every gradient component is below this.
    pub gradient_tolerance: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            max_iterations: 200,
            initial_lambda: 1e-3,
            cost_tolerance: 1e-12,
            step_tolerance: 1e-12,
            gradient_tolerance: 1e-14,
        }
    }
}

/// Why the solver stopped. All but `MaxIterations` and `NoDescent` mean it converged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    Cost,
    Step,
    Gradient,
    /// The iteration budget ran out first.
    MaxIterations,
    /// No step lowered the cost, however damped (a minimum, or a Jacobian that does
    /// not describe the residuals).
    NoDescent,
}

impl Stop {
    pub fn converged(self) -> bool {
        matches!(
            self,
            Stop::Cost | Stop::Step | Stop::Gradient | Stop::NoDescent
        )
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    pub x: DVector<f64>,
    pub residuals: DVector<f64>,
    /// Σ r² at `x`.
    pub cost: f64,
    pub iterations: usize,
    pub stop: Stop,
    /// Each parameter's standard deviation; infinite for one the data do not
    /// determine (a zero singular direction), NaN with no more residuals than
    /// parameters.
    pub std: DVector<f64>,
}

impl Solution {
    /// Root mean square of the residuals.
    pub fn rms(&self) -> f64 {
        (self.cost / self.residuals.len().max(1) as f64).sqrt()
    }
}

/// The Jacobian of `f` at `x` by central differences (`f(x)` = `r`, for its size).
pub fn numeric_jacobian<F>(f: &F, x: &DVector<f64>, r: &DVector<f64>) -> Option<DMatrix<f64>>
where
    F: Fn(&DVector<f64>) -> Option<DVector<f64>>,
{
    let mut j = DMatrix::zeros(r.len(), x.len());
    let mut xp = x.clone();
    for k in 0..x.len() {
        let h = 1e-6 * (1.0 + x[k].abs());
        xp[k] = x[k] + h;
        let fp = f(&xp)?;
        xp[k] = x[k] - h;
        let fm = f(&xp)?;
        xp[k] = x[k];
        if fp.len() != r.len() || fm.len() != r.len() {
            return None;
        }
        j.set_column(k, &((fp - fm) / (2.0 * h)));
    }
    Some(j)
}

/// Minimise Σ f(x)² from `x0`. `f` returns `None` for parameters it cannot evaluate
/// (the step is then treated as one that raised the cost).
pub fn solve<F>(f: F, x0: DVector<f64>, cfg: &Config) -> Result<Solution, CalibError>
where
    F: Fn(&DVector<f64>) -> Option<DVector<f64>>,
{
    let mut x = x0;
    let mut r = f(&x)
        .filter(|r| r.iter().all(|v| v.is_finite()))
        .ok_or(CalibError::BadStart)?;
    let mut cost = r.norm_squared();
    let mut lambda = cfg.initial_lambda;
    let mut stop = Stop::MaxIterations;
    let mut iterations = 0;
    'outer: while iterations < cfg.max_iterations {
        iterations += 1;
        let Some(j) = numeric_jacobian(&f, &x, &r) else {
            stop = Stop::NoDescent;
            break;
        };
        let a = j.transpose() * &j;
        let g = j.transpose() * &r;
        if g.amax() < cfg.gradient_tolerance {
            stop = Stop::Gradient;
            break;
        }
        let scale = a
            .diagonal()
            .map(|d| d.max(1e-12 * a.diagonal().amax().max(1e-300)));
        loop {
            let mut m = a.clone();
            for k in 0..m.nrows() {
                m[(k, k)] += lambda * scale[k];
            }
            let step = m.cholesky().map(|c| c.solve(&(-&g)));
            if let Some(delta) = step {
                let xn = &x + &delta;
                let trial = f(&xn).filter(|r| r.iter().all(|v| v.is_finite()));
                if let Some(rn) = trial {
                    let cn = rn.norm_squared();
                    if cn < cost {
                        let gain = (cost - cn) / cost.max(1e-300);
                        let small =
                            delta.norm() <= cfg.step_tolerance * (x.norm() + cfg.step_tolerance);
                        (x, r, cost) = (xn, rn, cn);
                        lambda = (lambda / 10.0).max(1e-15);
                        if gain < cfg.cost_tolerance {
                            stop = Stop::Cost;
                            break 'outer;
                        }
                        if small {
                            stop = Stop::Step;
                            break 'outer;
                        }
                        break;
                    }
                }
            }
            lambda *= 10.0;
            if lambda > 1e16 {
                stop = Stop::NoDescent;
                break 'outer;
            }
        }
    }
    let std = parameter_std(&f, &x, &r, cost);
    Ok(Solution {
        x,
        residuals: r,
        cost,
        iterations,
        stop,
        std,
    })
}

/// `sqrt(diag(σ² (JᵀJ)⁺))`, the pseudo-inverse through the SVD of J.
fn parameter_std<F>(f: &F, x: &DVector<f64>, r: &DVector<f64>, cost: f64) -> DVector<f64>
where
    F: Fn(&DVector<f64>) -> Option<DVector<f64>>,
{
    let (m, n) = (r.len(), x.len());
    if m <= n {
        return DVector::from_element(n, f64::NAN);
    }
    let Some(j) = numeric_jacobian(f, x, r) else {
        return DVector::from_element(n, f64::NAN);
    };
    let sigma2 = cost / (m - n) as f64;
    let svd = j.svd(false, true);
    let (Some(vt), s) = (svd.v_t, svd.singular_values) else {
        return DVector::from_element(n, f64::NAN);
    };
    let tol = s.amax() * 1e-10 * m.max(n) as f64;
    DVector::from_fn(n, |k, _| {
        let mut var = 0.0;
        for (i, si) in s.iter().enumerate() {
            let v = vt[(i, k)];
            if *si > tol {
                var += v * v / (si * si);
            } else if v.abs() > 1e-6 {
                return f64::INFINITY;
            }
        }
        (sigma2 * var).sqrt()
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use geometry::rng::XorShift64;

    #[test]
    fn rosenbrock_reaches_its_minimum_from_the_textbook_start() {
        let f = |x: &DVector<f64>| {
            Some(DVector::from_vec(vec![
                10.0 * (x[1] - x[0] * x[0]),
                1.0 - x[0],
            ]))
        };
        let s = solve(f, DVector::from_vec(vec![-1.2, 1.0]), &Config::default()).unwrap();
        assert!(s.stop.converged(), "{:?}", s.stop);
        assert!(
            (s.x[0] - 1.0).abs() < 1e-8 && (s.x[1] - 1.0).abs() < 1e-8,
            "{}",
            s.x
        );
    }

    #[test]
    fn an_exponential_is_fitted_exactly_from_a_rough_start() {
        let t: Vec<f64> = (0..30).map(|i| i as f64 * 0.1).collect();
        let y: Vec<f64> = t.iter().map(|t| 2.5 * (-1.3 * t).exp() + 0.4).collect();
        let f = |p: &DVector<f64>| {
            Some(DVector::from_iterator(
                t.len(),
                t.iter()
                    .zip(&y)
                    .map(|(t, y)| p[0] * (p[1] * t).exp() + p[2] - y),
            ))
        };
        let s = solve(
            f,
            DVector::from_vec(vec![1.0, -0.5, 0.0]),
            &Config::default(),
        )
        .unwrap();
        assert!(s.stop.converged());
        for (got, want) in s.x.iter().zip([2.5, -1.3, 0.4]) {
            assert!((got - want).abs() < 1e-7, "{}", s.x);
        }
        assert!(s.rms() < 1e-9);
    }

    /// A straight line through noisy points: the solution and its standard deviations
    /// are ordinary least squares' closed form.
    #[test]
    fn the_standard_deviations_are_those_of_ordinary_least_squares() {
        let mut rng = XorShift64::new(3);
        let t: Vec<f64> = (0..50).map(|i| i as f64 * 0.2).collect();
        let y: Vec<f64> = t
            .iter()
            .map(|t| 0.7 * t - 1.0 + 0.05 * rng.normal())
            .collect();
        let f = |p: &DVector<f64>| {
            Some(DVector::from_iterator(
                t.len(),
                t.iter().zip(&y).map(|(t, y)| p[0] * t + p[1] - y),
            ))
        };
        let s = solve(f, DVector::from_vec(vec![0.0, 0.0]), &Config::default()).unwrap();
        let n = t.len() as f64;
        let (st, sy) = (t.iter().sum::<f64>(), y.iter().sum::<f64>());
        let stt = t.iter().map(|t| t * t).sum::<f64>();
        let sty = t.iter().zip(&y).map(|(t, y)| t * y).sum::<f64>();
        let den = n * stt - st * st;
        let slope = (n * sty - st * sy) / den;
        let icpt = (sy - slope * st) / n;
        assert!((s.x[0] - slope).abs() < 1e-9 && (s.x[1] - icpt).abs() < 1e-9);
        let sigma2 = s.cost / (n - 2.0);
        let std_slope = (sigma2 * n / den).sqrt();
        let std_icpt = (sigma2 * stt / den).sqrt();
        assert!(
            (s.std[0] / std_slope - 1.0).abs() < 1e-5,
            "{} {}",
            s.std[0],
            std_slope
        );
        assert!(
            (s.std[1] / std_icpt - 1.0).abs() < 1e-5,
            "{} {}",
            s.std[1],
            std_icpt
        );
    }

    #[test]
    fn a_parameter_the_residuals_do_not_see_has_an_infinite_std() {
        let f =
            |p: &DVector<f64>| Some(DVector::from_vec(vec![p[0] - 1.0, p[0] - 1.2, p[0] - 0.9]));
        let s = solve(f, DVector::from_vec(vec![0.0, 5.0]), &Config::default()).unwrap();
        assert!(s.std[0].is_finite() && s.std[1].is_infinite(), "{}", s.std);
    }

    #[test]
    fn residuals_that_cannot_be_evaluated_at_the_start_are_an_error() {
        let f = |_: &DVector<f64>| None;
        assert_eq!(
            solve(f, DVector::from_vec(vec![0.0]), &Config::default()).err(),
            Some(CalibError::BadStart)
        );
    }
}
