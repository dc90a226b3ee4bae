//! Where the hand should go for a target lying, leaning or standing: the grasp rule.
//!
//! The stereo-ellipses paper aligns the hand's axis with the object's. That is kept for
//! objects that stand or lean, with the hand beside the object, offset perpendicular to
//! both the object's axis and the line of sight from the head, so that neither hides
//! the other in either camera (a hand on a leaning object's upper side would sit in
//! front of it whenever it leans away from the head). Of the two sides, the upper one
//! (a leaning object) or the one facing the arm (an upright object) — one score, see
//! [`side_score`]; near a tie the servo keeps the side it chose, and it takes the other
//! side when the arm cannot reach the preferred one. Either side is a valid grasp
//! ([`alternatives`]). A lying object is taken
//! from above: the hand's axis along the support normal, its centre above the object's.
//! Two reasons for not aligning with a lying object: the hand would be in the air
//! beside nothing it could rest on, and for an object lying along the baseline the
//! hand's axis would be as unobservable as the object's (both in an epipolar plane),
//! while a vertical hand is always well measured.
//!
//! The same rule is applied by the servo to its estimate of the target and by the
//! monitor to the simulator's truth, so "the true grasp" is the rule's output for the
//! true pose. Near a class boundary either class is a valid grasp: [`admissible`] says
//! which classes a pose allows.

use crate::law::AxisPose;
use nalgebra::{Point3, Unit, Vector3};

/// Within this of a class boundary (rad) either class is a valid grasp: the servo
/// keeps a class once chosen while its estimate stays this close to the class's band
/// (so noise at a boundary does not switch the grasp back and forth), and the monitor
/// accepts either class for a true pose this close to the boundary.
pub const CLASS_MARGIN: f64 = 0.052; // 3 degrees

/// The surface objects rest on (a table top).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupportPlane {
    pub point: Point3<f64>,
    /// Unit, pointing up out of the surface.
    pub normal: Unit<Vector3<f64>>,
}

impl SupportPlane {
    /// Signed height of `p` above the plane (m).
    pub fn height(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&(p - self.point))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GraspClass {
    /// Axis within `upright_within` of the support normal: the hand beside it.
    Upright,
    /// Neither upright nor lying: the hand parallel, on the upper side.
    Leaning,
    /// Axis within `lying_within` of the support plane: the hand from above.
    Lying,
}

impl GraspClass {
    pub const ALL: [GraspClass; 3] = [GraspClass::Upright, GraspClass::Leaning, GraspClass::Lying];

    pub fn name(self) -> &'static str {
        match self {
            GraspClass::Upright => "upright",
            GraspClass::Leaning => "leaning",
            GraspClass::Lying => "lying",
        }
    }

    pub fn code(self) -> u32 {
        match self {
            GraspClass::Upright => 1,
            GraspClass::Leaning => 2,
            GraspClass::Lying => 3,
        }
    }

    pub fn from_code(c: u32) -> Option<GraspClass> {
        GraspClass::ALL.into_iter().find(|k| k.code() == c)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspRule {
    pub support: SupportPlane,
    /// Hand centre above a lying object's centre (m).
    pub top_standoff: f64,
    /// Hand axis from a standing or leaning object's axis (m).
    pub side_standoff: f64,
    /// The hand's lowest point stays this far above the support (m).
    pub clearance: f64,
    /// The tracked hand's half length along its axis and its radius (m).
    pub hand_half_length: f64,
    pub hand_radius: f64,
    /// Angle from the normal within which an object counts as upright (rad).
    pub upright_within: f64,
    /// Angle from the support plane within which an object counts as lying (rad).
    pub lying_within: f64,
    /// Where the cameras are (the head's midpoint): an upright object is taken from the
    /// side perpendicular to the line of sight.
    pub viewer: Point3<f64>,
    /// Of the two sides, the one facing this point (the arm's base).
    pub side_toward: Point3<f64>,
}

impl GraspRule {
    pub fn validate(&self) -> Result<(), &'static str> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if !(pos(self.top_standoff) && pos(self.side_standoff)) {
            return Err("standoffs must be positive");
        }
        if !(self.clearance.is_finite() && self.clearance >= 0.0) {
            return Err("clearance must be >= 0");
        }
        if !(pos(self.hand_half_length) && pos(self.hand_radius)) {
            return Err("hand size must be positive");
        }
        let deg = std::f64::consts::FRAC_PI_2;
        if !(self.upright_within > 0.0
            && self.lying_within > 0.0
            && self.upright_within + self.lying_within < deg)
        {
            return Err("upright and lying bands must be positive and leave a leaning band");
        }
        Ok(())
    }

    /// The class of an axis: its angle from the support normal decides.
    pub fn classify(&self, axis: &Unit<Vector3<f64>>) -> GraspClass {
        let from_normal = self.from_normal(axis);
        if from_normal <= self.upright_within {
            GraspClass::Upright
        } else if from_normal >= std::f64::consts::FRAC_PI_2 - self.lying_within {
            GraspClass::Lying
        } else {
            GraspClass::Leaning
        }
    }

    /// Angle (rad, 0..π/2) between a line and the support normal.
    pub fn from_normal(&self, axis: &Unit<Vector3<f64>>) -> f64 {
        axis.dot(&self.support.normal).abs().min(1.0).acos()
    }

    /// The classes a pose allows: its own, and the neighbour within `margin` (rad) of
    /// the boundary (either grasp is valid there, and an estimate may fall either side).
    pub fn admissible(&self, axis: &Unit<Vector3<f64>>, margin: f64) -> Vec<GraspClass> {
        let a = self.from_normal(axis);
        let lying_from = std::f64::consts::FRAC_PI_2 - self.lying_within;
        let mut v = Vec::new();
        if a <= self.upright_within + margin {
            v.push(GraspClass::Upright);
        }
        if a >= self.upright_within - margin && a <= lying_from + margin {
            v.push(GraspClass::Leaning);
        }
        if a >= lying_from - margin {
            v.push(GraspClass::Lying);
        }
        v
    }
}

/// Where the hand goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grasp {
    pub class: GraspClass,
    /// The target's centre the grasp was planned for.
    pub target: Point3<f64>,
    /// The hand's centre and axis at the grasp (the PBVS goal).
    pub goal: AxisPose,
    /// Unit direction the hand moves in on its final approach; the reach preparation
    /// waits back against it.
    pub approach: Unit<Vector3<f64>>,
}

/// Within this of a tie in [`side_score`] either side of the object is a valid grasp.
pub const SIDE_MARGIN: f64 = 0.1;

/// The grasp of `target` in its own class.
pub fn plan(target: &AxisPose, rule: &GraspRule) -> Grasp {
    plan_as(target, rule, rule.classify(&target.axis))
}

/// The grasp of `target` taken as `class`, on the side the rule prefers.
pub fn plan_as(target: &AxisPose, rule: &GraspRule, class: GraspClass) -> Grasp {
    plan_keeping(target, rule, class, None)
}

/// As [`plan_as`], but near a tie between the two sides the side closest to `keep`
/// (the side of the grasp planned before) is kept, so noise does not swap sides.
pub fn plan_keeping(
    target: &AxisPose,
    rule: &GraspRule,
    class: GraspClass,
    keep: Option<Unit<Vector3<f64>>>,
) -> Grasp {
    let side = beside(target, rule);
    match keep {
        Some(k) if side_score(target, rule, &side) < SIDE_MARGIN => {
            plan_on_side(target, rule, class, k)
        }
        _ => grasp_on(target, rule, class, side),
    }
}

/// As [`plan_as`], on the side of the object closest to `side` whatever the rule
/// prefers (the servo's choice once the arm has refused the other side).
pub fn plan_on_side(
    target: &AxisPose,
    rule: &GraspRule,
    class: GraspClass,
    side: Unit<Vector3<f64>>,
) -> Grasp {
    let b = beside(target, rule);
    grasp_on(target, rule, class, if b.dot(&side) < 0.0 { -b } else { b })
}

/// Every valid grasp of `target` as `class`, the rule's preferred first: for a
/// standing or leaning object both sides across the line of sight (the servo takes the
/// other side when the arm cannot reach the preferred one, or near a tie), for a lying
/// one the one from above. The monitor judges against the nearest.
pub fn alternatives(target: &AxisPose, rule: &GraspRule, class: GraspClass) -> Vec<Grasp> {
    let side = beside(target, rule);
    let mut v = vec![grasp_on(target, rule, class, side)];
    if class != GraspClass::Lying {
        v.push(grasp_on(target, rule, class, -side));
    }
    v
}

fn grasp_on(
    target: &AxisPose,
    rule: &GraspRule,
    class: GraspClass,
    beside: Unit<Vector3<f64>>,
) -> Grasp {
    let n = rule.support.normal;
    let (axis, side, standoff) = match class {
        GraspClass::Lying => (n, n, rule.top_standoff),
        GraspClass::Upright | GraspClass::Leaning => (target.axis, beside, rule.side_standoff),
    };
    let mut centre = target.position + side.into_inner() * standoff;
    lift_clear(&mut centre, &axis, rule);
    Grasp {
        class,
        target: target.position,
        goal: AxisPose {
            position: centre,
            axis,
        },
        approach: -side,
    }
}

/// How much the rule prefers `side` (a unit vector perpendicular to the object's axis):
/// its upward component, plus half its component toward `side_toward` in the support
/// plane. Upright objects have no upper side, so there the arm's side decides.
pub fn side_score(target: &AxisPose, rule: &GraspRule, side: &Unit<Vector3<f64>>) -> f64 {
    let n = rule.support.normal.into_inner();
    let toward = rule.side_toward - target.position;
    let toward = toward - n * toward.dot(&n);
    let toward = toward.try_normalize(1e-9).unwrap_or_else(Vector3::zeros);
    side.dot(&n) + 0.5 * side.dot(&toward)
}

/// Beside a standing or leaning object: perpendicular to its axis and to the line of
/// sight from the viewer, on the side [`side_score`] prefers.
fn beside(target: &AxisPose, rule: &GraspRule) -> Unit<Vector3<f64>> {
    let n = rule.support.normal.into_inner();
    let a = target.axis.into_inner();
    let sight = target.position - rule.viewer;
    // An axis along the line of sight: its upper side, else across the sight line.
    let across = Unit::try_new(a.cross(&sight), 1e-6 * sight.norm())
        .or_else(|| Unit::try_new(n - a * a.dot(&n), 1e-9))
        .or_else(|| Unit::try_new(n.cross(&sight), 1e-9))
        .unwrap_or_else(Vector3::x_axis);
    if side_score(target, rule, &across) < 0.0 {
        -across
    } else {
        across
    }
}

/// Raises the hand's centre (along its own axis when that has an upward component,
/// else along the normal) until its lowest point is `clearance` above the support.
fn lift_clear(centre: &mut Point3<f64>, axis: &Unit<Vector3<f64>>, rule: &GraspRule) {
    let n = rule.support.normal;
    let up = axis.dot(&n).abs();
    let lowest = rule.support.height(centre)
        - rule.hand_half_length * up
        - rule.hand_radius * (1.0 - up * up).max(0.0).sqrt();
    let deficit = rule.clearance - lowest;
    if deficit <= 0.0 {
        return;
    }
    if up > 0.3 {
        let along = if axis.dot(&n) >= 0.0 { *axis } else { -*axis };
        *centre += along.into_inner() * (deficit / up);
    } else {
        *centre += n.into_inner() * deficit;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn rule() -> GraspRule {
        GraspRule {
            support: SupportPlane {
                point: Point3::new(0.0, 0.0, -0.35),
                normal: Vector3::z_axis(),
            },
            top_standoff: 0.10,
            side_standoff: 0.07,
            clearance: 0.015,
            hand_half_length: 0.07,
            hand_radius: 0.0175,
            upright_within: 10f64.to_radians(),
            lying_within: 20f64.to_radians(),
            viewer: Point3::origin(),
            side_toward: Point3::new(0.28, 1.6, -0.35),
        }
    }

    fn pose(c: [f64; 3], a: [f64; 3]) -> AxisPose {
        AxisPose {
            position: Point3::from(c),
            axis: Unit::new_normalize(Vector3::from(a)),
        }
    }

    #[test]
    fn a_lying_object_is_taken_from_above_with_the_hand_upright() {
        let r = rule();
        let g = plan(&pose([-0.05, 1.3, -0.33], [1.0, 0.2, 0.0]), &r);
        assert_eq!(g.class, GraspClass::Lying);
        assert!((g.goal.axis.into_inner() - Vector3::z()).norm() < 1e-12);
        assert!((g.goal.position - Point3::new(-0.05, 1.3, -0.23)).norm() < 1e-12);
        assert!((g.approach.into_inner() + Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn an_upright_object_is_taken_beside_on_the_arm_side_across_the_line_of_sight() {
        let r = rule();
        let c = [-0.05, 1.3, -0.28];
        let g = plan(&pose(c, [0.0, 0.0, 1.0]), &r);
        assert_eq!(g.class, GraspClass::Upright);
        let off = g.goal.position - Point3::from(c);
        // Horizontal offset perpendicular to the sight line, toward +x (the arm).
        let sight = Vector3::new(-0.05, 1.3, 0.0).normalize();
        assert!(off.xy().norm() > 0.069 && off.x > 0.0);
        assert!(off.xy().dot(&sight.xy()).abs() < 1e-9);
        // Lifted so the hand's lower end clears the table by 1.5 cm.
        let lowest = g.goal.position.z - 0.07;
        assert!((lowest - (-0.35 + 0.015)).abs() < 1e-9, "{lowest}");
    }

    #[test]
    fn a_leaning_object_is_taken_parallel_beside_it_on_its_upper_side() {
        let r = rule();
        // Leaning sideways (in the image plane): the hand on its upper side.
        let a = Vector3::new(60f64.to_radians().sin(), 0.0, 60f64.to_radians().cos());
        let c = Point3::new(0.0, 1.3, -0.25);
        let g = plan(&pose(c.into(), a.into()), &r);
        assert_eq!(g.class, GraspClass::Leaning);
        let off = g.goal.position - c;
        // Well clear of the table, so not lifted: the offset is perpendicular.
        assert!(off.dot(&a).abs() < 1e-9, "{off:?}");
        assert!((off.norm() - 0.07).abs() < 1e-9, "{off:?}");
        assert!(off.z > 0.0, "above the object: {off:?}");
        assert!((g.goal.axis.into_inner() - a).norm() < 1e-12);
        assert!(
            off.dot(&(c - r.viewer)).abs() < 1e-9,
            "across the sight line"
        );
        assert_eq!(alternatives(&pose(c.into(), a.into()), &r, g.class)[0], g);
    }

    #[test]
    fn a_hand_never_waits_in_front_of_an_object_leaning_away_from_the_head() {
        let r = rule();
        // Leaning 30 deg away from the head: its upper side faces the cameras, so
        // the hand goes beside it (across the sight line), toward the arm (+x).
        let a = Vector3::new(0.0, 30f64.to_radians().sin(), 30f64.to_radians().cos());
        // (High enough above the table that the hand is not lifted.)
        let c = Point3::new(0.0, 1.3, -0.20);
        let g = plan(&pose(c.into(), a.into()), &r);
        let off = (g.goal.position - c).normalize();
        let sight = (c - r.viewer).normalize();
        assert!(off.dot(&sight).abs() < 1e-9, "{off:?}");
        assert!(off.x > 0.9, "toward the arm: {off:?}");
    }

    #[test]
    fn near_a_tie_between_the_sides_both_are_valid_and_the_servo_keeps_its_own() {
        let mut r = rule();
        // Arm straight behind the upright object as seen from the head: no side is
        // preferred.
        r.side_toward = Point3::new(0.0, 2.0, -0.35);
        let t = pose([0.0, 1.3, -0.28], [0.0, 0.0, 1.0]);
        let both = alternatives(&t, &r, GraspClass::Upright);
        assert_eq!(both.len(), 2);
        let dx = |g: &Grasp| g.goal.position.x;
        assert!(dx(&both[0]) * dx(&both[1]) < 0.0);
        for keep in [Vector3::x_axis(), -Vector3::x_axis()] {
            let g = plan_keeping(&t, &r, GraspClass::Upright, Some(keep));
            assert!(dx(&g) * keep.x > 0.0);
        }
        // Far from a tie the rule's side wins over the one kept ...
        let r = rule();
        let g = plan_keeping(&t, &r, GraspClass::Upright, Some(-Vector3::x_axis()));
        assert!(dx(&g) > 0.0);
        // ... unless the side is forced.
        let g = plan_on_side(&t, &r, GraspClass::Upright, -Vector3::x_axis());
        assert!(dx(&g) < 0.0);
    }

    #[test]
    fn near_a_boundary_both_classes_are_admissible() {
        let r = rule();
        let tilt = |deg: f64| {
            Unit::new_normalize(Vector3::new(
                deg.to_radians().sin(),
                0.0,
                deg.to_radians().cos(),
            ))
        };
        let m = 2f64.to_radians();
        assert_eq!(r.admissible(&tilt(0.0), m), vec![GraspClass::Upright]);
        assert_eq!(
            r.admissible(&tilt(9.0), m),
            vec![GraspClass::Upright, GraspClass::Leaning]
        );
        assert_eq!(r.admissible(&tilt(40.0), m), vec![GraspClass::Leaning]);
        assert_eq!(r.admissible(&tilt(90.0), m), vec![GraspClass::Lying]);
        assert_eq!(r.classify(&tilt(71.0)), GraspClass::Lying);
        assert!(rule().validate().is_ok());
    }
}
