//! The SIMD paths, chosen at run time from the CPU's features: which exist
//! ([`Simd`]), and the kernels (x86_64 only) for the fused back-projection rows and
//! meanShift's row sums. Every kernel has a scalar twin it is tested against.

#[cfg(target_arch = "x86_64")]
pub(crate) mod backproject;
#[cfg(target_arch = "x86_64")]
mod lanes;
#[cfg(target_arch = "x86_64")]
mod moments;

/// Which kernels run: the CPU's widest unless a caller restricts it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Simd {
    Scalar,
    /// SSE4.1 with SSSE3, 16 pixels per step.
    Sse41,
    /// 32 pixels per step. CPUs with AVX-512 run this too: no 512-bit variant is built,
    /// since no machine here can run it to test it.
    Avx2,
}

impl Simd {
    /// Every path this CPU can run, narrowest first.
    pub fn available() -> Vec<Simd> {
        let best = Self::best();
        [Simd::Scalar, Simd::Sse41, Simd::Avx2]
            .into_iter()
            .filter(|&s| s <= best)
            .collect()
    }

    /// The widest path this CPU runs.
    pub fn best() -> Simd {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                return Simd::Avx2;
            }
            if std::arch::is_x86_feature_detected!("sse4.1")
                && std::arch::is_x86_feature_detected!("ssse3")
            {
                return Simd::Sse41;
            }
        }
        Simd::Scalar
    }

    /// The path's name as the bench and `grasp track --simd` spell it.
    pub fn name(self) -> &'static str {
        match self {
            Simd::Scalar => "scalar",
            Simd::Sse41 => "sse4.1",
            Simd::Avx2 => "avx2",
        }
    }
}

/// ([sum v, sum x v, sum x^2 v (0 unless `second`)], pixels done) over the leading
/// whole vectors of `row` on `simd` (which must be available on this CPU); nothing on
/// the scalar path.
#[inline]
pub(crate) fn row_sums(row: &[u8], second: bool, simd: Simd) -> ([u64; 3], usize) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: callers pass paths from `Simd::available` (kernels and sources clamp
        // to it).
        match simd {
            Simd::Avx2 => return unsafe { moments::sums_avx2(row, second) },
            Simd::Sse41 => return unsafe { moments::sums_sse41(row, second) },
            Simd::Scalar => {}
        }
    }
    let _ = (row, second, simd);
    ([0; 3], 0)
}
