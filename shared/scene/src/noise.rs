//! Fast seeded sensor noise: a 64-bit integer generator feeding a Gaussian lookup table.

/// SplitMix64: one multiply-xorshift chain per 64 bits, good enough statistically for
/// image noise and far cheaper than a Box–Muller per sample.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }
}

/// Mixes the scene seed and the frame seed so that neighbouring frame seeds give
/// unrelated noise.
pub fn frame_seed(scene_seed: u64, frame: u64) -> u64 {
    let mut a = SplitMix64::new(scene_seed ^ 0x5EED_0F5C_E4E5_0000);
    let mut b = SplitMix64::new(frame.wrapping_add(a.next_u64()));
    b.next_u64()
}

pub const TABLE_BITS: u32 = 12;
const TABLE_LEN: usize = 1 << TABLE_BITS;
const MASK: u64 = (1 << TABLE_BITS) - 1;
/// Box–Muller samples averaged into each table entry (stratifies the table so it follows
/// the Gaussian quantiles closely with few entries).
const GROUP: usize = 16;

/// 4096 samples of N(0, σ²) in 1/256 DN, rescaled to exactly zero mean and std σ. Small
/// enough to stay in L1, so a uniform 12-bit index draws a sample for the cost of a load.
#[derive(Debug, Clone)]
pub struct GaussTable {
    std_dn: f64,
    values: Vec<i32>,
}

impl GaussTable {
    pub fn new(std_dn: f64) -> Self {
        let mut rng = SplitMix64::new(0x6A09_E667_F3BC_C908);
        let mut raw = Vec::with_capacity(TABLE_LEN * GROUP);
        while raw.len() < TABLE_LEN * GROUP {
            // Box–Muller, once per table, not per pixel.
            let u1 = 1.0 - rng.next_f64();
            let u2 = rng.next_f64();
            let r = (-2.0 * u1.ln()).sqrt();
            let a = std::f64::consts::TAU * u2;
            raw.push(r * a.cos());
            raw.push(r * a.sin());
        }
        raw.sort_by(f64::total_cmp);
        let strata: Vec<f64> = raw
            .chunks_exact(GROUP)
            .map(|g| g.iter().sum::<f64>() / GROUP as f64)
            .collect();
        let n = strata.len() as f64;
        let mean = strata.iter().sum::<f64>() / n;
        let var = strata.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let k = std_dn * 256.0 / var.sqrt();
        let values = strata
            .iter()
            .map(|x| ((x - mean) * k).round() as i32)
            .collect();
        Self { std_dn, values }
    }

    pub fn std_dn(&self) -> f64 {
        self.std_dn
    }

    /// Fills `out` with independent samples (1/256 DN), five per 64-bit draw.
    pub fn fill(&self, rng: &mut SplitMix64, out: &mut [i32]) {
        let table: &[i32; TABLE_LEN] = match self.values.as_slice().try_into() {
            Ok(t) => t,
            Err(_) => return out.fill(0),
        };
        let mut chunks = out.chunks_exact_mut(5);
        for chunk in &mut chunks {
            let r = rng.next_u64();
            for (i, o) in chunk.iter_mut().enumerate() {
                *o = table[((r >> (TABLE_BITS as usize * i)) & MASK) as usize];
            }
        }
        let rest = chunks.into_remainder();
        let r = rng.next_u64();
        for (i, o) in rest.iter_mut().enumerate() {
            *o = table[((r >> (TABLE_BITS as usize * i)) & MASK) as usize];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_has_requested_moments() {
        let t = GaussTable::new(3.0);
        let n = t.values.len() as f64;
        let mean = t.values.iter().map(|&v| v as f64).sum::<f64>() / n / 256.0;
        let std = (t
            .values
            .iter()
            .map(|&v| (v as f64 / 256.0 - mean).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        assert!(mean.abs() < 1e-3, "{mean}");
        assert!((std - 3.0).abs() < 1e-3, "{std}");
        // Gaussian tails: ~4.55 % beyond 2σ, ~0.27 % beyond 3σ.
        let beyond = |k: f64| {
            t.values
                .iter()
                .filter(|&&v| (v as f64 / 256.0).abs() > k * 3.0)
                .count() as f64
                / n
        };
        assert!((beyond(2.0) - 0.0455).abs() < 0.003, "{}", beyond(2.0));
        assert!((beyond(3.0) - 0.0027).abs() < 0.0012, "{}", beyond(3.0));
    }

    #[test]
    fn fill_draws_every_table_entry_uniformly() {
        let t = GaussTable::new(2.0);
        let mut rng = SplitMix64::new(1);
        let mut buf = vec![0i32; 5 * 4096 * 20 + 3];
        t.fill(&mut rng, &mut buf);
        let n = buf.len() as f64;
        let mean = buf.iter().map(|&v| v as f64).sum::<f64>() / n / 256.0;
        let std = (buf
            .iter()
            .map(|&v| (v as f64 / 256.0 - mean).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((std - 2.0).abs() < 0.01, "{std}");
        // Neighbouring samples (same 64-bit draw) are uncorrelated.
        let c = buf
            .windows(2)
            .map(|w| w[0] as f64 * w[1] as f64)
            .sum::<f64>()
            / ((n - 1.0) * (2.0f64 * 256.0).powi(2));
        assert!(c.abs() < 0.01, "{c}");
    }

    #[test]
    fn frame_seeds_differ() {
        assert_ne!(frame_seed(0, 1), frame_seed(0, 2));
        assert_ne!(frame_seed(1, 1), frame_seed(2, 1));
        assert_eq!(frame_seed(5, 9), frame_seed(5, 9));
    }
}
