//! The judgement of a simulated grasp on the truth: the grasp rule applied to the
//! simulator's true target pose against the true hand (and, taken from above, the true
//! fingers).

use messages::GroundTruth;
use messages::summary::{FINGERS_ACROSS_DEG, SUCCESS_ANGLE_DEG, SUCCESS_POSITION_M};
use nalgebra::{Point3, Unit, Vector3};
use servo::grasp::CLASS_MARGIN;
use servo::{AxisPose, GraspClass, GraspRule};

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

pub fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    if a.norm() < 1e-9 || b.norm() < 1e-9 {
        return f64::NAN;
    }
    a.normalize()
        .dot(&b.normalize())
        .abs()
        .min(1.0)
        .acos()
        .to_degrees()
}

/// The true hand against the true grasp: the grasp rule applied to the true target,
/// in the class the servo chose when the true pose allows it (near a class boundary
/// either grasp is valid), else in the true pose's own class; on the nearer side when
/// the rule ties between the object's two sides.
pub struct Judged {
    pub position_error: f64,
    pub angle_error: f64,
    /// A lying grasp: the true fingers' line from across the true axis (deg; NaN: the
    /// true tool was not seen). `None`: a grasp whose roll is free.
    pub fingers_error: Option<f64>,
    pub true_classes: Vec<GraspClass>,
    pub class_admissible: bool,
}

/// `fingers`: the true tool's closing line (world), when its pose was seen.
pub fn judge(
    rule: &GraspRule,
    t: &GroundTruth,
    servo_class: Option<GraspClass>,
    fingers: Option<Vector3<f64>>,
) -> Option<Judged> {
    let axis = Unit::try_new(v3(t.target_axis), 1e-9)?;
    let target = AxisPose {
        position: Point3::from(v3(t.target_position)),
        axis,
    };
    let true_classes = rule.admissible(&axis, CLASS_MARGIN);
    let class_admissible = servo_class.is_some_and(|c| true_classes.contains(&c));
    let class = match servo_class {
        Some(c) if class_admissible => c,
        _ => rule.classify(&axis),
    };
    // Near a tie between the object's two sides either is valid: the nearer counts.
    let (position_error, angle_error) = servo::grasp::alternatives(&target, rule, class)
        .iter()
        .map(|g| {
            (
                (v3(t.hand_position) - g.goal.position.coords).norm(),
                angle_deg(&v3(t.hand_axis), &g.goal.axis.into_inner()),
            )
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))?;
    // Across the axis: the closing line's angle from the plane perpendicular to it.
    let fingers_error = (class == GraspClass::Lying)
        .then(|| fingers.map_or(f64::NAN, |f| 90.0 - angle_deg(&f, &axis.into_inner())));
    Some(Judged {
        position_error,
        angle_error,
        fingers_error,
        true_classes,
        class_admissible,
    })
}

/// A converged grasp in an admissible class against the bounds: success, or why not.
pub fn verdict(j: &Judged) -> (Option<bool>, Option<String>) {
    let ok = j.position_error <= SUCCESS_POSITION_M && j.angle_error <= SUCCESS_ANGLE_DEG;
    if !ok {
        return (
            Some(false),
            Some(format!(
                "converged {:.1} mm and {:.2} deg off the true grasp (bounds {} mm, {} deg)",
                j.position_error * 1e3,
                j.angle_error,
                SUCCESS_POSITION_M * 1e3,
                SUCCESS_ANGLE_DEG
            )),
        );
    }
    match j.fingers_error {
        Some(f) if f.is_nan() => (
            Some(false),
            Some("the true tool pose was never seen: the fingers cannot be judged".into()),
        ),
        Some(f) if f > FINGERS_ACROSS_DEG => (
            Some(false),
            Some(format!(
                "the fingers close {f:.1} deg from across the target's axis (bound \
                 {FINGERS_ACROSS_DEG} deg)"
            )),
        ),
        _ => (Some(true), None),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn rule() -> GraspRule {
        let p = std::path::Path::new("config/servo.toml");
        let text = include_str!("../../../config/servo.toml");
        stages::servo_config::parse(text, p).unwrap().grasp
    }

    /// The true hand exactly at the rule's grasp of a target at `axis`.
    fn truth_at_grasp(axis: Vector3<f64>) -> GroundTruth {
        let target = AxisPose {
            position: Point3::new(0.1, 1.3, -0.33),
            axis: Unit::new_normalize(axis),
        };
        let g = servo::grasp::plan(&target, &rule());
        GroundTruth {
            target_position: target.position.coords.into(),
            target_axis: target.axis.into_inner().into(),
            hand_position: g.goal.position.coords.into(),
            hand_axis: g.goal.axis.into_inner().into(),
            ..GroundTruth::default()
        }
    }

    fn turned(deg: f64, v: Vector3<f64>) -> Vector3<f64> {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), deg.to_radians()) * v
    }

    #[test]
    fn a_lying_grasp_needs_the_fingers_across_the_axis_and_says_how_far_they_are() {
        let t = truth_at_grasp(Vector3::x());
        let lying = Some(GraspClass::Lying);
        let across = judge(&rule(), &t, lying, Some(Vector3::y())).unwrap();
        assert!(across.fingers_error.unwrap().abs() < 1e-9);
        assert_eq!(verdict(&across), (Some(true), None));
        let near = judge(&rule(), &t, lying, Some(turned(8.0, Vector3::y()))).unwrap();
        assert_eq!(verdict(&near).0, Some(true));
        let off = judge(&rule(), &t, lying, Some(turned(-12.0, -Vector3::y()))).unwrap();
        assert!((off.fingers_error.unwrap() - 12.0).abs() < 1e-6);
        let (ok, why) = verdict(&off);
        assert_eq!(ok, Some(false));
        let why = why.unwrap();
        assert!(why.contains("fingers close 12.0 deg from across"), "{why}");
        let unseen = judge(&rule(), &t, lying, None).unwrap();
        assert!(verdict(&unseen).1.unwrap().contains("never seen"));
    }

    #[test]
    fn beside_a_standing_target_the_fingers_roll_is_not_judged() {
        let t = truth_at_grasp(Vector3::z());
        let j = judge(&rule(), &t, Some(GraspClass::Upright), None).unwrap();
        assert_eq!(j.fingers_error, None);
        assert_eq!(verdict(&j), (Some(true), None));
    }
}
