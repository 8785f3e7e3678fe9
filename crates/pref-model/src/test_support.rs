//! Synthetic datasets and labels with a planted reward, for this crate's tests.

use datasets::{
    DatasetBuilder, LabelRecord, OfflineDataset, PreferenceLabel, PreferenceSet, Segment,
    Transition, WeightedSegment,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

/// A dataset with random observations and rewards `θ*ᵀs`.
pub fn planted(theta: &[f64], episodes: usize, len: usize, seed: u64) -> OfflineDataset {
    planted_with(theta.len(), episodes, len, seed, |s| {
        s.iter().zip(theta).map(|(&x, &w)| f64::from(x) * w).sum()
    })
}

/// A dataset with `d`-dimensional N(0, I) observations, one N(0, 1) action (which the
/// reward ignores) and rewards `f(s)`.
pub fn planted_with(
    d: usize,
    episodes: usize,
    len: usize,
    seed: u64,
    f: impl Fn(&[f32]) -> f64,
) -> OfflineDataset {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut b = DatasetBuilder::new(d, 1, true);
    for _ in 0..episodes {
        for t in 0..len {
            let s: Vec<f32> = (0..d).map(|_| rng.sample(StandardNormal)).collect();
            let a: f32 = rng.sample(StandardNormal);
            b.push(Transition {
                observation: &s,
                action: &[a],
                next_observation: &s,
                reward: Some(f(&s) as f32),
                terminal: false,
                timeout: t + 1 == len,
            })
            .unwrap();
        }
        b.end_episode();
    }
    b.finish("planted", serde_json::Value::Null).unwrap()
}

/// `n` labels drawn from the Bradley–Terry model of the true returns on random pairs of
/// whole episodes with uniform(−1, 1) weights (`weighted`) or none.
pub fn labels_with(
    ds: &OfflineDataset,
    n: usize,
    len: usize,
    seed: u64,
    weighted: bool,
    noisy: bool,
) -> PreferenceSet {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut set = PreferenceSet::new();
    for round in 0..n {
        let item = |rng: &mut StdRng| {
            let e = rng.random_range(0..ds.num_episodes());
            let seg = Segment::new(e, 0, len);
            if weighted {
                let w: Vec<f32> = (0..len).map(|_| rng.random_range(-1.0..1.0)).collect();
                WeightedSegment::weighted(seg, w).unwrap()
            } else {
                WeightedSegment::unweighted(seg)
            }
        };
        let (first, second) = (item(&mut rng), item(&mut rng));
        let margin =
            ds.true_return(&first, "test").unwrap() - ds.true_return(&second, "test").unwrap();
        let p_first = if noisy {
            crate::bradley_terry::sigmoid(margin)
        } else if margin > 0.0 {
            1.0
        } else {
            0.0
        };
        let label = if !noisy && margin == 0.0 {
            PreferenceLabel::Tie
        } else if rng.random_bool(p_first) {
            PreferenceLabel::First
        } else {
            PreferenceLabel::Second
        };
        set.push(LabelRecord {
            first,
            second,
            label,
            dataset_hash: ds.hash().into(),
            segment_length: len,
            teacher: "bradley-terry".into(),
            strategy: "test".into(),
            round,
            seed,
        })
        .unwrap();
    }
    set
}

/// Stochastic Bradley–Terry labels on weighted pairs.
pub fn labels(ds: &OfflineDataset, n: usize, len: usize, seed: u64) -> PreferenceSet {
    labels_with(ds, n, len, seed, true, true)
}

pub use crate::diagnostics::pearson as correlation;
