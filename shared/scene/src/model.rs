//! Typed, validated scene description and ground-truth helpers.

use nalgebra::{Isometry3, Point3, Unit, Vector3};

/// 8-bit RGB albedo (the colour a surface shows when fully lit head-on with `ambient +
/// diffuse = 1`).
pub type Rgb = [u8; 3];

/// Primitive shapes. Every shape is defined by its full extents `size = (sx, sy, sz)` in
/// its own frame, centred on the frame origin.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// Edges sx × sy × sz.
    Box,
    /// Elliptic cross-section with diameters sx, sy in the local xy plane, length sz along
    /// local z, flat caps.
    Cylinder,
    /// Diameters sx, sy, sz (a sphere when all equal).
    Ellipsoid,
}

/// What a scene object is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The object to reach; exactly one per scene.
    Target,
    /// Deliberately confusable (similar hue) object.
    Distractor,
    /// Any other background object.
    Clutter,
}

/// A primitive's shape, size and colour, independent of where it is.
#[derive(Debug, Clone, PartialEq)]
pub struct Primitive {
    pub shape: Shape,
    /// Full extents along the local axes, m (all > 0).
    pub size: Vector3<f64>,
    pub color: Rgb,
}

impl Primitive {
    /// Radius of a sphere about the local origin that contains the primitive.
    pub fn bounding_radius(&self) -> f64 {
        let h = self.size * 0.5;
        match self.shape {
            Shape::Box => h.norm(),
            Shape::Ellipsoid => h.max(),
            Shape::Cylinder => (h.x.max(h.y).powi(2) + h.z * h.z).sqrt(),
        }
    }

    /// Index of the longest local axis (ties go to the lower index).
    pub fn major_axis_index(&self) -> usize {
        let s = self.size;
        if s.x >= s.y && s.x >= s.z {
            0
        } else if s.y >= s.z {
            1
        } else {
            2
        }
    }

    /// Centre, major axis and length of this primitive placed at `world_from_local`.
    pub fn axis_truth(&self, world_from_local: &Isometry3<f64>) -> AxisTruth {
        let k = self.major_axis_index();
        let local = Vector3::ith(k, 1.0);
        AxisTruth {
            centre: Point3::from(world_from_local.translation.vector),
            axis: Unit::new_normalize(world_from_local.rotation * local),
            length: self.size[k],
        }
    }
}

/// A placed object of the scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    pub name: String,
    pub role: Role,
    pub primitive: Primitive,
    pub world_from_object: Isometry3<f64>,
}

/// The robot hand: a primitive fixed to the arm's tool frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Hand {
    pub primitive: Primitive,
    pub tool_from_hand: Isometry3<f64>,
    /// Calibration markers carried with it.
    pub markers: Vec<Marker>,
}

/// A calibration marker on the hand: an emissive ball (an LED: unshaded, so its image is
/// a disc of one colour from any side, its centre the image of the ball's).
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    pub hand_from_marker: Vector3<f64>,
    pub primitive: Primitive,
}

/// Which in-plane coordinate a stripe pattern varies along.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StripeAxis {
    U,
    V,
}

/// Stripes of equal width cycling through `colors`, starting at coordinate 0.
#[derive(Debug, Clone, PartialEq)]
pub struct Stripes {
    pub along: StripeAxis,
    /// m, > 0.
    pub width: f64,
    /// At least one.
    pub colors: Vec<Rgb>,
}

/// An axis-aligned rectangle in plane coordinates (u, v), drawn over the stripes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Patch {
    /// (u, v) of the centre, m.
    pub center: [f64; 2],
    /// Full extents (along u, along v), m.
    pub size: [f64; 2],
    pub color: Rgb,
}

/// A background plane (table top, wall, floor), rendered analytically per pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    pub name: String,
    /// Origin of the plane coordinates (and centre of the extent).
    pub point: Point3<f64>,
    pub normal: Unit<Vector3<f64>>,
    /// In-plane axes; `v = normal × u`.
    pub u_axis: Unit<Vector3<f64>>,
    pub v_axis: Unit<Vector3<f64>>,
    /// Full extents along u and v, m; `None` = unbounded.
    pub size: Option<[f64; 2]>,
    pub color: Rgb,
    pub stripes: Option<Stripes>,
    /// Later patches are drawn over earlier ones.
    pub patches: Vec<Patch>,
}

impl Plane {
    /// Albedo at plane coordinates (u, v) inside the extent.
    pub fn color_at(&self, u: f64, v: f64) -> Rgb {
        for p in self.patches.iter().rev() {
            if (u - p.center[0]).abs() <= 0.5 * p.size[0]
                && (v - p.center[1]).abs() <= 0.5 * p.size[1]
            {
                return p.color;
            }
        }
        match &self.stripes {
            Some(s) => {
                let c = match s.along {
                    StripeAxis::U => u,
                    StripeAxis::V => v,
                };
                let n = s.colors.len() as i64;
                let k = (c / s.width).floor() as i64;
                s.colors[k.rem_euclid(n) as usize]
            }
            None => self.color,
        }
    }
}

/// One directional light plus ambient: shade = albedo·(ambient + diffuse·max(0, n·l)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    /// Unit vector from the surface toward the light, world frame.
    pub to_light: Unit<Vector3<f64>>,
    pub diffuse: f64,
    pub ambient: f64,
}

/// Additive sensor noise per channel, applied after shading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// Standard deviation in digital numbers (0 = noise off).
    pub std_dn: f64,
    /// Mixed with the per-frame seed so two scenes can differ.
    pub seed: u64,
}

/// A validated scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Colour of rays that hit nothing (not shaded).
    pub background: Rgb,
    pub lighting: Lighting,
    pub noise: Noise,
    pub planes: Vec<Plane>,
    /// Exactly one has `Role::Target`.
    pub objects: Vec<Object>,
    pub hand: Option<Hand>,
}

/// Ground-truth axis of an elongated primitive. The axis sign is the local +axis of the
/// primitive; as for an ellipse, only the line matters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisTruth {
    pub centre: Point3<f64>,
    pub axis: Unit<Vector3<f64>>,
    /// Full length along the axis, m.
    pub length: f64,
}

impl AxisTruth {
    /// The two ends of the major axis (centre ∓ half length along the axis).
    pub fn endpoints(&self) -> (Point3<f64>, Point3<f64>) {
        let h = self.axis.into_inner() * (0.5 * self.length);
        (self.centre - h, self.centre + h)
    }
}

impl Scene {
    /// The single target object.
    pub fn target(&self) -> Option<&Object> {
        self.objects.iter().find(|o| o.role == Role::Target)
    }

    /// Ground truth of the target: centre and major axis in the world. Evaluation only.
    pub fn target_truth(&self) -> Option<AxisTruth> {
        self.target()
            .map(|t| t.primitive.axis_truth(&t.world_from_object))
    }

    /// World pose of the hand primitive when the arm's TRUE tool frame is `world_from_tool`.
    pub fn hand_world_pose(&self, world_from_tool: &Isometry3<f64>) -> Option<Isometry3<f64>> {
        self.hand
            .as_ref()
            .map(|h| world_from_tool * h.tool_from_hand)
    }

    /// Where each marker's centre is for a tool pose (the TRUE one for the truth, the
    /// arm's reported one for what the arm says).
    pub fn marker_positions(&self, world_from_tool: &Isometry3<f64>) -> Vec<Point3<f64>> {
        self.hand.as_ref().map_or_else(Vec::new, |h| {
            h.markers
                .iter()
                .map(|m| world_from_tool * h.tool_from_hand * Point3::from(m.hand_from_marker))
                .collect()
        })
    }

    /// Ground truth of the hand for a TRUE tool pose. Evaluation only.
    pub fn hand_truth(&self, world_from_tool: &Isometry3<f64>) -> Option<AxisTruth> {
        self.hand.as_ref().map(|h| {
            h.primitive
                .axis_truth(&(world_from_tool * h.tool_from_hand))
        })
    }
}
