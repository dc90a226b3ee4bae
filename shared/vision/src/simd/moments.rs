//! Row sums (sum v, sum x v and, for the final CamShift pass, sum x^2 v) of a
//! probability row, 16 pixels per 128-bit lane: `psadbw` for the mass and 16-bit
//! multiply-adds for the moments. Exact (integer), equal to [`crate::camshift`]'s
//! scalar sums.
//!
//! Columns are taken relative to blocks of [`BLOCK`] pixels, so u and u^2 (u < 128) fit
//! the signed 16-bit multiply-add; each block's sums are moved to its column x0 in u64
//! via sum (x0+u)^2 v = x0^2 c0 + 2 x0 c1 + c2, as the scalar code does per 16 pixels.

use super::lanes::Lanes;
use std::arch::x86_64::*;

/// Pixels per block: u^2 <= 127^2 fits i16, and a 32-bit lane gains at most
/// 2 * 255 * 127^2 per vector, 8 vectors per block at most: far below 2^31.
const BLOCK: usize = 128;

/// ([sum v, sum x v, sum x^2 v (0 unless SECOND)], pixels done): the whole vectors of
/// `row` (x from 0); the caller adds the tail.
#[inline(always)]
fn sums<V: Lanes, const SECOND: bool>(row: &[u8]) -> ([u64; 3], usize) {
    let vectors = row.len() / V::PIXELS;
    let per_block = BLOCK / V::PIXELS;
    let zero = V::zero();
    let step = V::splat16(V::PIXELS as u16);
    let mut out = [0u64; 3];
    let mut k = 0;
    while k < vectors {
        let end = (k + per_block).min(vectors);
        let (mut u_lo, mut u_hi) = (V::iota16(0), V::iota16(8));
        let (mut c0, mut c1, mut c2) = (zero, zero, zero);
        for j in k..end {
            // SAFETY: (j + 1) * PIXELS <= row.len().
            let v = unsafe { V::load(row.as_ptr().add(j * V::PIXELS)) };
            c0 = c0.add64(v.sum8());
            let (lo, hi) = (v.lo8(zero), v.hi8(zero));
            c1 = c1.add32(lo.madd16(u_lo).add32(hi.madd16(u_hi)));
            if SECOND {
                let sq = lo
                    .madd16(u_lo.mullo16(u_lo))
                    .add32(hi.madd16(u_hi.mullo16(u_hi)));
                c2 = c2.add32(sq);
            }
            u_lo = u_lo.add16(step);
            u_hi = u_hi.add16(step);
        }
        let x0 = (k * V::PIXELS) as u64;
        let (c0, c1, c2) = (c0.hsum64(), c1.hsum32(), c2.hsum32());
        out[0] += c0;
        out[1] += x0 * c0 + c1;
        if SECOND {
            out[2] += x0 * x0 * c0 + 2 * x0 * c1 + c2;
        }
        k = end;
    }
    (out, vectors * V::PIXELS)
}

/// # Safety
/// The CPU must support SSE4.1 and SSSE3.
#[target_feature(enable = "sse4.1,ssse3")]
pub(crate) unsafe fn sums_sse41(row: &[u8], second: bool) -> ([u64; 3], usize) {
    if second {
        sums::<__m128i, true>(row)
    } else {
        sums::<__m128i, false>(row)
    }
}

/// # Safety
/// The CPU must support AVX2.
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn sums_avx2(row: &[u8], second: bool) -> ([u64; 3], usize) {
    if second {
        sums::<__m256i, true>(row)
    } else {
        sums::<__m256i, false>(row)
    }
}
