//! Ray-cast renderer: analytic background planes per pixel, primitives only inside the
//! screen rectangle of their bounding sphere, Lambert shading, table-driven Gaussian noise.

use geometry::camera::Intrinsics;
use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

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

/// The output buffer or camera cannot be rendered into.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    #[error("row stride {stride} B is smaller than 3 × width = {min} B")]
    StrideTooSmall { stride: usize, min: usize },
    #[error("output buffer holds {got} B, the image needs {needed} B")]
    BufferTooSmall { needed: usize, got: usize },
    #[error("intrinsics must have finite fx, fy > 0 and a non-empty image")]
    BadIntrinsics,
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
            ambient: scene.lighting.ambient,
            diffuse: scene.lighting.diffuse,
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
            );
        }
        if let (Some(hand), Some(tool)) = (&scene.hand, world_from_tool) {
            let pose = tool * hand.tool_from_hand;
            self.prepare_prim(&hand.primitive, &pose, scene, &cam_from_world, intr);
        }
        if scene.noise.std_dn > 0.0
            && self
                .noise
                .as_ref()
                .is_none_or(|t| t.std_dn() != scene.noise.std_dn)
        {
            self.noise = Some(GaussTable::new(scene.noise.std_dn));
        }
        let noise = if scene.noise.std_dn > 0.0 {
            self.noise.as_ref()
        } else {
            None
        };
        self.row_rgb.resize(3 * w, 0);
        self.row_idx.resize(w, 0);
        self.row_w.resize(w, 0.0);
        self.row_noise.resize(3 * w, 0);
        let mut rng = SplitMix64::new(frame_seed(scene.noise.seed, frame_seed_value));

        for v in 0..h {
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
            let row_out = &mut out[v * stride..v * stride + 3 * w];
            match noise {
                Some(table) => {
                    table.fill(&mut rng, &mut self.row_noise);
                    for ((dst, &c), &n) in
                        row_out.iter_mut().zip(&self.row_rgb).zip(&self.row_noise)
                    {
                        *dst = ((c as i32 + n + 128) >> 8).clamp(0, 255) as u8;
                    }
                }
                None => {
                    for (dst, &c) in row_out.iter_mut().zip(&self.row_rgb) {
                        *dst = ((c as u32 + 128) >> 8).min(255) as u8;
                    }
                }
            }
        }
        Ok(())
    }
}

/// Integers u in `span` = [a, b) where α + β·u ≥ 0 (an interval, since the test is linear).
#[inline]
fn clip_ge(span: (i64, i64), alpha: f64, beta: f64) -> (i64, i64) {
    let (a, b) = span;
    if a >= b {
        return span;
    }
    if beta > 0.0 {
        let r = (-alpha / beta).clamp(a as f64, b as f64);
        (a.max(r.ceil() as i64), b)
    } else if beta < 0.0 {
        let r = (-alpha / beta).clamp(a as f64 - 1.0, b as f64);
        (a, b.min(r.floor() as i64 + 1))
    } else if alpha >= 0.0 {
        span
    } else {
        (a, a)
    }
}

/// One image row against one plane. Along a row the ray is d(u) = d₀ + u·d₁, so
/// N(u) = n·d(u), and the plane coordinates s = P(u)/N(u) with P linear in u: every region
/// bounded by lines in the plane (extent, patches, stripe edges) is an interval of u found
/// with one linear solve, and inverse depth N(u)/(n·p0) is linear too.
#[derive(Debug, Clone)]
struct RowLine {
    n0: f64,
    n1: f64,
    /// P for the u and v plane coordinates.
    pu: [f64; 2],
    pv: [f64; 2],
    /// sign(n·p0): multiplying by N·σ > 0 keeps inequalities' direction.
    sigma: f64,
}

impl RowLine {
    #[inline]
    fn coord(&self, p: &[f64; 2], u: f64) -> f64 {
        (p[0] + p[1] * u) / (self.n0 + self.n1 * u)
    }

    /// Part of `span` where the coordinate P/N ≤ c.
    #[inline]
    fn le(&self, span: (i64, i64), p: &[f64; 2], c: f64) -> (i64, i64) {
        let s = self.sigma;
        clip_ge(span, s * (c * self.n0 - p[0]), s * (c * self.n1 - p[1]))
    }

    /// Part of `span` where the coordinate P/N ≥ c.
    #[inline]
    fn ge(&self, span: (i64, i64), p: &[f64; 2], c: f64) -> (i64, i64) {
        let s = self.sigma;
        clip_ge(span, s * (p[0] - c * self.n0), s * (p[1] - c * self.n1))
    }

    fn rect(&self, span: (i64, i64), center: [f64; 2], half: [f64; 2]) -> (i64, i64) {
        let span = self.ge(span, &self.pu, center[0] - half[0]);
        let span = self.le(span, &self.pu, center[0] + half[0]);
        let span = self.ge(span, &self.pv, center[1] - half[1]);
        self.le(span, &self.pv, center[1] + half[1])
    }
}

fn stripe_index(stripes: &crate::model::Stripes, c: f64) -> u16 {
    let k = (c / stripes.width).floor() as i64;
    1 + k.rem_euclid(stripes.colors.len() as i64) as u16
}

#[inline]
fn fill_span(idx: &mut [u16], span: (i64, i64), value: u16) {
    let (a, b) = (span.0.max(0) as usize, span.1.max(0) as usize);
    if a < b {
        idx[a..b].fill(value);
    }
}

/// A plane's part of one row: where it is hit and how its inverse depth runs.
#[derive(Debug, Clone)]
struct RowPlane {
    span: (i64, i64),
    /// Inverse depth 1/z = w0 + w1·u.
    w0: f64,
    w1: f64,
    line: RowLine,
    plane: usize,
}

/// Palette indices of `seg`, which `ps` owns: base or stripes, then patches on top.
fn paint(ps: &PlaneSetup, plane: &Plane, line: &RowLine, seg: (i64, i64), idx: &mut [u16]) {
    let (a, b) = seg;
    let base = ps.pal_offset;
    match &plane.stripes {
        None => fill_span(idx, seg, base),
        Some(st) => {
            let p = match st.along {
                crate::model::StripeAxis::U => line.pu,
                crate::model::StripeAxis::V => line.pv,
            };
            let ca = line.coord(&p, a as f64);
            let cb = line.coord(&p, (b - 1) as f64);
            let k_lo = (ca.min(cb) / st.width).floor();
            let k_hi = (ca.max(cb) / st.width).floor();
            let crossings = k_hi - k_lo;
            if !(crossings.is_finite() && crossings <= (b - a) as f64) {
                // Finer than the pixels: colour each pixel on its own.
                for u in a..b {
                    let k = stripe_index(st, line.coord(&p, u as f64));
                    fill_span(idx, (u, u + 1), base + k);
                }
            } else {
                let increasing = cb >= ca;
                let mut start = a;
                let mut m = 1.0;
                while start < b {
                    let end = if m <= crossings {
                        let c = st.width * if increasing { k_lo + m } else { k_hi - m + 1.0 };
                        // Solve P(u) = c·N(u) for the stripe edge.
                        let denom = p[1] - c * line.n1;
                        let root = if denom != 0.0 {
                            (c * line.n0 - p[0]) / denom
                        } else {
                            b as f64
                        };
                        (root.ceil().clamp(start as f64, b as f64)) as i64
                    } else {
                        b
                    };
                    if end > start {
                        // The middle pixel decides, so edge rounding cannot recolour a span.
                        let mid = ((start + end - 1) / 2) as f64;
                        fill_span(
                            idx,
                            (start, end),
                            base + stripe_index(st, line.coord(&p, mid)),
                        );
                    }
                    start = end;
                    m += 1.0;
                }
            }
        }
    }
    let n_stripes = plane.stripes.as_ref().map_or(0, |s| s.colors.len()) as u16;
    for (j, patch) in plane.patches.iter().enumerate() {
        let half = [0.5 * patch.size[0], 0.5 * patch.size[1]];
        let sub = line.rect(seg, patch.center, half);
        fill_span(idx, sub, base + 1 + n_stripes + j as u16);
    }
}

/// Background of one row: palette indices and inverse depth. Visibility between planes is
/// resolved analytically: inverse depths are linear in u, so the nearest plane can only
/// change at span ends and pairwise crossings.
fn background_row(
    planes: &[PlaneSetup],
    scene: &Scene,
    v: f64,
    idx: &mut [u16],
    inv_depth: &mut [f32],
    rows: &mut Vec<RowPlane>,
    breaks: &mut Vec<i64>,
) {
    idx.fill(0);
    inv_depth.fill(0.0);
    let width = idx.len() as i64;
    rows.clear();
    for (pi, ps) in planes.iter().enumerate() {
        let num = ps.num;
        if num == 0.0 {
            // The camera lies in the plane and sees it edge-on.
            continue;
        }
        let n0 = ps.nd[0] + ps.nd[2] * v;
        let n1 = ps.nd[1];
        let ud0 = ps.ud[0] + ps.ud[2] * v;
        let vd0 = ps.vd[0] + ps.vd[2] * v;
        let line = RowLine {
            n0,
            n1,
            pu: [num * ud0 - ps.u0 * n0, num * ps.ud[1] - ps.u0 * n1],
            pv: [num * vd0 - ps.v0 * n0, num * ps.vd[1] - ps.v0 * n1],
            sigma: num.signum(),
        };
        // In front of the camera: t = num/N > 0.
        let mut span = clip_ge((0, width), line.sigma * n0, line.sigma * n1);
        if let Some(half) = ps.half {
            span = line.rect(span, [0.0, 0.0], half);
        }
        if span.0 < span.1 {
            rows.push(RowPlane {
                span,
                w0: n0 / num,
                w1: n1 / num,
                line,
                plane: pi,
            });
        }
    }
    if rows.is_empty() {
        return;
    }
    breaks.clear();
    breaks.push(0);
    breaks.push(width);
    for (i, r) in rows.iter().enumerate() {
        breaks.push(r.span.0);
        breaks.push(r.span.1);
        for q in &rows[i + 1..] {
            let dw = r.w1 - q.w1;
            if dw != 0.0 {
                let x = (q.w0 - r.w0) / dw;
                if x > 0.0 && x < width as f64 {
                    breaks.push(x.ceil() as i64);
                }
            }
        }
    }
    breaks.sort_unstable();
    breaks.dedup();
    for pair in breaks.windows(2) {
        let (s, e) = (pair[0], pair[1]);
        if s >= e {
            continue;
        }
        let mid = ((s + e - 1) / 2) as f64;
        let mut best: Option<&RowPlane> = None;
        let mut best_w = 0.0;
        for r in rows.iter() {
            let w = r.w0 + r.w1 * mid;
            if r.span.0 <= s && e <= r.span.1 && w > best_w {
                best_w = w;
                best = Some(r);
            }
        }
        let Some(r) = best else { continue };
        let ps = &planes[r.plane];
        paint(ps, &scene.planes[ps.plane], &r.line, (s, e), idx);
        let (w0, w1) = (r.w0 as f32, r.w1 as f32);
        for (u, z) in inv_depth[s as usize..e as usize].iter_mut().enumerate() {
            *z = w0 + w1 * (u as i64 + s) as f32;
        }
    }
}

/// Entry distance and unit-space normal of the ray o + t·d into the unit shape.
#[inline]
fn intersect(shape: Shape, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
    match shape {
        Shape::Ellipsoid => {
            let a = d.dot(d);
            let b = o.dot(d);
            let c = o.dot(o) - 1.0;
            let disc = b * b - a * c;
            if disc < 0.0 {
                return None;
            }
            let t = (-b - disc.sqrt()) / a;
            (t > 0.0).then(|| (t, o + d * t))
        }
        Shape::Box => {
            let mut t_in = f64::NEG_INFINITY;
            let mut t_out = f64::INFINITY;
            let mut axis = 0;
            for i in 0..3 {
                let inv = 1.0 / d[i];
                let t1 = (-1.0 - o[i]) * inv;
                let t2 = (1.0 - o[i]) * inv;
                let (lo, hi) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                if lo > t_in {
                    t_in = lo;
                    axis = i;
                }
                t_out = t_out.min(hi);
            }
            if !(t_in < t_out && t_in > 0.0) {
                return None;
            }
            let mut n = Vector3::zeros();
            n[axis] = -d[axis].signum();
            Some((t_in, n))
        }
        Shape::Cylinder => {
            let a = d.x * d.x + d.y * d.y;
            let b = o.x * d.x + o.y * d.y;
            let c = o.x * o.x + o.y * o.y - 1.0;
            let (s_in, s_out) = if a > 1e-18 {
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                ((-b - s) / a, (-b + s) / a)
            } else if c <= 0.0 {
                (f64::NEG_INFINITY, f64::INFINITY)
            } else {
                return None;
            };
            let inv = 1.0 / d.z;
            let t1 = (-1.0 - o.z) * inv;
            let t2 = (1.0 - o.z) * inv;
            let (z_in, z_out) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
            let t_in = s_in.max(z_in);
            let t_out = s_out.min(z_out);
            if !(t_in < t_out && t_in > 0.0) {
                return None;
            }
            let n = if s_in >= z_in {
                let p = o + d * t_in;
                Vector3::new(p.x, p.y, 0.0)
            } else {
                Vector3::new(0.0, 0.0, -d.z.signum())
            };
            Some((t_in, n))
        }
    }
}

fn prim_row(p: &PrimSetup, v: f64, rgb: &mut [u16], inv_depth: &mut [f32], idx: &mut [u16]) {
    let row = p.d0 + p.dv * v;
    for u in p.u_lo..=p.u_hi {
        let d = row + p.du * (u as f64);
        let Some((t, n_unit)) = intersect(p.shape, &p.o, &d) else {
            continue;
        };
        let w = (1.0 / t) as f32;
        if w <= inv_depth[u] {
            continue;
        }
        inv_depth[u] = w;
        idx[u] = OBJECT;
        // Unit-space normal → local normal: scale by 1/half size (inverse transpose).
        let n = n_unit.component_mul(&p.inv_half);
        let cos = n.dot(&p.light) / n.norm();
        let c = shade_fix(p.albedo, p.ambient + p.diffuse * cos.max(0.0));
        rgb[3 * u..3 * u + 3].copy_from_slice(&c);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Lighting, Noise, Object, Role};
    use crate::{look_at_angles, look_pose};
    use nalgebra::{Translation3, Unit, UnitQuaternion};

    fn intr() -> Intrinsics {
        // Off-centre principal point so a half-pixel convention slip cannot hide.
        Intrinsics {
            fx: 600.0,
            fy: 590.0,
            cx: 320.3,
            cy: 241.7,
            width: 640,
            height: 480,
        }
    }

    fn flat_scene(objects: Vec<Object>) -> Scene {
        Scene {
            background: [0, 0, 0],
            lighting: Lighting {
                to_light: Vector3::z_axis(),
                diffuse: 0.0,
                ambient: 1.0,
            },
            noise: Noise {
                std_dn: 0.0,
                seed: 0,
            },
            planes: Vec::new(),
            objects,
            hand: None,
        }
    }

    fn object(shape: Shape, size: [f64; 3], pose: Isometry3<f64>, color: Rgb) -> Object {
        Object {
            name: String::new(),
            role: Role::Clutter,
            primitive: Primitive {
                shape,
                size: Vector3::from(size),
                color,
            },
            world_from_object: pose,
        }
    }

    fn render(r: &mut Renderer, scene: &Scene, cam: &Isometry3<f64>, k: &Intrinsics) -> Vec<u8> {
        let stride = 3 * k.width as usize + 5;
        let mut buf = vec![0u8; stride * k.height as usize];
        r.render(scene, None, cam, k, 7, &mut buf, stride)
            .expect("renders");
        // Repack without the stride padding.
        let w = 3 * k.width as usize;
        buf.chunks(stride)
            .flat_map(|row| row[..w].to_vec())
            .collect()
    }

    fn mask(img: &[u8], color: Rgb) -> Vec<(usize, usize)> {
        img.chunks_exact(3)
            .enumerate()
            .filter(|(_, px)| **px == color)
            .map(|(i, _)| (i % 640, i / 640))
            .collect()
    }

    #[test]
    fn sphere_centroids_match_projection_from_several_head_poses() {
        let colors: [Rgb; 5] = [
            [255, 0, 0],
            [0, 255, 0],
            [0, 0, 255],
            [255, 255, 0],
            [0, 255, 255],
        ];
        let centres = [
            Point3::new(-0.05, 1.3, -0.33),
            Point3::new(0.25, 1.2, -0.2),
            Point3::new(-0.3, 1.5, -0.1),
            Point3::new(0.1, 1.0, -0.45),
            Point3::new(-0.15, 1.1, 0.05),
        ];
        let objects = centres
            .iter()
            .zip(colors)
            .map(|(c, col)| {
                object(
                    Shape::Ellipsoid,
                    [0.03; 3],
                    Isometry3::translation(c.x, c.y, c.z),
                    col,
                )
            })
            .collect();
        let scene = flat_scene(objects);
        let k = intr();
        let mut r = Renderer::new();
        let mut checked = 0;
        for (pos, pan, tilt) in [
            (Point3::new(-0.1, 0.0, 0.0), 0.0, 0.0),
            (Point3::new(0.1, 0.0, 0.0), -0.05, -0.15),
            (Point3::new(-0.1, 0.0, 0.0), 0.12, -0.25),
            (Point3::new(0.1, 0.02, -0.01), -0.2, 0.08),
            (Point3::new(0.0, -0.1, 0.1), 0.07, -0.3),
        ] {
            let cam = look_pose(pos, pan, tilt);
            let img = render(&mut r, &scene, &cam, &k);
            let cam_from_world = cam.inverse();
            for (c, col) in centres.iter().zip(colors) {
                let Some(expected) = k.project(&(cam_from_world * c)) else {
                    continue;
                };
                if expected.x < 20.0
                    || expected.x > 620.0
                    || expected.y < 20.0
                    || expected.y > 460.0
                {
                    continue;
                }
                let m = mask(&img, col);
                assert!(m.len() > 100, "sphere too small: {}", m.len());
                let n = m.len() as f64;
                let cu = m.iter().map(|p| p.0 as f64).sum::<f64>() / n;
                let cv = m.iter().map(|p| p.1 as f64).sum::<f64>() / n;
                let err = ((cu - expected.x).powi(2) + (cv - expected.y).powi(2)).sqrt();
                // Spec is 0.5 px; 0.2 px also catches a half-pixel convention error.
                assert!(err < 0.2, "centroid ({cu}, {cv}) vs {expected}: {err}");
                checked += 1;
            }
        }
        assert!(checked >= 20, "only {checked} spheres in view");
    }

    /// The same check through the project's head model (the chain the reconstructor
    /// uses): both cameras of the pan/tilt head at several joint settings.
    #[test]
    fn sphere_centroids_match_head_model_projection_at_several_pan_tilt() {
        use geometry::{CameraId, HeadModel};
        let centres = [
            Point3::new(-0.05, 1.3, -0.33),
            Point3::new(0.2, 1.2, -0.2),
            Point3::new(-0.25, 1.5, -0.1),
        ];
        let colors: [Rgb; 3] = [[255, 0, 0], [0, 255, 0], [0, 0, 255]];
        let objects = centres
            .iter()
            .zip(colors)
            .map(|(c, col)| {
                object(
                    Shape::Ellipsoid,
                    [0.03; 3],
                    Isometry3::translation(c.x, c.y, c.z),
                    col,
                )
            })
            .collect();
        let scene = flat_scene(objects);
        let head = HeadModel::ptu_default();
        let mut r = Renderer::new();
        let mut checked = 0;
        for deg in [
            [0.0, -10.0, 0.0, -10.0],
            [5.0, -15.0, -5.0, -14.0],
            [-8.0, -5.0, 3.0, -20.0],
            [10.0, -12.0, 12.0, -12.0],
        ] {
            let joints: Vec<f64> = deg.iter().map(|d: &f64| d.to_radians()).collect();
            for cam in CameraId::BOTH {
                let view = head.view(cam, &joints).expect("valid joints");
                let k = view.intrinsics;
                let img = render(&mut r, &scene, &view.world_from_camera, &k);
                let cam_from_world = view.world_from_camera.inverse();
                for (c, col) in centres.iter().zip(colors) {
                    let Some(expected) = k.project(&(cam_from_world * c)) else {
                        continue;
                    };
                    if expected.x < 20.0
                        || expected.x > 620.0
                        || expected.y < 20.0
                        || expected.y > 460.0
                    {
                        continue;
                    }
                    let m = mask(&img, col);
                    let n = m.len() as f64;
                    assert!(n > 100.0, "sphere too small: {n}");
                    let cu = m.iter().map(|p| p.0 as f64).sum::<f64>() / n;
                    let cv = m.iter().map(|p| p.1 as f64).sum::<f64>() / n;
                    let err = ((cu - expected.x).powi(2) + (cv - expected.y).powi(2)).sqrt();
                    assert!(
                        err < 0.5,
                        "{cam:?} {deg:?}: centroid ({cu}, {cv}) vs {expected}: {err}"
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked >= 16, "only {checked} spheres in view");
    }

    #[test]
    fn box_seen_head_on_has_expected_extent() {
        // Front face at y = 0.95, x ∈ [−0.08, 0.12], z ∈ [−0.04, 0.06]; it straddles the
        // optical axis so no side face is visible from the origin.
        let b = object(
            Shape::Box,
            [0.2, 0.1, 0.1],
            Isometry3::translation(0.02, 1.0, 0.01),
            [200, 10, 10],
        );
        let scene = flat_scene(vec![b]);
        let k = intr();
        let img = render(
            &mut Renderer::new(),
            &scene,
            &look_pose(Point3::origin(), 0.0, 0.0),
            &k,
        );
        let m = mask(&img, [200, 10, 10]);
        let z = 0.95;
        let (u0, u1) = (k.cx + k.fx * -0.08 / z, k.cx + k.fx * 0.12 / z);
        // Image y = −world z.
        let (v0, v1) = (k.cy + k.fy * -0.06 / z, k.cy + k.fy * 0.04 / z);
        let (eu0, eu1) = (u0.ceil() as usize, u1.floor() as usize);
        let (ev0, ev1) = (v0.ceil() as usize, v1.floor() as usize);
        assert_eq!(m.iter().map(|p| p.0).min(), Some(eu0));
        assert_eq!(m.iter().map(|p| p.0).max(), Some(eu1));
        assert_eq!(m.iter().map(|p| p.1).min(), Some(ev0));
        assert_eq!(m.iter().map(|p| p.1).max(), Some(ev1));
        assert_eq!(
            m.len(),
            (eu1 - eu0 + 1) * (ev1 - ev0 + 1),
            "face fully filled"
        );
    }

    #[test]
    fn lambert_shading_darkens_toward_grazing() {
        let k = intr();
        let cam = look_pose(Point3::origin(), 0.0, 0.0);
        let mut r = Renderer::new();
        let mut last = 256.0;
        for deg in [0.0, 30.0, 60.0, 80.0_f64] {
            // Thin plate facing the head, turned about the vertical by `deg`.
            let pose = Isometry3::from_parts(
                Translation3::new(0.0, 1.0, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, deg.to_radians()),
            );
            let mut scene = flat_scene(vec![object(
                Shape::Box,
                [0.2, 0.02, 0.2],
                pose,
                [200, 200, 200],
            )]);
            // Light from the head: the face normal makes `deg` with it.
            scene.lighting = Lighting {
                to_light: -Vector3::y_axis(),
                diffuse: 0.8,
                ambient: 0.2,
            };
            let img = render(&mut r, &scene, &cam, &k);
            let centre = (k.cy.round() as usize * 640 + k.cx.round() as usize) * 3;
            let got = img[centre] as f64;
            let want = 200.0 * (0.2 + 0.8 * deg.to_radians().cos());
            assert!((got - want).abs() <= 0.5 + 1e-9, "{deg}°: {got} vs {want}");
            assert!(got < last);
            last = got;
        }
    }

    #[test]
    fn plane_shading_follows_lambert_and_occlusion_holds() {
        let k = intr();
        let cam = look_pose(Point3::origin(), 0.0, -0.3);
        let mut scene = flat_scene(vec![object(
            Shape::Ellipsoid,
            [0.1; 3],
            Isometry3::translation(0.0, 1.2, -0.3),
            [10, 200, 10],
        )]);
        let to_light = Unit::new_normalize(Vector3::new(0.3, -0.5, 1.0));
        scene.lighting = Lighting {
            to_light,
            diffuse: 0.6,
            ambient: 0.3,
        };
        scene.planes.push(Plane {
            name: "table".into(),
            point: Point3::new(0.0, 1.2, -0.35),
            normal: Vector3::z_axis(),
            u_axis: Vector3::x_axis(),
            v_axis: Vector3::y_axis(),
            size: None,
            color: [100, 150, 200],
            stripes: None,
            patches: Vec::new(),
        });
        let img = render(&mut Renderer::new(), &scene, &cam, &k);
        let shade = 0.3 + 0.6 * to_light.z;
        let want = [100.0 * shade, 150.0 * shade, 200.0 * shade].map(|x: f64| x.round() as u8);
        // Bottom-left corner: table, no object.
        let px = &img[(470 * 640 + 10) * 3..(470 * 640 + 10) * 3 + 3];
        assert_eq!(px, want);
        // The sphere (above the table) covers the table where it projects.
        let c = k
            .project(&(cam.inverse() * Point3::new(0.0, 1.2, -0.3)))
            .expect("in front");
        let i = (c.y.round() as usize * 640 + c.x.round() as usize) * 3;
        assert!(img[i + 1] > 100 && img[i] < 40, "{:?}", &img[i..i + 3]);
    }

    /// Straightforward per-pixel ray–plane reference for the span-based background.
    fn reference_background(scene: &Scene, cam: &Isometry3<f64>, k: &Intrinsics) -> Vec<u8> {
        let mut img = vec![0u8; 3 * (k.width * k.height) as usize];
        let origin = Point3::from(cam.translation.vector);
        for v in 0..k.height as usize {
            for u in 0..k.width as usize {
                let dc = Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
                let d = cam.rotation * dc;
                let mut best = f64::INFINITY;
                let mut color = unshaded_fix(scene.background);
                for p in &scene.planes {
                    let t = p.normal.dot(&(p.point - origin)) / p.normal.dot(&d);
                    if !(t > 0.0 && t < best) {
                        continue;
                    }
                    let x = origin + d * t - p.point;
                    let (su, sv) = (x.dot(&p.u_axis), x.dot(&p.v_axis));
                    if let Some([a, b]) = p.size
                        && (su.abs() > 0.5 * a || sv.abs() > 0.5 * b)
                    {
                        continue;
                    }
                    best = t;
                    let side = if (origin - p.point).dot(&p.normal) >= 0.0 {
                        1.0
                    } else {
                        -1.0
                    };
                    let l = &scene.lighting;
                    let shade = l.ambient + l.diffuse * (side * p.normal.dot(&l.to_light)).max(0.0);
                    color = shade_fix(p.color_at(su, sv), shade);
                }
                for c in 0..3 {
                    img[3 * (v * k.width as usize + u) + c] = ((color[c] as u32 + 128) >> 8) as u8;
                }
            }
        }
        img
    }

    #[test]
    fn span_background_matches_per_pixel_reference() {
        let mut rng = SplitMix64::new(5);
        let k = intr();
        let mut r = Renderer::new();
        let mut total = 0usize;
        let mut wrong = 0usize;
        for trial in 0..12 {
            let mut scene = flat_scene(Vec::new());
            scene.background = [3, 4, 5];
            scene.lighting = Lighting {
                to_light: Unit::new_normalize(Vector3::new(0.3, -0.5, 1.0)),
                diffuse: 0.6,
                ambient: 0.4,
            };
            for j in 0..3 {
                let normal = Unit::new_normalize(Vector3::new(
                    rng.next_f64() - 0.5,
                    -rng.next_f64(),
                    rng.next_f64() - 0.5,
                ));
                let guess = Vector3::new(1.0, 0.3, 0.2);
                let u_axis = Unit::new_normalize(guess - normal.into_inner() * guess.dot(&normal));
                let v_axis = Unit::new_normalize(normal.cross(&u_axis));
                let stripes = (trial % 2 == 0).then(|| crate::model::Stripes {
                    along: if j % 2 == 0 {
                        crate::model::StripeAxis::U
                    } else {
                        crate::model::StripeAxis::V
                    },
                    width: 0.03 + 0.2 * rng.next_f64(),
                    colors: vec![[200, 10, 10], [10, 200, 10], [10, 10, 200]],
                });
                let patches = (0..3)
                    .map(|q| crate::model::Patch {
                        center: [rng.next_f64() - 0.5, rng.next_f64() - 0.5],
                        size: [0.05 + 0.3 * rng.next_f64(), 0.05 + 0.3 * rng.next_f64()],
                        color: [(60 * q + 20) as u8, 250, (90 * j) as u8],
                    })
                    .collect();
                scene.planes.push(Plane {
                    name: String::new(),
                    point: Point3::new(
                        rng.next_f64() - 0.5,
                        1.0 + 2.0 * rng.next_f64(),
                        rng.next_f64() - 0.5,
                    ),
                    normal,
                    u_axis,
                    v_axis,
                    size: (j != 2).then(|| [0.3 + rng.next_f64(), 0.3 + rng.next_f64()]),
                    color: [120, 120, (40 * j) as u8],
                    stripes,
                    patches,
                });
            }
            let cam = look_pose(
                Point3::new(0.1, 0.0, 0.0),
                0.3 * (rng.next_f64() - 0.5),
                0.3 * (rng.next_f64() - 0.5),
            );
            let got = render(&mut r, &scene, &cam, &k);
            let want = reference_background(&scene, &cam, &k);
            total += got.len() / 3;
            wrong += got
                .chunks_exact(3)
                .zip(want.chunks_exact(3))
                .filter(|(a, b)| a != b)
                .count();
            let distinct: std::collections::HashSet<_> = got.chunks_exact(3).collect();
            assert!(
                distinct.len() >= 4,
                "trial {trial}: too plain to test anything"
            );
        }
        // Only exact boundary ties may differ.
        assert!(
            (wrong as f64) < 1e-4 * total as f64,
            "{wrong} of {total} pixels differ"
        );
    }

    #[test]
    fn culling_rectangles_are_conservative() {
        let mut rng = SplitMix64::new(42);
        let mut objects = Vec::new();
        for i in 0..24 {
            let shape = [Shape::Box, Shape::Cylinder, Shape::Ellipsoid][i % 3];
            let size = [
                0.02 + 0.15 * rng.next_f64(),
                0.02 + 0.1 * rng.next_f64(),
                0.02 + 0.2 * rng.next_f64(),
            ];
            let pose = Isometry3::from_parts(
                Translation3::new(
                    rng.next_f64() - 0.5,
                    0.6 + rng.next_f64(),
                    0.6 * rng.next_f64() - 0.4,
                ),
                UnitQuaternion::from_euler_angles(
                    6.0 * rng.next_f64(),
                    6.0 * rng.next_f64(),
                    6.0 * rng.next_f64(),
                ),
            );
            let color = [(40 + 8 * i) as u8, (250 - 9 * i) as u8, (17 * i) as u8];
            objects.push(object(shape, size, pose, color));
        }
        let mut scene = flat_scene(objects);
        scene.lighting = Lighting {
            to_light: Unit::new_normalize(Vector3::new(0.3, -0.5, 1.0)),
            diffuse: 0.7,
            ambient: 0.3,
        };
        let k = intr();
        let cam = look_pose(Point3::new(0.1, 0.0, 0.0), -0.05, -0.2);
        let culled = render(&mut Renderer::new(), &scene, &cam, &k);
        let mut brute = Renderer::new();
        brute.no_cull = true;
        let full = render(&mut brute, &scene, &cam, &k);
        let non_background = full.chunks_exact(3).filter(|p| **p != [0, 0, 0]).count();
        assert!(
            non_background > 5_000,
            "objects must be visible: {non_background}"
        );
        assert!(culled == full, "culling changed the image");
    }

    #[test]
    fn noise_has_the_configured_std_and_follows_the_seed() {
        let k = intr();
        let mut scene = flat_scene(Vec::new());
        scene.noise = Noise {
            std_dn: 3.0,
            seed: 9,
        };
        scene.planes.push(Plane {
            name: "wall".into(),
            point: Point3::new(0.0, 2.0, 0.0),
            normal: -Vector3::y_axis(),
            u_axis: Vector3::x_axis(),
            v_axis: Vector3::z_axis(),
            size: None,
            color: [128, 100, 160],
            stripes: None,
            patches: Vec::new(),
        });
        let cam = look_pose(Point3::origin(), 0.0, 0.0);
        let mut r = Renderer::new();
        let img = render(&mut r, &scene, &cam, &k);
        for (ch, base) in [128.0, 100.0, 160.0].iter().enumerate() {
            let vals: Vec<f64> = img.iter().skip(ch).step_by(3).map(|&x| x as f64).collect();
            let n = vals.len() as f64;
            let mean = vals.iter().sum::<f64>() / n;
            let std = (vals.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
            // Final rounding to integers adds 1/12 DN² of variance.
            let want = (9.0_f64 + 1.0 / 12.0).sqrt();
            assert!((mean - base).abs() < 0.05, "channel {ch}: mean {mean}");
            assert!(
                (std - want).abs() < 0.03,
                "channel {ch}: std {std} vs {want}"
            );
        }
        // Channels are independent.
        let r_ch: Vec<f64> = img.iter().step_by(3).map(|&x| x as f64 - 128.0).collect();
        let g_ch: Vec<f64> = img
            .iter()
            .skip(1)
            .step_by(3)
            .map(|&x| x as f64 - 100.0)
            .collect();
        let corr =
            r_ch.iter().zip(&g_ch).map(|(a, b)| a * b).sum::<f64>() / (r_ch.len() as f64 * 9.0);
        assert!(corr.abs() < 0.01, "{corr}");
        let again = render(&mut r, &scene, &cam, &k);
        assert!(img == again, "same frame seed, same image");
        let stride = 3 * 640;
        let mut other = vec![0u8; stride * 480];
        r.render(&scene, None, &cam, &k, 8, &mut other, stride)
            .expect("renders");
        assert!(img != other, "another frame seed, other noise");
    }

    #[test]
    fn hand_follows_the_tool_pose() {
        let text = include_str!("../../../config/scenes/default.toml");
        let scene = Scene::from_toml_str(text, "default.toml").expect("valid");
        let hand = scene.hand.as_ref().expect("hand").primitive.color;
        let k = intr();
        let target = scene.target_truth().expect("target").centre;
        let eye = Point3::new(-0.1, 0.0, 0.0);
        let (pan, tilt) = look_at_angles(&eye, &target);
        let cam = look_pose(eye, pan, tilt);
        let tool = Isometry3::from_parts(
            Translation3::new(0.12, 1.24, -0.15),
            UnitQuaternion::rotation_between(&Vector3::z(), &Vector3::new(-1.0, 0.3, -0.6))
                .expect("ok"),
        );
        let stride = 3 * 640;
        let mut with = vec![0u8; stride * 480];
        let mut without = vec![0u8; stride * 480];
        let mut r = Renderer::new();
        r.render(&scene, Some(&tool), &cam, &k, 1, &mut with, stride)
            .expect("renders");
        r.render(&scene, None, &cam, &k, 1, &mut without, stride)
            .expect("renders");
        // Blue-dominant pixels appear only with the hand; their centroid is near the
        // projection of the hand centre (noise on, shading on: a loose check).
        let blue = |img: &[u8]| -> Vec<(f64, f64)> {
            img.chunks_exact(3)
                .enumerate()
                .filter(|(_, p)| {
                    p[2] as i32 > p[0] as i32 + 80 && p[2] as i32 > p[1] as i32 + 40 && p[2] > 90
                })
                .map(|(i, _)| ((i % 640) as f64, (i / 640) as f64))
                .collect()
        };
        let truth = scene.hand_truth(&tool).expect("hand");
        let p = k.project(&(cam.inverse() * truth.centre)).expect("visible");
        // ±45 px covers the 14 cm hand here; the scene's blue wall poster, its only other
        // blue-dominant surface, comes within 60 px of the hand in this view.
        let near = |v: Vec<(f64, f64)>| -> Vec<(f64, f64)> {
            v.into_iter()
                .filter(|q| (q.0 - p.x).abs() < 45.0 && (q.1 - p.y).abs() < 45.0)
                .collect()
        };
        let hand_px = near(blue(&with));
        assert!(hand_px.len() > 300, "{}", hand_px.len());
        assert!(
            near(blue(&without)).is_empty(),
            "blue around the hand without the hand"
        );
        let n = hand_px.len() as f64;
        let cu = hand_px.iter().map(|q| q.0).sum::<f64>() / n;
        let cv = hand_px.iter().map(|q| q.1).sum::<f64>() / n;
        assert!(
            (cu - p.x).abs() < 3.0 && (cv - p.y).abs() < 3.0,
            "({cu}, {cv}) vs {p}"
        );
        assert_eq!(hand, [30, 90, 230]);
    }

    #[test]
    fn rejects_bad_buffers() {
        let scene = flat_scene(Vec::new());
        let k = intr();
        let cam = look_pose(Point3::origin(), 0.0, 0.0);
        let mut r = Renderer::new();
        let mut small = vec![0u8; 100];
        assert!(matches!(
            r.render(&scene, None, &cam, &k, 0, &mut small, 1920),
            Err(RenderError::BufferTooSmall { .. })
        ));
        assert!(matches!(
            r.render(&scene, None, &cam, &k, 0, &mut small, 100),
            Err(RenderError::StrideTooSmall { .. })
        ));
        let bad = Intrinsics { fx: 0.0, ..k };
        let mut buf = vec![0u8; 1920 * 480];
        assert_eq!(
            r.render(&scene, None, &cam, &bad, 0, &mut buf, 1920),
            Err(RenderError::BadIntrinsics)
        );
        // Exactly stride·(h−1) + 3w bytes is enough.
        let mut exact = vec![0u8; 2000 * 479 + 1920];
        assert!(
            r.render(&scene, None, &cam, &k, 0, &mut exact, 2000)
                .is_ok()
        );
    }
}
