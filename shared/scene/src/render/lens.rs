//! A lens's radial distortion on the rendered image: the pinhole image is rendered on a
//! canvas large enough for every ray the lens takes in, and each output pixel samples it
//! (bilinear) where its ray meets it; the sensor's noise is added after, in the
//! distorted image, as a sensor adds it.

use super::{RenderError, Renderer, check_out};
use crate::model::Scene;
use crate::noise::{SplitMix64, frame_seed};
use geometry::camera::Intrinsics;
use geometry::head::Radial;
use nalgebra::{Isometry3, Point2};

/// Where each output pixel samples the pinhole canvas.
#[derive(Debug, Clone)]
pub(super) struct LensMap {
    intr: Intrinsics,
    lens: Radial,
    /// The pinhole camera the canvas is rendered with (the output's focal lengths, its
    /// principal point moved by the canvas's margin).
    canvas: Intrinsics,
    /// Per output pixel: the canvas pixel above and left of where its ray lands, and
    /// the bilinear weights of its right and lower neighbours (of 256).
    taps: Vec<(u32, u16, u16)>,
}

/// A canvas more than this many times the output's side is a lens this renderer does
/// not model (a fisheye).
const MAX_CANVAS_SCALE: f64 = 3.0;

/// Lens maps kept (a stereo pair's two, and room for a change of intrinsics).
const MAX_LENS_MAPS: usize = 4;

impl LensMap {
    fn new(intr: &Intrinsics, lens: &Radial) -> Result<LensMap, RenderError> {
        let (w, h) = (intr.width as usize, intr.height as usize);
        let ray = |u: usize, v: usize| -> Result<Point2<f64>, RenderError> {
            let d = Point2::new(u as f64, v as f64);
            let p = lens.undistort(intr, d);
            // The lens must map the ray back onto the pixel (the fixed point converged).
            let (x, y) = ((p.x - intr.cx) / intr.fx, (p.y - intr.cy) / intr.fy);
            let f = lens.factor(x * x + y * y);
            let back = Point2::new(intr.cx + intr.fx * x * f, intr.cy + intr.fy * y * f);
            if p.x.is_finite() && p.y.is_finite() && (back - d).norm() < 1e-3 {
                Ok(p)
            } else {
                Err(RenderError::BadLens {
                    k1: lens.k1,
                    k2: lens.k2,
                })
            }
        };
        let mut rays = Vec::with_capacity(w * h);
        let (mut lo, mut hi) = (
            Point2::new(f64::MAX, f64::MAX),
            Point2::new(f64::MIN, f64::MIN),
        );
        for v in 0..h {
            for u in 0..w {
                let p = ray(u, v)?;
                lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
                hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
                rays.push(p);
            }
        }
        let (ox, oy) = (lo.x.floor() - 1.0, lo.y.floor() - 1.0);
        let (cw, ch) = (hi.x.ceil() - ox + 2.0, hi.y.ceil() - oy + 2.0);
        if cw > MAX_CANVAS_SCALE * w as f64 || ch > MAX_CANVAS_SCALE * h as f64 {
            return Err(RenderError::BadLens {
                k1: lens.k1,
                k2: lens.k2,
            });
        }
        let canvas = Intrinsics {
            cx: intr.cx - ox,
            cy: intr.cy - oy,
            width: cw as u32,
            height: ch as u32,
            ..*intr
        };
        let cw = cw as usize;
        let taps = rays
            .iter()
            .map(|p| {
                let (x, y) = (p.x - ox, p.y - oy);
                let (x0, y0) = (x.floor(), y.floor());
                let wt = |f: f64| ((f * 256.0).round() as u16).min(256);
                (
                    (y0 as usize * cw + x0 as usize) as u32,
                    wt(x - x0),
                    wt(y - y0),
                )
            })
            .collect();
        Ok(LensMap {
            intr: *intr,
            lens: *lens,
            canvas,
            taps,
        })
    }
}

impl Renderer {
    /// [`Renderer::render`] through a lens with radial distortion `lens` (the output's
    /// pixel (u, v) sees the ray of the pinhole pixel `lens.undistort(intr, (u, v))`).
    /// No distortion renders exactly as `render` does.
    #[allow(clippy::too_many_arguments)]
    pub fn render_through_lens(
        &mut self,
        scene: &Scene,
        world_from_tool: Option<&Isometry3<f64>>,
        world_from_camera: &Isometry3<f64>,
        intr: &Intrinsics,
        lens: &Radial,
        frame_seed_value: u64,
        out: &mut [u8],
        stride: usize,
    ) -> Result<(), RenderError> {
        if lens.is_none() {
            return self.render(
                scene,
                world_from_tool,
                world_from_camera,
                intr,
                frame_seed_value,
                out,
                stride,
            );
        }
        check_out(intr, out, stride)?;
        // One map per camera (each has its own lens), kept across frames.
        let map = match self
            .lens_maps
            .iter()
            .position(|m| m.intr == *intr && m.lens == *lens)
        {
            Some(i) => self.lens_maps.swap_remove(i),
            None => LensMap::new(intr, lens)?,
        };
        let c = map.canvas;
        let (cw, ch) = (c.width as usize, c.height as usize);
        self.prepare(scene, world_from_tool, world_from_camera, &c);
        self.canvas.resize(3 * cw * ch, 0);
        for v in 0..ch {
            self.shade_row(scene, v);
            self.canvas[3 * v * cw..3 * (v + 1) * cw].copy_from_slice(&self.row_rgb[..3 * cw]);
        }
        let noise = self.noise_table(scene);
        let (w, h) = (intr.width as usize, intr.height as usize);
        self.row_noise.resize(3 * w, 0);
        let mut rng = SplitMix64::new(frame_seed(scene.noise.seed, frame_seed_value));
        let canvas = &self.canvas;
        for v in 0..h {
            match &noise {
                Some(t) => t.fill(&mut rng, &mut self.row_noise),
                None => self.row_noise.fill(0),
            }
            let row_out = &mut out[v * stride..v * stride + 3 * w];
            let taps = &map.taps[v * w..(v + 1) * w];
            for ((px, &(i, wx, wy)), n) in row_out
                .chunks_exact_mut(3)
                .zip(taps)
                .zip(self.row_noise.chunks_exact(3))
            {
                let (i, wx, wy) = (3 * i as usize, u32::from(wx), u32::from(wy));
                let below = i + 3 * cw;
                for k in 0..3 {
                    let at = |j: usize| u32::from(canvas[j + k]);
                    let top = at(i) * (256 - wx) + at(i + 3) * wx;
                    let bottom = at(below) * (256 - wx) + at(below + 3) * wx;
                    let c = ((top * (256 - wy) + bottom * wy + 32_768) >> 16) as i32;
                    px[k] = ((c + n[k] + 128) >> 8).clamp(0, 255) as u8;
                }
            }
        }
        if let Some(t) = noise {
            self.noise = Some(t);
        }
        if self.lens_maps.len() >= MAX_LENS_MAPS {
            self.lens_maps.remove(0);
        }
        self.lens_maps.push(map);
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::Scene;

    /// A dark scene with one bright ball straight ahead, 1 m away, `at` metres off
    /// the axis (x right, y down in the camera frame, which is the world frame here).
    fn ball_scene(at: [f64; 2]) -> Scene {
        let text = format!(
            r#"
background_color = [10, 10, 10]
[lighting]
to_light = [0.0, 0.0, -1.0]
diffuse = 0.0
ambient = 1.0
[[objects]]
name = "ball"
role = "target"
shape = "ellipsoid"
size = [0.02, 0.02, 0.02]
position = [{}, {}, 1.0]
color = [250, 250, 250]
"#,
            at[0], at[1]
        );
        Scene::from_toml_str(&text, "test").unwrap()
    }

    /// The centroid of the bright pixels.
    fn centroid(img: &[u8], w: usize) -> Point2<f64> {
        let (mut m, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for (i, p) in img.chunks_exact(3).enumerate() {
            let v = (f64::from(p[0]) - 10.0).max(0.0);
            m += v;
            sx += v * (i % w) as f64;
            sy += v * (i / w) as f64;
        }
        Point2::new(sx / m, sy / m)
    }

    #[test]
    fn a_point_lands_where_the_lens_model_puts_it() {
        let intr = Intrinsics::default();
        let lens = Radial { k1: -0.2, k2: 0.05 };
        let (w, h) = (intr.width as usize, intr.height as usize);
        let mut r = Renderer::new();
        let mut img = vec![0u8; 3 * w * h];
        for at in [[0.0, 0.0], [0.3, 0.2], [-0.45, 0.3], [0.25, -0.3]] {
            let s = ball_scene(at);
            let cam = Isometry3::identity();
            r.render_through_lens(&s, None, &cam, &intr, &lens, 0, &mut img, 3 * w)
                .unwrap();
            let (x, y) = (at[0], at[1]);
            let f = lens.factor(x * x + y * y);
            let want = Point2::new(intr.cx + intr.fx * x * f, intr.cy + intr.fy * y * f);
            let got = centroid(&img, w);
            // The ball's image is 12 px across; its centroid off its centre's image by
            // the lens's stretch across it (a few hundredths of a pixel).
            assert!((got - want).norm() < 0.1, "{at:?}: {got} vs {want}");
            // And far from where a pinhole would put it.
            let pin = Point2::new(intr.cx + intr.fx * x, intr.cy + intr.fy * y);
            assert!(at == [0.0, 0.0] || (got - pin).norm() > 3.0, "{at:?}");
        }
    }

    #[test]
    fn no_distortion_renders_as_the_pinhole_does_and_a_fisheye_is_refused() {
        let intr = Intrinsics::default();
        let (w, h) = (intr.width as usize, intr.height as usize);
        let s = ball_scene([0.1, 0.1]);
        let cam = Isometry3::identity();
        let (mut a, mut b) = (vec![0u8; 3 * w * h], vec![0u8; 3 * w * h]);
        let mut r = Renderer::new();
        r.render(&s, None, &cam, &intr, 3, &mut a, 3 * w).unwrap();
        r.render_through_lens(&s, None, &cam, &intr, &Radial::default(), 3, &mut b, 3 * w)
            .unwrap();
        assert_eq!(a, b);
        let fisheye = Radial { k1: -2.0, k2: 0.0 };
        assert!(matches!(
            r.render_through_lens(&s, None, &cam, &intr, &fisheye, 3, &mut b, 3 * w),
            Err(RenderError::BadLens { .. })
        ));
    }
}
