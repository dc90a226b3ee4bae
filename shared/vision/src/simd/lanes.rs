//! The vector operations the SIMD kernels share, per 128-bit lane, for SSE4.1 and AVX2.

use std::arch::x86_64::*;

/// The vector operations the kernel needs, per 128-bit lane. Implemented for `__m128i`
/// (SSE4.1 + SSSE3) and `__m256i` (AVX2); every method is `#[inline(always)]` so it
/// compiles inside the `#[target_feature]` function that instantiates the kernel, and
/// must only be called from there.
pub(super) trait Lanes: Copy {
    /// Pixels per vector: 16 per lane.
    const PIXELS: usize;
    /// The three 16-byte loads per lane holding 16 RGB pixels.
    ///
    /// # Safety
    /// `3 * PIXELS` bytes from `p` must be readable.
    unsafe fn load_rgb(p: *const u8) -> [Self; 3];
    /// # Safety
    /// `PIXELS` bytes from `p` must be writable.
    unsafe fn store(self, p: *mut u8);
    fn bcast(t: [u8; 16]) -> Self;
    fn splat8(x: u8) -> Self;
    fn splat16(x: u16) -> Self;
    fn splat32(x: i32) -> Self;
    fn zero() -> Self;
    fn shuffle(self, idx: Self) -> Self;
    fn or(self, o: Self) -> Self;
    fn and(self, o: Self) -> Self;
    /// `!self & o`.
    fn andnot(self, o: Self) -> Self;
    fn max_u8(self, o: Self) -> Self;
    fn min_u8(self, o: Self) -> Self;
    fn eq8(self, o: Self) -> Self;
    fn sub8(self, o: Self) -> Self;
    fn adds_u8(self, o: Self) -> Self;
    fn lo8(self, o: Self) -> Self;
    fn hi8(self, o: Self) -> Self;
    fn lo16(self, o: Self) -> Self;
    fn hi16(self, o: Self) -> Self;
    fn add16(self, o: Self) -> Self;
    fn sub16(self, o: Self) -> Self;
    fn shl2_16(self) -> Self;
    fn shr2_16(self) -> Self;
    fn mulhi_u16(self, o: Self) -> Self;
    /// Bytes of `o` where `mask`'s byte has its top bit set, else of `self`.
    fn blend8(self, o: Self, mask: Self) -> Self;
    fn packus16(self, o: Self) -> Self;
    fn packs32(self, o: Self) -> Self;
    fn add32(self, o: Self) -> Self;
    fn gt32(self, o: Self) -> Self;
    fn mullo32(self, o: Self) -> Self;
    fn sar16_32(self) -> Self;
    fn sar12_32(self) -> Self;
    /// `round(num / self)` per 32-bit lane (i32 -> f32 -> i32).
    fn div_round32(self, num: f32) -> Self;
    fn is_zero(self) -> bool;
    /// # Safety
    /// `PIXELS` bytes from `p` must be readable.
    unsafe fn load(p: *const u8) -> Self;
    /// Per 8 bytes, their sum as a u64 lane (`psadbw` against zero).
    fn sum8(self) -> Self;
    fn add64(self, o: Self) -> Self;
    /// Signed 16-bit products, adjacent pairs summed into 32-bit lanes.
    fn madd16(self, o: Self) -> Self;
    fn mullo16(self, o: Self) -> Self;
    /// 16-bit lanes `base + 16 * lane + i`, i in 0..8, per 128-bit lane.
    fn iota16(base: u16) -> Self;
    fn hsum64(self) -> u64;
    /// The 32-bit lanes as unsigned, summed.
    fn hsum32(self) -> u64;
}

// SAFETY (both impls): the intrinsics need SSE4.1/SSSE3 or AVX2; the methods are only
// inlined into `row_sse41` / `row_avx2`, which enable them (see `Lanes`).
impl Lanes for __m128i {
    const PIXELS: usize = 16;
    #[inline(always)]
    unsafe fn load_rgb(p: *const u8) -> [Self; 3] {
        // SAFETY: the caller guarantees 48 readable bytes.
        unsafe {
            [
                _mm_loadu_si128(p.cast()),
                _mm_loadu_si128(p.add(16).cast()),
                _mm_loadu_si128(p.add(32).cast()),
            ]
        }
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut u8) {
        // SAFETY: the caller guarantees 16 writable bytes.
        unsafe { _mm_storeu_si128(p.cast(), self) }
    }
    #[inline(always)]
    fn bcast(t: [u8; 16]) -> Self {
        // SAFETY: an unaligned 16-byte load from a 16-byte array.
        unsafe { _mm_loadu_si128(t.as_ptr().cast()) }
    }
    #[inline(always)]
    fn splat8(x: u8) -> Self {
        unsafe { _mm_set1_epi8(x as i8) }
    }
    #[inline(always)]
    fn splat16(x: u16) -> Self {
        unsafe { _mm_set1_epi16(x as i16) }
    }
    #[inline(always)]
    fn splat32(x: i32) -> Self {
        unsafe { _mm_set1_epi32(x) }
    }
    #[inline(always)]
    fn zero() -> Self {
        unsafe { _mm_setzero_si128() }
    }
    #[inline(always)]
    fn shuffle(self, idx: Self) -> Self {
        unsafe { _mm_shuffle_epi8(self, idx) }
    }
    #[inline(always)]
    fn or(self, o: Self) -> Self {
        unsafe { _mm_or_si128(self, o) }
    }
    #[inline(always)]
    fn and(self, o: Self) -> Self {
        unsafe { _mm_and_si128(self, o) }
    }
    #[inline(always)]
    fn andnot(self, o: Self) -> Self {
        unsafe { _mm_andnot_si128(self, o) }
    }
    #[inline(always)]
    fn max_u8(self, o: Self) -> Self {
        unsafe { _mm_max_epu8(self, o) }
    }
    #[inline(always)]
    fn min_u8(self, o: Self) -> Self {
        unsafe { _mm_min_epu8(self, o) }
    }
    #[inline(always)]
    fn eq8(self, o: Self) -> Self {
        unsafe { _mm_cmpeq_epi8(self, o) }
    }
    #[inline(always)]
    fn sub8(self, o: Self) -> Self {
        unsafe { _mm_sub_epi8(self, o) }
    }
    #[inline(always)]
    fn adds_u8(self, o: Self) -> Self {
        unsafe { _mm_adds_epu8(self, o) }
    }
    #[inline(always)]
    fn lo8(self, o: Self) -> Self {
        unsafe { _mm_unpacklo_epi8(self, o) }
    }
    #[inline(always)]
    fn hi8(self, o: Self) -> Self {
        unsafe { _mm_unpackhi_epi8(self, o) }
    }
    #[inline(always)]
    fn lo16(self, o: Self) -> Self {
        unsafe { _mm_unpacklo_epi16(self, o) }
    }
    #[inline(always)]
    fn hi16(self, o: Self) -> Self {
        unsafe { _mm_unpackhi_epi16(self, o) }
    }
    #[inline(always)]
    fn add16(self, o: Self) -> Self {
        unsafe { _mm_add_epi16(self, o) }
    }
    #[inline(always)]
    fn sub16(self, o: Self) -> Self {
        unsafe { _mm_sub_epi16(self, o) }
    }
    #[inline(always)]
    fn shl2_16(self) -> Self {
        unsafe { _mm_slli_epi16::<2>(self) }
    }
    #[inline(always)]
    fn shr2_16(self) -> Self {
        unsafe { _mm_srli_epi16::<2>(self) }
    }
    #[inline(always)]
    fn mulhi_u16(self, o: Self) -> Self {
        unsafe { _mm_mulhi_epu16(self, o) }
    }
    #[inline(always)]
    fn blend8(self, o: Self, mask: Self) -> Self {
        unsafe { _mm_blendv_epi8(self, o, mask) }
    }
    #[inline(always)]
    fn packus16(self, o: Self) -> Self {
        unsafe { _mm_packus_epi16(self, o) }
    }
    #[inline(always)]
    fn packs32(self, o: Self) -> Self {
        unsafe { _mm_packs_epi32(self, o) }
    }
    #[inline(always)]
    fn add32(self, o: Self) -> Self {
        unsafe { _mm_add_epi32(self, o) }
    }
    #[inline(always)]
    fn gt32(self, o: Self) -> Self {
        unsafe { _mm_cmpgt_epi32(self, o) }
    }
    #[inline(always)]
    fn mullo32(self, o: Self) -> Self {
        unsafe { _mm_mullo_epi32(self, o) }
    }
    #[inline(always)]
    fn sar16_32(self) -> Self {
        unsafe { _mm_srai_epi32::<16>(self) }
    }
    #[inline(always)]
    fn sar12_32(self) -> Self {
        unsafe { _mm_srai_epi32::<12>(self) }
    }
    #[inline(always)]
    fn div_round32(self, num: f32) -> Self {
        unsafe { _mm_cvtps_epi32(_mm_div_ps(_mm_set1_ps(num), _mm_cvtepi32_ps(self))) }
    }
    #[inline(always)]
    fn is_zero(self) -> bool {
        unsafe { _mm_testz_si128(self, self) == 1 }
    }
    #[inline(always)]
    unsafe fn load(p: *const u8) -> Self {
        // SAFETY: the caller guarantees 16 readable bytes.
        unsafe { _mm_loadu_si128(p.cast()) }
    }
    #[inline(always)]
    fn sum8(self) -> Self {
        unsafe { _mm_sad_epu8(self, _mm_setzero_si128()) }
    }
    #[inline(always)]
    fn add64(self, o: Self) -> Self {
        unsafe { _mm_add_epi64(self, o) }
    }
    #[inline(always)]
    fn madd16(self, o: Self) -> Self {
        unsafe { _mm_madd_epi16(self, o) }
    }
    #[inline(always)]
    fn mullo16(self, o: Self) -> Self {
        unsafe { _mm_mullo_epi16(self, o) }
    }
    #[inline(always)]
    fn iota16(base: u16) -> Self {
        let b = base as i16;
        unsafe { _mm_setr_epi16(b, b + 1, b + 2, b + 3, b + 4, b + 5, b + 6, b + 7) }
    }
    #[inline(always)]
    fn hsum64(self) -> u64 {
        // SAFETY: any 16 bytes are two valid u64.
        let a: [u64; 2] = unsafe { std::mem::transmute(self) };
        a[0] + a[1]
    }
    #[inline(always)]
    fn hsum32(self) -> u64 {
        // SAFETY: any 16 bytes are four valid u32.
        let a: [u32; 4] = unsafe { std::mem::transmute(self) };
        a.iter().map(|&x| u64::from(x)).sum()
    }
}

impl Lanes for __m256i {
    const PIXELS: usize = 32;
    #[inline(always)]
    unsafe fn load_rgb(p: *const u8) -> [Self; 3] {
        // SAFETY: the caller guarantees 96 readable bytes: pixels 0..16 in the low
        // lanes (bytes 0..48), 16..32 in the high lanes (bytes 48..96).
        unsafe {
            [
                _mm256_loadu2_m128i(p.add(48).cast(), p.cast()),
                _mm256_loadu2_m128i(p.add(64).cast(), p.add(16).cast()),
                _mm256_loadu2_m128i(p.add(80).cast(), p.add(32).cast()),
            ]
        }
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut u8) {
        // SAFETY: the caller guarantees 32 writable bytes.
        unsafe { _mm256_storeu_si256(p.cast(), self) }
    }
    #[inline(always)]
    fn bcast(t: [u8; 16]) -> Self {
        // SAFETY: an unaligned 16-byte load from a 16-byte array.
        unsafe { _mm256_broadcastsi128_si256(_mm_loadu_si128(t.as_ptr().cast())) }
    }
    #[inline(always)]
    fn splat8(x: u8) -> Self {
        unsafe { _mm256_set1_epi8(x as i8) }
    }
    #[inline(always)]
    fn splat16(x: u16) -> Self {
        unsafe { _mm256_set1_epi16(x as i16) }
    }
    #[inline(always)]
    fn splat32(x: i32) -> Self {
        unsafe { _mm256_set1_epi32(x) }
    }
    #[inline(always)]
    fn zero() -> Self {
        unsafe { _mm256_setzero_si256() }
    }
    #[inline(always)]
    fn shuffle(self, idx: Self) -> Self {
        unsafe { _mm256_shuffle_epi8(self, idx) }
    }
    #[inline(always)]
    fn or(self, o: Self) -> Self {
        unsafe { _mm256_or_si256(self, o) }
    }
    #[inline(always)]
    fn and(self, o: Self) -> Self {
        unsafe { _mm256_and_si256(self, o) }
    }
    #[inline(always)]
    fn andnot(self, o: Self) -> Self {
        unsafe { _mm256_andnot_si256(self, o) }
    }
    #[inline(always)]
    fn max_u8(self, o: Self) -> Self {
        unsafe { _mm256_max_epu8(self, o) }
    }
    #[inline(always)]
    fn min_u8(self, o: Self) -> Self {
        unsafe { _mm256_min_epu8(self, o) }
    }
    #[inline(always)]
    fn eq8(self, o: Self) -> Self {
        unsafe { _mm256_cmpeq_epi8(self, o) }
    }
    #[inline(always)]
    fn sub8(self, o: Self) -> Self {
        unsafe { _mm256_sub_epi8(self, o) }
    }
    #[inline(always)]
    fn adds_u8(self, o: Self) -> Self {
        unsafe { _mm256_adds_epu8(self, o) }
    }
    #[inline(always)]
    fn lo8(self, o: Self) -> Self {
        unsafe { _mm256_unpacklo_epi8(self, o) }
    }
    #[inline(always)]
    fn hi8(self, o: Self) -> Self {
        unsafe { _mm256_unpackhi_epi8(self, o) }
    }
    #[inline(always)]
    fn lo16(self, o: Self) -> Self {
        unsafe { _mm256_unpacklo_epi16(self, o) }
    }
    #[inline(always)]
    fn hi16(self, o: Self) -> Self {
        unsafe { _mm256_unpackhi_epi16(self, o) }
    }
    #[inline(always)]
    fn add16(self, o: Self) -> Self {
        unsafe { _mm256_add_epi16(self, o) }
    }
    #[inline(always)]
    fn sub16(self, o: Self) -> Self {
        unsafe { _mm256_sub_epi16(self, o) }
    }
    #[inline(always)]
    fn shl2_16(self) -> Self {
        unsafe { _mm256_slli_epi16::<2>(self) }
    }
    #[inline(always)]
    fn shr2_16(self) -> Self {
        unsafe { _mm256_srli_epi16::<2>(self) }
    }
    #[inline(always)]
    fn mulhi_u16(self, o: Self) -> Self {
        unsafe { _mm256_mulhi_epu16(self, o) }
    }
    #[inline(always)]
    fn blend8(self, o: Self, mask: Self) -> Self {
        unsafe { _mm256_blendv_epi8(self, o, mask) }
    }
    #[inline(always)]
    fn packus16(self, o: Self) -> Self {
        unsafe { _mm256_packus_epi16(self, o) }
    }
    #[inline(always)]
    fn packs32(self, o: Self) -> Self {
        unsafe { _mm256_packs_epi32(self, o) }
    }
    #[inline(always)]
    fn add32(self, o: Self) -> Self {
        unsafe { _mm256_add_epi32(self, o) }
    }
    #[inline(always)]
    fn gt32(self, o: Self) -> Self {
        unsafe { _mm256_cmpgt_epi32(self, o) }
    }
    #[inline(always)]
    fn mullo32(self, o: Self) -> Self {
        unsafe { _mm256_mullo_epi32(self, o) }
    }
    #[inline(always)]
    fn sar16_32(self) -> Self {
        unsafe { _mm256_srai_epi32::<16>(self) }
    }
    #[inline(always)]
    fn sar12_32(self) -> Self {
        unsafe { _mm256_srai_epi32::<12>(self) }
    }
    #[inline(always)]
    fn div_round32(self, num: f32) -> Self {
        unsafe { _mm256_cvtps_epi32(_mm256_div_ps(_mm256_set1_ps(num), _mm256_cvtepi32_ps(self))) }
    }
    #[inline(always)]
    fn is_zero(self) -> bool {
        unsafe { _mm256_testz_si256(self, self) == 1 }
    }
    #[inline(always)]
    unsafe fn load(p: *const u8) -> Self {
        // SAFETY: the caller guarantees 32 readable bytes.
        unsafe { _mm256_loadu_si256(p.cast()) }
    }
    #[inline(always)]
    fn sum8(self) -> Self {
        unsafe { _mm256_sad_epu8(self, _mm256_setzero_si256()) }
    }
    #[inline(always)]
    fn add64(self, o: Self) -> Self {
        unsafe { _mm256_add_epi64(self, o) }
    }
    #[inline(always)]
    fn madd16(self, o: Self) -> Self {
        unsafe { _mm256_madd_epi16(self, o) }
    }
    #[inline(always)]
    fn mullo16(self, o: Self) -> Self {
        unsafe { _mm256_mullo_epi16(self, o) }
    }
    #[inline(always)]
    fn iota16(base: u16) -> Self {
        let b = base as i16;
        let c = b + 16;
        unsafe {
            _mm256_setr_epi16(
                b,
                b + 1,
                b + 2,
                b + 3,
                b + 4,
                b + 5,
                b + 6,
                b + 7,
                c,
                c + 1,
                c + 2,
                c + 3,
                c + 4,
                c + 5,
                c + 6,
                c + 7,
            )
        }
    }
    #[inline(always)]
    fn hsum64(self) -> u64 {
        // SAFETY: any 32 bytes are four valid u64.
        let a: [u64; 4] = unsafe { std::mem::transmute(self) };
        a.iter().sum()
    }
    #[inline(always)]
    fn hsum32(self) -> u64 {
        // SAFETY: any 32 bytes are eight valid u32.
        let a: [u32; 8] = unsafe { std::mem::transmute(self) };
        a.iter().map(|&x| u64::from(x)).sum()
    }
}
