//! What each scene of an evaluation is: drawn from the whole space of everyday poses,
//! or the old narrow slice kept as a preset for comparison.

use serde::Serialize;

/// The space scenes are drawn from.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Space {
    /// Upright, leaning 0–60°, lying at any yaw (along the baseline too), cylinders and
    /// boxes of 8–20 cm, 1.0–1.6 m away anywhere in the arm's reach, a distractor near
    /// the target, the head starting at its home pose. Equal shares per class.
    Whole,
    /// The first evaluation's slice, for comparison: lying cylinders turned 50–130°
    /// from the baseline in a 20 × 16 cm patch, the head started on the TRUE target
    /// (ground truth in the loop: not a measure of the product).
    LyingAcross,
}

/// The classes the whole space is reported by.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Class {
    Upright,
    Leaning,
    LyingNearBaseline,
    LyingOther,
    Box,
}

impl Class {
    pub const ALL: [Class; 5] = [
        Class::Upright,
        Class::Leaning,
        Class::LyingNearBaseline,
        Class::LyingOther,
        Class::Box,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Class::Upright => "upright",
            Class::Leaning => "leaning",
            Class::LyingNearBaseline => "lying-near-baseline",
            Class::LyingOther => "lying-other",
            Class::Box => "box",
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Distractor {
    pub position_m: [f64; 3],
    pub color: [i64; 3],
}

#[derive(Debug, Clone, Serialize)]
pub struct SceneParams {
    pub index: u32,
    pub class: Class,
    /// "cylinder" or "box".
    pub shape: &'static str,
    /// Full extents in the object's frame (the major axis along local z), m.
    pub size_m: [f64; 3],
    pub position_m: [f64; 3],
    pub rpy_deg: [f64; 3],
    pub color: [i64; 3],
    pub distractor: Option<Distractor>,
    /// `Some`: the head starts fixating the TRUE target offset by these (lying-across
    /// only); `None`: at the camera config's home pose.
    pub head_offset_deg: Option<[f64; 4]>,
    pub base_error_m: [f64; 3],
    pub base_error_yaw_deg: f64,
}

const TABLE_Z: f64 = -0.35;
/// The arm's base on the table (config/arm.toml) and the default scene's other
/// objects, which a target must not be placed on.
const ARM_BASE: [f64; 2] = [0.28, 1.60];
const OTHERS: [[f64; 2]; 5] = [
    [-0.42, 1.62],
    [-0.38, 1.08],
    [0.58, 1.90],
    [-0.68, 1.95],
    [0.50, 1.05],
];

type Rng = scene::SplitMix64;

fn orange(r: &mut Rng) -> [i64; 3] {
    // Orange family (hue 22–27 deg), varied brightness: what the tracker is set for.
    let v = r.uniform(0.8, 1.0);
    let g = r.uniform(95.0, 120.0);
    [
        (255.0 * v).round() as i64,
        (g * v).round() as i64,
        (10.0 * v).round() as i64,
    ]
}

/// A table position 1.0–1.6 m from the head, within ±25° of straight ahead, 0.25–0.62 m
/// from the arm's base (in its reach, clear of it) and clear of the other objects.
fn position(r: &mut Rng) -> [f64; 2] {
    loop {
        let d = r.uniform(1.0, 1.6);
        let b = r.uniform(-25.0f64, 25.0).to_radians();
        let p = [d * b.sin(), d * b.cos()];
        let from = |q: [f64; 2]| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
        let reach = from(ARM_BASE);
        if (0.25..=0.62).contains(&reach) && OTHERS.iter().all(|o| from(*o) > 0.16) {
            return p;
        }
    }
}

/// The rotation of an object placed with `rpy_deg` (the scene format's
/// R = Rz(yaw)·Ry(pitch)·Rx(roll), which is nalgebra's Euler-angle order).
fn rotation(rpy: [f64; 3]) -> nalgebra::Rotation3<f64> {
    let r = rpy.map(f64::to_radians);
    nalgebra::Rotation3::from_euler_angles(r[0], r[1], r[2])
}

/// The unit major axis (local z) of an object placed with `rpy_deg`.
fn axis_of(rpy: [f64; 3]) -> [f64; 3] {
    (rotation(rpy) * nalgebra::Vector3::z()).into()
}

/// A confusable object 10–20 cm from the target's axis: red-orange or amber, hues just
/// outside the tracker's band.
fn distractor(r: &mut Rng, centre: [f64; 3], axis: [f64; 3], half: f64) -> Distractor {
    loop {
        let a = r.uniform(0.0, std::f64::consts::TAU);
        let d = r.uniform(0.10, 0.20) + half * r.uniform(0.0, 1.0);
        let p = [centre[0] + d * a.cos(), centre[1] + d * a.sin()];
        // Distance from the target's axis segment (in the table plane).
        let rel = [p[0] - centre[0], p[1] - centre[1]];
        let along = (rel[0] * axis[0] + rel[1] * axis[1]).clamp(-half, half);
        let q = [rel[0] - along * axis[0], rel[1] - along * axis[1]];
        let clear = (q[0] * q[0] + q[1] * q[1]).sqrt();
        let from_arm = ((p[0] - ARM_BASE[0]).powi(2) + (p[1] - ARM_BASE[1]).powi(2)).sqrt();
        if clear >= 0.10 && from_arm > 0.15 {
            let color = if r.uniform(0.0, 1.0) < 0.5 {
                [230, 45, 20]
            } else {
                [240, 170, 30]
            };
            return Distractor {
                position_m: [p[0], p[1], TABLE_Z + 0.025],
                color,
            };
        }
    }
}

fn base_error(r: &mut Rng) -> ([f64; 3], f64) {
    let dir = r.uniform(0.0, std::f64::consts::TAU);
    let mag = r.uniform(0.0, 0.03);
    (
        [mag * dir.cos(), mag * dir.sin(), r.uniform(-0.01, 0.01)],
        r.uniform(-5.0, 5.0),
    )
}

/// Draw `attempt` of scene `index` of an evaluation with `seed` (the same seed gives
/// the same scenes; the later attempts replace a scene whose target is not in full
/// view of the head).
pub fn draw(space: Space, seed: u64, index: u32, only: Option<Class>, attempt: u32) -> SceneParams {
    let mut r = Rng::new(
        seed.wrapping_mul(0x9E37_79B9)
            .wrapping_add(u64::from(index) * 7919 + 1)
            .wrapping_add(u64::from(attempt).wrapping_mul(0x5851_F42D_4C95_7F2D)),
    );
    match space {
        Space::Whole => whole(&mut r, index, only),
        Space::LyingAcross => lying_across(&mut r, index),
    }
}

fn whole(r: &mut Rng, index: u32, only: Option<Class>) -> SceneParams {
    let class = only.unwrap_or(Class::ALL[index as usize % Class::ALL.len()]);
    let length = r.uniform(0.08, 0.20);
    let (shape, size) = if class == Class::Box {
        (
            "box",
            [r.uniform(0.04, 0.06), r.uniform(0.04, 0.06), length],
        )
    } else {
        let d = r.uniform(0.03, 0.05);
        ("cylinder", [d, d, length])
    };
    let radius = 0.5 * size[0];
    let yaw_any = r.uniform(0.0, 180.0);
    let box_upright = r.uniform(0.0, 1.0) < 0.5;
    let (rpy, height) = match class {
        Class::Upright => ([0.0, 0.0, yaw_any], 0.5 * length),
        Class::Leaning => {
            let tilt = r.uniform(0.0, 60.0);
            let t = tilt.to_radians();
            (
                [0.0, tilt, r.uniform(0.0, 360.0)],
                0.5 * length * t.cos() + radius * t.sin(),
            )
        }
        Class::LyingNearBaseline => ([0.0, 90.0, r.uniform(-20.0, 20.0)], radius),
        Class::LyingOther => ([0.0, 90.0, r.uniform(20.0, 160.0)], radius),
        Class::Box if box_upright => ([0.0, 0.0, yaw_any], 0.5 * length),
        Class::Box => ([0.0, 90.0, yaw_any], 0.5 * size[0]),
    };
    let xy = position(r);
    let centre = [xy[0], xy[1], TABLE_Z + height];
    let color = orange(r);
    let axis = axis_of(rpy);
    let d = distractor(r, centre, axis, 0.5 * length);
    let (base_error_m, base_error_yaw_deg) = base_error(r);
    SceneParams {
        index,
        class,
        shape,
        size_m: size,
        position_m: centre,
        rpy_deg: rpy,
        color,
        distractor: Some(d),
        head_offset_deg: None,
        base_error_m,
        base_error_yaw_deg,
    }
}

fn lying_across(r: &mut Rng, index: u32) -> SceneParams {
    let yaw = if r.uniform(0.0, 1.0) < 0.5 {
        r.uniform(50.0, 90.0)
    } else {
        r.uniform(90.0, 130.0)
    };
    let length = r.uniform(0.10, 0.18);
    let diameter = r.uniform(0.028, 0.045);
    let color = orange(r);
    let (base_error_m, base_error_yaw_deg) = base_error(r);
    let position_m = [
        r.uniform(-0.15, 0.05),
        r.uniform(1.22, 1.38),
        TABLE_Z + diameter / 2.0,
    ];
    SceneParams {
        index,
        class: Class::LyingOther,
        shape: "cylinder",
        size_m: [diameter, diameter, length],
        position_m,
        rpy_deg: [0.0, 90.0, yaw],
        color,
        distractor: None,
        head_offset_deg: Some([
            r.uniform(-4.0, 4.0),
            r.uniform(-3.0, 3.0),
            r.uniform(-4.0, 4.0),
            r.uniform(-3.0, 3.0),
        ]),
        base_error_m,
        base_error_yaw_deg,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_whole_space_has_every_class_and_objects_rest_on_the_table() {
        let mut seen = std::collections::BTreeSet::new();
        for i in 0..50 {
            let p = draw(Space::Whole, 7, i, None, 0);
            seen.insert(p.class);
            let a = axis_of(p.rpy_deg);
            let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
            assert!((n - 1.0).abs() < 1e-9);
            // The lowest point of the object is on the table (within a millimetre): a
            // cylinder's rim, or a box's lowest corner.
            let rot = rotation(p.rpy_deg);
            let below = if p.shape == "box" {
                (0..3)
                    .map(|i| 0.5 * p.size_m[i] * rot[(2, i)].abs())
                    .sum::<f64>()
            } else {
                0.5 * p.size_m[2] * a[2].abs() + 0.5 * p.size_m[0] * (1.0 - a[2] * a[2]).sqrt()
            };
            let lowest = p.position_m[2] - below;
            assert!((lowest - TABLE_Z).abs() < 1e-3, "{p:?}: lowest {lowest}");
            let d = (p.position_m[0].powi(2) + p.position_m[1].powi(2)).sqrt();
            assert!((0.99..=1.61).contains(&d), "{d}");
            if p.class == Class::LyingNearBaseline {
                assert!(a[0].abs() > 20f64.to_radians().cos() - 1e-9, "{a:?}");
            }
        }
        assert_eq!(seen.len(), Class::ALL.len());
    }
}
