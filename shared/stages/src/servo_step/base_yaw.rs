//! How far the arm's believed base is turned about the support's normal, seen from the
//! hand's own motion: the hand's centre as the arm reports it (through its believed
//! base) and as the cameras see it, each as a displacement from where both were first
//! seen, are the same motion turned by that error. A round hand shows no roll in the
//! images, so the fingers' roll rests on the arm's pose; with this the roll goal is
//! turned into the arm's believed frame (a 5 deg error in the base's yaw is otherwise
//! 5 deg on the fingers, measured 3.1-5.1 deg).
//!
//! The arm reports at 200 Hz and a pose is of a frame taken some 15-40 ms earlier: each
//! sighting is paired with the arm's report nearest its capture.

use nalgebra::{Point3, Unit, Vector3};
use std::collections::VecDeque;

/// The displacements must span this much across the normal before an estimate counts (m).
pub const MIN_BASELINE_M: f64 = 0.08;
/// Arm reports kept to pair with a sighting (at 200 Hz: 0.4 s).
const HISTORY: usize = 80;

#[derive(Debug, Clone)]
pub struct BaseYaw {
    up: Unit<Vector3<f64>>,
    /// The arm's reports: (time, the hand's centre through the believed base).
    reports: VecDeque<(u64, Point3<f64>)>,
    anchor: Option<(Point3<f64>, Point3<f64>)>,
    sum_cross: f64,
    sum_dot: f64,
    baseline: f64,
}

impl BaseYaw {
    pub fn new(up: Unit<Vector3<f64>>) -> BaseYaw {
        BaseYaw {
            up,
            reports: VecDeque::with_capacity(HISTORY),
            anchor: None,
            sum_cross: 0.0,
            sum_dot: 0.0,
            baseline: 0.0,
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
            .min_by_key(|(t, _)| t.abs_diff(capture_ns))
        else {
            return;
        };
        let Some((a0, s0)) = self.anchor else {
            self.anchor = Some((arm, seen));
            return;
        };
        let flat = |v: Vector3<f64>| v - self.up.into_inner() * self.up.dot(&v);
        let (a, s) = (flat(arm - a0), flat(seen - s0));
        // Weighted by the lengths (a x s and a . s carry both): long moves count most.
        self.sum_cross += a.cross(&s).dot(&self.up);
        self.sum_dot += a.dot(&s);
        self.baseline = self.baseline.max(a.norm().min(s.norm()));
    }

    /// The believed base's turn about the normal (rad: the seen motion is the arm's
    /// turned by this), once the hand has moved far enough across it.
    pub fn estimate(&self) -> Option<f64> {
        (self.baseline >= MIN_BASELINE_M).then(|| self.sum_cross.atan2(self.sum_dot))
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
