//! Diagnostics of a learned reward against the true one, for datasets that still carry
//! their reward column: the per-step correlation and a held-out ranking accuracy.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use datasets::{OfflineDataset, Segment};

use crate::error::{Error, Result};
use crate::model::RewardModel;
use crate::relabel::{relabel_rewards, RelabelConfig, RelabelWindow};

/// Pearson correlation of two series (0 when either is constant).
pub fn pearson(a: &[f32], b: &[f32]) -> f64 {
    let n = a.len().min(b.len()).max(1) as f64;
    let ma = a.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
    let mb = b.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (dx, dy) = (f64::from(x) - ma, f64::from(y) - mb);
        sab += dx * dy;
        saa += dx * dx;
        sbb += dy * dy;
    }
    if saa <= 0.0 || sbb <= 0.0 {
        0.0
    } else {
        sab / (saa * sbb).sqrt()
    }
}

/// Held-out ranking accuracy of `rewards` against `truth` on random pairs of `pool`
/// segments with different true returns: the fraction of up to 1000 seeded pairs that
/// `rewards` orders like `truth` (0 when no pair's true returns differ). Both are per-step
/// and flat, one value per dataset transition.
pub fn pair_accuracy(
    dataset: &OfflineDataset,
    pool: &[Segment],
    rewards: &[f32],
    truth: &[f32],
    seed: u64,
) -> Result<f64> {
    for (what, values) in [("rewards", rewards), ("truth", truth)] {
        if values.len() != dataset.len() {
            return Err(Error::Shape {
                what,
                expected: format!("{} per-step values (one per transition)", dataset.len()),
                found: format!("{} values", values.len()),
            });
        }
    }
    let sum = |values: &[f32], s: &Segment| -> Result<f64> {
        let begin = dataset.segment(s)?.first_index();
        Ok(values[begin..begin + s.length]
            .iter()
            .map(|&x| f64::from(x))
            .sum())
    };
    let mut rng = StdRng::seed_from_u64(seed);
    let (mut right, mut counted) = (0usize, 0usize);
    for _ in 0..10_000 {
        if counted == 1000 || pool.len() < 2 {
            break;
        }
        let a = &pool[rng.random_range(0..pool.len())];
        let b = &pool[rng.random_range(0..pool.len())];
        let true_diff = sum(truth, a)? - sum(truth, b)?;
        if true_diff.abs() < 1e-9 {
            continue;
        }
        counted += 1;
        if (sum(rewards, a)? - sum(rewards, b)?) * true_diff > 0.0 {
            right += 1;
        }
    }
    Ok(if counted == 0 {
        0.0
    } else {
        right as f64 / counted as f64
    })
}

/// [`pair_accuracy`] of a model: relabels every transition of `dataset` (which must keep its
/// reward column) in blocks of `segment_length` steps, then ranks random `pool` pairs.
pub fn model_pair_accuracy(
    model: &(impl RewardModel + ?Sized),
    dataset: &OfflineDataset,
    pool: &[Segment],
    segment_length: usize,
    seed: u64,
) -> Result<f64> {
    let truth = dataset
        .columns()
        .rewards
        .as_ref()
        .ok_or_else(|| Error::Shape {
            what: "dataset rewards",
            expected: "a reward column to compare with".into(),
            found: format!("none in {}", dataset.metadata().source),
        })?;
    let rewards = relabel_rewards(
        model,
        dataset,
        &RelabelConfig {
            window: RelabelWindow::Blocks {
                length: segment_length,
            },
            chunk: 256,
        },
    )?;
    pair_accuracy(dataset, pool, &rewards, truth, seed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::planted;

    #[test]
    fn pair_accuracy_ranks_like_the_truth_or_against_it() {
        let dataset = planted(&[1.0, -0.5], 4, 12, 0);
        let truth = dataset.columns().rewards.clone().expect("toy rewards");
        let pool = dataset.windows(3, 1);
        let negated: Vec<f32> = truth.iter().map(|r| -r).collect();
        assert_eq!(
            pair_accuracy(&dataset, &pool, &truth, &truth, 0).unwrap(),
            1.0
        );
        assert_eq!(
            pair_accuracy(&dataset, &pool, &negated, &truth, 0).unwrap(),
            0.0
        );
        assert!(pair_accuracy(&dataset, &pool, &truth[1..], &truth, 0).is_err());
        assert!((pearson(&truth, &truth) - 1.0).abs() < 1e-9);
        assert!((pearson(&negated, &truth) + 1.0).abs() < 1e-9);
        assert_eq!(pearson(&vec![1.0; truth.len()], &truth), 0.0);
    }
}
