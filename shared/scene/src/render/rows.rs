//! One image row: the spans of the planes and stripes behind the objects, and the primitives' pixels, in fixed point.

use super::*;

/// Integers u in `span` = [a, b) where α + β·u ≥ 0 (an interval, since the test is linear).
#[inline]
pub(super) fn clip_ge(span: (i64, i64), alpha: f64, beta: f64) -> (i64, i64) {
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
pub(super) struct RowLine {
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

pub(super) fn stripe_index(stripes: &crate::model::Stripes, c: f64) -> u16 {
    let k = (c / stripes.width).floor() as i64;
    1 + k.rem_euclid(stripes.colors.len() as i64) as u16
}

#[inline]
pub(super) fn fill_span(idx: &mut [u16], span: (i64, i64), value: u16) {
    let (a, b) = (span.0.max(0) as usize, span.1.max(0) as usize);
    if a < b {
        idx[a..b].fill(value);
    }
}

/// A plane's part of one row: where it is hit and how its inverse depth runs.
#[derive(Debug, Clone)]
pub(super) struct RowPlane {
    span: (i64, i64),
    /// Inverse depth 1/z = w0 + w1·u.
    w0: f64,
    w1: f64,
    line: RowLine,
    plane: usize,
}

/// Palette indices of `seg`, which `ps` owns: base or stripes, then patches on top.
pub(super) fn paint(
    ps: &PlaneSetup,
    plane: &Plane,
    line: &RowLine,
    seg: (i64, i64),
    idx: &mut [u16],
) {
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
pub(super) fn background_row(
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
pub(super) fn intersect(
    shape: Shape,
    o: &Vector3<f64>,
    d: &Vector3<f64>,
) -> Option<(f64, Vector3<f64>)> {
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

pub(super) fn prim_row(
    p: &PrimSetup,
    v: f64,
    rgb: &mut [u16],
    inv_depth: &mut [f32],
    idx: &mut [u16],
) {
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
