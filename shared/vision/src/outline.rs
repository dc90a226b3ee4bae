//! An outline (a polygon dragged roughly onto a face of the object) refined onto the
//! image's edges: each side's edge is found across the side at many points along it, a
//! line is fitted through them, and each corner becomes the intersection of its two
//! sides' lines. A line fitted along a whole side averages over tens of pixels, so it is
//! read to a small fraction of a pixel even where each pixel is sampled once (a
//! staircase edge) and where a corner's own neighbourhood is cluttered by the other
//! edges meeting there — which a corner window ([`crate::corner`]) reads no better than
//! about half a pixel.

use crate::GrayView;

/// How the sides are searched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutlineConfig {
    /// How far across each side the edge is looked for (px): the outline's error.
    pub search_px: f64,
    /// Samples along each side, spread over its middle part.
    pub samples: usize,
    /// The part of each side near its corners left out (fraction of its length at
    /// each end): other edges meet there.
    pub end_margin: f64,
    /// Weakest edge taken (grey levels per pixel across it).
    pub min_gradient: f64,
    /// Edge points farther than this from a side's line are dropped and it is fitted
    /// again (px).
    pub outlier_px: f64,
}

impl Default for OutlineConfig {
    fn default() -> Self {
        Self {
            search_px: 4.0,
            samples: 40,
            end_margin: 0.15,
            min_gradient: 6.0,
            outlier_px: 0.75,
        }
    }
}

/// Why an outline could not be refined.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OutlineError {
    #[error("an outline needs 3 to 16 corners, got {got}")]
    CornerCount { got: usize },
    #[error("corner {index} is not a finite pixel")]
    NonFinite { index: usize },
    #[error("side {side} (corner {side} to the next) is shorter than 4 px")]
    ShortSide { side: usize },
    #[error("no edge found along side {side}: only {found} of its samples crossed one")]
    NoEdge { side: usize, found: usize },
    #[error("sides {a} and {b} are within 5 deg of parallel: their corner is not defined")]
    Parallel { a: usize, b: usize },
}

/// A line through `point` along unit `dir`, and the points it was fitted to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SideLine {
    pub point: (f64, f64),
    pub dir: (f64, f64),
    /// Edge points the line rests on after the outliers were dropped.
    pub support: usize,
    /// RMS distance of those points from it (px).
    pub rms_px: f64,
}

/// Bilinear sample; `None` off the image.
fn sample(img: &GrayView<'_>, x: f64, y: f64) -> Option<f64> {
    let (x0, y0) = (x.floor(), y.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= img.width() as f64 || y0 + 1.0 >= img.height() as f64 {
        return None;
    }
    let (fx, fy) = (x - x0, y - y0);
    let (ix, iy) = (x0 as usize, y0 as usize);
    let p = |dx: usize, dy: usize| f64::from(img.get(ix + dx, iy + dy));
    Some(
        (p(0, 0) * (1.0 - fx) + p(1, 0) * fx) * (1.0 - fy)
            + (p(0, 1) * (1.0 - fx) + p(1, 1) * fx) * fy,
    )
}

/// Where across the side at `p` the face's own edge is: walking out from the face along
/// the outward normal `n`, the first place where the intensity changes about as fast
/// as anywhere in the search (at least a fifth of the strongest change); the offset along `n`
/// (px, parabola-refined), or none where no edge is strong enough. The first, not the
/// strongest: beside a face's side another face of the same object often shows, and
/// its far silhouette against the table can be the stronger edge.
fn edge_across(
    img: &GrayView<'_>,
    p: (f64, f64),
    n: (f64, f64),
    cfg: &OutlineConfig,
) -> Option<f64> {
    const STEP: f64 = 0.25;
    let k = (cfg.search_px / STEP).round() as i64 + 1;
    let at = |t: f64| sample(img, p.0 + n.0 * t, p.1 + n.1 * t);
    let profile: Vec<f64> = (-k..=k)
        .map(|i| at(i as f64 * STEP))
        .collect::<Option<Vec<_>>>()?;
    // Derivative over one pixel (4 steps), so sampling noise averages.
    let d: Vec<f64> = (2..profile.len() - 2)
        .map(|i| (profile[i + 2] - profile[i - 2]).abs())
        .collect();
    let strongest = d.iter().copied().fold(0.0, f64::max);
    let floor = cfg.min_gradient.max(0.2 * strongest);
    let imax = (1..d.len() - 1).find(|&j| d[j] >= floor && d[j] >= d[j - 1] && d[j] >= d[j + 1])?;
    let dmax = d[imax];
    let (l, r) = (d[imax - 1], d[imax + 1]);
    let denom = l - 2.0 * dmax + r;
    let frac = if denom.abs() > 1e-12 {
        0.5 * (l - r) / denom
    } else {
        0.0
    };
    // d[j] is centred on profile[j + 2], at offset (j + 2 - k) steps.
    Some(((imax as f64 + frac) + 2.0 - k as f64) * STEP)
}

/// Total least squares line through `pts`.
fn fit(pts: &[(f64, f64)]) -> ((f64, f64), (f64, f64)) {
    let n = pts.len() as f64;
    let (mx, my) = pts
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.0 / n, b + p.1 / n));
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in pts {
        let (dx, dy) = (p.0 - mx, p.1 - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    ((mx, my), (angle.cos(), angle.sin()))
}

fn distance(line: &((f64, f64), (f64, f64)), p: (f64, f64)) -> f64 {
    let ((px, py), (dx, dy)) = *line;
    ((p.0 - px) * dy - (p.1 - py) * dx).abs()
}

/// The line of side `side`, from `a` to `b`, fitted to the image's edge near it.
/// `outward_sign`: +1 when the left-hand normal of a → b, (-dy, dx), points out of the
/// face, -1 when it points in.
pub fn fit_side(
    img: &GrayView<'_>,
    a: (f64, f64),
    b: (f64, f64),
    side: usize,
    outward_sign: f64,
    cfg: &OutlineConfig,
) -> Result<SideLine, OutlineError> {
    let (vx, vy) = (b.0 - a.0, b.1 - a.1);
    let len = (vx * vx + vy * vy).sqrt();
    if len < 4.0 {
        return Err(OutlineError::ShortSide { side });
    }
    let (ux, uy) = (vx / len, vy / len);
    let n = if outward_sign > 0.0 {
        (-uy, ux)
    } else {
        (uy, -ux)
    };
    let mut pts = Vec::with_capacity(cfg.samples);
    for i in 0..cfg.samples {
        let s =
            cfg.end_margin + (1.0 - 2.0 * cfg.end_margin) * (i as f64 + 0.5) / cfg.samples as f64;
        let p = (a.0 + vx * s, a.1 + vy * s);
        if let Some(t) = edge_across(img, p, n, cfg) {
            pts.push((p.0 + n.0 * t, p.1 + n.1 * t));
        }
    }
    let need = (cfg.samples / 4).max(3);
    if pts.len() < need {
        return Err(OutlineError::NoEdge {
            side,
            found: pts.len(),
        });
    }
    let mut line = fit(&pts);
    for _ in 0..3 {
        let kept: Vec<_> = pts
            .iter()
            .copied()
            .filter(|p| distance(&line, *p) <= cfg.outlier_px)
            .collect();
        if kept.len() < need {
            break;
        }
        line = fit(&kept);
        pts = kept;
    }
    let rms =
        (pts.iter().map(|p| distance(&line, *p).powi(2)).sum::<f64>() / pts.len() as f64).sqrt();
    Ok(SideLine {
        point: line.0,
        dir: line.1,
        support: pts.len(),
        rms_px: rms,
    })
}

/// Where two side lines cross.
fn intersect(l: &SideLine, m: &SideLine) -> Option<(f64, f64)> {
    // Sides within ~5 deg of parallel (an extra point on a straight side) cross
    // somewhere far off: no corner.
    let det = l.dir.0 * m.dir.1 - l.dir.1 * m.dir.0;
    if det.abs() < 0.087 {
        return None;
    }
    let (wx, wy) = (m.point.0 - l.point.0, m.point.1 - l.point.1);
    let t = (wx * m.dir.1 - wy * m.dir.0) / det;
    Some((l.point.0 + l.dir.0 * t, l.point.1 + l.dir.1 * t))
}

/// A refined outline.
#[derive(Debug, Clone, PartialEq)]
pub struct Refined {
    /// The corners, in the order given, where their sides' lines cross.
    pub corners: Vec<(f64, f64)>,
    /// Side `i` runs from corner `i` to the next.
    pub sides: Vec<SideLine>,
}

/// Refines the outline `corners` (in order around the face) onto the image's edges.
pub fn refine_outline(
    img: &GrayView<'_>,
    corners: &[(f64, f64)],
    cfg: &OutlineConfig,
) -> Result<Refined, OutlineError> {
    let k = corners.len();
    if !(3..=16).contains(&k) {
        return Err(OutlineError::CornerCount { got: k });
    }
    if let Some(index) = corners
        .iter()
        .position(|c| !(c.0.is_finite() && c.1.is_finite()))
    {
        return Err(OutlineError::NonFinite { index });
    }
    // Shoelace: the outline's turning sense says which normal points out.
    let area2: f64 = (0..k)
        .map(|i| {
            let (a, b) = (corners[i], corners[(i + 1) % k]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum();
    let outward = if area2 > 0.0 { -1.0 } else { 1.0 };
    let sides = (0..k)
        .map(|i| fit_side(img, corners[i], corners[(i + 1) % k], i, outward, cfg))
        .collect::<Result<Vec<_>, _>>()?;
    let refined = (0..k)
        .map(|i| {
            let before = (i + k - 1) % k;
            intersect(&sides[before], &sides[i]).ok_or(OutlineError::Parallel { a: before, b: i })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Refined {
        corners: refined,
        sides,
    })
}

/// The best match found along a segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    pub x: f64,
    pub y: f64,
    /// Normalised cross-correlation of the patches (1: identical up to gain and offset).
    pub score: f64,
}

/// The patch of half-size `half` around `(x, y)`, bilinear; `None` off the image.
fn patch(img: &GrayView<'_>, x: f64, y: f64, half: i64) -> Option<Vec<f64>> {
    (-half..=half)
        .flat_map(|dy| (-half..=half).map(move |dx| (dx, dy)))
        .map(|(dx, dy)| sample(img, x + dx as f64, y + dy as f64))
        .collect()
}

fn ncc(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        let (u, v) = (x - ma, y - mb);
        sab += u * v;
        saa += u * u;
        sbb += v * v;
    }
    if saa <= 1e-9 || sbb <= 1e-9 {
        return 0.0;
    }
    sab / (saa * sbb).sqrt()
}

/// Where the neighbourhood of `at` in `src` shows in `dst` along the segment `a`–`b`
/// (a piece of the epipolar line: [`geometry`]'s `face::epipolar_segment`), by
/// normalised cross-correlation of `(2 half + 1)²` patches every half pixel, refined by
/// a parabola; `None` when nothing along it scores `min_score`.
pub fn match_along(
    src: &GrayView<'_>,
    at: (f64, f64),
    dst: &GrayView<'_>,
    a: (f64, f64),
    b: (f64, f64),
    half: usize,
    min_score: f64,
) -> Option<Match> {
    let h = half as i64;
    let reference = patch(src, at.0, at.1, h)?;
    let (vx, vy) = (b.0 - a.0, b.1 - a.1);
    let len = (vx * vx + vy * vy).sqrt();
    let steps = (len / 0.5).ceil().max(1.0) as usize;
    let scores: Vec<Option<f64>> = (0..=steps)
        .map(|i| {
            let t = i as f64 / steps as f64;
            patch(dst, a.0 + vx * t, a.1 + vy * t, h).map(|p| ncc(&reference, &p))
        })
        .collect();
    let (best, score) = scores
        .iter()
        .enumerate()
        .filter_map(|(i, s)| s.map(|s| (i, s)))
        .max_by(|x, y| x.1.total_cmp(&y.1))?;
    if score < min_score {
        return None;
    }
    let around = |i: Option<usize>| i.and_then(|i| scores.get(i).copied().flatten());
    let frac = match (around(best.checked_sub(1)), around(Some(best + 1))) {
        (Some(l), Some(r)) if (l - 2.0 * score + r).abs() > 1e-12 => {
            (0.5 * (l - r) / (l - 2.0 * score + r)).clamp(-0.5, 0.5)
        }
        _ => 0.0,
    };
    let t = (best as f64 + frac) / steps as f64;
    Some(Match {
        x: a.0 + vx * t,
        y: a.1 + vy * t,
        score,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bright quadrilateral (area-sampled 4 x 4 per pixel) on a dark image.
    fn polygon(w: usize, h: usize, poly: &[(f64, f64)]) -> Vec<u8> {
        let inside = |x: f64, y: f64| {
            let k = poly.len();
            (0..k).all(|i| {
                let (a, b) = (poly[i], poly[(i + 1) % k]);
                (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0) >= 0.0
            })
        };
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut n = 0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let (fx, fy) = (sx as f64 / 4.0 - 0.375, sy as f64 / 4.0 - 0.375);
                        n += usize::from(inside(x as f64 + fx, y as f64 + fy));
                    }
                }
                img[y * w + x] = (50 + n * 10) as u8;
            }
        }
        img
    }

    #[test]
    fn an_outline_three_pixels_off_is_refined_onto_the_face_to_a_sixth_of_a_pixel() {
        let (w, h) = (160, 120);
        // Clockwise in image coordinates (y down): inside is on the right of each side.
        let truth = [(40.3, 30.6), (118.2, 36.1), (112.7, 90.4), (46.9, 84.2)];
        let data = polygon(w, h, &truth);
        let img = GrayView::new(&data, w, h, w).unwrap();
        let guess: Vec<_> = truth
            .iter()
            .zip([(3.0, -2.0), (-2.5, 3.0), (2.0, 2.5), (-3.0, -3.0)])
            .map(|(t, o)| (t.0 + o.0, t.1 + o.1))
            .collect();
        let Refined { corners, sides } =
            refine_outline(&img, &guess, &OutlineConfig::default()).unwrap();
        for (r, t) in corners.iter().zip(&truth) {
            assert!(
                (r.0 - t.0).abs() < 0.15 && (r.1 - t.1).abs() < 0.15,
                "{r:?} vs {t:?}"
            );
        }
        assert!(
            sides.iter().all(|s| s.support >= 20 && s.rms_px < 0.3),
            "{sides:?}"
        );
        // The same outline the other way round: the other normal points out.
        let back: Vec<_> = guess.iter().rev().copied().collect();
        let r = refine_outline(&img, &back, &OutlineConfig::default()).unwrap();
        for (r, t) in r.corners.iter().zip(truth.iter().rev()) {
            assert!(
                (r.0 - t.0).abs() < 0.15 && (r.1 - t.1).abs() < 0.15,
                "{r:?} vs {t:?}"
            );
        }
    }

    #[test]
    fn a_patch_is_found_again_along_a_segment_in_the_other_image() {
        let (w, h) = (160, 120);
        let truth = [(40.3, 30.6), (118.2, 36.1), (112.7, 90.4), (46.9, 84.2)];
        let left = polygon(w, h, &truth);
        // The right image: the same face 7.3 px to the left.
        let shifted: Vec<_> = truth.iter().map(|p| (p.0 - 7.3, p.1)).collect();
        let right = polygon(w, h, &shifted);
        let (l, r) = (
            GrayView::new(&left, w, h, w).unwrap(),
            GrayView::new(&right, w, h, w).unwrap(),
        );
        let m = match_along(&l, truth[2], &r, (90.0, 90.4), (120.0, 90.4), 5, 0.8).unwrap();
        assert!((m.x - (112.7 - 7.3)).abs() < 0.3 && m.score > 0.95, "{m:?}");
        let flat = vec![90u8; w * h];
        let f = GrayView::new(&flat, w, h, w).unwrap();
        assert!(match_along(&l, truth[2], &f, (90.0, 90.4), (120.0, 90.4), 5, 0.8).is_none());
    }

    /// Beside the face's side another, stronger edge (the silhouette of a neighbouring
    /// face of the same object): the face's own edge, the first walking out, is taken.
    #[test]
    fn the_faces_own_edge_is_taken_before_a_stronger_one_beyond_it() {
        let (w, h) = (160, 120);
        let mut data = vec![30u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f64, y as f64);
                // The face 120, a neighbouring face 150 to its right up to x = 103.5,
                // the background 30.
                if (30.0..=90.0).contains(&fy) && (40.0..=100.0).contains(&fx) {
                    data[y * w + x] = 120;
                } else if (30.0..=90.0).contains(&fy) && fx > 100.0 && fx <= 103.0 {
                    data[y * w + x] = 150;
                }
            }
        }
        let img = GrayView::new(&data, w, h, w).unwrap();
        let guess = [(42.0, 32.0), (102.5, 32.0), (102.5, 88.0), (42.0, 88.0)];
        let r = refine_outline(&img, &guess, &OutlineConfig::default()).unwrap();
        // The face's right side is between x = 100 and 101 (pixel centres).
        assert!((r.corners[1].0 - 100.5).abs() < 0.3, "{:?}", r.corners);
        assert!((r.corners[2].0 - 100.5).abs() < 0.3, "{:?}", r.corners);
    }

    #[test]
    fn outlines_without_edges_or_corners_are_refused_by_name() {
        let flat = vec![90u8; 160 * 120];
        let img = GrayView::new(&flat, 160, 120, 160).unwrap();
        let square = [(40.0, 30.0), (100.0, 30.0), (100.0, 90.0), (40.0, 90.0)];
        let cfg = OutlineConfig::default();
        assert!(matches!(
            refine_outline(&img, &square, &cfg),
            Err(OutlineError::NoEdge { side: 0, found: 0 })
        ));
        assert!(matches!(
            refine_outline(&img, &square[..2], &cfg),
            Err(OutlineError::CornerCount { got: 2 })
        ));
        let mut nan = square;
        nan[3].1 = f64::NAN;
        assert!(matches!(
            refine_outline(&img, &nan, &cfg),
            Err(OutlineError::NonFinite { index: 3 })
        ));
        let short = [(40.0, 30.0), (41.0, 31.0), (100.0, 90.0)];
        assert!(matches!(
            refine_outline(&img, &short, &cfg),
            Err(OutlineError::ShortSide { side: 0 })
        ));
    }
}

/// An ellipse in an image: `centre + u cos t + v sin t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipse {
    pub centre: (f64, f64),
    pub u: (f64, f64),
    pub v: (f64, f64),
}

impl Ellipse {
    pub fn point(&self, t: f64) -> (f64, f64) {
        let (c, s) = (t.cos(), t.sin());
        (
            self.centre.0 + self.u.0 * c + self.v.0 * s,
            self.centre.1 + self.u.1 * c + self.v.1 * s,
        )
    }
}

/// Why an ellipse could not be refined.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EllipseError {
    #[error("the ellipse is not finite or is flat (a diameter under 4 px)")]
    Degenerate,
    #[error("the rim's edge was found at only {found} of {samples} points around it")]
    NoEdge { found: usize, samples: usize },
    #[error("the edge points around the rim do not lie on an ellipse")]
    NotAnEllipse,
    #[error(
        "only {within} of {found} edge points around the rim lie within {outlier_px} px of \
         one ellipse: the rim is not where the ellipse was placed"
    )]
    Scattered {
        within: usize,
        found: usize,
        outlier_px: f64,
    },
}

/// Solves the 5 x 5 system `a x = b` (Gaussian elimination, partial pivoting); `None`
/// when singular. Hand-written: the vision crate has no linear-algebra dependency and
/// this is its only system.
fn solve5(mut a: [[f64; 5]; 5], mut b: [f64; 5]) -> Option<[f64; 5]> {
    for col in 0..5 {
        let piv = (col..5).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        let pivot = a[col];
        for row in col + 1..5 {
            let f = a[row][col] / pivot[col];
            for (x, p) in a[row][col..].iter_mut().zip(&pivot[col..]) {
                *x -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 5];
    for row in (0..5).rev() {
        let s: f64 = (row + 1..5).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// The conic `A x² + B xy + C y² + D x + E y = 1` (coordinates about `m`) through
/// `pts` in least squares, as an ellipse; `None` when it is not one.
fn fit_ellipse(pts: &[(f64, f64)]) -> Option<Ellipse> {
    let n = pts.len() as f64;
    let m = pts
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let mut ata = [[0.0; 5]; 5];
    let mut atb = [0.0; 5];
    for p in pts {
        let (x, y) = (p.0 - m.0, p.1 - m.1);
        let row = [x * x, x * y, y * y, x, y];
        for i in 0..5 {
            for j in 0..5 {
                ata[i][j] += row[i] * row[j];
            }
            atb[i] += row[i];
        }
    }
    let [a, b, c, d, e] = solve5(ata, atb)?;
    // Ellipse: 4AC − B² > 0. Centre where the gradient vanishes.
    let det = 4.0 * a * c - b * b;
    if !(det > 0.0) {
        return None;
    }
    let cx = (b * e - 2.0 * c * d) / det;
    let cy = (b * d - 2.0 * a * e) / det;
    // The value at the centre: A cx² + B cx cy + C cy² + D cx + E cy − 1 = −k.
    let k = 1.0 - (a * cx * cx + b * cx * cy + c * cy * cy + d * cx + e * cy);
    // Principal axes of [[A, B/2], [B/2, C]].
    let th = 0.5 * b.atan2(a - c);
    let (ct, st) = (th.cos(), th.sin());
    let l1 = a * ct * ct + b * ct * st + c * st * st;
    let l2 = a * st * st - b * ct * st + c * ct * ct;
    if !(k > 0.0 && l1 > 0.0 && l2 > 0.0) {
        return None;
    }
    let (r1, r2) = ((k / l1).sqrt(), (k / l2).sqrt());
    Some(Ellipse {
        centre: (cx + m.0, cy + m.1),
        u: (r1 * ct, r1 * st),
        v: (-r2 * st, r2 * ct),
    })
}

/// Distance of `p` from the ellipse, to first order: with `(s, t) = M⁻¹ (p − c)` (M the
/// columns u, v) the conic is Q = s² + t² = 1, and the distance is |Q − 1| / |∇Q|,
/// ∇Q = 2 M⁻ᵀ (s, t), in px.
fn ellipse_distance(e: &Ellipse, p: (f64, f64)) -> f64 {
    let det = e.u.0 * e.v.1 - e.u.1 * e.v.0;
    let (dx, dy) = (p.0 - e.centre.0, p.1 - e.centre.1);
    let s = (dx * e.v.1 - dy * e.v.0) / det;
    let t = (-dx * e.u.1 + dy * e.u.0) / det;
    // M⁻ᵀ = [[v.1, -u.1], [-v.0, u.0]] / det.
    let gx = 2.0 * (e.v.1 * s - e.u.1 * t) / det;
    let gy = 2.0 * (-e.v.0 * s + e.u.0 * t) / det;
    let g = (gx * gx + gy * gy).sqrt();
    if g < 1e-12 {
        return f64::INFINITY;
    }
    (s * s + t * t - 1.0).abs() / g
}

/// Refines an ellipse placed over a round face onto the image's edge: at points around
/// it the first strong edge across the rim (as for a polygon's sides, walking outward:
/// the can's side below a lid can be the stronger edge), an ellipse fitted to them,
/// the points farther than `cfg.outlier_px` from it dropped and it fitted again.
pub fn refine_ellipse(
    img: &GrayView<'_>,
    guess: &Ellipse,
    cfg: &OutlineConfig,
) -> Result<Ellipse, EllipseError> {
    let g = guess;
    let vals = [g.centre.0, g.centre.1, g.u.0, g.u.1, g.v.0, g.v.1];
    let det = g.u.0 * g.v.1 - g.u.1 * g.v.0;
    let norm = |p: (f64, f64)| (p.0 * p.0 + p.1 * p.1).sqrt();
    if !vals.iter().all(|v| v.is_finite()) || det.abs() < 4.0 || norm(g.u) < 2.0 || norm(g.v) < 2.0
    {
        return Err(EllipseError::Degenerate);
    }
    let samples = cfg.samples.max(12) * 2;
    // Inward no farther than a good part of the semi-minor axis (|det| / the longer
    // diameter is at least it): on a thin lid the search must not reach the far rim.
    let semi_minor = det.abs() / norm(g.u).max(norm(g.v));
    let cfg = &OutlineConfig {
        search_px: cfg.search_px.min(0.4 * semi_minor).max(1.0),
        ..*cfg
    };
    let mut pts = Vec::with_capacity(samples);
    for i in 0..samples {
        let t = i as f64 / samples as f64 * std::f64::consts::TAU;
        let p = g.point(t);
        // The outward normal: the tangent (−u sin t + v cos t) turned a right angle,
        // its sign away from the centre.
        let (tx, ty) = (
            -g.u.0 * t.sin() + g.v.0 * t.cos(),
            -g.u.1 * t.sin() + g.v.1 * t.cos(),
        );
        let len = norm((tx, ty));
        if len < 1e-9 {
            continue;
        }
        let mut n = (ty / len, -tx / len);
        if n.0 * (p.0 - g.centre.0) + n.1 * (p.1 - g.centre.1) < 0.0 {
            n = (-n.0, -n.1);
        }
        if let Some(off) = edge_across(img, p, n, cfg) {
            pts.push((p.0 + n.0 * off, p.1 + n.1 * off));
        }
    }
    let need = samples / 2;
    if pts.len() < need {
        return Err(EllipseError::NoEdge {
            found: pts.len(),
            samples,
        });
    }
    let found = pts.len();
    let mut e = fit_ellipse(&pts).ok_or(EllipseError::NotAnEllipse)?;
    for _ in 0..3 {
        let kept: Vec<_> = pts
            .iter()
            .copied()
            .filter(|p| ellipse_distance(&e, *p) <= cfg.outlier_px)
            .collect();
        if kept.len() < need {
            // The fit the outliers pulled is not returned as the rim.
            return Err(EllipseError::Scattered {
                within: kept.len(),
                found,
                outlier_px: cfg.outlier_px,
            });
        }
        if kept.len() == pts.len() {
            break;
        }
        e = fit_ellipse(&kept).ok_or(EllipseError::NotAnEllipse)?;
        pts = kept;
    }
    Ok(e)
}

#[cfg(test)]
mod ellipse_tests {
    use super::*;

    /// A dark disk's ellipse on a light table, its rim area-sampled (4 x 4 per pixel).
    fn disk(e: &Ellipse, w: usize, h: usize) -> Vec<u8> {
        let det = e.u.0 * e.v.1 - e.u.1 * e.v.0;
        let inside = |x: f64, y: f64| {
            let (dx, dy) = (x - e.centre.0, y - e.centre.1);
            let s = (dx * e.v.1 - dy * e.v.0) / det;
            let t = (-dx * e.u.1 + dy * e.u.0) / det;
            s * s + t * t <= 1.0
        };
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut k = 0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let (fx, fy) = (
                            x as f64 - 0.375 + sx as f64 * 0.25,
                            y as f64 - 0.375 + sy as f64 * 0.25,
                        );
                        k += usize::from(inside(fx, fy));
                    }
                }
                img[y * w + x] = (200.0 - 140.0 * k as f64 / 16.0).round() as u8;
            }
        }
        img
    }

    #[test]
    fn a_careless_ellipse_is_brought_onto_the_rim() {
        let truth = Ellipse {
            centre: (160.3, 120.7),
            u: (38.0 * 0.94, 38.0 * 0.34),
            v: (-11.0 * 0.34, 11.0 * 0.94),
        };
        let img = disk(&truth, 320, 240);
        let view = GrayView::new(&img, 320, 240, 320).unwrap_or_else(|e| panic!("{e}"));
        // Handles 2-3 px off, as a person drops them.
        let guess = Ellipse {
            centre: (162.0, 119.0),
            u: (37.0, 15.0),
            v: (-6.0, 12.5),
        };
        let got = refine_ellipse(&view, &guess, &OutlineConfig::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let dc = ((got.centre.0 - truth.centre.0).powi(2)
            + (got.centre.1 - truth.centre.1).powi(2))
        .sqrt();
        assert!(dc < 0.15, "centre {:?} vs {:?}", got.centre, truth.centre);
        for t in 0..16 {
            let p = got.point(t as f64 / 16.0 * std::f64::consts::TAU);
            assert!(ellipse_distance(&truth, p) < 0.2, "rim point {p:?}");
        }
    }

    #[test]
    fn no_rim_in_a_flat_image_is_an_error_and_a_flat_guess_too() {
        let img = vec![128u8; 320 * 240];
        let view = GrayView::new(&img, 320, 240, 320).unwrap_or_else(|e| panic!("{e}"));
        let guess = Ellipse {
            centre: (160.0, 120.0),
            u: (30.0, 0.0),
            v: (0.0, 10.0),
        };
        let e = refine_ellipse(&view, &guess, &OutlineConfig::default());
        assert!(matches!(e, Err(EllipseError::NoEdge { .. })), "{e:?}");
        let flat = Ellipse {
            v: (0.0, 0.5),
            ..guess
        };
        assert_eq!(
            refine_ellipse(&view, &flat, &OutlineConfig::default()),
            Err(EllipseError::Degenerate)
        );
    }
}
