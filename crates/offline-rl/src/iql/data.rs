//! IQL's training data: transitions, rewards (one column per agent or shared), reward
//! normalisation and observation standardisation, and the fingerprint a checkpoint checks.

use serde::{Deserialize, Serialize};

use datasets::OfflineDataset;

use crate::error::{Error, Result};

use super::*;

/// Where the rewards of the training data come from.
#[derive(Debug, Clone, Copy)]
pub enum RewardSource<'a> {
    /// The dataset's own reward column (True Reward).
    Dataset,
    /// One learned reward per transition, shared by all agents.
    Shared(&'a [f32]),
    /// One reward column per agent (e.g. one per ensemble member).
    PerAgent(&'a [Vec<f32>]),
}

/// Per-dimension observation standardisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObsNorm {
    /// Means.
    pub mean: Vec<f32>,
    /// Standard deviations (at least 1e-3).
    pub std: Vec<f32>,
}

impl ObsNorm {
    pub(super) fn fit(obs: &[f32], dim: usize) -> Self {
        let n = (obs.len() / dim).max(1) as f64;
        let mut mean = vec![0.0f64; dim];
        for row in obs.chunks_exact(dim) {
            for (m, &x) in mean.iter_mut().zip(row) {
                *m += f64::from(x);
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = vec![0.0f64; dim];
        for row in obs.chunks_exact(dim) {
            for ((v, &x), m) in var.iter_mut().zip(row).zip(&mean) {
                *v += (f64::from(x) - m).powi(2);
            }
        }
        Self {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std: var
                .iter()
                .map(|&v| ((v / n).sqrt() as f32).max(1e-3))
                .collect(),
        }
    }

    /// Standardises `obs` (rows of the fitted width) in place.
    pub fn apply(&self, obs: &mut [f32]) {
        let dim = self.mean.len();
        for row in obs.chunks_exact_mut(dim) {
            for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *x = (*x - m) / s;
            }
        }
    }
}

/// Transitions ready for IQL: normalised rewards (one column per agent or shared), masks,
/// optionally standardised observations.
#[derive(Debug, Clone)]
pub struct IqlData {
    pub(super) obs_dim: usize,
    pub(super) act_dim: usize,
    pub(super) observations: Vec<f32>,
    pub(super) actions: Vec<f32>,
    pub(super) next_observations: Vec<f32>,
    pub(super) rewards: Vec<Vec<f32>>,
    pub(super) not_done: Vec<f32>,
    pub(super) obs_norm: Option<ObsNorm>,
    pub(super) fingerprint: String,
}

impl IqlData {
    /// Builds the training data of `dataset` with rewards from `rewards`, normalised and
    /// standardised as `config` says.
    pub fn new(
        dataset: &OfflineDataset,
        rewards: RewardSource<'_>,
        config: &IqlConfig,
    ) -> Result<Self> {
        config.validate()?;
        if dataset.is_empty() {
            return Err(Error::Training(format!(
                "dataset `{}` has no transitions",
                dataset.metadata().source
            )));
        }
        let cols = dataset.columns();
        let raw: Vec<&[f32]> = match rewards {
            RewardSource::Dataset => vec![cols.rewards.as_deref().ok_or_else(|| {
                Error::Training(format!(
                    "dataset `{}` has no reward column; pass learned rewards instead",
                    dataset.metadata().source
                ))
            })?],
            RewardSource::Shared(r) => vec![r],
            RewardSource::PerAgent(cols) => {
                if cols.is_empty() {
                    return Err(Error::Training("PerAgent rewards: no columns given".into()));
                }
                cols.iter().map(Vec::as_slice).collect()
            }
        };
        let rewards = raw
            .iter()
            .map(|r| {
                config
                    .reward_normalization
                    .apply(dataset, r, config.return_range)
            })
            .collect::<Result<Vec<_>>>()?;
        let mut observations = cols.observations.clone();
        let mut next_observations = cols.next_observations.clone();
        let obs_norm = config.normalize_observations.then(|| {
            let norm = ObsNorm::fit(&observations, cols.obs_dim);
            norm.apply(&mut observations);
            norm.apply(&mut next_observations);
            norm
        });
        let mut fnv = datasets::Fnv1a::new();
        fnv.bytes(dataset.hash().as_bytes());
        for r in &rewards {
            for x in r {
                fnv.bytes(&x.to_le_bytes());
            }
        }
        let h = fnv.value();
        Ok(Self {
            obs_dim: cols.obs_dim,
            act_dim: cols.act_dim,
            observations,
            actions: cols.actions.clone(),
            next_observations,
            rewards,
            not_done: cols
                .terminals
                .iter()
                .map(|&t| if t { 0.0 } else { 1.0 })
                .collect(),
            obs_norm,
            fingerprint: format!("fnv1a64:{h:016x}"),
        })
    }

    /// Transitions.
    pub fn len(&self) -> usize {
        self.not_done.len()
    }

    /// Whether there are none (never, once built).
    pub fn is_empty(&self) -> bool {
        self.not_done.is_empty()
    }

    /// Reward columns (1 shared, or one per agent).
    pub fn reward_columns(&self) -> usize {
        self.rewards.len()
    }

    /// The normalised rewards of column `c`.
    pub fn rewards(&self, c: usize) -> &[f32] {
        &self.rewards[c]
    }

    /// A hash of the dataset and the normalised rewards (checked when resuming).
    pub fn fingerprint(&self) -> &str {
        &self.fingerprint
    }
}
