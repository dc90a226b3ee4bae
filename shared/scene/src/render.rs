//! Ray-cast renderer: analytic background planes per pixel, primitives only inside the
//! screen rectangle of their bounding sphere, Lambert shading, table-driven Gaussian noise.

use geometry::camera::Intrinsics;
use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Vector3};

use crate::model::{Plane, Primitive, Rgb, Scene, Shape};

/// Most background planes per scene (palette indices are u16).
pub const MAX_PLANES: usize = 64;
/// Most stripe colours per plane (palette size bound).
pub const MAX_STRIPES: usize = 64;
/// Most patches per plane (palette size bound).
pub const MAX_PATCHES: usize = 256;
/// Row palette index meaning "an object's colour, see `row_rgb`".
const OBJECT: u16 = u16::MAX;
use crate::noise::{GaussTable, SplitMix64, frame_seed};

mod lens;
mod rows;
use rows::*;

/// The output buffer or camera cannot be rendered into.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    #[error("row stride {stride} B is smaller than 3 × width = {min} B")]
    StrideTooSmall { stride: usize, min: usize },
    #[error("output buffer holds {got} B, the image needs {needed} B")]
    BufferTooSmall { needed: usize, got: usize },
    #[error("intrinsics must have finite fx, fy > 0 and a non-empty image")]
    BadIntrinsics,
    #[error(
        "lens k1 = {k1}, k2 = {k2}: not a lens this renderer models (the distortion folds over or takes in more than three times the image)"
    )]
    BadLens { k1: f64, k2: f64 },
}

/// Fixed-point colour: 8 fractional bits, so noise finer than 1 DN survives until the final
/// rounding.
type Fix = [u16; 3];

const FIX_ONE: f64 = 256.0;
const FIX_MAX: f64 = 255.0 * 256.0;

fn shade_fix(albedo: Rgb, shade: f64) -> Fix {
    albedo.map(|c| (c as f64 * shade * FIX_ONE).round().clamp(0.0, FIX_MAX) as u16)
}

fn unshaded_fix(c: Rgb) -> Fix {
    c.map(|x| x as u16 * 256)
}

/// A background plane in camera coordinates for one frame.
#[derive(Debug, Clone)]
struct PlaneSetup {
    /// n·d(u, v) = nd_0 + nd_u·u + nd_v·v for the ray d = ((u − cx)/fx, (v − cy)/fy, 1).
    nd: [f64; 3],
    /// n·p0: the hit depth is t = num / (n·d), and t is the camera z of the hit.
    num: f64,
    /// Plane coordinate s_u = t·(u_axis·d) − u_axis·p0, with u_axis·d linear like n·d.
    ud: [f64; 3],
    u0: f64,
    vd: [f64; 3],
    v0: f64,
    half: Option<[f64; 2]>,
    /// Index of the plane in the scene (pattern lookup).
    plane: usize,
    /// Offset of this plane's shaded colours (base, stripes..., patches...) in the frame
    /// palette.
    pal_offset: u16,
}

/// A primitive prepared for one frame: everything in its unit-shape space, where the box
/// is [−1, 1]³, the ellipsoid the unit sphere and the cylinder x² + y² ≤ 1, |z| ≤ 1.
#[derive(Debug, Clone)]
struct PrimSetup {
    shape: Shape,
    /// Camera origin in unit space.
    o: Vector3<f64>,
    /// Ray direction in unit space: d'(u, v) = d0 + du·u + dv·v (same t as the camera ray).
    d0: Vector3<f64>,
    du: Vector3<f64>,
    dv: Vector3<f64>,
    /// 1 / half size: unit-space normals become local normals by this scaling.
    inv_half: Vector3<f64>,
    /// Light direction in the primitive's local frame.
    light: Vector3<f64>,
    albedo: Rgb,
    ambient: f64,
    diffuse: f64,
    /// Inclusive pixel rectangle.
    u_lo: usize,
    u_hi: usize,
    v_lo: usize,
    v_hi: usize,
}

/// Reusable renderer: holds per-frame setup and row scratch so `render` allocates nothing
/// once the first frame of a given size and scene has been drawn.
#[derive(Debug, Clone, Default)]
pub struct Renderer {
    planes: Vec<PlaneSetup>,
    prims: Vec<PrimSetup>,
    /// Frame palette: background, then every plane's shaded colours.
    palette: Vec<Fix>,
    /// Palette index per pixel of the row, or `OBJECT` (colour in `row_rgb`).
    row_idx: Vec<u16>,
    row_rgb: Vec<u16>,
    /// 1 / camera z of the nearest surface so far (0 = nothing).
    row_w: Vec<f32>,
    row_noise: Vec<i32>,
    row_planes: Vec<RowPlane>,
    row_breaks: Vec<i64>,
    noise: Option<GaussTable>,
    /// The pinhole image a distorted one samples, and where each pixel samples it.
    canvas: Vec<u16>,
    lens_maps: Vec<lens::LensMap>,
    /// Tests switch culling off to check the screen rectangles are conservative.
    no_cull: bool,
}

/// Camera-frame ray direction coefficients of a world vector `a`: a_c·d(u, v) as
/// [constant, per-u, per-v].
fn linear_coeffs(a: &Vector3<f64>, intr: &Intrinsics) -> [f64; 3] {
    [
        a.z - a.x * intr.cx / intr.fx - a.y * intr.cy / intr.fy,
        a.x / intr.fx,
        a.y / intr.fy,
    ]
}

/// Range of k = x/z over a sphere (centre (c, cz) in the x–z plane, radius r) seen from
/// the origin: the slopes of the two tangent planes through the camera's y axis.
fn tangent_slopes(c: f64, cz: f64, r: f64) -> Option<(f64, f64)> {
    let a = cz * cz - r * r;
    if cz <= r || a <= 1e-12 {
        return None;
    }
    let b = c * cz;
    let disc = (b * b - a * (c * c - r * r)).max(0.0);
    let s = disc.sqrt();
    Some(((b - s) / a, (b + s) / a))
}

fn pixel_range(lo: f64, hi: f64, n: u32) -> Option<(usize, usize)> {
    // One pixel of margin absorbs rounding at the silhouette.
    let lo = (lo - 1.0).floor().max(0.0);
    let hi = (hi + 1.0).ceil().min(n as f64 - 1.0);
    if hi < lo || !lo.is_finite() || !hi.is_finite() {
        return None;
    }
    Some((lo as usize, hi as usize))
}

impl Renderer {
    pub fn new() -> Self {
        Self::default()
    }

    fn prepare_plane(
        &mut self,
        idx: usize,
        plane: &Plane,
        scene: &Scene,
        cam_from_world: &Isometry3<f64>,
        cam_pos_world: &Point3<f64>,
        intr: &Intrinsics,
    ) {
        let n = cam_from_world.rotation * plane.normal.into_inner();
        let p0 = cam_from_world * plane.point;
        let ua = cam_from_world.rotation * plane.u_axis.into_inner();
        let va = cam_from_world.rotation * plane.v_axis.into_inner();
        // Two-sided: shade the face the camera sees.
        let side = if (cam_pos_world - plane.point).dot(&plane.normal) >= 0.0 {
            1.0
        } else {
            -1.0
        };
        let l = &scene.lighting;
        let shade = l.ambient + l.diffuse * (side * plane.normal.dot(&l.to_light)).max(0.0);
        // Validation bounds planes, stripes and patches so the palette fits u16 indices.
        let pal_offset = self.palette.len() as u16;
        self.palette.push(shade_fix(plane.color, shade));
        if let Some(s) = &plane.stripes {
            self.palette
                .extend(s.colors.iter().map(|&c| shade_fix(c, shade)));
        }
        self.palette
            .extend(plane.patches.iter().map(|p| shade_fix(p.color, shade)));
        self.planes.push(PlaneSetup {
            nd: linear_coeffs(&n, intr),
            num: n.dot(&p0.coords),
            ud: linear_coeffs(&ua, intr),
            u0: ua.dot(&p0.coords),
            vd: linear_coeffs(&va, intr),
            v0: va.dot(&p0.coords),
            half: plane.size.map(|s| [0.5 * s[0], 0.5 * s[1]]),
            plane: idx,
            pal_offset,
        });
    }

    fn prepare_prim(
        &mut self,
        prim: &Primitive,
        world_from_local: &Isometry3<f64>,
        scene: &Scene,
        cam_from_world: &Isometry3<f64>,
        intr: &Intrinsics,
        emissive: bool,
    ) {
        let cam_from_local = cam_from_world * world_from_local;
        let centre = cam_from_local.translation.vector;
        let r = prim.bounding_radius();
        if centre.z + r <= 0.0 {
            return;
        }
        let full = (0, intr.width as usize - 1, 0, intr.height as usize - 1);
        let (u_lo, u_hi, v_lo, v_hi) = if self.no_cull {
            full
        } else {
            let (u_lo, u_hi) = match tangent_slopes(centre.x, centre.z, r) {
                Some((a, b)) => {
                    match pixel_range(intr.cx + intr.fx * a, intr.cx + intr.fx * b, intr.width) {
                        Some(x) => x,
                        None => return,
                    }
                }
                None => (0, intr.width as usize - 1),
            };
            let (v_lo, v_hi) = match tangent_slopes(centre.y, centre.z, r) {
                Some((a, b)) => {
                    match pixel_range(intr.cy + intr.fy * a, intr.cy + intr.fy * b, intr.height) {
                        Some(x) => x,
                        None => return,
                    }
                }
                None => (0, intr.height as usize - 1),
            };
            (u_lo, u_hi, v_lo, v_hi)
        };
        let half = prim.size * 0.5;
        let inv_half = half.map(|h| 1.0 / h);
        let local_from_cam = cam_from_local.inverse();
        let rot: Matrix3<f64> = local_from_cam.rotation.to_rotation_matrix().into_inner();
        let to_unit = |v: Vector3<f64>| v.component_mul(&inv_half);
        // d(u, v) = (−cx/fx, −cy/fy, 1) + u·(1/fx, 0, 0) + v·(0, 1/fy, 0) in camera coords.
        let d0c = Vector3::new(-intr.cx / intr.fx, -intr.cy / intr.fy, 1.0);
        let duc = Vector3::new(1.0 / intr.fx, 0.0, 0.0);
        let dvc = Vector3::new(0.0, 1.0 / intr.fy, 0.0);
        let light_world = scene.lighting.to_light.into_inner();
        self.prims.push(PrimSetup {
            shape: prim.shape,
            o: to_unit(local_from_cam.translation.vector),
            d0: to_unit(rot * d0c),
            du: to_unit(rot * duc),
            dv: to_unit(rot * dvc),
            inv_half,
            light: world_from_local.rotation.inverse() * light_world,
            albedo: prim.color,
            // An emissive body (a marker LED) shows its colour whatever the light.
            ambient: if emissive {
                1.0
            } else {
                scene.lighting.ambient
            },
            diffuse: if emissive {
                0.0
            } else {
                scene.lighting.diffuse
            },
            u_lo,
            u_hi,
            v_lo,
            v_hi,
        });
    }

    /// Renders `scene` as seen by a camera at `world_from_camera` with intrinsics `intr`
    /// into `out` (RGB8, row `v` starting at byte `v·stride`). `world_from_tool` is the arm's
    /// TRUE tool pose; the scene's hand is drawn at `world_from_tool · tool_from_hand` (not
    /// drawn when `None`). `frame_seed` selects the noise: give each image its own (e.g.
    /// 2·frame + camera index). Rays pass through pixel centres at integer (u, v).
    #[allow(clippy::too_many_arguments)]
    pub fn render(
        &mut self,
        scene: &Scene,
        world_from_tool: Option<&Isometry3<f64>>,
        world_from_camera: &Isometry3<f64>,
        intr: &Intrinsics,
        frame_seed_value: u64,
        out: &mut [u8],
        stride: usize,
    ) -> Result<(), RenderError> {
        check_out(intr, out, stride)?;
        self.prepare(scene, world_from_tool, world_from_camera, intr);
        let noise = self.noise_table(scene);
        let w = intr.width as usize;
        let mut rng = SplitMix64::new(frame_seed(scene.noise.seed, frame_seed_value));
        for v in 0..intr.height as usize {
            self.shade_row(scene, v);
            let row_out = &mut out[v * stride..v * stride + 3 * w];
            let row = &self.row_rgb;
            match &noise {
                Some(table) => {
                    table.fill(&mut rng, &mut self.row_noise);
                    for ((dst, &c), &n) in row_out.iter_mut().zip(row).zip(&self.row_noise) {
                        *dst = ((c as i32 + n + 128) >> 8).clamp(0, 255) as u8;
                    }
                }
                None => {
                    for (dst, &c) in row_out.iter_mut().zip(row) {
                        *dst = ((c as u32 + 128) >> 8).min(255) as u8;
                    }
                }
            }
        }
        if let Some(t) = noise {
            self.noise = Some(t);
        }
        Ok(())
    }

    /// The noise table for `scene`'s noise (built when it changes), taken out of `self`
    /// for the frame (`render` puts it back).
    fn noise_table(&mut self, scene: &Scene) -> Option<GaussTable> {
        if scene.noise.std_dn <= 0.0 {
            return None;
        }
        match self.noise.take() {
            Some(t) if t.std_dn() == scene.noise.std_dn => Some(t),
            _ => Some(GaussTable::new(scene.noise.std_dn)),
        }
    }

    /// The frame's planes, palette and primitives, and the row buffers sized for `intr`.
    fn prepare(
        &mut self,
        scene: &Scene,
        world_from_tool: Option<&Isometry3<f64>>,
        world_from_camera: &Isometry3<f64>,
        intr: &Intrinsics,
    ) {
        let w = intr.width as usize;
        let cam_from_world = world_from_camera.inverse();
        let cam_pos = Point3::from(world_from_camera.translation.vector);
        self.planes.clear();
        self.palette.clear();
        self.palette.push(unshaded_fix(scene.background));
        for (i, p) in scene.planes.iter().enumerate() {
            self.prepare_plane(i, p, scene, &cam_from_world, &cam_pos, intr);
        }
        self.prims.clear();
        for o in &scene.objects {
            self.prepare_prim(
                &o.primitive,
                &o.world_from_object,
                scene,
                &cam_from_world,
                intr,
                false,
            );
        }
        if let (Some(hand), Some(tool)) = (&scene.hand, world_from_tool) {
            let pose = tool * hand.tool_from_hand;
            self.prepare_prim(&hand.primitive, &pose, scene, &cam_from_world, intr, false);
            for m in &hand.markers {
                let at = pose * Translation3::from(m.hand_from_marker);
                self.prepare_prim(&m.primitive, &at, scene, &cam_from_world, intr, true);
            }
        }
        self.row_rgb.resize(3 * w, 0);
        self.row_idx.resize(w, 0);
        self.row_w.resize(w, 0.0);
        self.row_noise.resize(3 * w, 0);
    }

    /// Row `v` of the prepared frame into `row_rgb` (fixed point, no noise).
    fn shade_row(&mut self, scene: &Scene, v: usize) {
        {
            let vf = v as f64;
            background_row(
                &self.planes,
                scene,
                vf,
                &mut self.row_idx,
                &mut self.row_w,
                &mut self.row_planes,
                &mut self.row_breaks,
            );
            for p in &self.prims {
                if v >= p.v_lo && v <= p.v_hi {
                    prim_row(p, vf, &mut self.row_rgb, &mut self.row_w, &mut self.row_idx);
                }
            }
            // Resolve palette indices so the output pass below is one straight loop.
            let palette = &self.palette;
            for (px, &i) in self.row_rgb.chunks_exact_mut(3).zip(&self.row_idx) {
                if i != OBJECT {
                    px.copy_from_slice(&palette[i as usize]);
                }
            }
        }
    }
}

/// `intr` renderable and `out` large enough for its image at `stride`.
fn check_out(intr: &Intrinsics, out: &[u8], stride: usize) -> Result<(), RenderError> {
    let valid = intr.fx.is_finite()
        && intr.fy.is_finite()
        && intr.fx > 0.0
        && intr.fy > 0.0
        && intr.cx.is_finite()
        && intr.cy.is_finite()
        && intr.width > 0
        && intr.height > 0;
    if !valid {
        return Err(RenderError::BadIntrinsics);
    }
    let w = intr.width as usize;
    let h = intr.height as usize;
    if stride < 3 * w {
        return Err(RenderError::StrideTooSmall { stride, min: 3 * w });
    }
    let needed = stride * (h - 1) + 3 * w;
    if out.len() < needed {
        return Err(RenderError::BufferTooSmall {
            needed,
            got: out.len(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests;
