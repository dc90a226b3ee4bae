use super::*;
use nalgebra::Point2;

fn approx(a: &Vector3<f64>, b: &Vector3<f64>, tol: f64) -> bool {
    (a - b).norm() < tol
}

#[test]
fn zero_joints_cameras_look_forward_and_sit_on_the_baseline() {
    let head = HeadModel::ptu_default();
    let q = [0.0; 4];
    for (cam, sx) in [(CameraId::Left, -0.16), (CameraId::Right, 0.16)] {
        let Ok(p) = head.camera_pose(cam, &q) else {
            panic!("valid joints")
        };
        assert!(approx(
            &p.translation.vector,
            &Vector3::new(sx, 0.04, 0.03),
            1e-12
        ));
        let r = p.rotation;
        assert!(
            approx(&(r * Vector3::z()), &Vector3::y(), 1e-12),
            "optical axis"
        );
        assert!(
            approx(&(r * Vector3::x()), &Vector3::x(), 1e-12),
            "image right"
        );
        assert!(
            approx(&(r * Vector3::y()), &-Vector3::z(), 1e-12),
            "image down"
        );
    }
}

#[test]
fn pan_and_tilt_signs() {
    let head = HeadModel::ptu_default();
    let pan = 0.3;
    let Ok(p) = head.camera_pose(CameraId::Left, &[pan, 0.0, 0.0, 0.0]) else {
        panic!()
    };
    let axis = p.rotation * Vector3::z();
    // Positive pan turns left (toward −x) about world up.
    assert!(approx(
        &axis,
        &Vector3::new(-pan.sin(), pan.cos(), 0.0),
        1e-12
    ));
    let Ok(p) = head.camera_pose(CameraId::Right, &[0.0, 0.0, 0.0, 0.2]) else {
        panic!()
    };
    let axis = p.rotation * Vector3::z();
    assert!(axis.z > 0.0, "positive tilt looks up");
    // Tilt about the horizontal axis *after* pan: the tilt axis is the panned x axis.
    let (pan, tilt) = (0.5, -0.4);
    let Ok(p) = head.camera_pose(CameraId::Right, &[0.0, 0.0, pan, tilt]) else {
        panic!()
    };
    let expect = Vector3::new(-pan.sin() * tilt.cos(), pan.cos() * tilt.cos(), tilt.sin());
    assert!(approx(&(p.rotation * Vector3::z()), &expect, 1e-12));
    // The optical centre moves with the rotation about the PTU point (0.16, 0, 0).
    let off = p.translation.vector - Vector3::new(0.16, 0.0, 0.0);
    assert!((off.norm() - 0.05).abs() < 1e-12);
}

#[test]
fn projection_is_k_times_camera_from_world() {
    let head = HeadModel::ptu_default();
    let q = [0.1, -0.2, -0.05, -0.25];
    let x = Point3::new(0.05, 1.4, -0.3);
    for cam in CameraId::BOTH {
        let (Ok(a), Ok(view)) = (head.projection(cam, &q), head.view(cam, &q)) else {
            panic!()
        };
        let h = a * x.to_homogeneous();
        let Some(px) = view.project(&x) else { panic!() };
        assert!((Point2::new(h.x / h.z, h.y / h.z) - px).norm() < 1e-9);
    }
}

#[test]
fn joint_vector_is_validated() {
    let head = HeadModel::ptu_default();
    assert_eq!(
        head.camera_pose(CameraId::Left, &[0.0; 3]),
        Err(GeometryError::JointCountMismatch {
            expected: 4,
            got: 3
        })
    );
    assert!(
        head.camera_pose(CameraId::Left, &[0.0, f64::NAN, 0.0, 0.0])
            .is_err()
    );
    let mut bad = HeadParams::ptu(&PtuHeadSpec::default());
    bad.left.links.push(LinkParams::Revolute {
        axis: [0.0, 0.0, 1.0],
        joint: 4,
        offset: 0.0,
    });
    assert!(matches!(
        HeadModel::from_params(bad),
        Err(GeometryError::JointIndexOutOfRange { joint: 4, .. })
    ));
    let mut bad = HeadParams::ptu(&PtuHeadSpec::default());
    bad.joints[1].min = 1.0;
    assert!(HeadModel::from_params(bad).is_err());
    let mut bad = HeadParams::ptu(&PtuHeadSpec::default());
    for i in 0..3 {
        bad.joints.push(JointParams {
            name: format!("extra{i}"),
            min: 0.0,
            max: 0.0,
        });
    }
    assert!(matches!(
        HeadModel::from_params(bad),
        Err(GeometryError::TooManyJoints { .. })
    ));
    assert!(HeadJoints::from_slice(&[0.0; 7]).is_err());
}

#[test]
fn built_in_models_are_valid() {
    assert!(HeadModel::from_params(HeadParams::ptu(&PtuHeadSpec::default())).is_ok());
    assert!(HeadModel::from_params(HeadParams::neck(0.07, Intrinsics::DEFAULT_VGA)).is_ok());
}

#[test]
fn params_round_trip_through_toml() {
    let params = HeadParams::ptu(&PtuHeadSpec::default());
    let Ok(text) = toml::to_string(&params) else {
        panic!("serialise")
    };
    assert!(text.contains("type = \"revolute\""), "{text}");
    let Ok(back) = toml::from_str::<HeadParams>(&text) else {
        panic!("parse back: {text}")
    };
    assert_eq!(back, params);
    // A hand-written fixed link may omit the rotation.
    let Ok(link) = toml::from_str::<LinkParams>("type = \"fixed\"\ntranslation = [0.1, 0, 0]")
    else {
        panic!("hand-written link")
    };
    assert_eq!(
        link,
        LinkParams::Fixed {
            translation: [0.1, 0.0, 0.0],
            rotation_vector: [0.0; 3]
        }
    );
}

#[test]
fn neck_head_moves_both_eyes_with_the_neck() {
    let head = HeadModel::neck_default();
    let Ok(l0) = head.camera_pose(CameraId::Left, &[0.0; 4]) else {
        panic!()
    };
    let Ok(r0) = head.camera_pose(CameraId::Right, &[0.0; 4]) else {
        panic!()
    };
    assert!(((r0.translation.vector - l0.translation.vector).norm() - 0.07).abs() < 1e-12);
    assert!(approx(&(l0.rotation * Vector3::z()), &Vector3::y(), 1e-12));
    let q = [0.4, 0.0, 0.0, 0.0];
    let (Ok(l), Ok(r)) = (
        head.camera_pose(CameraId::Left, &q),
        head.camera_pose(CameraId::Right, &q),
    ) else {
        panic!()
    };
    let expect = Vector3::new(-0.4f64.sin(), 0.4f64.cos(), 0.0);
    assert!(approx(&(l.rotation * Vector3::z()), &expect, 1e-12));
    assert!(approx(&(r.rotation * Vector3::z()), &expect, 1e-12));
    // Eye pan moves only its own eye.
    let Ok(r2) = head.camera_pose(CameraId::Right, &[0.0, 0.0, 0.3, 0.0]) else {
        panic!()
    };
    assert!(approx(
        &r2.translation.vector,
        &r0.translation.vector,
        1e-12
    ));
}

fn centred(head: &HeadModel, cam: CameraId, q: &[f64], x: &Point3<f64>) -> f64 {
    let Ok(view) = head.view(cam, q) else {
        panic!()
    };
    let Some(px) = view.project(x) else {
        return f64::INFINITY;
    };
    (px - Point2::new(view.intrinsics.cx, view.intrinsics.cy)).norm()
}

#[test]
fn gaze_centres_points_in_each_camera() {
    let head = HeadModel::ptu_default();
    let start = [0.0; 4];
    for x in [
        Point3::new(0.0, 1.5, -0.4),
        Point3::new(0.5, 0.8, 0.2),
        Point3::new(-0.9, 0.3, -0.5),
        Point3::new(-0.05, 0.6, 0.0),
    ] {
        for cam in CameraId::BOTH {
            let Ok(sol) = head.gaze(cam, &x, &start) else {
                panic!()
            };
            assert!(sol.converged && !sol.clamped, "{x} {cam:?} {sol:?}");
            assert!(sol.iterations < 15, "{sol:?}");
            let err = centred(&head, cam, sol.joints.as_slice(), &x);
            assert!(err < 1e-6, "{x} {cam:?} off by {err} px");
            // Only that camera's pan/tilt changed.
            let other = match cam {
                CameraId::Left => [2, 3],
                CameraId::Right => [0, 1],
            };
            for j in other {
                assert_eq!(sol.joints.values[j], 0.0);
            }
        }
        let Ok(both) = head.fixate(&x, &start) else {
            panic!()
        };
        for cam in CameraId::BOTH {
            assert!(centred(&head, cam, both.joints.as_slice(), &x) < 1e-6);
        }
    }
}

#[test]
fn gaze_reports_clamping() {
    let head = HeadModel::ptu_default();
    // Straight above: needs tilt near +90°, beyond the +30° limit.
    let x = Point3::new(-0.16, 0.1, 2.0);
    let Ok(sol) = head.gaze(CameraId::Left, &x, &[0.0; 4]) else {
        panic!()
    };
    assert!(sol.clamped);
    assert!((sol.joints.values[1] - 30f64.to_radians()).abs() < 1e-12);
    assert!(sol.residual_rad > 0.5);
    // Behind the head: the solver turns around, then pan is clamped.
    let Ok(sol) = head.gaze(CameraId::Right, &Point3::new(0.16, -2.0, 0.0), &[0.0; 4]) else {
        panic!()
    };
    assert!(sol.clamped && head.within_limits(sol.joints.as_slice()));
}

#[test]
fn neck_head_fixates_with_shared_tilt() {
    let head = HeadModel::neck_default();
    let x = Point3::new(0.1, 0.9, -0.3);
    let Ok(sol) = head.fixate(&x, &[0.0; 4]) else {
        panic!()
    };
    // Eye pans + shared tilt: 3 joints for 4 residuals; a point in front of both eyes at
    // equal height is reachable exactly.
    for cam in CameraId::BOTH {
        let err = centred(&head, cam, sol.joints.as_slice(), &x);
        assert!(err < 1e-5, "{cam:?} {err} {sol:?}");
    }
    assert_eq!(sol.joints.values[0], 0.0, "neck pan is not a gaze joint");
}
