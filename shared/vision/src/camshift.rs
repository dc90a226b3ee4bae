//! `cv::meanShift` and `cv::CamShift`, generic over where the probability image's
//! moments come from ([`MomentSource`]): a full back-projection ([`GrayView`]) or the
//! lazily evaluated fast path ([`crate::fast::LazyBackProjection`]). Both give the same
//! integer moments, and everything after the moments is this one code path, so the two
//! cannot diverge.

use crate::error::VisionError;
use crate::image::GrayView;
use crate::simd::Simd;

/// OpenCV's `cvRound`: round half to even.
#[inline]
fn cv_round(v: f64) -> i32 {
    v.round_ties_even() as i32
}

/// Integer rectangle as `cv::Rect` (x, y of the top-left pixel; width, height).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct Rect {
    pub x: i32,
    pub y: i32,
    pub width: i32,
    pub height: i32,
}

impl Rect {
    pub const fn new(x: i32, y: i32, width: i32, height: i32) -> Self {
        Self {
            x,
            y,
            width,
            height,
        }
    }

    pub fn area(&self) -> i64 {
        i64::from(self.width.max(0)) * i64::from(self.height.max(0))
    }

    pub fn is_empty(&self) -> bool {
        self.width <= 0 || self.height <= 0
    }

    /// `a & b` as OpenCV defines it: an empty intersection is the all-zero rect.
    pub fn intersect(&self, other: &Rect) -> Rect {
        if self.is_empty() || other.is_empty() {
            return Rect::default();
        }
        let x0 = self.x.max(other.x);
        let y0 = self.y.max(other.y);
        let x1 = (i64::from(self.x) + i64::from(self.width))
            .min(i64::from(other.x) + i64::from(other.width));
        let y1 = (i64::from(self.y) + i64::from(self.height))
            .min(i64::from(other.y) + i64::from(other.height));
        if x1 <= i64::from(x0) || y1 <= i64::from(y0) {
            return Rect::default();
        }
        Rect::new(
            x0,
            y0,
            (x1 - i64::from(x0)) as i32,
            (y1 - i64::from(y0)) as i32,
        )
    }
}

/// `cv::TermCriteria` for meanShift: `max_count` is TermCriteria::COUNT, `epsilon` is
/// TermCriteria::EPS; a missing one takes OpenCV's default (100 iterations / eps 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TermCriteria {
    pub max_count: Option<u32>,
    pub epsilon: Option<f64>,
}

impl TermCriteria {
    /// COUNT | EPS.
    pub const fn new(max_count: u32, epsilon: f64) -> Self {
        Self {
            max_count: Some(max_count),
            epsilon: Some(epsilon),
        }
    }
    /// The camshift sample's (EPS | COUNT, 10, 1).
    pub const OPENCV_SAMPLE: Self = Self::new(10, 1.0);
}

impl Default for TermCriteria {
    fn default() -> Self {
        Self::OPENCV_SAMPLE
    }
}

/// Raw moments up to order 2 of a window, in coordinates local to the window's
/// top-left pixel (as `cv::moments` on a ROI). Exact integers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RawMoments {
    pub m00: u64,
    pub m10: u64,
    pub m01: u64,
    pub m20: u64,
    pub m11: u64,
    pub m02: u64,
}

impl RawMoments {
    /// Adds one row's sums (s0 = sum v, s1 = sum x v, s2 = sum x^2 v) at local row `y`.
    #[inline]
    pub(crate) fn add_row(&mut self, y: u64, s0: u64, s1: u64, s2: u64) {
        self.m00 += s0;
        self.m10 += s1;
        self.m01 += y * s0;
        self.m20 += s2;
        self.m11 += y * s1;
        self.m02 += y * y * s0;
    }
}

/// Pixels per chunk in the row sums: within a chunk the weights t and t^2 are small
/// constants (t < 16), so the inner sums are u32 multiply-adds that vectorise; each
/// chunk is then shifted to its column x0 exactly in u64 via
/// sum (x0+t)^2 v = x0^2 c0 + 2 x0 c1 + c2.
const CHUNK: usize = 16;

/// Sum v, sum x v and (if `second`, else 0) sum x^2 v over one row, x from 0. Exact.
/// The leading whole vectors run on `simd`, the rest in [`scalar_row_sums`].
#[inline]
pub(crate) fn row_sums(row: &[u8], second: bool, simd: Simd) -> (u64, u64, u64) {
    let ([w0, w1, w2], done) = crate::simd::row_sums(row, second, simd);
    let (s0, s1, s2) = scalar_row_sums(&row[done..], done as u64, second);
    (w0 + s0, w1 + s1, w2 + s2)
}

/// The same sums over `row` whose first pixel is column `base`.
fn scalar_row_sums(row: &[u8], base: u64, second: bool) -> (u64, u64, u64) {
    let (mut s0, mut s1, mut s2) = (0u64, 0u64, 0u64);
    let chunks = row.chunks_exact(CHUNK);
    let tail = chunks.remainder();
    for (ci, c) in chunks.enumerate() {
        let x0 = base + (ci * CHUNK) as u64;
        let (mut c0, mut c1, mut c2) = (0u32, 0u32, 0u32);
        for (t, &v) in c.iter().enumerate() {
            let v = u32::from(v);
            c0 += v;
            c1 += t as u32 * v;
            if second {
                c2 += (t * t) as u32 * v;
            }
        }
        let (c0, c1, c2) = (u64::from(c0), u64::from(c1), u64::from(c2));
        s0 += c0;
        s1 += x0 * c0 + c1;
        if second {
            s2 += x0 * x0 * c0 + 2 * x0 * c1 + c2;
        }
    }
    let tail_base = base + (row.len() - tail.len()) as u64;
    for (t, &v) in tail.iter().enumerate() {
        let (x, v) = (tail_base + t as u64, u64::from(v));
        s0 += v;
        s1 += x * v;
        if second {
            s2 += x * x * v;
        }
    }
    (s0, s1, s2)
}

/// Moments of rows of a probability image: the rows are the window's pixels.
pub(crate) fn moments_of_rows<'r>(
    rows: impl Iterator<Item = &'r [u8]>,
    second_order: bool,
    simd: Simd,
) -> RawMoments {
    let mut m = RawMoments::default();
    for (y, row) in rows.enumerate() {
        let (s0, s1, s2) = row_sums(row, second_order, simd);
        m.add_row(y as u64, s0, s1, s2);
    }
    m
}

/// Where meanShift / CamShift read the probability image.
pub trait MomentSource {
    /// Image size in pixels.
    fn size(&self) -> (i32, i32);
    /// Raw moments of `r`, which is non-empty and inside the image. Second-order
    /// moments may be left 0 unless `second_order`.
    fn moments(&mut self, r: Rect, second_order: bool) -> RawMoments;
}

impl MomentSource for GrayView<'_> {
    fn size(&self) -> (i32, i32) {
        (self.width() as i32, self.height() as i32)
    }
    fn moments(&mut self, r: Rect, second_order: bool) -> RawMoments {
        GraySource::new(*self, Simd::best()).moments(r, second_order)
    }
}

/// A probability image read with row sums on a chosen SIMD path (a [`GrayView`] uses
/// the CPU's widest).
#[derive(Debug, Clone, Copy)]
pub struct GraySource<'a> {
    view: GrayView<'a>,
    simd: Simd,
}

impl<'a> GraySource<'a> {
    /// `simd` is clamped to what this CPU runs.
    pub fn new(view: GrayView<'a>, simd: Simd) -> Self {
        Self {
            view,
            simd: simd.min(Simd::best()),
        }
    }
}

impl MomentSource for GraySource<'_> {
    fn size(&self) -> (i32, i32) {
        (self.view.width() as i32, self.view.height() as i32)
    }
    fn moments(&mut self, r: Rect, second_order: bool) -> RawMoments {
        let (x0, x1) = (r.x as usize, (r.x + r.width) as usize);
        let rows = (r.y as usize..(r.y + r.height) as usize).map(|y| &self.view.row(y)[x0..x1]);
        moments_of_rows(rows, second_order, self.simd)
    }
}

/// A 2-D point in f32 (OpenCV's Point2f).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Point2f {
    pub x: f32,
    pub y: f32,
}

/// A 2-D point in f64.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Point2 {
    pub x: f64,
    pub y: f64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Size2f {
    pub width: f32,
    pub height: f32,
}

/// `cv::RotatedRect` as CamShift fills it: `size.height` is the major axis length,
/// `size.width` the minor (both 4 sigma), `angle_deg` in [0, 180) is the direction of the
/// `width` side, so the major axis points along `angle_deg - 90`. `center` is the centre
/// of the new window, not the centroid. All zero when the window held no mass.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RotatedRect {
    pub center: Point2f,
    pub size: Size2f,
    pub angle_deg: f32,
}

impl RotatedRect {
    /// CamShift's "nothing found" value.
    pub fn is_empty(&self) -> bool {
        *self == RotatedRect::default()
    }

    fn axis(&self, half: f32, dir_deg: f64) -> (Point2, Point2) {
        let (s, c) = dir_deg.to_radians().sin_cos();
        let h = f64::from(half) / 2.0;
        let (cx, cy) = (f64::from(self.center.x), f64::from(self.center.y));
        (
            Point2 {
                x: cx + h * c,
                y: cy + h * s,
            },
            Point2 {
                x: cx - h * c,
                y: cy - h * s,
            },
        )
    }

    /// Major-axis endpoints (p1, p2) = centre +- (height / 2)(cos phi, sin phi) with
    /// phi = angle - 90 deg (x right, y down). Since phi is in [-90, 90), p1 is never left
    /// of p2.
    pub fn major_axis(&self) -> (Point2, Point2) {
        self.axis(self.size.height, f64::from(self.angle_deg) - 90.0)
    }

    /// Minor-axis endpoints: centre +- (width / 2)(cos angle, sin angle).
    pub fn minor_axis(&self) -> (Point2, Point2) {
        self.axis(self.size.width, f64::from(self.angle_deg))
    }
}

/// meanShift's result: the final window and OpenCV's return value (iterations).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MeanShift {
    pub window: Rect,
    pub iterations: u32,
}

/// CamShift's result. `window` is what OpenCV writes back into its window argument;
/// `grown` is the meanShift window grown by 10 px where the box moments were taken, and
/// `moments` are those moments (so callers can judge the mass behind the box).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CamShift {
    pub rect: RotatedRect,
    pub window: Rect,
    pub grown: Rect,
    pub moments: RawMoments,
    pub iterations: u32,
}

impl CamShift {
    /// True when the grown window held no mass (CamShift returned an all-zero box and
    /// kept the grown window).
    pub fn is_empty(&self) -> bool {
        self.moments.m00 == 0
    }
}

/// `cv::meanShift(prob, window, criteria)`.
pub fn mean_shift<S: MomentSource + ?Sized>(
    src: &mut S,
    window: Rect,
    criteria: TermCriteria,
) -> Result<MeanShift, VisionError> {
    if window.is_empty() {
        return Err(VisionError::EmptyWindow(window));
    }
    let (w, h) = src.size();
    let image = Rect::new(0, 0, w, h);
    // The clipped input window's size is what the shift centres on, even after the
    // moving window is re-centred (OpenCV uses `window`, not `cur_rect`, there).
    let clipped = window.intersect(&image);
    let eps = criteria.epsilon.map_or(1.0, |e| e.max(0.0));
    let eps = f64::from(cv_round(eps * eps));
    let niters = criteria.max_count.map_or(100, |n| n.max(1));

    let mut cur = window;
    let mut prev: Option<(Rect, AbsMoments)> = None;
    let mut i = 0;
    while i < niters {
        cur = cur.intersect(&image);
        if cur == Rect::default() {
            cur.x = w / 2;
            cur.y = h / 2;
        }
        cur.width = cur.width.max(1);
        cur.height = cur.height.max(1);
        let abs = match prev {
            Some((pr, pm)) => shifted_moments(src, pr, pm, cur),
            None => AbsMoments::of(src, cur),
        };
        prev = Some((cur, abs));
        let m = abs.local(cur);
        if m.m00 == 0 {
            break;
        }
        let m00 = m.m00 as f64;
        let dx = cv_round(m.m10 as f64 / m00 - f64::from(clipped.width) * 0.5);
        let dy = cv_round(m.m01 as f64 / m00 - f64::from(clipped.height) * 0.5);
        let nx = (cur.x + dx).max(0).min(w - cur.width);
        let ny = (cur.y + dy).max(0).min(h - cur.height);
        let (dx, dy) = (nx - cur.x, ny - cur.y);
        cur.x = nx;
        cur.y = ny;
        if f64::from(dx * dx + dy * dy) < eps {
            break;
        }
        i += 1;
    }
    Ok(MeanShift {
        window: cur,
        iterations: i,
    })
}

/// Order 0 and 1 moments in image coordinates, so that moments of overlapping
/// windows can be combined. Exact integers; wrapping arithmetic is exact here because
/// every final value is a true non-negative sum that fits in u64.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct AbsMoments {
    m00: u64,
    m10: u64,
    m01: u64,
}

impl AbsMoments {
    fn of<S: MomentSource + ?Sized>(src: &mut S, r: Rect) -> Self {
        if r.is_empty() {
            return Self::default();
        }
        let m = src.moments(r, false);
        Self {
            m00: m.m00,
            m10: m.m10 + r.x as u64 * m.m00,
            m01: m.m01 + r.y as u64 * m.m00,
        }
    }
    fn add(self, o: Self) -> Self {
        Self {
            m00: self.m00.wrapping_add(o.m00),
            m10: self.m10.wrapping_add(o.m10),
            m01: self.m01.wrapping_add(o.m01),
        }
    }
    fn sub(self, o: Self) -> Self {
        Self {
            m00: self.m00.wrapping_sub(o.m00),
            m10: self.m10.wrapping_sub(o.m10),
            m01: self.m01.wrapping_sub(o.m01),
        }
    }
    /// Back to coordinates local to `r`, as cv::moments on the ROI gives them.
    fn local(self, r: Rect) -> RawMoments {
        RawMoments {
            m00: self.m00,
            m10: self.m10.wrapping_sub(r.x as u64 * self.m00),
            m01: self.m01.wrapping_sub(r.y as u64 * self.m00),
            ..RawMoments::default()
        }
    }
}

/// `r` minus `inner` (which lies inside `r`) as up to four disjoint rectangles.
fn difference(r: Rect, inner: Rect) -> [Rect; 4] {
    let (rx1, ry1) = (r.x + r.width, r.y + r.height);
    let (ix1, iy1) = (inner.x + inner.width, inner.y + inner.height);
    [
        Rect::new(r.x, r.y, inner.x - r.x, r.height),
        Rect::new(ix1, r.y, rx1 - ix1, r.height),
        Rect::new(inner.x, r.y, inner.width, inner.y - r.y),
        Rect::new(inner.x, iy1, inner.width, ry1 - iy1),
    ]
}

/// Moments of `new` from those of `old`: subtract what leaves, add what enters.
/// meanShift windows keep their size and move a few pixels, so this reads a thin
/// border instead of the whole window; when the two barely overlap it reads `new`.
fn shifted_moments<S: MomentSource + ?Sized>(
    src: &mut S,
    old: Rect,
    old_m: AbsMoments,
    new: Rect,
) -> AbsMoments {
    let inter = old.intersect(&new);
    if inter.area() * 2 < new.area() {
        return AbsMoments::of(src, new);
    }
    let mut m = old_m;
    for r in difference(old, inter) {
        m = m.sub(AbsMoments::of(src, r));
    }
    for r in difference(new, inter) {
        m = m.add(AbsMoments::of(src, r));
    }
    m
}

/// Pixels CamShift adds on each side of the meanShift window before taking the moments.
const TOLERANCE: i32 = 10;

/// `cv::CamShift(prob, window, criteria)`.
pub fn cam_shift<S: MomentSource + ?Sized>(
    src: &mut S,
    window: Rect,
    criteria: TermCriteria,
) -> Result<CamShift, VisionError> {
    let ms = mean_shift(src, window, criteria)?;
    let (w, h) = src.size();
    // OpenCV's order: move the origin (clamped at 0), then grow by 2*TOLERANCE and clip
    // the far side, so a clamped origin extends the far side by more than 10 px.
    let mut win = ms.window;
    win.x = (win.x - TOLERANCE).max(0);
    win.y = (win.y - TOLERANCE).max(0);
    win.width += 2 * TOLERANCE;
    if win.x + win.width > w {
        win.width = w - win.x;
    }
    win.height += 2 * TOLERANCE;
    if win.y + win.height > h {
        win.height = h - win.y;
    }
    let grown = win;
    let m = src.moments(grown, true);
    if m.m00 == 0 {
        return Ok(CamShift {
            rect: RotatedRect::default(),
            window: grown,
            grown,
            moments: m,
            iterations: ms.iterations,
        });
    }
    let (m00, m10, m01) = (m.m00 as f64, m.m10 as f64, m.m01 as f64);
    let (m20, m11, m02) = (m.m20 as f64, m.m11 as f64, m.m02 as f64);
    // Central moments exactly as cv::Moments computes them.
    let inv = 1.0 / m00;
    let (cx, cy) = (m10 * inv, m01 * inv);
    let mu20 = m20 - m10 * cx;
    let mu11 = m11 - m10 * cy;
    let mu02 = m02 - m01 * cy;

    let xc = cv_round(m10 * inv + f64::from(grown.x));
    let yc = cv_round(m01 * inv + f64::from(grown.y));
    let (a, b, c) = (mu20 * inv, mu11 * inv, mu02 * inv);
    let square = (4.0 * b * b + (a - c) * (a - c)).sqrt();
    let mut theta = (2.0 * b).atan2(a - c + square);
    let mut cs = theta.cos();
    let mut sn = theta.sin();
    let rotate_a = (cs * cs * mu20 + 2.0 * cs * sn * mu11 + sn * sn * mu02).max(0.0);
    let rotate_c = (sn * sn * mu20 - 2.0 * cs * sn * mu11 + cs * cs * mu02).max(0.0);
    let mut length = (rotate_a * inv).sqrt() * 4.0;
    let mut width = (rotate_c * inv).sqrt() * 4.0;
    if length < width {
        std::mem::swap(&mut length, &mut width);
        std::mem::swap(&mut cs, &mut sn);
        theta = std::f64::consts::FRAC_PI_2 - theta;
    }

    let t0 = cv_round((length * cs).abs());
    let t1 = cv_round((width * sn).abs());
    let new_w = (t0.max(t1) + 2).min((w - xc) * 2);
    let t0 = cv_round((length * sn).abs());
    let t1 = cv_round((width * cs).abs());
    let new_h = (t0.max(t1) + 2).min((h - yc) * 2);
    let mut nw = Rect::new(0, 0, new_w, new_h);
    nw.x = (xc - nw.width / 2).max(0);
    nw.y = (yc - nw.height / 2).max(0);
    nw.width = (w - nw.x).min(nw.width);
    nw.height = (h - nw.y).min(nw.height);

    let mut angle = ((std::f64::consts::FRAC_PI_2 + theta) * 180.0 / std::f64::consts::PI) as f32;
    while angle < 0.0 {
        angle += 360.0;
    }
    while angle >= 360.0 {
        angle -= 360.0;
    }
    if angle >= 180.0 {
        angle -= 180.0;
    }
    let rect = RotatedRect {
        center: Point2f {
            x: nw.x as f32 + nw.width as f32 * 0.5,
            y: nw.y as f32 + nw.height as f32 * 0.5,
        },
        size: Size2f {
            width: width as f32,
            height: length as f32,
        },
        angle_deg: angle,
    };
    Ok(CamShift {
        rect,
        window: nw,
        grown,
        moments: m,
        iterations: ms.iterations,
    })
}

#[cfg(test)]
mod tests;
