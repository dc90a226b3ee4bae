//! OpenCV's 8-bit RGB->HSV conversion (`COLOR_RGB2HSV`, H in 0..=179), fixed point with
//! a 12-bit shift. Frames here are RGB; OpenCV's scripts load BGR and use
//! `COLOR_BGR2HSV`, which is the same arithmetic on the same (r, g, b) triple.

use crate::image::RgbView;

const SHIFT: u32 = 12;
const HALF: i32 = 1 << (SHIFT - 1);

/// round((255 << 12) / v). The quotient never has a fractional part of exactly 1/2
/// (that would need 2^13 to divide v), so integer round-half-up equals OpenCV's cvRound.
pub(crate) const SDIV: [i32; 256] = {
    let mut t = [0i32; 256];
    let mut i = 1;
    while i < 256 {
        let num = 255 << SHIFT;
        t[i] = (2 * num + i as i32) / (2 * i as i32);
        i += 1;
    }
    t
};

/// round((180 << 12) / (6 d)); no ties for the same reason as [`SDIV`].
pub(crate) const HDIV: [i32; 256] = {
    let mut t = [0i32; 256];
    let mut i = 1;
    while i < 256 {
        let num = 180 << SHIFT;
        let den = 6 * i as i32;
        t[i] = (2 * num + den) / (2 * den);
        i += 1;
    }
    t
};

/// Saturation from V (= max) and diff (= max - min).
#[inline(always)]
pub(crate) fn saturation(v: i32, diff: i32) -> i32 {
    (diff * SDIV[v as usize] + HALF) >> SHIFT
}

/// Hue 0..=179 from the channels, V and diff. Ties between channels resolve R first,
/// then G, as OpenCV does.
#[inline(always)]
pub(crate) fn hue(r: i32, g: i32, b: i32, v: i32, diff: i32) -> i32 {
    let h = if v == r {
        g - b
    } else if v == g {
        b - r + 2 * diff
    } else {
        r - g + 4 * diff
    };
    let h = (h * HDIV[diff as usize] + HALF) >> SHIFT;
    if h < 0 { h + 180 } else { h }
}

/// One pixel: `[r, g, b]` -> `[h, s, v]`.
#[inline]
pub fn rgb_to_hsv(rgb: [u8; 3]) -> [u8; 3] {
    let (r, g, b) = (rgb[0] as i32, rgb[1] as i32, rgb[2] as i32);
    let v = r.max(g).max(b);
    let diff = v - r.min(g).min(b);
    [
        hue(r, g, b, v, diff) as u8,
        saturation(v, diff) as u8,
        v as u8,
    ]
}

/// An owned, tightly packed HSV8 image (interleaved H, S, V), what `cv2.cvtColor` returns.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HsvImage {
    data: Vec<u8>,
    width: usize,
    height: usize,
}

impl HsvImage {
    /// Full-frame conversion (OpenCV's first pass).
    pub fn from_rgb(frame: RgbView<'_>) -> Self {
        let mut out = Self {
            data: Vec::new(),
            width: 0,
            height: 0,
        };
        out.convert(frame);
        out
    }

    /// Converts into this image, reusing its allocation.
    pub fn convert(&mut self, frame: RgbView<'_>) {
        self.width = frame.width();
        self.height = frame.height();
        self.data.resize(self.width * self.height * 3, 0);
        for (y, out) in self.data.chunks_exact_mut(self.width * 3).enumerate() {
            for (px, o) in frame.row(y).chunks_exact(3).zip(out.chunks_exact_mut(3)) {
                o.copy_from_slice(&rgb_to_hsv([px[0], px[1], px[2]]));
            }
        }
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = 3 * (y * self.width + x);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
    pub fn as_slice(&self) -> &[u8] {
        &self.data
    }

    /// `cv2.inRange(hsv, lo, hi)`: 255 where every channel is within its inclusive
    /// bounds, else 0. Bounds are already-rounded integers.
    pub fn in_range(&self, lo: [u8; 3], hi: [u8; 3]) -> crate::GrayImage {
        let data = self
            .data
            .chunks_exact(3)
            .map(|p| {
                let inside = (0..3).all(|c| lo[c] <= p[c] && p[c] <= hi[c]);
                if inside { 255 } else { 0 }
            })
            .collect();
        crate::GrayImage::from_raw(data, self.width, self.height)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Independent floating-point formulation (hue in half-degrees, S in 0..255).
    fn reference_f64(rgb: [u8; 3]) -> (f64, f64, u8) {
        let (r, g, b) = (rgb[0] as f64, rgb[1] as f64, rgb[2] as f64);
        let v = r.max(g).max(b);
        let mn = r.min(g).min(b);
        let d = v - mn;
        let s = if v > 0.0 { 255.0 * d / v } else { 0.0 };
        let h = if d == 0.0 {
            0.0
        } else if v == r {
            60.0 * (g - b) / d
        } else if v == g {
            120.0 + 60.0 * (b - r) / d
        } else {
            240.0 + 60.0 * (r - g) / d
        };
        let h = (h / 2.0).rem_euclid(180.0);
        (h, s, v as u8)
    }

    fn check_against_f64(rgb: [u8; 3]) {
        let [h, s, v] = rgb_to_hsv(rgb);
        let (hf, sf, vf) = reference_f64(rgb);
        assert!(h < 180, "{rgb:?} -> h {h}");
        assert_eq!(v, vf, "{rgb:?}");
        let dh = (h as f64 - hf).abs();
        let dh = dh.min(180.0 - dh);
        // Fixed point: the rounded table entries (error <= 1/2) add at most
        // 5*255*0.5/4096 = 0.156 (hue) and 255*0.5/4096 = 0.031 (saturation) to the
        // final rounding's 0.5.
        assert!(dh <= 0.657, "{rgb:?}: h {h} vs {hf}");
        assert!((s as f64 - sf).abs() <= 0.532, "{rgb:?}: s {s} vs {sf}");
    }

    #[test]
    fn all_colours_agree_with_f64_formulation() {
        // All 2^24 in release; every 3rd r and g (all b) in debug builds to stay quick.
        // The cv2 digest test below covers all 2^24 exactly in both.
        let step = if cfg!(debug_assertions) { 3 } else { 1 };
        for r in (0..=255u8).step_by(step).chain([254, 255]) {
            for g in (0..=255u8).step_by(step).chain([254, 255]) {
                for b in 0..=255u8 {
                    check_against_f64([r, g, b]);
                }
            }
        }
    }

    #[test]
    fn hand_checked_values() {
        // Worked by hand from the fixed-point rules and confirmed with cv2.cvtColor.
        assert_eq!(rgb_to_hsv([255, 0, 0]), [0, 255, 255]);
        assert_eq!(rgb_to_hsv([0, 255, 0]), [60, 255, 255]);
        assert_eq!(rgb_to_hsv([0, 0, 255]), [120, 255, 255]);
        assert_eq!(rgb_to_hsv([255, 255, 0]), [30, 255, 255]);
        assert_eq!(rgb_to_hsv([0, 255, 255]), [90, 255, 255]);
        assert_eq!(rgb_to_hsv([255, 0, 255]), [150, 255, 255]);
        assert_eq!(rgb_to_hsv([128, 128, 128]), [0, 0, 128]);
        assert_eq!(rgb_to_hsv([0, 0, 0]), [0, 0, 0]);
        // r max, g < b: h = (g-b)*hdiv[diff]: (0-1)*482+2048 >> 12 = 0 (rounds to 0, not 179)
        assert_eq!(rgb_to_hsv([255, 0, 1]), [0, 255, 255]);
        // (255,0,20): h = -20*482 = -9640, +2048 = -7592 >> 12 = -2 -> 178
        assert_eq!(rgb_to_hsv([255, 0, 20]), [178, 255, 255]);
        // S for v=200, diff=100: (100*5222+2048) >> 12 = 127 (5222 = round(1044480/200)),
        // although 255*100/200 = 127.5 exactly.
        assert_eq!(rgb_to_hsv([200, 100, 150]), [165, 127, 200]);
        assert_eq!(SDIV[200], 5222);
        assert_eq!(HDIV[255], 482);
    }

    /// Order-sensitive digest over all 2^24 colours in r-major order, identical to the
    /// one `scripts/camshift_conformance.py --hsv-digest` prints from cv2.cvtColor.
    pub(crate) fn digest_all_colours(f: impl Fn([u8; 3]) -> [u8; 3]) -> u64 {
        let mut acc = 0u64;
        for i in 0u64..(1 << 24) {
            let rgb = [(i >> 16) as u8, (i >> 8) as u8, i as u8];
            let [h, s, v] = f(rgb);
            let w = i.wrapping_mul(2_654_435_761).wrapping_add(1);
            let val = ((h as u64) << 16 | (s as u64) << 8 | v as u64) + 1;
            acc = acc.wrapping_add(w.wrapping_mul(val));
        }
        acc
    }

    #[test]
    fn all_2_pow_24_colours_match_cv2_digest() {
        assert_eq!(digest_all_colours(rgb_to_hsv), CV2_HSV_DIGEST);
    }

    /// From cv2 5.1.0 (`python scripts/camshift_conformance.py --hsv-digest`).
    const CV2_HSV_DIGEST: u64 = 6_822_244_286_973_893_824;

    #[test]
    fn image_conversion_and_in_range() {
        let px = [255u8, 0, 0, 10, 10, 10, 0, 0, 200, 0, 0, 20];
        let frame = RgbView::packed(&px, 2, 2).unwrap();
        let hsv = HsvImage::from_rgb(frame);
        assert_eq!(hsv.pixel(1, 0), [0, 0, 10]);
        assert_eq!(hsv.pixel(0, 1), [120, 255, 200]);
        let m = hsv.in_range([0, 60, 32], [180, 255, 255]);
        assert_eq!(m.as_slice(), &[255, 0, 255, 0]);
    }
}
