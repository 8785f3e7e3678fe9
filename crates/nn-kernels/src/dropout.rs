//! Inverted dropout whose mask is a counter-based hash of `(seed, index)`: a forward and its
//! backward regenerate the same mask, so none is stored or allocated.

/// The mask of one dropout call: element `i` is kept (and scaled by `1 / (1 − p)`) unless a
/// 32-bit hash of `(seed, i)` falls below `p · 2³²`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DropoutMask {
    /// Drop when the 32-bit hash falls below this.
    threshold: u32,
    /// `1 / (1 − p)`, as bits (so the mask compares exactly).
    scale_bits: u32,
    seed: u64,
}

impl DropoutMask {
    /// The mask of drop probability `p` (`0 ≤ p < 1`) and `seed`.
    pub fn new(p: f32, seed: u64) -> Self {
        Self {
            threshold: (f64::from(p) * 4_294_967_296.0).min(u32::MAX as f64) as u32,
            scale_bits: (1.0 / (1.0 - p)).to_bits(),
            seed,
        }
    }

    /// The factor of element `i`: 0 (dropped) or `1 / (1 − p)`. A 32-bit hash of `(seed, i)`
    /// (murmur3's finaliser of `i·φ ⊕ seed`), in 32-bit arithmetic so that loops over it
    /// vectorise.
    #[inline]
    pub fn factor(&self, i: usize) -> f32 {
        let mut z = (i as u32).wrapping_mul(0x9E37_79B1) ^ (self.seed as u32);
        z = z.wrapping_add((self.seed >> 32) as u32);
        z ^= z >> 16;
        z = z.wrapping_mul(0x85EB_CA6B);
        z ^= z >> 13;
        z = z.wrapping_mul(0xC2B2_AE35);
        z ^= z >> 16;
        if z < self.threshold {
            0.0
        } else {
            f32::from_bits(self.scale_bits)
        }
    }

    /// `x` with the mask applied, as a new vector.
    pub fn apply(&self, x: &[f32]) -> Vec<f32> {
        x.iter()
            .enumerate()
            .map(|(i, &v)| v * self.factor(i))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mask_drops_about_p_and_is_the_same_for_the_same_seed() {
        let m = DropoutMask::new(0.25, 42);
        let x = vec![1.0f32; 100_000];
        let y = m.apply(&x);
        let dropped = y.iter().filter(|&&v| v == 0.0).count() as f64 / x.len() as f64;
        assert!((dropped - 0.25).abs() < 0.01, "{dropped}");
        assert!(y.iter().all(|&v| v == 0.0 || (v - 4.0 / 3.0).abs() < 1e-6));
        assert_eq!(y, DropoutMask::new(0.25, 42).apply(&x));
        assert_ne!(y, DropoutMask::new(0.25, 43).apply(&x));
        assert!(DropoutMask::new(0.0, 1).apply(&x).iter().all(|&v| v == 1.0));
    }
}
