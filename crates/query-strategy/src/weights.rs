//! Random temporal weights for query items (RW, Eq. 11; the Fig. 10 variants).

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// How per-step weights `w_h` are drawn, i.i.d. per step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum WeightScheme {
    /// `clip(N(0, 1), −1, 1)`: the paper's default.
    #[default]
    ClippedGaussian,
    /// `N(0, 1)`, unclipped (Fig. 10a).
    Gaussian,
    /// `U(−1, 1)` (Fig. 10b).
    Uniform,
    /// `±1` with probability ½ each (Fig. 10b, "Bernoulli").
    Rademacher,
    /// All ones: the unweighted case.
    Ones,
    /// `{0, 1}` with probability ½ each: a non-negative law (a random sub-window of steps),
    /// one reading of Fig. 10b's "Bernoulli". A weighted return then keeps the sign of the
    /// rewards it sums, so a weighting cannot flip which side the teacher prefers by sign
    /// alone.
    Bernoulli,
}

impl WeightScheme {
    /// Every scheme, in a fixed order.
    pub const ALL: [WeightScheme; 6] = [
        WeightScheme::ClippedGaussian,
        WeightScheme::Gaussian,
        WeightScheme::Uniform,
        WeightScheme::Rademacher,
        WeightScheme::Ones,
        WeightScheme::Bernoulli,
    ];

    /// Short stable name (the serde name).
    pub fn name(self) -> &'static str {
        match self {
            WeightScheme::ClippedGaussian => "clipped_gaussian",
            WeightScheme::Gaussian => "gaussian",
            WeightScheme::Uniform => "uniform",
            WeightScheme::Rademacher => "rademacher",
            WeightScheme::Ones => "ones",
            WeightScheme::Bernoulli => "bernoulli",
        }
    }

    /// True for the all-ones scheme, whose items are plain unweighted segments.
    pub fn is_unweighted(self) -> bool {
        self == WeightScheme::Ones
    }

    /// One weight.
    pub fn sample_one<R: Rng + ?Sized>(self, rng: &mut R) -> f32 {
        match self {
            WeightScheme::ClippedGaussian => {
                let x: f32 = StandardNormal.sample(rng);
                x.clamp(-1.0, 1.0)
            }
            WeightScheme::Gaussian => StandardNormal.sample(rng),
            WeightScheme::Uniform => rng.random_range(-1.0..=1.0),
            WeightScheme::Rademacher => {
                if rng.random_bool(0.5) {
                    1.0
                } else {
                    -1.0
                }
            }
            WeightScheme::Ones => 1.0,
            WeightScheme::Bernoulli => {
                if rng.random_bool(0.5) {
                    1.0
                } else {
                    0.0
                }
            }
        }
    }

    /// `len` weights.
    pub fn sample<R: Rng + ?Sized>(self, len: usize, rng: &mut R) -> Vec<f32> {
        (0..len).map(|_| self.sample_one(rng)).collect()
    }
}

impl std::fmt::Display for WeightScheme {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    #[test]
    fn schemes_have_their_distributions() {
        let mut rng = StdRng::seed_from_u64(3);
        let n = 20_000;
        let stats = |w: &[f32]| {
            let m = w.iter().sum::<f32>() / w.len() as f32;
            let v = w.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / w.len() as f32;
            (m, v, w.iter().cloned().fold(f32::MIN, f32::max))
        };
        let (m, v, max) = stats(&WeightScheme::ClippedGaussian.sample(n, &mut rng));
        // Var of clip(N(0,1), -1, 1) is about 0.516.
        assert!(
            m.abs() < 0.03 && (v - 0.516).abs() < 0.03 && max <= 1.0,
            "{m} {v} {max}"
        );
        let (_, v, max) = stats(&WeightScheme::Gaussian.sample(n, &mut rng));
        assert!((v - 1.0).abs() < 0.05 && max > 2.0);
        let (_, v, _) = stats(&WeightScheme::Uniform.sample(n, &mut rng));
        assert!((v - 1.0 / 3.0).abs() < 0.02);
        let r = WeightScheme::Rademacher.sample(n, &mut rng);
        assert!(r.iter().all(|&x| x == 1.0 || x == -1.0));
        assert!(WeightScheme::Ones
            .sample(5, &mut rng)
            .iter()
            .all(|&x| x == 1.0));
    }
}
