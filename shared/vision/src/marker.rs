//! A calibration marker's image: a small disc of a colour nothing else in view has
//! (magenta by default), found over a frame or a window of it, its centre to a fraction
//! of a pixel.
//!
//! The mask is chromatic, so shading does not move it: a pixel belongs to the marker
//! when its green is well below both red and blue and red and blue are alike (magenta at
//! any brightness above `min_value`). The centre is the centroid of those pixels, each
//! weighted by its chroma's share of the disc's own, which is the share of the pixel
//! the disc covers (its colour is the mix of the disc's and the background's): the rim
//! does not snap the centre to the pixel grid.

use crate::RgbView;

/// What the marker looks like.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DotSpec {
    /// The disc's own chroma, min(red, blue) − green, at least this (DN).
    pub min_chroma: u8,
    /// The brighter of red and blue at least this (DN).
    pub min_value: u8,
    /// Red and blue may differ by at most this share of the brighter.
    pub max_red_blue_ratio: f64,
    /// The disc's area in pixels, to tell it from noise and from something large.
    pub min_area: f64,
    pub max_area: f64,
}

impl Default for DotSpec {
    fn default() -> Self {
        DotSpec {
            min_chroma: 60,
            min_value: 80,
            max_red_blue_ratio: 0.15,
            min_area: 4.0,
            max_area: 4000.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dot {
    /// Centre (px, OpenCV convention: pixel centres at integers).
    pub x: f64,
    pub y: f64,
    /// Weighted area (px).
    pub area: f64,
}

/// Why no marker was taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DotOutcome {
    Found(Dot),
    /// No disc of the marker's colour within the area bounds (nothing, a speck, a blob
    /// too large or wider than one disc, or one cut by the window's edge).
    NotSeen,
    /// More than one disc (two markers, or something else of that colour): no single
    /// centre to give; `area` is theirs together.
    Ambiguous {
        area: f64,
    },
}

/// A pixel's marker chroma (min(red, blue) − green) when its colour is the marker's
/// hue (red and blue alike, bright enough), else `None`. Linear in how much of the pixel
/// the disc covers, as its colour is the mix of the disc's and the background's.
fn chroma(p: [u8; 3], s: &DotSpec) -> Option<f64> {
    let (r, g, b) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
    let hi = r.max(b);
    (hi >= f64::from(s.min_value) && (r - b).abs() <= s.max_red_blue_ratio * hi)
        .then_some(r.min(b) - g)
}

/// Pixels weaker than this share of the disc's own chroma are left out (noise on the
/// background); above it each pixel weighs its share, so a rim pixel counts as much as
/// the disc covers it.
const RIM_SHARE: f64 = 0.15;

/// The marker in `view` within `[x, y, w, h]` (clipped to the frame; the whole frame
/// when `None`): the one disc [`find_dots`] finds there.
pub fn find_dot(view: RgbView<'_>, spec: &DotSpec, window: Option<[usize; 4]>) -> DotOutcome {
    let dots = find_dots(view, spec, window);
    match dots.as_slice() {
        [] => DotOutcome::NotSeen,
        [d] => DotOutcome::Found(*d),
        more => DotOutcome::Ambiguous {
            area: more.iter().map(|d| d.area).sum(),
        },
    }
}

/// Every disc of the marker's colour in `view` within `[x, y, w, h]` (a grid plate's
/// dots): the pixels of the marker's hue above [`RIM_SHARE`] of the strongest,
/// grouped into 8-connected blobs, each blob's centre the chroma-weighted centroid the
/// module's head describes (weights against the blob's own strongest chroma). Blobs
/// outside the area bounds, spread wider than one disc (two dots touching) or touching
/// the window's edge (cut by it or by the image's) are left out; order: as found, row
/// by row.
pub fn find_dots(view: RgbView<'_>, spec: &DotSpec, window: Option<[usize; 4]>) -> Vec<Dot> {
    let [x0, y0, w, h] = window.unwrap_or([0, 0, view.width(), view.height()]);
    let (x1, y1) = ((x0 + w).min(view.width()), (y0 + h).min(view.height()));
    let (x0, y0) = (x0.min(x1), y0.min(y1));
    let (w, h) = (x1 - x0, y1 - y0);
    let mut chroma_at = vec![0.0f64; w * h];
    let mut full = 0.0f64;
    for y in 0..h {
        let row = view.row(y0 + y);
        for x in 0..w {
            let i = 3 * (x0 + x);
            if let Some(c) = chroma([row[i], row[i + 1], row[i + 2]], spec) {
                chroma_at[y * w + x] = c;
                full = full.max(c);
            }
        }
    }
    if full < f64::from(spec.min_chroma) {
        return Vec::new();
    }
    let keep = RIM_SHARE * full;
    let mut seen = vec![false; w * h];
    let (mut dots, mut stack, mut blob) = (Vec::new(), Vec::new(), Vec::new());
    for start in 0..w * h {
        if seen[start] || chroma_at[start] < keep {
            continue;
        }
        // One blob by flood fill.
        seen[start] = true;
        stack.push(start);
        blob.clear();
        while let Some(i) = stack.pop() {
            blob.push(i);
            let (x, y) = (i % w, i / w);
            for ny in y.saturating_sub(1)..(y + 2).min(h) {
                for nx in x.saturating_sub(1)..(x + 2).min(w) {
                    let j = ny * w + nx;
                    if !seen[j] && chroma_at[j] >= keep {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        let own = blob.iter().map(|&i| chroma_at[i]).fold(0.0, f64::max);
        if own < f64::from(spec.min_chroma) {
            continue;
        }
        let (mut m, mut sx, mut sy) = (0.0, 0.0, 0.0);
        let (mut minx, mut maxx, mut miny, mut maxy) = (usize::MAX, 0, usize::MAX, 0);
        for &i in &blob {
            let (x, y) = (i % w, i / w);
            let wt = (chroma_at[i] / own).min(1.0);
            m += wt;
            sx += wt * (x0 + x) as f64;
            sy += wt * (y0 + y) as f64;
            (minx, maxx, miny, maxy) = (minx.min(x), maxx.max(x), miny.min(y), maxy.max(y));
        }
        let span = (maxx - minx).max(maxy - miny) as f64 + 1.0;
        // A blob on the window's edge may go on past it: its centre would be off.
        let cut = minx == 0 || miny == 0 || maxx + 1 == w || maxy + 1 == h;
        if cut
            || m < spec.min_area
            || m > spec.max_area
            || span > 4.0 * (m / std::f64::consts::PI).sqrt() + 3.0
        {
            continue;
        }
        dots.push(Dot {
            x: sx / m,
            y: sy / m,
            area: m,
        });
    }
    dots
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grey frame with a magenta disc at (cx, cy), radius r, rendered with 8×8
    /// supersampling (its rim mixed with the grey) and `shade` on its colour.
    fn frame(cx: f64, cy: f64, r: f64, shade: f64) -> Vec<u8> {
        let (w, h) = (160usize, 120usize);
        let mut f = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                let mut cover = 0.0;
                for sy in 0..8 {
                    for sx in 0..8 {
                        let (px, py) = (
                            x as f64 - 0.5 + (sx as f64 + 0.5) / 8.0,
                            y as f64 - 0.5 + (sy as f64 + 0.5) / 8.0,
                        );
                        if (px - cx).powi(2) + (py - cy).powi(2) <= r * r {
                            cover += 1.0 / 64.0;
                        }
                    }
                }
                let bg = [120.0, 125.0, 130.0];
                let fg = [235.0 * shade, 30.0 * shade, 225.0 * shade];
                for c in 0..3 {
                    f[3 * (y * w + x) + c] = (bg[c] * (1.0 - cover) + fg[c] * cover).round() as u8;
                }
            }
        }
        f
    }

    #[test]
    fn a_disc_is_found_to_a_twentieth_of_a_pixel_wherever_it_sits_on_the_grid() {
        for (cx, cy) in [(80.0, 60.0), (40.37, 71.81), (120.5, 30.25), (63.9, 88.12)] {
            for (r, shade) in [(3.0, 1.0), (6.0, 0.6)] {
                let f = frame(cx, cy, r, shade);
                let v = RgbView::packed(&f, 160, 120).unwrap();
                let DotOutcome::Found(d) = find_dot(v, &DotSpec::default(), None) else {
                    panic!("not found at {cx},{cy}");
                };
                let e = ((d.x - cx).powi(2) + (d.y - cy).powi(2)).sqrt();
                eprintln!("({cx}, {cy}) r {r}: off by {e:.4} px");
                assert!(e < 0.05, "({cx}, {cy}) r {r}: off by {e} px");
            }
        }
    }

    #[test]
    fn no_marker_or_two_are_said_so() {
        let grey = frame(-50.0, -50.0, 3.0, 1.0);
        let v = RgbView::packed(&grey, 160, 120).unwrap();
        assert_eq!(find_dot(v, &DotSpec::default(), None), DotOutcome::NotSeen);
        let mut two = frame(30.0, 30.0, 4.0, 1.0);
        let other = frame(120.0, 90.0, 4.0, 1.0);
        for (a, b) in two.iter_mut().zip(&other) {
            *a = (*a).max(*b);
        }
        let v = RgbView::packed(&two, 160, 120).unwrap();
        assert!(matches!(
            find_dot(v, &DotSpec::default(), None),
            DotOutcome::Ambiguous { .. }
        ));
        // Within a window around one of them, that one is found.
        let DotOutcome::Found(d) = find_dot(v, &DotSpec::default(), Some([10, 10, 40, 40])) else {
            panic!("the windowed marker");
        };
        assert!((d.x - 30.0).abs() < 0.05 && (d.y - 30.0).abs() < 0.05);
    }

    #[test]
    fn every_dot_of_a_plate_is_found_to_a_twentieth_of_a_pixel() {
        let centres: Vec<(f64, f64)> = (0..9)
            .map(|i| (30.3 + 22.0 * (i % 3) as f64, 25.7 + 21.0 * (i / 3) as f64))
            .collect();
        let mut f = frame(-50.0, -50.0, 3.0, 1.0);
        for &(cx, cy) in &centres {
            let one = frame(cx, cy, 4.0, 0.8);
            // The discs are apart: a pixel not the background's grey is this disc's.
            for (a, b) in f.chunks_exact_mut(3).zip(one.chunks_exact(3)) {
                if b != [120, 125, 130] {
                    a.copy_from_slice(b);
                }
            }
        }
        // A speck of the marker's colour, too small for a disc.
        f[3 * (100 * 160 + 150)..3 * (100 * 160 + 150) + 3].copy_from_slice(&[200, 20, 190]);
        let v = RgbView::packed(&f, 160, 120).unwrap();
        let dots = find_dots(v, &DotSpec::default(), None);
        assert_eq!(dots.len(), 9, "{dots:?}");
        for &(cx, cy) in &centres {
            let e = dots
                .iter()
                .map(|d| ((d.x - cx).powi(2) + (d.y - cy).powi(2)).sqrt())
                .fold(f64::INFINITY, f64::min);
            assert!(e < 0.05, "({cx}, {cy}): off by {e} px");
        }
        // A window holds only its own dots.
        assert_eq!(
            find_dots(v, &DotSpec::default(), Some([0, 0, 45, 40])).len(),
            1
        );
    }
}
