//! How much of the target each camera sees: a property of the scene, measured for the
//! report and the draw, never given to the run.
//!
//! From the TRUE head fixated on the TRUE target, the scene is rendered without noise
//! twice with the target in two colours: the pixels that change are the target's
//! visible ones. Rendered again with every other object taken away, the same gives the
//! target's whole silhouette. What is seen is the first count over the second, per
//! camera. (The table and the wall are planes behind or under the target; they hide
//! nothing of it.)

use anyhow::{Context, Result};
use geometry::{CameraId, HeadModel};
use nalgebra::Point3;
use scene::{Renderer, Role, Scene};

/// A colour far from every scene colour, for the second rendering.
const OTHER: [u8; 3] = [20, 240, 250];

/// The fraction of the target's silhouette seen by the left and the right camera.
pub fn seen_fraction(scene: &Scene, head: &HeadModel) -> Result<[f64; 2]> {
    let target = scene
        .objects
        .iter()
        .position(|o| o.role == Role::Target)
        .context("the scene has no target")?;
    let centre = Point3::from(scene.objects[target].world_from_object.translation.vector);
    let joints = head
        .fixate(&centre, &vec![0.0; head.joint_count()])?
        .joints
        .as_slice()
        .to_vec();
    let mut quiet = scene.clone();
    quiet.noise.std_dn = 0.0;
    quiet.hand = None;
    let mut alone = quiet.clone();
    alone.objects = vec![quiet.objects[target].clone()];
    let mut renderer = Renderer::new();
    let mut out = [0.0; 2];
    for (k, cam) in [CameraId::Left, CameraId::Right].into_iter().enumerate() {
        let view = head.view(cam, &joints)?;
        let mut count = |s: &Scene, t: usize| -> Result<usize> {
            let mut img = [Vec::new(), Vec::new()];
            for (i, colour) in [s.objects[t].primitive.color, OTHER]
                .into_iter()
                .enumerate()
            {
                let mut v = s.clone();
                v.objects[t].primitive.color = colour;
                let (w, h) = (
                    view.intrinsics.width as usize,
                    view.intrinsics.height as usize,
                );
                img[i] = vec![0u8; w * h * 3];
                renderer.render(
                    &v,
                    None,
                    &view.world_from_camera,
                    &view.intrinsics,
                    0,
                    &mut img[i],
                    w * 3,
                )?;
            }
            Ok(img[0]
                .chunks_exact(3)
                .zip(img[1].chunks_exact(3))
                .filter(|(a, b)| a != b)
                .count())
        };
        let seen = count(&quiet, target)?;
        let whole = count(&alone, 0)?;
        out[k] = if whole == 0 {
            0.0
        } else {
            seen as f64 / whole as f64
        };
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

    fn default_scene() -> (Scene, HeadModel) {
        let text = include_str!("../../../config/scenes/default.toml");
        let s = Scene::from_toml_str(text, "config/scenes/default.toml").unwrap();
        let cam: toml::Value = toml::from_str(include_str!("../../../config/camera.toml")).unwrap();
        let head: geometry::head::PtuHeadConfig =
            cam.get("head").cloned().unwrap().try_into().unwrap();
        (s, head.build().unwrap())
    }

    #[test]
    fn the_default_target_is_in_full_view_and_one_behind_the_white_box_is_not() {
        let (mut s, head) = default_scene();
        let seen = seen_fraction(&s, &head).unwrap();
        assert!(seen.iter().all(|f| *f > 0.99), "{seen:?}");
        // Lying across the sight line just behind the white box (0.50, 1.05), its
        // lower part below the box's top as the head sees it.
        let t = s
            .objects
            .iter_mut()
            .find(|o| o.role == Role::Target)
            .unwrap();
        t.world_from_object = Isometry3::from_parts(
            Translation3::new(0.58, 1.22, -0.33),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2),
        );
        let seen = seen_fraction(&s, &head).unwrap();
        assert!(seen.iter().any(|f| *f < 0.9), "{seen:?}");
        assert!(seen.iter().all(|f| *f < 1.0), "{seen:?}");
    }
}
