//! The reconstructor's config: the shipped files parse and agree with the servo's, a
//! head calibration takes the design values' place, and each bad file or key is named.

use super::*;

/// The servo's grasp rule and the reconstructor's prior describe one table.
#[test]
fn the_shipped_configs_agree_on_the_support_plane() {
    let r = Config::parse(
        include_str!("../../../../config/reconstructor.toml"),
        Path::new("config/reconstructor.toml"),
    )
    .unwrap();
    let s = crate::servo_config::parse(
        include_str!("../../../../config/servo.toml"),
        Path::new("config/servo.toml"),
    )
    .unwrap();
    let g = s.grasp.support;
    assert!((g.normal.into_inner() - r.support.normal.into_inner()).norm() < 1e-12);
    assert!(g.normal.dot(&(g.point - r.support.point)).abs() < 1e-12);
}

/// A calibration of the shipped design head with a 1° pan offset on the left unit
/// and barrel distortion, as `grasp calibrate` would write it.
fn calibration_text(version: u32) -> String {
    use geometry::head::*;
    let cam = |s: f64, pan: f64| CalibratedCamera {
        fx: 600.0,
        fy: 600.0,
        cx: 319.5,
        cy: 239.5,
        k1: -0.1,
        k2: 0.02,
        ptu_translation_m: [s * 0.16, 0.0, 0.0],
        ptu_rotation_vector: [0.0; 3],
        pan_offset_deg: pan,
        tilt_offset_deg: 0.0,
        camera_translation_m: [0.0, 0.04, 0.03],
        camera_rotation_vector: [-std::f64::consts::FRAC_PI_2, 0.0, 0.0],
        residuals: CalibrationResiduals {
            rms_px: 0.1,
            max_px: 0.3,
            sightings: 400,
            rejected: 0,
            head_poses: 8,
            iterations: 6,
            converged: true,
        },
        std: CalibrationStd {
            fx: 0.1,
            fy: 0.1,
            cx: 0.2,
            cy: 0.2,
            k1: 0.001,
            k2: 0.001,
            ptu_translation_m: [1e-4; 3],
            ptu_tilt_deg: [0.01; 2],
            pan_offset_deg: 0.01,
            tilt_offset_deg: 0.01,
            camera_translation_m: [1e-4; 3],
            camera_tilt_deg: [0.01; 2],
        },
    };
    toml::to_string(&CalibrationFile {
        format: CALIBRATION_FORMAT.into(),
        version,
        created: "2026-12-18T14:00:00Z".into(),
        source: "sightings.json".into(),
        left: cam(-1.0, 1.0),
        right: cam(1.0, 0.0),
        arm: CalibratedArm {
            world_from_arm_translation_m: [0.28, 1.6, -0.35],
            world_from_arm_rotation_vector: [0.0, 0.0, 1.0],
        },
        held_out: None,
    })
    .unwrap()
}

fn with_calibration(file_text: Option<String>) -> Result<Config, ConfigError> {
    let text = format!(
        "head_calibration = \"calibration/head.toml\"\n{}",
        include_str!("../../../../config/reconstructor.toml")
    );
    Config::parse_with(&text, Path::new("/bench/config/reconstructor.toml"), &|p| {
        assert_eq!(p, Path::new("/bench/config/calibration/head.toml"));
        file_text
            .clone()
            .ok_or_else(|| std::io::Error::from(std::io::ErrorKind::NotFound))
    })
}

#[test]
fn a_head_calibration_replaces_the_design_values() {
    let cfg = with_calibration(Some(calibration_text(1))).unwrap();
    let design = Config::parse(
        include_str!("../../../../config/reconstructor.toml"),
        Path::new("r.toml"),
    )
    .unwrap();
    let j = [0.0; 4];
    let (a, b) = (
        cfg.head.camera_pose(geometry::CameraId::Left, &j).unwrap(),
        design
            .head
            .camera_pose(geometry::CameraId::Left, &j)
            .unwrap(),
    );
    // The left unit's 1 deg pan offset turns its camera.
    assert!((a.rotation.angle_to(&b.rotation).to_degrees() - 1.0).abs() < 1e-9);
    assert_eq!(cfg.distortion[0].k1, -0.1);
    assert_eq!(design.distortion[0], Radial::default());
    assert!(cfg.calibration.is_some() && design.calibration.is_none());
}

#[test]
fn a_command_line_calibration_takes_the_place_of_the_configs() {
    let text = format!(
        "head_calibration = \"calibration/head.toml\"\n{}",
        include_str!("../../../../config/reconstructor.toml")
    );
    let cfg = Config::parse_overriding(
        &text,
        Path::new("/bench/config/reconstructor.toml"),
        Some(Path::new("/runs/today/head.toml")),
        &|p| {
            assert_eq!(p, Path::new("/runs/today/head.toml"));
            Ok(calibration_text(1))
        },
    )
    .unwrap();
    assert_eq!(
        cfg.calibration.as_deref(),
        Some(Path::new("/runs/today/head.toml"))
    );
    assert_eq!(cfg.distortion[0].k1, -0.1);
}

#[test]
fn a_missing_or_stale_head_calibration_is_refused_naming_file_and_key() {
    let e = with_calibration(None).err().unwrap();
    assert!(
        e.0.contains("head_calibration = \"calibration/head.toml\"")
            && e.0.contains("/bench/config/calibration/head.toml"),
        "{}",
        e.0
    );
    let e = with_calibration(Some(calibration_text(2))).err().unwrap();
    assert!(
        e.0.contains("calibration/head.toml") && e.0.contains("version = 2"),
        "{}",
        e.0
    );
}

#[test]
fn tracks_are_undistorted_before_they_are_solved() {
    let k = geometry::Intrinsics::DEFAULT_VGA;
    let d = Radial { k1: -0.1, k2: 0.02 };
    let t = EllipseTrack {
        centroid: [520.0, 400.0],
        axis_p1: [500.0, 380.0],
        axis_p2: [540.0, 420.0],
        size: [10.0, 40.0],
        ..EllipseTrack::default()
    };
    let u = undistorted(&t, &k, &d);
    let c = d.undistort(&k, nalgebra::Point2::new(520.0, 400.0));
    assert_eq!(u.centroid, [c.x, c.y]);
    // Barrel distortion pulls the corner in: undistorted, it moves out and grows.
    assert!(u.centroid[0] > 520.0 && u.centroid[1] > 400.0);
    assert!(u.size[1] > 40.0 && u.axis_p2[0] > 540.0);
    assert_eq!(undistorted(&t, &k, &Radial::default()), t);
}

#[test]
fn a_bad_support_is_refused_naming_the_key() {
    let text = include_str!("../../../../config/reconstructor.toml")
        .replace("normal = [0.0, 0.0, 1.0]", "normal = [0.0, 0.0, 0.0]");
    let e = Config::parse(&text, Path::new("r.toml")).err().unwrap();
    assert!(e.0.contains("r.toml: support.normal"), "{}", e.0);
}

#[test]
fn a_silhouette_model_the_reconstructor_does_not_know_is_refused_naming_it() {
    let shipped = include_str!("../../../../config/reconstructor.toml");
    let r = Config::parse(shipped, Path::new("r.toml")).unwrap();
    assert_eq!(r.shape, [Shape::Cylinder, Shape::Cylinder]);
    let text = shipped.replace("object = \"cylinder\"", "object = \"sphere\"");
    let e = Config::parse(&text, Path::new("r.toml")).err().unwrap();
    assert!(e.0.contains("r.toml") && e.0.contains("sphere"), "{}", e.0);
    assert!(
        e.0.contains("object = \"sphere\""),
        "the line is shown: {}",
        e.0
    );
}

#[test]
fn a_box_shape_is_taken_and_an_unknown_one_refused_naming_it() {
    let text = include_str!("../../../../config/reconstructor.toml");
    let boxed = text.replace("object = \"cylinder\"", "object = \"box\"");
    let c = Config::parse(&boxed, Path::new("r.toml")).unwrap();
    assert_eq!(c.shape, [Shape::Box, Shape::Cylinder]);
    let bad = text.replace("object = \"cylinder\"", "object = \"sphere\"");
    let e = Config::parse(&bad, Path::new("r.toml"))
        .err()
        .expect("refused");
    assert!(e.0.contains("r.toml") && e.0.contains("sphere"), "{}", e.0);
}
