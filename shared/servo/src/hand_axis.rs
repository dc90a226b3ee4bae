//! The hand's axis as the cameras see it, fused with the axis the arm's joints put it
//! at (its reported pose through the believed base).
//!
//! Two views see the tilt of a hand's axis along their lines of sight poorly: the
//! planes back-projected from the two image axes meet at about the vergence angle, so
//! an image-line error of a fraction of a degree becomes several degrees of depth
//! tilt, and a hand has no support to snap to. Measured (seed 11 scene 89): the hand at
//! its goal, its blobs steady, the estimated axis drifted 0.5° → 4.9° toward the
//! cameras and the servo turned the true hand 5° to cancel it.
//!
//! The arm knows that tilt well: a base mounted level on the support is off mostly in
//! its turn about the support's normal (a hand-eye calibration error), and such a turn
//! barely moves an axis near the normal. So the kinematic axis is a prior with an
//! anisotropic spread in its tangent plane: `tilt_std` in every direction (how level
//! the believed base is with the support), plus `yaw_std · sin θ` across the vertical
//! plane through the axis (θ its angle from the normal). The visual axis counts with
//! its published worst-direction spread in every direction. Both spreads are diagonal
//! in the same tangent basis, so the fused direction is each component's
//! inverse-variance mean: a near-vertical hand's axis rests on the arm, a level hand's
//! turn about the normal on the cameras.

use nalgebra::{Unit, Vector3};

/// Two axes further apart than this (rad) are not one hand's: the visual one is kept
/// (a wrong `hand_axis_in_ee`, a blob that is not the hand).
pub const MAX_DISAGREEMENT: f64 = 0.35;

/// How well the arm's reported pose gives the hand's axis direction in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinematicAxisPrior {
    /// The support's normal (up): the believed base's turn is about it.
    pub up: Unit<Vector3<f64>>,
    /// How level the believed base is with the support (rad, each direction).
    pub tilt_std: f64,
    /// How well the believed base's turn about `up` is known (rad).
    pub yaw_std: f64,
}

/// The fused axis and its spread in its worst direction (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedHandAxis {
    pub axis: Unit<Vector3<f64>>,
    pub std: f64,
}

impl KinematicAxisPrior {
    pub fn valid(&self) -> bool {
        let ok = |s: f64| s.is_finite() && s > 0.0;
        ok(self.tilt_std) && ok(self.yaw_std)
    }

    /// The visual axis (`visual_std` its spread, rad; infinite: unmeasured) fused with
    /// the `kinematic` one; the visual axis as it was when the two disagree by more
    /// than [`MAX_DISAGREEMENT`]. The result points the visual axis's way.
    pub fn fuse(
        &self,
        visual: &Unit<Vector3<f64>>,
        visual_std: f64,
        kinematic: &Unit<Vector3<f64>>,
    ) -> FusedHandAxis {
        let kept = FusedHandAxis {
            axis: *visual,
            std: visual_std,
        };
        if visual_std.is_nan() || visual_std <= 0.0 {
            return kept;
        }
        // Lines, not vectors: the kinematic one is turned to the visual one's side.
        let k = if kinematic.dot(visual) < 0.0 {
            -kinematic.into_inner()
        } else {
            kinematic.into_inner()
        };
        let cos = k.dot(visual).min(1.0);
        if visual_std.is_finite() && cos.acos() > MAX_DISAGREEMENT {
            return kept;
        }
        // The tangent basis at k: h across the vertical plane through k, g within it.
        let across = self.up.cross(&k);
        let sin_theta = across.norm();
        let h = across.try_normalize(1e-9).unwrap_or_else(|| {
            let any = if k.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            k.cross(&any).normalize()
        });
        let g = k.cross(&h);
        let var_h = self.tilt_std.powi(2) + (self.yaw_std * sin_theta).powi(2);
        let var_g = self.tilt_std.powi(2);
        let var_v = visual_std * visual_std;
        // The visual axis's offset from k in the tangent plane (central projection).
        let v = visual.into_inner() / cos.max(1e-9);
        let mean = |var_k: f64, offset: f64| {
            if var_v.is_finite() {
                (
                    offset * var_k / (var_k + var_v),
                    var_k * var_v / (var_k + var_v),
                )
            } else {
                (0.0, var_k)
            }
        };
        let (xh, fused_h) = mean(var_h, v.dot(&h));
        let (xg, fused_g) = mean(var_g, v.dot(&g));
        FusedHandAxis {
            axis: Unit::new_normalize(k + h * xh + g * xg),
            std: fused_h.max(fused_g).sqrt(),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn prior() -> KinematicAxisPrior {
        KinematicAxisPrior {
            up: Vector3::z_axis(),
            tilt_std: 0.5f64.to_radians(),
            yaw_std: 6f64.to_radians(),
        }
    }

    fn angle(a: &Unit<Vector3<f64>>, b: &Unit<Vector3<f64>>) -> f64 {
        a.dot(b).abs().min(1.0).acos().to_degrees()
    }

    fn tilted(deg: f64, about: Vector3<f64>, axis: Unit<Vector3<f64>>) -> Unit<Vector3<f64>> {
        UnitQuaternion::from_axis_angle(&Unit::new_normalize(about), deg.to_radians()) * axis
    }

    #[test]
    fn an_upright_hand_whose_depth_tilt_the_cameras_misread_rests_on_the_arm() {
        // Seed 11 scene 89: the true hand upright, the cameras' axis 5 deg off with
        // a spread of 2 deg (as published there: 2.0-2.1 deg, plane angle 10.6 deg).
        let truth = Vector3::z_axis();
        let seen = tilted(5.0, Vector3::x(), truth);
        let f = prior().fuse(&seen, 2f64.to_radians(), &truth);
        assert!(angle(&f.axis, &truth) < 0.3, "{}", angle(&f.axis, &truth));
        assert!(f.std < 0.5f64.to_radians());
    }

    #[test]
    fn a_level_hand_takes_its_turn_about_the_normal_from_the_cameras() {
        // The believed base is turned 5 deg: the arm's level axis is 5 deg off in yaw,
        // its elevation right; the cameras see the true axis within 1 deg.
        let truth = Vector3::x_axis();
        let arm = tilted(5.0, Vector3::z(), truth);
        let seen = tilted(0.5, Vector3::y(), truth);
        let f = prior().fuse(&seen, 1f64.to_radians(), &arm);
        let yaw = f.axis.y.atan2(f.axis.x).to_degrees();
        assert!(yaw.abs() < 0.5, "yaw {yaw}");
        // The elevation comes mostly from the arm (0), not the cameras (0.5).
        let elevation = f.axis.z.asin().to_degrees().abs();
        assert!(elevation < 0.15, "elevation {elevation}");
    }

    #[test]
    fn the_result_points_the_visual_axis_way_and_an_unmeasured_one_takes_the_arms() {
        let truth = Vector3::z_axis();
        let seen = -tilted(2.0, Vector3::y(), truth);
        let f = prior().fuse(&seen, 1f64.to_radians(), &truth);
        assert!(f.axis.dot(&seen) > 0.99);
        let f = prior().fuse(&seen, f64::INFINITY, &truth);
        assert!(angle(&f.axis, &truth) < 1e-9);
        assert!((f.std - 0.5f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn axes_that_disagree_grossly_leave_the_visual_one_as_it_was() {
        let seen = Vector3::x_axis();
        let f = prior().fuse(&seen, 1f64.to_radians(), &Vector3::z_axis());
        assert_eq!(f.axis, seen);
        assert_eq!(f.std, 1f64.to_radians());
    }

    #[test]
    fn equal_spreads_meet_half_way() {
        let p = KinematicAxisPrior {
            tilt_std: 1f64.to_radians(),
            ..prior()
        };
        let truth = Vector3::z_axis();
        let seen = tilted(2.0, Vector3::x(), truth);
        let f = p.fuse(&seen, 1f64.to_radians(), &truth);
        assert!((angle(&f.axis, &truth) - 1.0).abs() < 0.01);
        assert!((f.std.to_degrees() - 0.5f64.sqrt()).abs() < 1e-6);
    }
}
