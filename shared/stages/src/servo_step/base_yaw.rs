//! How far the arm's believed base is turned about the support's normal, seen from the
//! hand's own motion: the hand's centre as the arm reports it (through its believed
//! base) and as the cameras see it, each as a displacement from where both were first
//! seen, are the same motion turned by that error. A round hand shows no roll in the
//! images, so the fingers' roll rests on the arm's pose; with this the roll goal is
//! turned into the arm's believed frame (a 5 deg error in the base's yaw is otherwise
//! 5 deg on the fingers, measured 3.1-5.1 deg).
//!
//! The arm reports at 200 Hz and a pose is of a frame taken some 15-40 ms earlier: each
//! sighting is paired with the arm's report nearest its capture (within 10 ms).

use nalgebra::{Point3, Unit, Vector3};
use std::collections::VecDeque;

/// The hand's path must spread this much across the normal (RMS about its mean, m)
/// before an estimate counts: about a 10 cm move.
pub const MIN_SPREAD_M: f64 = 0.03;
/// A sighting is paired with an arm report at most this far from its capture.
const MAX_GAP_NS: u64 = 10_000_000;
/// Arm reports kept to pair with a sighting (at 200 Hz: 0.4 s).
const HISTORY: usize = 80;

#[derive(Debug, Clone)]
pub struct BaseYaw {
    up: Unit<Vector3<f64>>,
    /// Two directions across the normal: the plane the yaw is measured in.
    e: [Vector3<f64>; 2],
    /// The arm's reports: (time, the hand's centre through the believed base).
    reports: VecDeque<(u64, Point3<f64>)>,
    /// Sums over the pairs (arm a, seen s) in the plane: n, Σa, Σs, Σ a_i s_j, Σ|a|².
    n: f64,
    sa: [f64; 2],
    ss: [f64; 2],
    sas: [[f64; 2]; 2],
    saa: f64,
}

impl BaseYaw {
    pub fn new(up: Unit<Vector3<f64>>) -> BaseYaw {
        let any = if up.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let e0 = up.cross(&any).normalize();
        BaseYaw {
            up,
            e: [e0, up.cross(&e0)],
            reports: VecDeque::with_capacity(HISTORY),
            n: 0.0,
            sa: [0.0; 2],
            ss: [0.0; 2],
            sas: [[0.0; 2]; 2],
            saa: 0.0,
        }
    }

    /// The arm reported at `time_ns` with its hand's centre at `hand`.
    pub fn on_arm(&mut self, time_ns: u64, hand: Point3<f64>) {
        if self.reports.len() == HISTORY {
            self.reports.pop_front();
        }
        self.reports.push_back((time_ns, hand));
    }

    /// The cameras saw the hand's centre at `seen` in a frame taken at `capture_ns`.
    pub fn on_seen(&mut self, capture_ns: u64, seen: Point3<f64>) {
        let Some(&(_, arm)) = self
            .reports
            .iter()
            .filter(|(t, _)| t.abs_diff(capture_ns) <= MAX_GAP_NS)
            .min_by_key(|(t, _)| t.abs_diff(capture_ns))
        else {
            return;
        };
        let flat = |p: &Point3<f64>| [p.coords.dot(&self.e[0]), p.coords.dot(&self.e[1])];
        let (a, s) = (flat(&arm), flat(&seen));
        self.n += 1.0;
        for i in 0..2 {
            self.sa[i] += a[i];
            self.ss[i] += s[i];
            for (sum, sj) in self.sas[i].iter_mut().zip(s) {
                *sum += a[i] * sj;
            }
        }
        self.saa += a[0] * a[0] + a[1] * a[1];
    }

    /// The believed base's turn about the normal (rad: the seen path is the arm's
    /// turned by this), once the hand has moved far enough across it: the rotation of
    /// the two paths about their means that fits best (2D Procrustes).
    pub fn estimate(&self) -> Option<f64> {
        if self.n < 10.0 {
            return None;
        }
        let n = self.n;
        let (ma, ms) = (self.sa.map(|v| v / n), self.ss.map(|v| v / n));
        let spread = (self.saa / n - ma[0] * ma[0] - ma[1] * ma[1])
            .max(0.0)
            .sqrt();
        if spread < MIN_SPREAD_M {
            return None;
        }
        let c = |i: usize, j: usize| self.sas[i][j] - n * ma[i] * ms[j];
        let dot = c(0, 0) + c(1, 1);
        let cross = c(0, 1) - c(1, 0);
        // e0 x e1 = up: cross > 0 is a turn about +up.
        Some(cross.atan2(dot))
    }

    /// `line` (world) as the arm's believed frame has it.
    pub fn to_believed(&self, line: &Unit<Vector3<f64>>) -> Unit<Vector3<f64>> {
        match self.estimate() {
            Some(yaw) => nalgebra::UnitQuaternion::from_axis_angle(&self.up, -yaw) * *line,
            None => *line,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn a_turned_base_is_found_from_the_motion_and_undone_on_the_roll_goal() {
        let up = Vector3::z_axis();
        let err = UnitQuaternion::from_axis_angle(&up, 5f64.to_radians());
        let mut y = BaseYaw::new(up);
        // The arm moves its hand along a curve in its believed frame; the cameras see
        // the same curve turned by 5 deg about the vertical (and shifted 3 cm), 30 ms
        // after each report, with a millimetre of noise.
        let mut seen_at = Vec::new();
        for k in 0..200u64 {
            let t = k as f64 * 0.005;
            let arm = Point3::new(0.3 - 0.4 * t, 1.5 - 0.2 * t * t, 0.1 - 0.1 * t);
            y.on_arm(k * 5_000_000, arm);
            let noise =
                Vector3::new(((k * 7) % 5) as f64 - 2.0, ((k * 3) % 5) as f64 - 2.0, 0.0) * 5e-4;
            seen_at.push((
                k * 5_000_000,
                err * arm + Vector3::new(0.03, -0.01, 0.0) + noise,
            ));
            if k % 6 == 0 && k >= 6 {
                let (c, s) = seen_at[(k - 6) as usize];
                y.on_seen(c, s);
            }
        }
        let est = y.estimate().expect("moved far enough").to_degrees();
        assert!((est - 5.0).abs() < 0.3, "{est}");
        let c = Vector3::x_axis();
        let b = y.to_believed(&c);
        assert!(((err * b).into_inner() - c.into_inner()).norm() < 0.01);
    }

    #[test]
    fn no_estimate_before_the_hand_has_moved_across() {
        let mut y = BaseYaw::new(Vector3::z_axis());
        for k in 0..50u64 {
            // Straight down: no motion across the normal.
            let p = Point3::new(0.1, 1.2, 0.2 - 0.002 * k as f64);
            y.on_arm(k, p);
            y.on_seen(k, p);
        }
        assert_eq!(y.estimate(), None);
        let c = Vector3::y_axis();
        assert_eq!(y.to_believed(&c), c);
    }
}
