//! Rewards for offline RL: a dataset relabelled with learned rewards, and the normalisation
//! schemes applied before training (the scheme is part of the method: it is recorded with
//! every run). Not to be confused with `pref-model`'s relabelling, which computes the rewards.

use serde::{Deserialize, Serialize};

use datasets::{DatasetColumns, OfflineDataset};

use crate::error::{Error, Result};

/// How rewards are rescaled before IQL.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "scheme", deny_unknown_fields)]
pub enum RewardNormalization {
    /// Leave rewards as they are.
    None,
    /// Min–max to `[0, 1]` over all transitions.
    MinMax,
    /// The Preference Transformer's scheme: divide by the range of episode returns and
    /// multiply by the episode length `scale` (1000 for locomotion, 500 for Meta-World),
    /// then add `shift` (AntMaze uses −1).
    #[default]
    ReturnRange,
    /// Add `shift` only (the PT code's AntMaze setting for the dataset's own reward:
    /// `r − 1`).
    Shift,
}

/// Parameters of [`RewardNormalization::ReturnRange`] that depend on the benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReturnRangeParams {
    /// Multiplier after dividing by the return range (the episode length).
    pub scale: f32,
    /// Added afterwards.
    pub shift: f32,
    /// Subtract the lowest episode return, spread evenly over each episode's steps, before
    /// scaling (`r − G_min / T_episode`: the PT code's AntMaze setting, which puts the
    /// worst episode's return at 0).
    pub subtract_min_return: bool,
}

impl Default for ReturnRangeParams {
    fn default() -> Self {
        Self {
            scale: 500.0,
            shift: 0.0,
            subtract_min_return: false,
        }
    }
}

impl RewardNormalization {
    /// Short stable name.
    pub fn name(self) -> &'static str {
        match self {
            RewardNormalization::None => "none",
            RewardNormalization::MinMax => "min_max",
            RewardNormalization::ReturnRange => "return_range",
            RewardNormalization::Shift => "shift",
        }
    }

    /// Normalises `rewards` (one per transition of `dataset`, episode boundaries from it).
    pub fn apply(
        self,
        dataset: &OfflineDataset,
        rewards: &[f32],
        params: ReturnRangeParams,
    ) -> Result<Vec<f32>> {
        check_count(dataset, rewards.len())?;
        let fail = |problem: String| Error::Normalization {
            scheme: self.name(),
            problem,
        };
        if let Some(i) = rewards.iter().position(|r| !r.is_finite()) {
            return Err(fail(format!("reward {i} is {}", rewards[i])));
        }
        match self {
            RewardNormalization::None => Ok(rewards.to_vec()),
            RewardNormalization::MinMax => {
                let lo = rewards.iter().copied().fold(f32::INFINITY, f32::min);
                let hi = rewards.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let range = hi - lo;
                if range <= 0.0 {
                    return Ok(vec![0.0; rewards.len()]);
                }
                Ok(rewards.iter().map(|r| (r - lo) / range).collect())
            }
            RewardNormalization::ReturnRange => {
                let offsets = &dataset.columns().episode_offsets;
                let returns: Vec<f64> = offsets
                    .windows(2)
                    .map(|w| rewards[w[0]..w[1]].iter().map(|&r| f64::from(r)).sum())
                    .collect();
                let lo = returns.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = returns.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let range = hi - lo;
                if range <= 0.0 {
                    return Err(fail(format!(
                        "all {} episode returns are equal ({lo}); the return range is zero",
                        returns.len()
                    )));
                }
                let k = f64::from(params.scale) / range;
                let mut out = Vec::with_capacity(rewards.len());
                for w in offsets.windows(2) {
                    let offset = if params.subtract_min_return {
                        lo / (w[1] - w[0]) as f64
                    } else {
                        0.0
                    };
                    out.extend(
                        rewards[w[0]..w[1]]
                            .iter()
                            .map(|&r| ((f64::from(r) - offset) * k) as f32 + params.shift),
                    );
                }
                Ok(out)
            }
            RewardNormalization::Shift => Ok(rewards.iter().map(|&r| r + params.shift).collect()),
        }
    }
}

fn check_count(dataset: &OfflineDataset, found: usize) -> Result<()> {
    if found != dataset.len() {
        return Err(Error::RewardCount {
            source_name: dataset.metadata().source.clone(),
            expected: dataset.len(),
            found,
        });
    }
    Ok(())
}

/// A copy of `dataset` whose reward column is `rewards`; the recipe records how they were
/// made (`relabelled_by`) and the content hash is recomputed.
pub fn relabel(
    dataset: &OfflineDataset,
    rewards: Vec<f32>,
    relabelled_by: serde_json::Value,
) -> Result<OfflineDataset> {
    check_count(dataset, rewards.len())?;
    let columns = DatasetColumns {
        rewards: Some(rewards),
        ..dataset.columns().clone()
    };
    let meta = dataset.metadata();
    let recipe = serde_json::json!({
        "relabelled_from": { "source": meta.source, "hash": meta.hash, "recipe": meta.recipe },
        "relabelled_by": relabelled_by,
    });
    Ok(OfflineDataset::from_columns(
        columns,
        meta.source.clone(),
        recipe,
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use datasets::{DatasetBuilder, Transition};

    fn two_episodes() -> OfflineDataset {
        let mut b = DatasetBuilder::new(1, 1, false);
        for len in [2, 3] {
            for t in 0..len {
                b.push(Transition {
                    observation: &[t as f32],
                    action: &[0.0],
                    next_observation: &[t as f32 + 1.0],
                    reward: None,
                    terminal: false,
                    timeout: t + 1 == len,
                })
                .unwrap();
            }
            b.end_episode();
        }
        b.finish("two", serde_json::Value::Null).unwrap()
    }

    #[test]
    fn return_range_scales_by_the_spread_of_episode_returns() {
        let ds = two_episodes();
        // Episode returns 1 + 1 = 2 and 2 + 2 + 2 = 6: range 4.
        let r = [1.0, 1.0, 2.0, 2.0, 2.0];
        let p = ReturnRangeParams {
            scale: 8.0,
            shift: -1.0,
            subtract_min_return: false,
        };
        let out = RewardNormalization::ReturnRange.apply(&ds, &r, p).unwrap();
        assert_eq!(out, vec![1.0, 1.0, 3.0, 3.0, 3.0]);
        // The PT code's AntMaze form: the lowest return (2) spread over each episode's
        // steps is taken off first: episode 1 (2 steps) loses 1 per step, episode 2 (3
        // steps) 2/3 per step; then × 8/4 − 1.
        let pt = ReturnRangeParams {
            subtract_min_return: true,
            ..p
        };
        let out = RewardNormalization::ReturnRange.apply(&ds, &r, pt).unwrap();
        let want = [-1.0, -1.0, 5.0 / 3.0, 5.0 / 3.0, 5.0 / 3.0];
        assert!(
            out.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6),
            "{out:?}"
        );
        // The worst episode's return is 0 before the shift: (−1 + 1) · 2 steps.
        assert!((out[0] + out[1] + 2.0).abs() < 1e-6);
        let shifted = RewardNormalization::Shift.apply(&ds, &r, p).unwrap();
        assert_eq!(shifted, vec![0.0, 0.0, 1.0, 1.0, 1.0]);
        let mm = RewardNormalization::MinMax.apply(&ds, &r, p).unwrap();
        assert_eq!(mm, vec![0.0, 0.0, 1.0, 1.0, 1.0]);
        let flat = RewardNormalization::ReturnRange.apply(&ds, &[1.0, 1.0, 0.5, 1.0, 0.5], p);
        assert!(flat
            .unwrap_err()
            .to_string()
            .contains("return range is zero"));
    }

    #[test]
    fn relabel_keeps_everything_but_rewards_and_records_its_origin() {
        let ds = two_episodes();
        let out = relabel(&ds, vec![0.5; 5], serde_json::json!({"model": "linear"})).unwrap();
        assert_eq!(out.columns().observations, ds.columns().observations);
        assert_eq!(out.columns().rewards.as_deref(), Some(&[0.5; 5][..]));
        assert_ne!(out.hash(), ds.hash());
        assert_eq!(out.metadata().recipe["relabelled_from"]["hash"], ds.hash());
        let e = relabel(&ds, vec![0.0; 4], serde_json::Value::Null)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("expected 5 rewards") && e.contains("found 4"),
            "{e}"
        );
    }
}
