//! Fixtures for tests and benchmarks of this crate and of the crates above it: a tiny
//! hand-made dataset, and seeded random Meta-World-sized data and labels for timings.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

use crate::dataset::{DatasetBuilder, OfflineDataset, Transition};
use crate::error::Result;
use crate::preference::{LabelRecord, PreferenceLabel, PreferenceSet};
use crate::segment::{Segment, WeightedSegment};

/// Meta-World's observation and action widths and episode length.
pub const METAWORLD_SHAPE: (usize, usize, usize) = (39, 4, 500);

/// A 2-episode dataset (lengths 3 and 4) with rewards equal to 10·episode + step.
pub fn tiny() -> OfflineDataset {
    let mut b = DatasetBuilder::new(2, 1, true);
    for e in 0..2 {
        for t in 0..(3 + e) {
            let x = (10 * e + t) as f32;
            b.push(Transition {
                observation: &[x, -x],
                action: &[x / 10.0],
                next_observation: &[x + 1.0, -x - 1.0],
                reward: Some(x),
                terminal: false,
                timeout: t == 2 + e,
            })
            .expect("the fixture is valid");
        }
        b.end_episode();
    }
    b.finish("tiny", serde_json::json!({"kind": "test"}))
        .expect("the fixture is valid")
}

/// A random dataset of `episodes` Meta-World-sized episodes.
pub fn synthetic_dataset(episodes: usize, seed: u64) -> Result<OfflineDataset> {
    let (obs, act, episode) = METAWORLD_SHAPE;
    let mut rng = StdRng::seed_from_u64(seed);
    let mut b = DatasetBuilder::new(obs, act, true);
    for _ in 0..episodes {
        for t in 0..episode {
            let o: Vec<f32> = (0..obs).map(|_| rng.sample(StandardNormal)).collect();
            let a: Vec<f32> = (0..act).map(|_| rng.sample(StandardNormal)).collect();
            b.push(Transition {
                observation: &o,
                action: &a,
                next_observation: &o,
                reward: Some(o[0]),
                terminal: false,
                timeout: t + 1 == episode,
            })?;
        }
        b.end_episode();
    }
    b.finish(
        "synthetic-bench",
        serde_json::json!({ "episodes": episodes, "seed": seed }),
    )
}

/// `pairs` random labelled pairs of segments of `length` steps.
pub fn synthetic_labels(
    ds: &OfflineDataset,
    pairs: usize,
    length: usize,
    seed: u64,
) -> Result<PreferenceSet> {
    let episode = METAWORLD_SHAPE.2;
    let mut rng = StdRng::seed_from_u64(seed);
    let mut set = PreferenceSet::new();
    for round in 0..pairs {
        let mut item = || {
            let e = rng.random_range(0..ds.num_episodes());
            let s = rng.random_range(0..=episode - length);
            WeightedSegment::unweighted(Segment::new(e, s, length))
        };
        let (first, second) = (item(), item());
        set.push(LabelRecord {
            first,
            second,
            label: if round % 2 == 0 {
                PreferenceLabel::First
            } else {
                PreferenceLabel::Second
            },
            dataset_hash: ds.hash().into(),
            segment_length: length,
            teacher: "synthetic".into(),
            strategy: "bench".into(),
            round,
            seed,
        })?;
    }
    Ok(set)
}
