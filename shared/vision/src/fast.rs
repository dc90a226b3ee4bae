//! The fast path: RGB -> back-projection value fused per pixel (no HSV image, no mask
//! image), evaluated only where CamShift reads it.
//!
//! Per pixel the mask test is folded into one comparison: for a fixed V, OpenCV's
//! saturation `(diff * sdiv[V] + 2048) >> 12` never decreases with diff, so
//! `S >= smin && vmin <= V <= vmax` is `diff >= dmin[V]` with a 256-entry table (V out of
//! range gets an unreachable threshold). Only pixels that pass compute the hue and look
//! it up in the model's LUT. The result equals `calcBackProject(...) & inRange(...)`
//! bit for bit (tested over all 2^24 colours).
//!
//! On x86_64 with AVX2 (detected at run time) rows are evaluated 8 pixels at a time: the
//! same integer formulas, with the three 256-entry tables read by gathers. The scalar
//! code is the fallback and the tail; a test checks both against each other on all
//! colours.

use crate::camshift::{MomentSource, RawMoments, Rect, moments_of_rows};
use crate::hsv::{hue, saturation};
use crate::image::{GrayImage, RgbView};
use crate::model::HueModel;

/// A [`HueModel`] compiled into the fused per-pixel decision.
#[derive(Debug, Clone)]
pub struct FusedKernel {
    /// Smallest max-min difference that passes the mask for each V (256 = never).
    dmin: [u16; 256],
    lut: [u8; 256],
    /// The same tables widened for 32-bit gathers.
    dmin32: [i32; 256],
    lut32: [i32; 256],
    simd: Simd,
}

/// Which row kernel runs, chosen once from the CPU's features.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Simd {
    None,
    Avx2,
    Avx512,
}

impl FusedKernel {
    pub fn new(model: &HueModel) -> Self {
        let mask = model.mask();
        let mut dmin = [256u16; 256];
        for (v, d) in dmin.iter_mut().enumerate() {
            let v8 = v as u8;
            if v8 < mask.vmin || v8 > mask.vmax {
                continue;
            }
            if let Some(first) =
                (0..=v as i32).find(|&diff| saturation(v as i32, diff) >= i32::from(mask.smin))
            {
                *d = first as u16;
            }
        }
        let lut = *model.lut();
        Self {
            dmin,
            lut,
            dmin32: dmin.map(i32::from),
            lut32: lut.map(i32::from),
            simd: simd_available(),
        }
    }

    /// The same kernel restricted to `simd` (or less, if the CPU lacks it), for
    /// comparing the paths.
    pub fn with_simd(mut self, simd: Simd) -> Self {
        let best = simd_available();
        self.simd = match (simd, best) {
            (Simd::Avx512, Simd::Avx512) => Simd::Avx512,
            (Simd::Avx512 | Simd::Avx2, Simd::Avx512 | Simd::Avx2) => Simd::Avx2,
            _ => Simd::None,
        };
        self
    }

    /// The row kernel in use.
    pub fn simd(&self) -> Simd {
        self.simd
    }

    /// Back-projection value of one RGB pixel, masked.
    #[inline(always)]
    pub fn eval(&self, r: u8, g: u8, b: u8) -> u8 {
        let v = r.max(g).max(b);
        let diff = v - r.min(g).min(b);
        if u16::from(diff) < self.dmin[v as usize] {
            return 0;
        }
        let h = hue(
            i32::from(r),
            i32::from(g),
            i32::from(b),
            i32::from(v),
            i32::from(diff),
        );
        self.lut[(h as usize) & 0xff]
    }

    /// `out[i]` = value of pixel `i` of `rgb` (3 bytes per pixel), for
    /// `min(out.len(), rgb.len() / 3)` pixels.
    #[inline]
    pub fn eval_row(&self, rgb: &[u8], out: &mut [u8]) {
        let n = out.len().min(rgb.len() / 3);
        let (rgb, out) = (&rgb[..3 * n], &mut out[..n]);
        // SAFETY: `simd` names a feature set only after it was detected on this CPU.
        #[cfg(target_arch = "x86_64")]
        let done = match self.simd {
            Simd::Avx512 => unsafe { avx512::eval_row(self, rgb, out) },
            Simd::Avx2 => unsafe { avx2::eval_row(self, rgb, out) },
            Simd::None => 0,
        };
        #[cfg(not(target_arch = "x86_64"))]
        let done = 0;
        for (o, p) in out[done..].iter_mut().zip(rgb[3 * done..].chunks_exact(3)) {
            *o = self.eval(p[0], p[1], p[2]);
        }
    }

    /// Full-frame back-projection in one pass (acquisition), into `out` (resized to the
    /// frame).
    pub fn back_project(&self, frame: RgbView<'_>, out: &mut GrayImage) {
        out.resize(frame.width(), frame.height());
        let h = frame.height();
        for y in 0..h {
            if y + PREFETCH_ROWS < h {
                prefetch(frame.row(y + PREFETCH_ROWS));
            }
            self.eval_row(frame.row(y), out.row_mut(y));
        }
    }
}

/// How many rows ahead to prefetch. A new camera frame is usually not in cache; the
/// hardware prefetcher restarts at every 4 KiB page, and asking for the rows a few ahead
/// cut a cold 640x480 pass by about a quarter (measured on the dev VM).
const PREFETCH_ROWS: usize = 6;

#[inline]
fn prefetch(bytes: &[u8]) {
    #[cfg(target_arch = "x86_64")]
    for off in (0..bytes.len()).step_by(64) {
        // SAFETY: a prefetch is only a hint and never faults; the address is inside
        // `bytes` anyway.
        unsafe {
            use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
            _mm_prefetch::<_MM_HINT_T0>(bytes.as_ptr().add(off).cast());
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = bytes;
}

fn simd_available() -> Simd {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Simd::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return Simd::Avx2;
        }
    }
    Simd::None
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::FusedKernel;
    use crate::hsv::HDIV;
    use std::arch::x86_64::*;

    /// Evaluates pixels 8 at a time while 8 whole pixels remain; returns how many.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn eval_row(k: &FusedKernel, rgb: &[u8], out: &mut [u8]) -> usize {
        let n = out.len().min(rgb.len() / 3);
        // Byte picks from two overlapping 16-byte loads at pixel offsets 0 and 8/3:
        // pixels 0..=4 from the first (bytes 0..15), 5..=7 from the second (bytes 8..23).
        const Z: i8 = -1;
        let pick = |c: i8| {
            (
                _mm_setr_epi8(
                    c,
                    c + 3,
                    c + 6,
                    c + 9,
                    c + 12,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                ),
                _mm_setr_epi8(Z, Z, Z, Z, Z, c + 7, c + 10, c + 13, Z, Z, Z, Z, Z, Z, Z, Z),
            )
        };
        let (r_lo, r_hi) = pick(0);
        let (g_lo, g_hi) = pick(1);
        let (b_lo, b_hi) = pick(2);
        let half = _mm256_set1_epi32(1 << 11);
        let k180 = _mm256_set1_epi32(180);
        let k255 = _mm256_set1_epi32(255);
        let zero = _mm256_setzero_si256();
        let mut i = 0;
        while i + 8 <= n {
            // SAFETY: pixels i..i+8 are inside `rgb` (3 * (i + 8) <= rgb.len()), so both
            // 16-byte loads (bytes 3i..3i+16 and 3i+8..3i+24) are in bounds; the 8-byte
            // store covers out[i..i+8]; gathers index 256-entry tables with values
            // masked to 0..=255.
            unsafe {
                let p = rgb.as_ptr().add(3 * i);
                let lo = _mm_loadu_si128(p.cast());
                let hi = _mm_loadu_si128(p.add(8).cast());
                let chan = |a: __m128i, b: __m128i| {
                    _mm256_cvtepu8_epi32(_mm_or_si128(
                        _mm_shuffle_epi8(lo, a),
                        _mm_shuffle_epi8(hi, b),
                    ))
                };
                let r = chan(r_lo, r_hi);
                let g = chan(g_lo, g_hi);
                let b = chan(b_lo, b_hi);
                let v = _mm256_max_epi32(_mm256_max_epi32(r, g), b);
                let mn = _mm256_min_epi32(_mm256_min_epi32(r, g), b);
                let d = _mm256_sub_epi32(v, mn);
                let dmin = _mm256_i32gather_epi32::<4>(k.dmin32.as_ptr(), v);
                let fail = _mm256_cmpgt_epi32(dmin, d);
                let h_r = _mm256_sub_epi32(g, b);
                let h_g = _mm256_add_epi32(_mm256_sub_epi32(b, r), _mm256_add_epi32(d, d));
                let h_b = _mm256_add_epi32(_mm256_sub_epi32(r, g), _mm256_slli_epi32::<2>(d));
                let is_r = _mm256_cmpeq_epi32(v, r);
                let is_g = _mm256_cmpeq_epi32(v, g);
                let h = _mm256_blendv_epi8(h_b, h_g, is_g);
                let h = _mm256_blendv_epi8(h, h_r, is_r);
                let hdiv = _mm256_i32gather_epi32::<4>(HDIV.as_ptr(), d);
                let h =
                    _mm256_srai_epi32::<12>(_mm256_add_epi32(_mm256_mullo_epi32(h, hdiv), half));
                let h = _mm256_add_epi32(h, _mm256_and_si256(_mm256_cmpgt_epi32(zero, h), k180));
                let h = _mm256_and_si256(h, k255);
                let val = _mm256_i32gather_epi32::<4>(k.lut32.as_ptr(), h);
                let val = _mm256_andnot_si256(fail, val);
                let w16 = _mm_packus_epi32(
                    _mm256_castsi256_si128(val),
                    _mm256_extracti128_si256::<1>(val),
                );
                let b8 = _mm_packus_epi16(w16, w16);
                _mm_storel_epi64(out.as_mut_ptr().add(i).cast(), b8);
            }
            i += 8;
        }
        i
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::FusedKernel;
    use crate::hsv::HDIV;
    use std::arch::x86_64::*;

    /// [`super::avx2::eval_row`] 16 pixels at a time; returns how many were done.
    ///
    /// # Safety
    /// The CPU must support AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn eval_row(k: &FusedKernel, rgb: &[u8], out: &mut [u8]) -> usize {
        let n = out.len().min(rgb.len() / 3);
        const Z: i8 = -1;
        // Per 8 pixels (24 bytes) as in the AVX2 kernel: pixels 0..=4 from a load at byte
        // 0, 5..=7 from a load at byte 8; bytes land in the low 8 of each pick.
        let pick = |c: i8| {
            (
                _mm_setr_epi8(
                    c,
                    c + 3,
                    c + 6,
                    c + 9,
                    c + 12,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                    Z,
                ),
                _mm_setr_epi8(Z, Z, Z, Z, Z, c + 7, c + 10, c + 13, Z, Z, Z, Z, Z, Z, Z, Z),
            )
        };
        let picks = [pick(0), pick(1), pick(2)];
        let half = _mm512_set1_epi32(1 << 11);
        let k180 = _mm512_set1_epi32(180);
        let k255 = _mm512_set1_epi32(255);
        let zero = _mm512_setzero_si512();
        let mut i = 0;
        while i + 16 <= n {
            // SAFETY: pixels i..i+16 are inside `rgb`, so the four 16-byte loads (bytes
            // 3i + {0, 8, 24, 32} .. +16, at most 3i + 48) are in bounds; the 16-byte
            // store covers out[i..i+16]; gathers index 256-entry tables with values in
            // 0..=255.
            unsafe {
                let p = rgb.as_ptr().add(3 * i);
                let l0 = _mm_loadu_si128(p.cast());
                let l1 = _mm_loadu_si128(p.add(8).cast());
                let l2 = _mm_loadu_si128(p.add(24).cast());
                let l3 = _mm_loadu_si128(p.add(32).cast());
                let chan = |(a, b): (__m128i, __m128i)| {
                    let first = _mm_or_si128(_mm_shuffle_epi8(l0, a), _mm_shuffle_epi8(l1, b));
                    let second = _mm_or_si128(_mm_shuffle_epi8(l2, a), _mm_shuffle_epi8(l3, b));
                    _mm512_cvtepu8_epi32(_mm_unpacklo_epi64(first, second))
                };
                let r = chan(picks[0]);
                let g = chan(picks[1]);
                let b = chan(picks[2]);
                let v = _mm512_max_epi32(_mm512_max_epi32(r, g), b);
                let mn = _mm512_min_epi32(_mm512_min_epi32(r, g), b);
                let d = _mm512_sub_epi32(v, mn);
                let dmin = _mm512_i32gather_epi32::<4>(v, k.dmin32.as_ptr());
                let pass = _mm512_cmpge_epi32_mask(d, dmin);
                let h_r = _mm512_sub_epi32(g, b);
                let h_g = _mm512_add_epi32(_mm512_sub_epi32(b, r), _mm512_add_epi32(d, d));
                let h_b = _mm512_add_epi32(_mm512_sub_epi32(r, g), _mm512_slli_epi32::<2>(d));
                let is_r = _mm512_cmpeq_epi32_mask(v, r);
                let is_g = _mm512_cmpeq_epi32_mask(v, g);
                let h = _mm512_mask_blend_epi32(is_g, h_b, h_g);
                let h = _mm512_mask_blend_epi32(is_r, h, h_r);
                let hdiv = _mm512_i32gather_epi32::<4>(d, HDIV.as_ptr());
                let h =
                    _mm512_srai_epi32::<12>(_mm512_add_epi32(_mm512_mullo_epi32(h, hdiv), half));
                let neg = _mm512_cmplt_epi32_mask(h, zero);
                let h = _mm512_mask_add_epi32(h, neg, h, k180);
                let h = _mm512_and_si512(h, k255);
                let val = _mm512_mask_i32gather_epi32::<4>(zero, pass, h, k.lut32.as_ptr());
                _mm_storeu_si128(out.as_mut_ptr().add(i).cast(), _mm512_cvtepi32_epi8(val));
            }
            i += 16;
        }
        i
    }
}

/// Reusable scratch for the lazy back-projection: a frame-sized value cache plus, per
/// row, the interval of columns already evaluated for the current frame. Windows move
/// a few pixels per meanShift iteration, so each row's evaluated columns stay one
/// interval (the hull of the windows' spans) and no pixel is evaluated twice.
#[derive(Debug, Clone, Default)]
pub struct FastBackProjection {
    width: usize,
    height: usize,
    cache: Vec<u8>,
    lo: Vec<u32>,
    hi: Vec<u32>,
}

impl FastBackProjection {
    pub fn new() -> Self {
        Self::default()
    }

    /// Starts a new frame: nothing of it is evaluated yet.
    pub fn source<'s, 'f>(
        &'s mut self,
        frame: RgbView<'f>,
        kernel: &'s FusedKernel,
    ) -> LazyBackProjection<'s, 'f> {
        if self.width != frame.width() || self.height != frame.height() {
            self.width = frame.width();
            self.height = frame.height();
            self.cache.clear();
            self.cache.resize(self.width * self.height, 0);
            self.lo.clear();
            self.lo.resize(self.height, 0);
            self.hi.clear();
            self.hi.resize(self.height, 0);
        } else {
            self.lo.fill(0);
            self.hi.fill(0);
        }
        LazyBackProjection {
            scratch: self,
            frame,
            kernel,
            evaluated: 0,
        }
    }
}

/// One frame's back-projection, evaluated on demand. Implements [`MomentSource`], so
/// [`crate::cam_shift`] runs on it unchanged.
#[derive(Debug)]
pub struct LazyBackProjection<'s, 'f> {
    scratch: &'s mut FastBackProjection,
    frame: RgbView<'f>,
    kernel: &'s FusedKernel,
    evaluated: u64,
}

impl LazyBackProjection<'_, '_> {
    /// Pixels evaluated so far on this frame.
    pub fn evaluated_pixels(&self) -> u64 {
        self.evaluated
    }

    fn eval_span(&mut self, y: usize, x0: usize, x1: usize) {
        let w = self.scratch.width;
        let rgb = &self.frame.row(y)[3 * x0..3 * x1];
        let out = &mut self.scratch.cache[y * w + x0..y * w + x1];
        self.kernel.eval_row(rgb, out);
        self.evaluated += (x1 - x0) as u64;
    }

    fn ensure(&mut self, r: Rect) {
        let (x0, x1) = (r.x as u32, (r.x + r.width) as u32);
        let y_end = (r.y + r.height) as usize;
        for y in r.y as usize..y_end {
            if y + PREFETCH_ROWS < y_end {
                prefetch(&self.frame.row(y + PREFETCH_ROWS)[3 * x0 as usize..3 * x1 as usize]);
            }
            let (lo, hi) = (self.scratch.lo[y], self.scratch.hi[y]);
            if lo >= hi {
                self.eval_span(y, x0 as usize, x1 as usize);
                self.scratch.lo[y] = x0;
                self.scratch.hi[y] = x1;
                continue;
            }
            if x0 < lo {
                self.eval_span(y, x0 as usize, lo as usize);
                self.scratch.lo[y] = x0;
            }
            if x1 > hi {
                self.eval_span(y, hi as usize, x1 as usize);
                self.scratch.hi[y] = x1;
            }
        }
    }
}

impl MomentSource for LazyBackProjection<'_, '_> {
    fn size(&self) -> (i32, i32) {
        (self.frame.width() as i32, self.frame.height() as i32)
    }

    fn moments(&mut self, r: Rect, second_order: bool) -> RawMoments {
        self.ensure(r);
        let w = self.scratch.width;
        let (x0, x1) = (r.x as usize, (r.x + r.width) as usize);
        let cache = &self.scratch.cache;
        let rows =
            (r.y as usize..(r.y + r.height) as usize).map(|y| &cache[y * w + x0..y * w + x1]);
        moments_of_rows(rows, second_order)
    }
}

#[cfg(test)]
mod tests;
