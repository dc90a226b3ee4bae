//! Bad input is refused naming what was wrong, and nothing is written then.
#![allow(clippy::unwrap_used)]

use super::*;
use calib::ptu::Lens;
use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use serde_json::json;

fn nominal_head() -> CameraCalibration {
    CameraCalibration {
        lens: Lens {
            fx: 600.0,
            fy: 600.0,
            cx: 319.5,
            cy: 239.5,
            k1: 0.0,
            k2: 0.0,
        },
        world_from_ptu: Isometry3::identity(),
        pan_offset: 0.0,
        tilt_offset: 0.0,
        gaze_from_camera: Isometry3::from_parts(
            Translation3::new(0.0, 0.04, 0.03),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -std::f64::consts::FRAC_PI_2),
        ),
    }
}

/// Sightings of a noise-free head (the arm frame is the world) at `poses` (deg,
/// [lp, lt, rp, rt]), markers on a grid, flattened to z = -0.2 when `flat`.
fn sightings(poses: &[[f64; 4]], flat: bool) -> serde_json::Value {
    let cam = |s: f64| CameraCalibration {
        world_from_ptu: Isometry3::translation(s * 0.16, 0.0, 0.0),
        ..nominal_head()
    };
    let cams = [cam(-1.0), cam(1.0)];
    let mut out = Vec::new();
    for p in poses {
        let j = p.map(f64::to_radians);
        for i in 0..60 {
            let z = if flat {
                -0.2
            } else {
                -0.3 + 0.05 * f64::from(i % 7)
            };
            let w = Point3::new(
                -0.3 + 0.1 * f64::from(i % 6),
                1.0 + 0.06 * f64::from(i / 6),
                z,
            );
            let px: Vec<Option<[f64; 2]>> = (0..2)
                .map(|c| {
                    let q = cams[c].world_from_camera(j[2 * c], j[2 * c + 1]).inverse() * w;
                    cams[c].lens.project(&q).map(|p| [p.x, p.y])
                })
                .collect();
            out.push(json!({"joints": j, "marker_m": [w.x, w.y, w.z], "left_px": px[0], "right_px": px[1]}));
        }
    }
    json!({"version": 1, "sightings": out})
}

const POSES: [[f64; 4]; 4] = [
    [5.0, -15.0, -5.0, -15.0],
    [-8.0, -25.0, -16.0, -24.0],
    [15.0, -8.0, 6.0, -6.0],
    [0.0, -30.0, -10.0, -32.0],
];

fn attempt(dir: &Path, data: &serde_json::Value) -> (Result<()>, PathBuf) {
    let src = dir.join("sightings.json");
    std::fs::write(&src, data.to_string()).unwrap();
    solve(Some(src), None, &dir.join("head.toml"))
}

/// `grasp calibrate` from sightings or a recording into `out`.
fn solve(
    sightings: Option<PathBuf>,
    recording: Option<PathBuf>,
    out: &Path,
) -> (Result<()>, PathBuf) {
    let a = CalibrateArgs {
        sightings,
        recording,
        rig: None,
        nominal: PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/camera.toml"
        )),
        out: out.to_path_buf(),
    };
    (run(&a, &|_, _| panic!("no rig here")), out.to_path_buf())
}

#[test]
fn good_sightings_give_a_versioned_file() {
    let dir = tempfile::tempdir().unwrap();
    let (r, out) = attempt(dir.path(), &sightings(&POSES, false));
    r.unwrap();
    let v: toml::Value = toml::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(v["format"].as_str(), Some(CALIBRATION_FORMAT));
    assert_eq!(
        v["version"].as_integer(),
        Some(i64::from(CALIBRATION_VERSION))
    );
    assert!(v["left"]["residuals"]["rms_px"].as_float().unwrap() < 1e-3);
    assert!((v["right"]["fx"].as_float().unwrap() - 600.0).abs() < 0.01);
    // Read back as the services read it, the file is the head that made the sightings.
    let file: geometry::head::CalibrationFile =
        toml::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let design: toml::Value = toml::from_str(include_str!("../../../config/camera.toml")).unwrap();
    let design: geometry::head::PtuHeadConfig = design["head"].clone().try_into().unwrap();
    let head = file.build(&design).unwrap();
    let truth = design.build().unwrap();
    let joints = [0.1, -0.3, -0.05, -0.28];
    for cam in geometry::CameraId::BOTH {
        let (a, b) = (
            head.model.camera_pose(cam, &joints).unwrap(),
            truth.camera_pose(cam, &joints).unwrap(),
        );
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-6);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-6);
    }
    assert!(
        head.world_from_arm.translation.vector.norm() < 1e-6,
        "the arm frame was the world"
    );
}

#[test]
fn a_calibration_file_of_another_version_or_unconverged_is_refused_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let (r, out) = attempt(dir.path(), &sightings(&POSES, false));
    r.unwrap();
    let text = std::fs::read_to_string(&out).unwrap();
    let design: toml::Value = toml::from_str(include_str!("../../../config/camera.toml")).unwrap();
    let design: geometry::head::PtuHeadConfig = design["head"].clone().try_into().unwrap();
    let build = |t: &str| {
        let f: geometry::head::CalibrationFile = toml::from_str(t).unwrap();
        f.build(&design).err().unwrap()
    };
    let e = build(&text.replacen("version = 1", "version = 2", 1));
    assert_eq!(e.key, "version");
    let e = build(&text.replacen("converged = true", "converged = false", 1));
    assert_eq!(e.key, "left.residuals.converged");
    let e = build(&text.replacen(
        "format = \"stereograsp-head-calibration\"",
        "format = \"other\"",
        1,
    ));
    assert_eq!(e.key, "format");
}

#[test]
fn too_few_head_poses_and_coplanar_points_are_refused_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let (r, out) = attempt(dir.path(), &sightings(&POSES[..2], false));
    let e = format!("{:#}", r.unwrap_err());
    assert!(
        e.contains("sightings.json") && e.contains("need at least 3, got 2"),
        "{e}"
    );
    assert!(!out.exists());
    let (r, out) = attempt(dir.path(), &sightings(&POSES, true));
    let e = format!("{:#}", r.unwrap_err());
    assert!(e.contains("non-coplanar") && e.contains("got 0"), "{e}");
    assert!(!out.exists());
}

#[test]
fn a_malformed_entry_is_named_and_an_existing_calibration_is_kept() {
    let dir = tempfile::tempdir().unwrap();
    let mut bad = sightings(&POSES, false);
    bad["sightings"][3]["joints"] = json!([0.1, 0.2, 0.3]);
    let e = format!("{:#}", attempt(dir.path(), &bad).0.unwrap_err());
    assert!(
        e.contains("not a sightings file") && e.contains("length 3"),
        "{e}"
    );
    let mut v2 = sightings(&POSES, false);
    v2["version"] = json!(2);
    let e = format!("{:#}", attempt(dir.path(), &v2).0.unwrap_err());
    assert!(e.contains("version = 2"), "{e}");
    std::fs::write(dir.path().join("head.toml"), "# the bench's calibration\n").unwrap();
    let (r, out) = attempt(dir.path(), &sightings(&POSES, false));
    let e = format!("{:#}", r.unwrap_err());
    assert!(
        e.contains("exists") && e.contains("never overwritten"),
        "{e}"
    );
    assert_eq!(
        std::fs::read_to_string(out).unwrap(),
        "# the bench's calibration\n"
    );
}

/// An MCAP of `points` rig points (the sightings of `sightings(&POSES, false)`, one
/// point per head pose's ten first) and some arm states.
fn recording_of(path: &Path, points: bool) {
    use messages::topics;
    let arm = topics::find(topics::ARM_STATE).unwrap();
    let point = topics::find(topics::CALIB_POINT).unwrap();
    let mut sink = recording::writer::Sink::create(
        path,
        &[arm, point],
        recording::layout::Compression::None,
        None,
    )
    .unwrap();
    for i in 0..5u64 {
        let st = messages::ArmState {
            seq: i,
            time_ns: 1000 * i,
            ..messages::ArmState::default()
        };
        sink.write_message(arm.name, &st, 1000 * i).unwrap();
    }
    if points {
        let s = sightings(&POSES, false);
        for (k, chunk) in s["sightings"].as_array().unwrap().chunks(10).enumerate() {
            let mut m = messages::CalibPoint {
                seq: k as u64,
                time_ns: 10_000 + k as u64,
                markers: chunk.len() as u32,
                ..messages::CalibPoint::default()
            };
            for (i, x) in chunk.iter().enumerate() {
                let f = |v: &serde_json::Value| v.as_f64().unwrap();
                let j: Vec<f64> = x["joints"].as_array().unwrap().iter().map(f).collect();
                m.joints.copy_from_slice(&j);
                let w: Vec<f64> = x["marker_m"].as_array().unwrap().iter().map(f).collect();
                m.marker_m[i].copy_from_slice(&w);
                for (c, key) in ["left_px", "right_px"].iter().enumerate() {
                    if let Some(p) = x[key].as_array() {
                        let at = if c == 0 {
                            &mut m.left_px
                        } else {
                            &mut m.right_px
                        };
                        at[i] = [f(&p[0]), f(&p[1])];
                        m.seen[i] |= 1 << c;
                    }
                }
            }
            sink.write_message(point.name, &m, 10_000 + k as u64)
                .unwrap();
        }
    }
    sink.finish().unwrap();
}

fn solve_recording(dir: &Path, rec: &Path) -> (Result<()>, PathBuf) {
    solve(
        None,
        Some(rec.to_path_buf()),
        &dir.join("from-recording.toml"),
    )
}

#[test]
fn a_recorded_rig_run_solves_as_its_sightings_do() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rig.mcap");
    recording_of(&rec, true);
    let from_rec = read_recording(&rec).unwrap();
    let (r, _) = attempt(dir.path(), &sightings(&POSES, false));
    r.unwrap();
    let direct = read_sightings(&dir.path().join("sightings.json")).unwrap();
    assert_eq!(from_rec.len(), direct.len());
    for (a, b) in from_rec.iter().zip(&direct) {
        assert_eq!(a.joints, b.joints);
        assert!((a.marker - b.marker).norm() < 1e-12);
        assert_eq!(a.pixels.map(|p| p.is_some()), b.pixels.map(|p| p.is_some()));
    }
    let (r, out) = solve_recording(dir.path(), &rec);
    r.unwrap();
    assert!(out.exists());
}

#[test]
fn a_recording_without_the_rigs_topic_is_refused_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("grasp.mcap");
    recording_of(&rec, false);
    let (r, out) = solve_recording(dir.path(), &rec);
    let e = format!("{:#}", r.unwrap_err());
    assert!(
        e.contains("grasp.mcap")
            && e.contains("stereograsp/calib/point")
            && e.contains("not a recording of a calibration rig run"),
        "{e}"
    );
    assert!(!out.exists());
    // Not an MCAP at all: named too.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not mcap").unwrap();
    let e = format!("{:#}", solve_recording(dir.path(), &junk).0.unwrap_err());
    assert!(e.contains("junk.mcap"), "{e}");
    assert!(!out.exists());
}
