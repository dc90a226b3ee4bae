//! The calibration marker through the renderer and the detector (the calibration rig's
//! perception, without processes): a magenta LED ball on the hand, rendered with the
//! default scene's sensor noise, found in both views where its true centre projects
//! (measured 2026-12-18: within 0.006 px). The rig searches a window around where the
//! arm says the marker is; over the whole default frame a few noise pixels of other
//! magenta-ish surfaces make the answer ambiguous, and it says so.
#![allow(clippy::unwrap_used)]

use geometry::head::PtuHeadConfig;
use geometry::{CameraId, HeadModel};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use vision::RgbView;
use vision::marker::{DotOutcome, DotSpec, find_dot};

fn repo(p: &str) -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(p)
}

fn head() -> HeadModel {
    let v: toml::Value =
        toml::from_str(&std::fs::read_to_string(repo("config/camera.toml")).unwrap()).unwrap();
    let cfg: PtuHeadConfig = v["head"].clone().try_into().unwrap();
    cfg.build().unwrap()
}

#[test]
fn a_marker_on_the_hand_is_found_within_a_twentieth_of_a_pixel_of_its_true_centre() {
    let text = std::fs::read_to_string(repo("config/scenes/default.toml"))
        .unwrap()
        .replacen(
            "color = [30, 90, 230]         # saturated blue, hue ~222°",
            "color = [30, 90, 230]\nmarkers = [{ position = [0.0, 0.03, 0.02], diameter_m = 0.02, color = [235, 30, 225] }]",
            1,
        );
    let sc = scene::Scene::from_toml_str(&text, "default.toml").unwrap();
    assert_eq!(sc.hand.as_ref().unwrap().markers.len(), 1);
    let head = head();
    let k = head.intrinsics(CameraId::Left).to_owned();
    let stride = 3 * k.width as usize;
    let mut buf = vec![0u8; stride * k.height as usize];
    let mut r = scene::Renderer::new();
    let mut worst = 0.0f64;
    for (i, (x, y, z)) in [(0.1, 1.2, -0.1), (-0.2, 1.0, 0.0), (0.25, 1.45, -0.2)]
        .into_iter()
        .enumerate()
    {
        let tool = Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::rotation_between(&Vector3::z(), &Vector3::new(-0.3, -1.0, -0.4))
                .unwrap(),
        );
        let centre = sc.marker_positions(&tool)[0];
        let joints = head.fixate(&centre, &[0.0; 4]).unwrap().joints;
        for cam in CameraId::BOTH {
            let view = head.view(cam, joints.as_slice()).unwrap();
            r.render(
                &sc,
                Some(&tool),
                &view.world_from_camera,
                &k,
                scene::frame_seed(1, i as u64),
                &mut buf,
                stride,
            )
            .unwrap();
            let img = RgbView::new(&buf, k.width as usize, k.height as usize, stride).unwrap();
            // The rig searches where the arm says the marker is (±40 px).
            let want = view.project(&centre).unwrap();
            let win = [
                (want.x - 40.0).max(0.0) as usize,
                (want.y - 40.0).max(0.0) as usize,
                80,
                80,
            ];
            let out = find_dot(img, &DotSpec::default(), Some(win));
            let DotOutcome::Found(d) = out else {
                panic!("marker not found at pose {i} in {cam:?}: {out:?}");
            };
            let e = ((d.x - want.x).powi(2) + (d.y - want.y).powi(2)).sqrt();
            eprintln!(
                "pose {i} {cam:?}: {:.1} px² of marker, {e:.3} px off",
                d.area
            );
            worst = worst.max(e);
        }
    }
    assert!(worst < 0.05, "marker centre off by up to {worst:.3} px");
}
