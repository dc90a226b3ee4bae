//! Snapping a corner dragged by hand onto the image's own corner, to a fraction of a
//! pixel (interactive-grasp paper §3.3: a person drags a wire-frame's corners onto the
//! object; issue #18 asks for snapping where a person is slow or careless).
//!
//! The rule is Förstner's, as OpenCV's `cornerSubPix` uses it: at the true corner q,
//! every image gradient g_i near it is perpendicular to q − p_i (p_i on an edge through
//! q sees the gradient across that edge; p_i in a flat area has no gradient), so q
//! minimises Σ w_i (g_iᵀ (q − p_i))², i.e. (Σ w g gᵀ) q = Σ w g gᵀ p, solved again in a
//! window centred on each new estimate until it settles. Written here rather than taken
//! from a crate: no image crate in the workspace has it, and it is twenty lines over the
//! gray view the tracker already uses. Where the gradients all point one way (an edge,
//! not a corner), the point moves only across the edge: it snaps onto the edge.

use crate::image::GrayView;

/// How the snap searches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SnapConfig {
    /// Half the window's side (px): it must reach the true corner from the guess.
    pub half_window: usize,
    pub max_iterations: usize,
    /// Stop once an iteration moves the estimate less than this (px).
    pub epsilon_px: f64,
    /// Below this ratio of the structure tensor's eigenvalues the window holds an edge,
    /// not a corner.
    pub corner_ratio: f64,
}

impl Default for SnapConfig {
    fn default() -> Self {
        Self {
            half_window: 6,
            max_iterations: 30,
            epsilon_px: 0.005,
            corner_ratio: 0.1,
        }
    }
}

/// Where the snap went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Snap {
    /// Onto a corner (x, y), OpenCV pixel convention (centres at integers).
    Corner { x: f64, y: f64, iterations: usize },
    /// Onto an edge: moved across it only.
    Edge { x: f64, y: f64, iterations: usize },
    /// Nothing to snap to (a flat window, the window off the image, or the estimate
    /// wandered farther than the window from the guess): the guess stands.
    Unchanged { why: &'static str },
}

impl Snap {
    /// The snapped point, or `guess` when nothing was snapped.
    pub fn point_or(&self, guess: (f64, f64)) -> (f64, f64) {
        match *self {
            Snap::Corner { x, y, .. } | Snap::Edge { x, y, .. } => (x, y),
            Snap::Unchanged { .. } => guess,
        }
    }
}

/// Snaps `guess` onto the nearest corner (or edge) of `img`.
pub fn snap_corner(img: &GrayView<'_>, guess: (f64, f64), cfg: &SnapConfig) -> Snap {
    let (gx0, gy0) = guess;
    if !(gx0.is_finite() && gy0.is_finite()) {
        return Snap::Unchanged {
            why: "the guess is not a finite pixel",
        };
    }
    let h = cfg.half_window as i64;
    let sigma2 = (cfg.half_window as f64 * 0.5).powi(2).max(0.25);
    let (mut qx, mut qy) = (gx0, gy0);
    let mut edge = false;
    for it in 1..=cfg.max_iterations {
        let (cx, cy) = (qx.round() as i64, qy.round() as i64);
        let (w, hh) = (img.width() as i64, img.height() as i64);
        if cx - h < 1 || cy - h < 1 || cx + h > w - 2 || cy + h > hh - 2 {
            return Snap::Unchanged {
                why: "the window reaches off the image",
            };
        }
        let px = |x: i64, y: i64| f64::from(img.get(x as usize, y as usize));
        let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for y in cy - h..=cy + h {
            for x in cx - h..=cx + h {
                let gx = 0.5 * (px(x + 1, y) - px(x - 1, y));
                let gy = 0.5 * (px(x, y + 1) - px(x, y - 1));
                let (dx, dy) = (x as f64 - qx, y as f64 - qy);
                let wgt = (-(dx * dx + dy * dy) / (2.0 * sigma2)).exp();
                let (gxx, gxy, gyy) = (wgt * gx * gx, wgt * gx * gy, wgt * gy * gy);
                a11 += gxx;
                a12 += gxy;
                a22 += gyy;
                b1 += gxx * x as f64 + gxy * y as f64;
                b2 += gxy * x as f64 + gyy * y as f64;
            }
        }
        // Eigen-decomposition of the 2x2 structure tensor.
        let tr = a11 + a22;
        let disc = ((a11 - a22).powi(2) + 4.0 * a12 * a12).sqrt();
        let (l1, l2) = (0.5 * (tr + disc), 0.5 * (tr - disc));
        if !(l1 > 1e-9) {
            return Snap::Unchanged {
                why: "no gradient in the window",
            };
        }
        let (nx, ny) = if (a11 - l2).abs() > (a22 - l2).abs() {
            (a11 - l2, a12)
        } else {
            (a12, a22 - l2)
        };
        let nn = (nx * nx + ny * ny).sqrt();
        let (e1x, e1y) = (nx / nn, ny / nn);
        let (nqx, nqy) = if l2 >= cfg.corner_ratio * l1 {
            edge = false;
            let det = a11 * a22 - a12 * a12;
            ((a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det)
        } else {
            // Only across the edge: the component of the normal equations along e1.
            edge = true;
            let (rx, ry) = (b1 - (a11 * qx + a12 * qy), b2 - (a12 * qx + a22 * qy));
            let step = (e1x * rx + e1y * ry) / l1;
            (qx + e1x * step, qy + e1y * step)
        };
        if ((nqx - gx0).powi(2) + (nqy - gy0).powi(2)).sqrt() > cfg.half_window as f64 {
            return Snap::Unchanged {
                why: "no corner within the window of the guess",
            };
        }
        let moved = ((nqx - qx).powi(2) + (nqy - qy).powi(2)).sqrt();
        (qx, qy) = (nqx, nqy);
        if moved < cfg.epsilon_px {
            return found(qx, qy, it, edge);
        }
    }
    found(qx, qy, cfg.max_iterations, edge)
}

fn found(x: f64, y: f64, iterations: usize, edge: bool) -> Snap {
    if edge {
        Snap::Edge { x, y, iterations }
    } else {
        Snap::Corner { x, y, iterations }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bright quadrant x >= cx, y >= cy (area-sampled, so the edges are sub-pixel)
    /// on a dark image.
    fn quadrant(w: usize, h: usize, cx: f64, cy: f64) -> Vec<u8> {
        let cover = |a: f64, c: f64| (a + 0.5 - c).clamp(0.0, 1.0);
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let f = cover(x as f64, cx) * cover(y as f64, cy);
                img[y * w + x] = (40.0 + 160.0 * f).round() as u8;
            }
        }
        img
    }

    #[test]
    fn a_guess_three_pixels_off_snaps_onto_the_corner_to_a_fifth_of_a_pixel() {
        let (w, h) = (64, 48);
        let (cx, cy) = (30.3, 22.7);
        let data = quadrant(w, h, cx, cy);
        let img = GrayView::new(&data, w, h, w).unwrap();
        for (dx, dy) in [
            (3.0, 3.0),
            (-3.0, 2.0),
            (2.5, -3.0),
            (-2.0, -2.5),
            (0.0, 0.0),
        ] {
            let s = snap_corner(&img, (cx + dx, cy + dy), &SnapConfig::default());
            let Snap::Corner { x, y, .. } = s else {
                panic!("{s:?} from ({dx}, {dy})");
            };
            assert!(
                (x - cx).abs() < 0.2 && (y - cy).abs() < 0.2,
                "({x}, {y}) from ({dx}, {dy})"
            );
        }
    }

    #[test]
    fn on_an_edge_it_moves_across_the_edge_only_and_a_flat_window_leaves_the_guess() {
        let (w, h) = (64, 48);
        // A vertical edge at x = 30.4 (the quadrant's corner far below the image).
        let data = quadrant(w, h, 30.4, -100.0);
        let img = GrayView::new(&data, w, h, w).unwrap();
        let s = snap_corner(&img, (32.0, 20.0), &SnapConfig::default());
        let Snap::Edge { x, y, .. } = s else {
            panic!("{s:?}");
        };
        assert!(
            (x - 30.4).abs() < 0.1 && (y - 20.0).abs() < 1e-6,
            "({x}, {y})"
        );
        let flat = vec![90u8; w * h];
        let img = GrayView::new(&flat, w, h, w).unwrap();
        let s = snap_corner(&img, (20.0, 20.0), &SnapConfig::default());
        assert!(matches!(s, Snap::Unchanged { .. }), "{s:?}");
        assert_eq!(s.point_or((20.0, 20.0)), (20.0, 20.0));
        let s = snap_corner(&img, (2.0, 20.0), &SnapConfig::default());
        assert!(
            matches!(s, Snap::Unchanged { why } if why.contains("off the image")),
            "{s:?}"
        );
    }
}
