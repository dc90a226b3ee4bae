//! The wide back-projection row kernel: the fused per-pixel decision of
//! [`crate::FusedKernel`] on 16 pixels per 128-bit lane, one code for SSE4.1 (one lane)
//! and AVX2 (two lanes) through [`Lanes`]. Hand-written because it must equal OpenCV's
//! fixed-point HSV rules bit for bit.
//!
//! No gathers (on the dev VM's Zen cores a 256-bit gather costs as much as 20 plain
//! vector operations, and the previous kernel spent three per 8 pixels):
//! - the mask `S >= smin && vmin <= V <= vmax` is `diff >= dmin[V]` (see the parent
//!   module); `dmin` is close to linear in V, so it is `(V * m) >> 16` plus a 0..=3
//!   correction stored two bits per V in a 64-byte table, read with byte shuffles;
//! - the hue divides by `diff` through OpenCV's table `round(122880 / diff)`, which the
//!   f32 division reproduces exactly after rounding (its error, below 0.01 / diff, never
//!   crosses the half: the table has no ties and the fraction is at least 1/(2 diff)
//!   from one; the all-colour tests check it);
//! - the model's 180-entry hue table is read 16 entries at a time with byte shuffles,
//!   only over the 16-hue blocks that hold a non-zero value (a typical target's
//!   histogram has one to three).
//!
//! Rows of 16/32 pixels whose mask rejects every pixel skip the hue: a branch per block,
//! never per pixel.

use super::lanes::Lanes;
use std::arch::x86_64::*;

/// Per-model constants of the wide kernel, built once from the scalar tables.
#[derive(Debug, Clone)]
pub(crate) struct WideTables {
    /// The V range whose `dmin` is reachable (V = 0 drops out when smin > 0: S = 0).
    vlo: u8,
    vhi: u8,
    /// False when no pixel can pass the mask.
    any: bool,
    /// `dmin[v] = ((v * m) >> 16) + corr(v)`.
    m: u16,
    /// `corr(v)` in bits `2 (v & 3)` of byte `v >> 2`, as shuffle blocks.
    corr: Vec<Block>,
    /// The non-zero 16-hue blocks of the back-projection table.
    lut: Vec<Block>,
}

/// 16 table entries starting at index `first`.
#[derive(Debug, Clone, Copy)]
struct Block {
    first: u8,
    values: [u8; 16],
}

impl WideTables {
    /// None when `dmin` does not fit the linear-plus-correction form (never seen for
    /// any smin; the kernel then stays scalar).
    pub(crate) fn new(dmin: &[u16; 256], lut: &[u8; 256]) -> Option<Self> {
        let reachable: Vec<usize> = (0..256).filter(|&v| dmin[v] < 256).collect();
        let (Some(&lo), Some(&hi)) = (reachable.first(), reachable.last()) else {
            return Some(Self {
                vlo: 1,
                vhi: 0,
                any: false,
                m: 0,
                corr: Vec::new(),
                lut: Vec::new(),
            });
        };
        if reachable.len() != hi - lo + 1 {
            return None;
        }
        let approx = |v: usize, m: u32| ((v as u32 * m) >> 16) as u16;
        let fits = |m: u32| (lo..=hi).all(|v| approx(v, m) <= dmin[v]);
        // The largest multiplier whose line stays under dmin (fits is monotone in m).
        let (mut good, mut bad) = (0u32, 65536u32);
        while bad - good > 1 {
            let mid = (good + bad) / 2;
            if fits(mid) { good = mid } else { bad = mid }
        }
        let mut corr = [0u8; 64];
        for v in lo..=hi {
            let c = dmin[v] - approx(v, good);
            if c > 3 {
                return None;
            }
            corr[v >> 2] |= (c as u8) << (2 * (v & 3));
        }
        Some(Self {
            vlo: lo as u8,
            vhi: hi as u8,
            any: true,
            m: good as u16,
            corr: blocks(&corr),
            lut: blocks(&lut[..180]),
        })
    }
}

/// The 16-entry blocks of `table` that hold a non-zero value.
fn blocks(table: &[u8]) -> Vec<Block> {
    table
        .chunks(16)
        .enumerate()
        .filter(|(_, c)| c.iter().any(|&x| x != 0))
        .map(|(i, c)| {
            let mut values = [0u8; 16];
            values[..c.len()].copy_from_slice(c);
            Block {
                first: (16 * i) as u8,
                values,
            }
        })
        .collect()
}

/// Byte picks for channel `c` of 16 interleaved RGB pixels from load `src` (0..3).
const fn pick(c: usize, src: usize) -> [u8; 16] {
    let mut m = [0x80u8; 16];
    let mut i = 0;
    while i < 16 {
        let byte = 3 * i + c;
        if byte / 16 == src {
            m[i] = (byte % 16) as u8;
        }
        i += 1;
    }
    m
}

const PICKS: [[[u8; 16]; 3]; 3] = {
    let mut t = [[[0u8; 16]; 3]; 3];
    let mut c = 0;
    while c < 3 {
        let mut s = 0;
        while s < 3 {
            t[c][s] = pick(c, s);
            s += 1;
        }
        c += 1;
    }
    t
};

/// `table[idx]` per byte over `blocks` (0 where no block holds idx).
#[inline(always)]
fn lookup<V: Lanes>(idx: V, blocks: &[Block]) -> V {
    let top = V::splat8(0x70);
    let mut out = V::zero();
    for b in blocks {
        // idx - first is 0..=15 inside the block; anything else wraps to >= 16, and the
        // saturating +0x70 then sets the top bit, for which the shuffle yields 0.
        let sel = idx.sub8(V::splat8(b.first)).adds_u8(top);
        out = out.or(V::bcast(b.values).shuffle(sel));
    }
    out
}

/// The hue (0..=179) of 8 pixels given as 16-bit lanes.
#[inline(always)]
fn hue16<V: Lanes>(r: V, g: V, b: V, d: V, is_r: V, is_g: V) -> V {
    let h_r = g.sub16(b);
    let h_g = b.sub16(r).add16(d.add16(d));
    let h_b = r.sub16(g).add16(d.shl2_16());
    let hn = h_b.blend8(h_g, is_g).blend8(h_r, is_r);
    let zero = V::zero();
    let lo = hue32(hn.lo16(hn).sar16_32(), d.lo16(zero));
    let hi = hue32(hn.hi16(hn).sar16_32(), d.hi16(zero));
    lo.packs32(hi)
}

/// OpenCV's `(hn * hdiv[d] + 2048) >> 12`, plus 180 when negative, in 32-bit lanes.
#[inline(always)]
fn hue32<V: Lanes>(hn: V, d: V) -> V {
    let h = hn
        .mullo32(d.div_round32(122_880.0))
        .add32(V::splat32(1 << 11))
        .sar12_32();
    h.add32(V::zero().gt32(h).and(V::splat32(180)))
}

/// Channel `c` of the 16 pixels per lane in the three loads.
#[inline(always)]
fn channel<V: Lanes>([a, b, c]: [V; 3], ch: usize) -> V {
    let p = &PICKS[ch];
    a.shuffle(V::bcast(p[0]))
        .or(b.shuffle(V::bcast(p[1])))
        .or(c.shuffle(V::bcast(p[2])))
}

/// One vector of pixels: the masked back-projection values.
#[inline(always)]
fn pixels<V: Lanes>(t: &WideTables, loads: [V; 3]) -> V {
    let (r, g, bl) = (channel(loads, 0), channel(loads, 1), channel(loads, 2));
    let v = r.max_u8(g).max_u8(bl);
    let d = v.sub8(r.min_u8(g).min_u8(bl));
    let zero = V::zero();
    // dmin[v] = line + correction, then the mask.
    let m = V::splat16(t.m);
    let line = v.lo8(zero).mulhi_u16(m).packus16(v.hi8(zero).mulhi_u16(m));
    let in_v = v
        .max_u8(V::splat8(t.vlo))
        .eq8(v)
        .and(v.min_u8(V::splat8(t.vhi)).eq8(v));
    // The line never exceeds dmin: below it (a grey or dark background) the pixel
    // fails whatever its correction, and a vector of such pixels is done.
    let maybe = in_v.and(d.max_u8(line).eq8(d));
    if maybe.is_zero() {
        return zero;
    }
    let byte = lookup(v.shr2_16().and(V::splat8(0x3f)), &t.corr);
    let quarter = v.and(V::splat8(3));
    let bit_lo = V::bcast([1, 4, 16, 64, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]).shuffle(quarter);
    let bit_hi = V::bcast([2, 8, 32, 128, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]).shuffle(quarter);
    let c0 = byte.and(bit_lo).eq8(bit_lo);
    let c1 = byte.and(bit_hi).eq8(bit_hi);
    let dmin = line.sub8(c0).sub8(c1).sub8(c1);
    let pass = in_v.and(d.max_u8(dmin).eq8(d));
    if pass.is_zero() {
        return zero;
    }
    let is_r = v.eq8(r);
    let is_g = is_r.andnot(v.eq8(g));
    let lo = hue16(
        r.lo8(zero),
        g.lo8(zero),
        bl.lo8(zero),
        d.lo8(zero),
        is_r.lo8(is_r),
        is_g.lo8(is_g),
    );
    let hi = hue16(
        r.hi8(zero),
        g.hi8(zero),
        bl.hi8(zero),
        d.hi8(zero),
        is_r.hi8(is_r),
        is_g.hi8(is_g),
    );
    lookup(lo.packus16(hi), &t.lut).and(pass)
}

/// Evaluates all `n` pixels when `n >= V::PIXELS` (the last vector overlaps the one
/// before it, rewriting equal values), else none; returns how many were done.
///
/// # Safety
/// Only from a function with the target features `V`'s operations need.
#[inline(always)]
unsafe fn row<V: Lanes>(t: &WideTables, rgb: &[u8], out: &mut [u8]) -> usize {
    let n = out.len().min(rgb.len() / 3);
    if n < V::PIXELS {
        return 0;
    }
    if !t.any {
        out[..n].fill(0);
        return n;
    }
    let mut i = 0;
    loop {
        // SAFETY: i + PIXELS <= n, so 3 * PIXELS bytes from 3i are inside `rgb` and
        // PIXELS bytes from i inside `out`.
        unsafe {
            let val = pixels(t, V::load_rgb(rgb.as_ptr().add(3 * i)));
            val.store(out.as_mut_ptr().add(i));
        }
        if i + V::PIXELS == n {
            return n;
        }
        i = (i + V::PIXELS).min(n - V::PIXELS);
    }
}

/// # Safety
/// The CPU must support SSE4.1 and SSSE3.
#[target_feature(enable = "sse4.1,ssse3")]
pub(crate) unsafe fn row_sse41(t: &WideTables, rgb: &[u8], out: &mut [u8]) -> usize {
    // SAFETY: the features `__m128i`'s operations use are enabled here.
    unsafe { row::<__m128i>(t, rgb, out) }
}

/// # Safety
/// The CPU must support AVX2.
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn row_avx2(t: &WideTables, rgb: &[u8], out: &mut [u8]) -> usize {
    // SAFETY: the features `__m256i`'s operations use are enabled here.
    let done = unsafe { row::<__m256i>(t, rgb, out) };
    if done > 0 {
        return done;
    }
    // SAFETY: AVX2 implies SSE4.1 and SSSE3.
    unsafe { row::<__m128i>(t, rgb, out) }
}
