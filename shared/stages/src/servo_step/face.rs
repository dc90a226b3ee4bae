//! The servo's plane-and-edge mode (interactive-grasp paper §3.4, closed on the hand
//! tracker): a [`GraspSpec`] fixes a face's midpoint, its normal and the line the
//! fingers close along; the hand goes to the standoff along the normal open loop, then
//! the closed loop brings it along the normal onto the face with the fingers across the
//! edge.

use messages::GraspSpec;
use nalgebra::{Point3, Rotation3, Unit, Vector3};
use servo::{AxisPose, TrackedPose};

/// Why a spec was not taken; the service logs it, the arm does not move for it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecRefused {
    #[error("this servo follows its trackers (target.from = \"trackers\" in its config)")]
    NotInSpecMode,
    #[error("grasp spec {seq}: {why}")]
    Invalid { seq: u64, why: String },
    #[error("grasp spec {seq}: the servo is already moving toward spec {current}")]
    Busy { seq: u64, current: u64 },
    #[error("grasp spec {seq}: the run is over (spec {current} was grasped or timed out)")]
    Finished { seq: u64, current: u64 },
}

/// A specified face as the servo uses it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaceGoal {
    pub seq: u64,
    pub midpoint: Point3<f64>,
    /// Unit, out of the face toward the head.
    pub normal: Unit<Vector3<f64>>,
    /// Unit, in the face: the fingers close along this line (none: a round face, any
    /// line will do).
    pub closing: Option<Unit<Vector3<f64>>>,
    /// The tracked hand's centre at the grasp: the tool centre point `grasp_depth`
    /// past the face, the hand's axis along the normal.
    pub hand_goal: Point3<f64>,
}

impl FaceGoal {
    /// The goal of a spec, checked; `hand_in_tool`: the hand's centre in the tool frame
    /// (tool z along the approach, x along the closing line).
    pub fn from_spec(
        s: &GraspSpec,
        hand_in_tool: &Vector3<f64>,
        grasp_depth: f64,
    ) -> Result<FaceGoal, SpecRefused> {
        s.check()
            .map_err(|why| SpecRefused::Invalid { seq: s.seq, why })?;
        let normal = Unit::new_normalize(Vector3::from(s.normal));
        let closing = Unit::try_new(Vector3::from(s.closing), 1e-9);
        let midpoint = Point3::from(s.midpoint);
        let approach = -normal.into_inner();
        // Any line of the face for a round one: the hand's centre lies on its axis.
        let across = closing.unwrap_or_else(|| {
            let any = if normal.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            Unit::new_normalize(normal.cross(&any))
        });
        let tool = Rotation3::from_basis_unchecked(&[
            across.into_inner(),
            approach.cross(&across),
            approach,
        ]);
        let tcp = midpoint + approach * grasp_depth;
        Ok(FaceGoal {
            seq: s.seq,
            midpoint,
            normal,
            closing,
            hand_goal: tcp + tool * hand_in_tool,
        })
    }

    /// The goal as the servo machine takes a target: fixed in the world, so never
    /// stale, its axis known exactly (it is the spec's normal).
    pub fn tracked(&self, now_ns: u64) -> TrackedPose {
        TrackedPose {
            pose: AxisPose {
                position: self.hand_goal,
                axis: self.normal,
            },
            stamp_ns: now_ns,
            lost: false,
            axis_std: 0.0,
        }
    }

    pub fn approach(&self) -> Unit<Vector3<f64>> {
        -self.normal
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use messages::NormalSource;

    pub(crate) fn top_face_spec(seq: u64) -> GraspSpec {
        GraspSpec {
            seq,
            corners: 4,
            edge: 0,
            normal_source: NormalSource::Fitted.code(),
            midpoint: [0.1, 1.3, -0.29],
            normal: [0.0, 0.0, 1.0],
            closing: [0.0, 1.0, 0.0],
            ..GraspSpec::default()
        }
    }

    #[test]
    fn the_hand_goes_above_the_face_with_its_tool_point_past_it() {
        let g =
            FaceGoal::from_spec(&top_face_spec(3), &Vector3::new(0.0, 0.0, -0.06), 0.015).unwrap();
        // TCP 1.5 cm below the face, the hand's centre 6 cm behind it along the approach.
        assert!((g.hand_goal - Point3::new(0.1, 1.3, -0.29 - 0.015 + 0.06)).norm() < 1e-12);
        assert_eq!(g.approach().into_inner(), Vector3::new(0.0, 0.0, -1.0));
        // A round face: no closing line, the same hand goal.
        let mut round = top_face_spec(4);
        round.closing = [0.0; 3];
        let r = FaceGoal::from_spec(&round, &Vector3::new(0.0, 0.0, -0.06), 0.015).unwrap();
        assert_eq!(r.closing, None);
        assert!((r.hand_goal - g.hand_goal).norm() < 1e-12);
        let t = g.tracked(42);
        assert_eq!((t.stamp_ns, t.lost, t.axis_std), (42, false, 0.0));
    }

    #[test]
    fn a_spec_that_is_not_consistent_is_refused_with_why() {
        let mut s = top_face_spec(4);
        s.closing = [0.0, 0.6, 0.8];
        let e = FaceGoal::from_spec(&s, &Vector3::zeros(), 0.0).unwrap_err();
        assert!(e.to_string().contains("out of the face"), "{e}");
        let mut s = top_face_spec(5);
        s.normal = [f64::NAN, 0.0, 1.0];
        let e = FaceGoal::from_spec(&s, &Vector3::zeros(), 0.0).unwrap_err();
        assert!(e.to_string().contains("grasp spec 5: normal"), "{e}");
        let mut s = top_face_spec(6);
        s.edge = 4;
        assert!(FaceGoal::from_spec(&s, &Vector3::zeros(), 0.0).is_err());
    }
}
