//! A grasp on a specified face judged on the truth: the target's face nearest the
//! spec's normal (a box's six, a cylinder's two caps), its true midpoint and normal,
//! the true edge the fingers should close across (the face's side nearest the spec's),
//! against the true tool pose at the end.

use messages::summary::{FACE_APPROACH_DEG, FACE_CLOSING_DEG, FACE_POSITION_M, FaceSummary};
use messages::{GraspSpec, GroundTruth, NormalSource, SimToolPose, TargetShape};
use nalgebra::{Point3, Quaternion, UnitQuaternion, Vector3};

/// A spec whose normal is farther than this from every face of the target outlined
/// none of them.
const MAX_FACE_MISMATCH_DEG: f64 = 30.0;

fn quat(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]))
}

fn deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    (a.dot(b) / (a.norm() * b.norm()))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// A true planar face: midpoint, outward normal, and its in-plane sides' directions
/// (none for a round face, whose fingers may close along any line).
struct TrueFace {
    midpoint: Point3<f64>,
    normal: Vector3<f64>,
    sides: Option<[Vector3<f64>; 2]>,
}

/// The target's face whose outward normal is nearest `n`.
fn nearest_face(t: &GroundTruth, n: &Vector3<f64>) -> Option<TrueFace> {
    let shape = TargetShape::from_code(t.target_shape).ok()?;
    let r = quat(t.target_orientation);
    let c = Point3::from(t.target_position);
    let h = Vector3::from(t.target_size) / 2.0;
    let axes: &[usize] = match shape {
        TargetShape::Box => &[0, 1, 2],
        // A cylinder's caps (its local z); its side is not planar.
        TargetShape::Cylinder => &[2],
        TargetShape::Ellipsoid => &[],
    };
    let faces = axes.iter().flat_map(|&i| {
        [1.0, -1.0].map(|s| {
            let local = Vector3::ith(i, s);
            let (a, b) = (
                Vector3::ith((i + 1) % 3, 1.0),
                Vector3::ith((i + 2) % 3, 1.0),
            );
            TrueFace {
                midpoint: c + r * (local * h[i]),
                normal: r * local,
                sides: (shape == TargetShape::Box).then(|| [r * a, r * b]),
            }
        })
    });
    faces
        .max_by(|x, y| x.normal.dot(n).total_cmp(&y.normal.dot(n)))
        .filter(|f| deg(&f.normal, n) <= MAX_FACE_MISMATCH_DEG)
}

/// What the spec said, what the truth was, and where the true tool ended.
pub struct Judged {
    pub summary: FaceSummary,
    /// Why the grasp missed on the truth (none: within every bound).
    pub miss: Option<String>,
}

pub fn judge(
    spec: &GraspSpec,
    truth: Option<&GroundTruth>,
    tool: Option<&SimToolPose>,
    grasp_depth: f64,
) -> Judged {
    let k = (spec.corners as usize).min(spec.residual_px.len());
    let mut s = FaceSummary {
        spec_seq: spec.seq,
        normal_source: match NormalSource::from_code(spec.normal_source) {
            Ok(NormalSource::Fitted) => "fitted",
            Ok(NormalSource::Support) => "support",
            Ok(NormalSource::Upright) => "upright",
            Err(_) => "unknown",
        }
        .to_string(),
        believed_midpoint_m: spec.midpoint,
        believed_normal: spec.normal,
        fit_rms_mm: spec.fit_rms_m * 1e3,
        max_residual_px: spec.residual_px[..k].iter().copied().fold(0.0, f64::max),
        ..FaceSummary::default()
    };
    let n = Vector3::from(spec.normal);
    let Some(t) = truth else {
        return Judged {
            summary: s,
            miss: Some("no ground truth of the target".into()),
        };
    };
    let Some(f) = nearest_face(t, &n) else {
        return Judged {
            summary: s,
            miss: Some(format!(
                "the spec's normal is more than {MAX_FACE_MISMATCH_DEG} deg from every planar face of the target"
            )),
        };
    };
    s.true_midpoint_m = Some(f.midpoint.coords.into());
    s.true_normal = Some(f.normal.into());
    s.midpoint_error_mm = Some((Vector3::from(spec.midpoint) - f.midpoint.coords).norm() * 1e3);
    s.normal_error_deg = Some(deg(&n, &f.normal));
    s.fitted_normal_error_deg = Some(deg(&Vector3::from(spec.fitted_normal), &f.normal));
    let Some(tool) = tool else {
        return Judged {
            summary: s,
            miss: Some("the arm's true tool pose was never seen".into()),
        };
    };
    let q = quat(tool.orientation);
    let tcp = Vector3::from(tool.position);
    let goal = f.midpoint.coords - f.normal * grasp_depth;
    let point = (tcp - goal).norm();
    let approach = deg(&(q * Vector3::z()), &(-f.normal));
    // The fingers close across the true edge nearest the spec's: along the face's
    // side nearest the spec's closing line.
    let c = Vector3::from(spec.closing);
    let along = f.sides.map(|sides| {
        sides
            .into_iter()
            .max_by(|a, b| a.dot(&c).abs().total_cmp(&b.dot(&c).abs()))
            .unwrap_or(sides[0])
    });
    let closing = along.map(|along| {
        let fingers = q * Vector3::x();
        let a = deg(&fingers, &along);
        a.min(180.0 - a)
    });
    s.true_closing = along.map(Into::into);
    s.grasp_point_error_mm = Some(point * 1e3);
    s.approach_error_deg = Some(approach);
    s.closing_error_deg = closing;
    let mut miss = Vec::new();
    if point > FACE_POSITION_M {
        miss.push(format!(
            "grasp point {:.1} mm off (bound {} mm)",
            point * 1e3,
            FACE_POSITION_M * 1e3
        ));
    }
    if approach > FACE_APPROACH_DEG {
        miss.push(format!(
            "approach {approach:.2} deg off the face's normal (bound {FACE_APPROACH_DEG} deg)"
        ));
    }
    if let Some(c) = closing.filter(|c| *c > FACE_CLOSING_DEG) {
        miss.push(format!(
            "fingers {c:.2} deg from across the edge (bound {FACE_CLOSING_DEG} deg)"
        ));
    }
    Judged {
        summary: s,
        miss: (!miss.is_empty()).then(|| miss.join("; ")),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A 12 x 10 x 6 cm box turned 30 deg on the table; its top face specified exactly,
    /// the fingers across its 10 cm side (closing along its local x).
    fn setup() -> (GroundTruth, GraspSpec, UnitQuaternion<f64>) {
        let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians());
        let t = GroundTruth {
            target_position: [0.1, 1.2, -0.32],
            target_orientation: [r.i, r.j, r.k, r.w],
            target_size: [0.12, 0.10, 0.06],
            target_shape: TargetShape::Box.code(),
            ..GroundTruth::default()
        };
        let spec = GraspSpec {
            seq: 2,
            corners: 4,
            normal_source: NormalSource::Support.code(),
            midpoint: [0.1, 1.2, -0.29],
            normal: [0.0, 0.0, 1.0],
            fitted_normal: [0.0, 0.0, 1.0],
            closing: (r * Vector3::x()).into(),
            ..GraspSpec::default()
        };
        (t, spec, r)
    }

    /// The true tool at `tcp`, pointing down, its fingers turned `roll` from the box's x.
    fn tool(tcp: [f64; 3], box_r: &UnitQuaternion<f64>, roll_deg: f64) -> SimToolPose {
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let roll = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll_deg.to_radians());
        let q = roll * box_r * down;
        SimToolPose {
            position: tcp,
            orientation: [q.i, q.j, q.k, q.w],
            ..SimToolPose::default()
        }
    }

    #[test]
    fn a_tool_on_the_true_grasp_passes_and_each_miss_is_named() {
        let (t, spec, r) = setup();
        let good = tool([0.1, 1.2, -0.305], &r, 2.0);
        let j = judge(&spec, Some(&t), Some(&good), 0.015);
        assert!(j.miss.is_none(), "{:?}", j.miss);
        let s = &j.summary;
        assert!(s.midpoint_error_mm.unwrap() < 1e-9);
        assert!(s.grasp_point_error_mm.unwrap() < 1e-6);
        assert!((s.closing_error_deg.unwrap() - 2.0).abs() < 1e-6);
        assert!(s.approach_error_deg.unwrap() < 1e-6);
        // 178 deg is 2 deg off the same line.
        let flipped = tool([0.1, 1.2, -0.305], &r, 178.0);
        let j = judge(&spec, Some(&t), Some(&flipped), 0.015);
        assert!((j.summary.closing_error_deg.unwrap() - 2.0).abs() < 1e-6);
        let off = tool([0.1, 1.207, -0.305], &r, 7.0);
        let miss = judge(&spec, Some(&t), Some(&off), 0.015).miss.unwrap();
        assert!(miss.contains("grasp point 7.0 mm off"), "{miss}");
        assert!(
            miss.contains("fingers 7.00 deg from across the edge"),
            "{miss}"
        );
    }

    #[test]
    fn a_spec_far_from_every_face_and_a_missing_tool_are_misses() {
        let (t, mut spec, _) = setup();
        spec.normal = [0.0, -0.6, 0.8];
        let j = judge(&spec, Some(&t), None, 0.015);
        assert!(j.miss.unwrap().contains("more than 30 deg"));
        let (t, spec, _) = setup();
        let j = judge(&spec, Some(&t), None, 0.015);
        assert!(j.miss.unwrap().contains("true tool pose was never seen"));
        assert!(j.summary.normal_error_deg.unwrap() < 1e-9);
    }
}
