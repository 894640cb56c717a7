//! Deterministic randomness: a seeded generator for scene and trajectory choices, and a
//! counter-based hash for per-pixel noise, so any pixel's noise is a pure function of
//! (seed, frame, pixel) and renders are identical for identical seeds.

/// SplitMix64 finaliser: a good 64-bit mix of its input.
pub fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A seeded generator (SplitMix64).
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
}

impl Rng {
    /// A generator for `seed`, separated into independent streams by `stream`.
    pub fn new(seed: u64, stream: u64) -> Self {
        Rng { state: mix(seed ^ mix(stream)) }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        mix(self.state)
    }

    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.unit().max(1e-300);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// A choice among `n` (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.unit() * n as f64) as usize % n.max(1)
    }
}

/// An approximately standard-normal sample from the four bytes of a 32-bit hash: their sum
/// (Irwin–Hall with four terms) centred and scaled to unit variance. Exact mean and variance,
/// tails cut at ±3.45σ, and only shifts and adds, so per-pixel loops vectorise without table
/// gathers (slow on current x86 microcode).
#[inline(always)]
pub fn normal_from_bytes(hash: u32) -> f32 {
    let sum = (hash & 0xff) + (hash >> 8 & 0xff) + (hash >> 16 & 0xff) + (hash >> 24);
    // Each byte has mean 127.5 and variance (256² − 1) / 12.
    const SIGMA: f32 = 147.800_54;
    (sum as f32 - 510.0) * (1.0 / SIGMA)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream() {
        let a: Vec<u64> = (0..5).scan(Rng::new(7, 1), |r, _| Some(r.next_u64())).collect();
        let b: Vec<u64> = (0..5).scan(Rng::new(7, 1), |r, _| Some(r.next_u64())).collect();
        let c: Vec<u64> = (0..5).scan(Rng::new(7, 2), |r, _| Some(r.next_u64())).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn bytes_give_a_standard_normal() {
        let mut rng = Rng::new(3, 0);
        let n = 200_000;
        let samples: Vec<f64> =
            (0..n).map(|_| f64::from(normal_from_bytes(rng.next_u64() as u32))).collect();
        let mean = samples.iter().sum::<f64>() / n as f64;
        let var = samples.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
        let within_one = samples.iter().filter(|v| v.abs() < 1.0).count() as f64 / n as f64;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.01, "{var}");
        // The exact share within one sigma of a sum of four bytes (by convolution): 67.0 %,
        // against a normal's 68.3 %, the price of no table.
        let mut dist = vec![1.0f64];
        for _ in 0..4 {
            let mut next = vec![0.0; dist.len() + 255];
            for (s, p) in dist.iter().enumerate() {
                for b in 0..256 {
                    next[s + b] += p / 256.0;
                }
            }
            dist = next;
        }
        let expected: f64 = dist
            .iter()
            .enumerate()
            .filter(|(s, _)| ((*s as f64 - 510.0) / 147.800_54).abs() < 1.0)
            .map(|(_, p)| p)
            .sum();
        assert!((expected - 0.683).abs() < 0.02, "{expected}");
        assert!((within_one - expected).abs() < 0.005, "{within_one} vs {expected}");
    }
}
