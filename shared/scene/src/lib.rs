//! The simulated world the cameras look at: a TOML scene description (primitives with a
//! role, the robot hand fixed to the arm's tool frame, background planes with coloured
//! patches and stripes, one directional light, sensor noise) and a fast CPU ray-caster that
//! writes RGB8 images straight into a caller-provided buffer. Also ground-truth helpers
//! (target and hand axes) for evaluation.
//!
//! It is NOT a general renderer (no shadows, reflections, textures, anti-aliasing, lens
//! distortion or motion blur), does no IO (the caller reads the file and passes the text),
//! reads no clock, and does not know the arm's kinematics: the caller passes the arm's TRUE
//! tool pose per frame.

mod config;
mod model;
mod noise;
mod render;

pub use config::SceneError;
pub use model::{
    AxisTruth, Hand, Lighting, Marker, Noise, Object, Patch, Plane, Primitive, Rgb, Role, Scene,
    Shape, StripeAxis, Stripes,
};
pub use noise::{SplitMix64, frame_seed};
pub use render::{RenderError, Renderer};

/// `world_from_camera` for a head camera at `position` after `pan` and `tilt` (rad). At
/// pan = tilt = 0 the camera looks along world +y with image x = world x and image
/// y = world −z (the notes' convention). Positive `pan` turns the optical axis toward +x (to the right), positive `tilt` raises it
/// toward +z. For tests, benches and simple callers; the head service owns the real chain.
pub fn look_pose(position: nalgebra::Point3<f64>, pan: f64, tilt: f64) -> nalgebra::Isometry3<f64> {
    use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
    // Columns: camera x, y, z axes in world coordinates at pan = tilt = 0.
    let base = Rotation3::from_matrix_unchecked(Matrix3::new(
        1.0, 0.0, 0.0, //
        0.0, 0.0, 1.0, //
        0.0, -1.0, 0.0,
    ));
    // Pan about world z (a negative angle turns +y toward +x), then tilt about the camera's
    // own x axis (a positive angle turns z_c toward −y_c, which is world up).
    let pan_r = Rotation3::from_axis_angle(&Vector3::z_axis(), -pan);
    let tilt_r = Rotation3::from_axis_angle(&Vector3::x_axis(), tilt);
    nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::from(position.coords),
        UnitQuaternion::from_rotation_matrix(&(pan_r * base * tilt_r)),
    )
}

/// Pan and tilt (as in [`look_pose`]) that point the optical axis from `from` at `to`.
pub fn look_at_angles(from: &nalgebra::Point3<f64>, to: &nalgebra::Point3<f64>) -> (f64, f64) {
    let d = to - from;
    let pan = d.x.atan2(d.y);
    let tilt = d.z.atan2((d.x * d.x + d.y * d.y).sqrt());
    (pan, tilt)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};

    /// OpenCV-style hue in degrees of an RGB colour.
    fn hue_deg(c: Rgb) -> f64 {
        let [r, g, b] = c.map(|x| x as f64);
        let max = r.max(g).max(b);
        let d = max - r.min(g).min(b);
        let h = if d == 0.0 {
            0.0
        } else if max == r {
            60.0 * (g - b) / d
        } else if max == g {
            120.0 + 60.0 * (b - r) / d
        } else {
            240.0 + 60.0 * (r - g) / d
        };
        h.rem_euclid(360.0)
    }

    #[test]
    fn default_scene_matches_the_documented_layout() {
        let text = include_str!("../../../config/scenes/default.toml");
        let scene = Scene::from_toml_str(text, "config/scenes/default.toml").expect("valid");
        let target = scene.target().expect("target");
        let truth = scene.target_truth().expect("target");
        assert!((0.12..=0.15).contains(&truth.length));
        let dist = truth.centre.coords.norm();
        assert!(
            (1.2..=1.5).contains(&truth.centre.y) && dist < 1.5,
            "{dist}"
        );
        assert!(truth.centre.z < -0.2, "below eye level");
        // Lying on the table: axis horizontal, lowest point on the table top.
        let table = scene
            .planes
            .iter()
            .find(|p| p.name == "table")
            .expect("table");
        assert!(truth.axis.z.abs() < 1e-9);
        let radius = 0.5 * target.primitive.size.x;
        assert!((truth.centre.z - radius - table.point.z).abs() < 1e-9);
        // Arm base (config/arm.toml) about 0.45 m from the target.
        let base = Point3::new(0.28, 1.60, -0.35);
        let d = ((base.x - truth.centre.x).powi(2) + (base.y - truth.centre.y).powi(2)).sqrt();
        assert!((0.4..=0.5).contains(&d), "{d}");
        // Distractors: hue within 35° of the target's but at least 10° away, and clear of it.
        let th = hue_deg(target.primitive.color);
        let mut n = 0;
        for o in scene.objects.iter().filter(|o| o.role == Role::Distractor) {
            let dh = (hue_deg(o.primitive.color) - th + 180.0).rem_euclid(360.0) - 180.0;
            assert!((10.0..=35.0).contains(&dh.abs()), "{}: {dh}", o.name);
            let gap = (o.world_from_object.translation.vector - truth.centre.coords).norm()
                - o.primitive.bounding_radius()
                - target.primitive.bounding_radius();
            assert!(gap > 0.1, "{} too close: {gap}", o.name);
            n += 1;
        }
        assert!(n >= 2);
        // The hand is clearly another hue.
        let hand = scene.hand.as_ref().expect("hand");
        let dh = (hue_deg(hand.primitive.color) - th + 180.0).rem_euclid(360.0) - 180.0;
        assert!(dh.abs() > 120.0);
        assert_eq!(
            hand.primitive.major_axis_index(),
            2,
            "hand axis along tool z"
        );
    }

    #[test]
    fn look_pose_axes() {
        let p = look_pose(Point3::origin(), 0.0, 0.0);
        assert!((p.rotation * Vector3::z() - Vector3::y()).norm() < 1e-12);
        assert!((p.rotation * Vector3::x() - Vector3::x()).norm() < 1e-12);
        assert!((p.rotation * Vector3::y() + Vector3::z()).norm() < 1e-12);
        let from = Point3::new(0.1, 0.0, 0.0);
        let to = Point3::new(-0.3, 1.2, -0.4);
        let (pan, tilt) = look_at_angles(&from, &to);
        assert!(pan < 0.0 && tilt < 0.0);
        let p = look_pose(from, pan, tilt);
        let axis = p.rotation * Vector3::z();
        assert!((axis - (to - from).normalize()).norm() < 1e-12);
        // Tilting keeps the image x axis horizontal (no roll).
        assert!((p.rotation * Vector3::x()).z.abs() < 1e-12);
    }
}
