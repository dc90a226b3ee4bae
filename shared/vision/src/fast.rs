//! The fast path: RGB -> back-projection value fused per pixel (no HSV image, no mask
//! image), evaluated only where CamShift reads it.
//!
//! Per pixel the mask test is folded into one comparison: for a fixed V, OpenCV's
//! saturation `(diff * sdiv[V] + 2048) >> 12` never decreases with diff, so
//! `S >= smin && vmin <= V <= vmax` is `diff >= dmin[V]` with a 256-entry table (V out of
//! range gets an unreachable threshold). The hue is looked up in the model's LUT. The
//! result equals `calcBackProject(...) & inRange(...)` bit for bit (tested over all 2^24
//! colours).
//!
//! Rows run through the widest kernel the CPU has (see [`Simd`]): AVX2 32 pixels at a
//! time, SSE4.1 16 at a time (both the same code, in `crate::simd`), else the scalar
//! code, which is also the tail of rows shorter than 16 pixels. Tests check every path
//! against the scalar one on all colours.

use crate::camshift::{MomentSource, RawMoments, Rect, moments_of_rows};
use crate::hsv::{HDIV, saturation};
use crate::image::{GrayImage, RgbView};
use crate::model::HueModel;

pub use crate::simd::Simd;
#[cfg(target_arch = "x86_64")]
use crate::simd::backproject as simd;

/// A [`HueModel`] compiled into the fused per-pixel decision.
#[derive(Debug, Clone)]
pub struct FusedKernel {
    /// Smallest max-min difference that passes the mask for each V (256 = never).
    dmin: [u16; 256],
    lut: [u8; 256],
    /// The same decision in the wide kernel's form (None: scalar only).
    #[cfg(target_arch = "x86_64")]
    wide: Option<simd::WideTables>,
    simd: Simd,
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
        #[cfg(target_arch = "x86_64")]
        let wide = simd::WideTables::new(&dmin, &lut);
        #[cfg(target_arch = "x86_64")]
        let simd = if wide.is_some() {
            Simd::best()
        } else {
            Simd::Scalar
        };
        #[cfg(not(target_arch = "x86_64"))]
        let simd = Simd::Scalar;
        Self {
            dmin,
            lut,
            #[cfg(target_arch = "x86_64")]
            wide,
            simd,
        }
    }

    /// The same kernel restricted to `simd` (or less, if the CPU lacks it), for
    /// comparing the paths.
    pub fn with_simd(mut self, simd: Simd) -> Self {
        self.simd = self.simd.min(simd);
        self
    }

    /// The row kernel in use.
    pub fn simd(&self) -> Simd {
        self.simd
    }

    /// Back-projection value of one RGB pixel, masked. The hue's three sectors are
    /// selected with masks, not branches (texture makes the channel order unpredictable
    /// per pixel; 810 -> 430 us per frame on the bench's typical sequences). The mask
    /// stays a branch: masking a hue worked out for every pixel measured 5x slower on
    /// the dev VM, since the compiler then vectorises the loop around scalar table
    /// reads.
    #[inline(always)]
    pub fn eval(&self, r: u8, g: u8, b: u8) -> u8 {
        let v = r.max(g).max(b);
        let diff = v - r.min(g).min(b);
        if u16::from(diff) < self.dmin[v as usize] {
            return 0;
        }
        let (ri, gi, bi, vi, d) = (
            i32::from(r),
            i32::from(g),
            i32::from(b),
            i32::from(v),
            i32::from(diff),
        );
        let is_r = -i32::from(vi == ri);
        let is_g = -i32::from(vi == gi) & !is_r;
        let is_b = !(is_r | is_g);
        let hn = (is_r & (gi - bi)) | (is_g & (bi - ri + 2 * d)) | (is_b & (ri - gi + 4 * d));
        let h = (hn * HDIV[diff as usize] + (1 << 11)) >> 12;
        let h = h + ((h >> 31) & 180);
        self.lut[(h as usize) & 0xff]
    }

    /// `out[i]` = value of pixel `i` of `rgb` (3 bytes per pixel), for
    /// `min(out.len(), rgb.len() / 3)` pixels.
    #[inline]
    pub fn eval_row(&self, rgb: &[u8], out: &mut [u8]) {
        let n = out.len().min(rgb.len() / 3);
        let (rgb, out) = (&rgb[..3 * n], &mut out[..n]);
        #[cfg(target_arch = "x86_64")]
        let done = match (&self.wide, self.simd) {
            // SAFETY: `simd` names a feature set only after it was detected on this CPU.
            (Some(w), Simd::Avx2) => unsafe { simd::row_avx2(w, rgb, out) },
            (Some(w), Simd::Sse41) => unsafe { simd::row_sse41(w, rgb, out) },
            _ => 0,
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
        moments_of_rows(rows, second_order, self.kernel.simd())
    }
}

#[cfg(test)]
mod tests;
