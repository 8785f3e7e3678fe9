//! The reward-model trait family.
//!
//! Every reward model maps a padded [`SegmentBatch`] to per-step rewards `r(s_h, a_h)` and
//! scores weighted segments; a trainable one fits itself to a [`PreferenceSet`] with the
//! Bradley–Terry cross-entropy of Eq. 6. Linear, MLP and Preference-Transformer models and
//! ensembles all implement these traits, so strategies and methods never depend on the kind
//! of model.

use serde::{Deserialize, Serialize};

use datasets::{OfflineDataset, PreferencePair, PreferenceSet, SegmentBatch, WeightedSegment};

use crate::bradley_terry;
use crate::error::{Error, Result};

/// A learned per-step reward.
pub trait RewardModel {
    /// Observation width the model expects.
    fn obs_dim(&self) -> usize;

    /// Action width the model expects.
    fn act_dim(&self) -> usize;

    /// Per-step rewards, `[B, T]` like `batch.mask`; padding steps are 0.
    fn step_rewards(&self, batch: &SegmentBatch) -> Result<Vec<f32>>;

    /// The model's score of each weighted segment, the `R(w, τ)` its preferences compare.
    /// The default is the weighted return `Σ_h w_h r_h`; models with another read-out (the
    /// Preference Transformer's attention-weighted mean) override it.
    fn segment_scores(&self, batch: &SegmentBatch) -> Result<Vec<f64>> {
        let rewards = self.step_rewards(batch)?;
        Ok((0..batch.batch)
            .map(|b| batch.weighted_sum(&rewards, b))
            .collect())
    }

    /// The model as an ensemble, for strategies that need its members (VD, disagreement);
    /// `None` for single models.
    fn as_ensemble(&self) -> Option<&dyn EnsembleRewardModel> {
        None
    }
}

/// Checks that a batch has the widths a model expects.
pub fn check_batch(model: &(impl RewardModel + ?Sized), batch: &SegmentBatch) -> Result<()> {
    if batch.obs_dim != model.obs_dim() || batch.act_dim != model.act_dim() {
        return Err(Error::Shape {
            what: "segment batch",
            expected: format!("obs_dim {}, act_dim {}", model.obs_dim(), model.act_dim()),
            found: format!("obs_dim {}, act_dim {}", batch.obs_dim, batch.act_dim),
        });
    }
    Ok(())
}

/// Scores of the given items under `model`.
pub fn score_items(
    model: &(impl RewardModel + ?Sized),
    dataset: &OfflineDataset,
    items: &[WeightedSegment],
) -> Result<Vec<f64>> {
    let batch = SegmentBatch::gather(dataset, items)?;
    model.segment_scores(&batch)
}

/// `P(first ≻ second)` for each pair under `model` (Bradley–Terry on the scores).
pub fn preference_probabilities(
    model: &(impl RewardModel + ?Sized),
    dataset: &OfflineDataset,
    pairs: &[PreferencePair],
) -> Result<Vec<f64>> {
    let items: Vec<WeightedSegment> = pairs
        .iter()
        .flat_map(|p| [p.first.clone(), p.second.clone()])
        .collect();
    let scores = score_items(model, dataset, &items)?;
    Ok(scores
        .chunks_exact(2)
        .map(|s| bradley_terry::preference_probability(s[0] - s[1]))
        .collect())
}

/// What a fit reports: the final training loss, label accuracy and effort spent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    /// Mean Bradley–Terry cross-entropy over the labels (regulariser excluded).
    pub loss: f64,
    /// Fraction of non-tie labels whose preferred item the model scores higher.
    pub accuracy: f64,
    /// Optimiser iterations (Newton steps, gradient steps) run.
    pub iterations: usize,
    /// Whether the optimiser met its convergence criterion.
    pub converged: bool,
}

/// A reward model that learns from preference labels.
pub trait PreferenceLearner: RewardModel {
    /// Fits the model to all labels in `labels` (whose segments index into `dataset`),
    /// starting from the current parameters.
    fn fit(&mut self, dataset: &OfflineDataset, labels: &PreferenceSet) -> Result<FitReport>;

    /// Sets the optimiser steps of the following fits. Returns `false` for models that train
    /// to convergence and have no step budget (the linear model's Newton fit), which keep
    /// their behaviour.
    fn set_training_steps(&mut self, _steps: usize) -> bool {
        false
    }

    /// Re-initialises the parameters exactly as at construction, so that the next fit starts
    /// cold. Returns `false` for models whose fit does not depend on its start (convex fits).
    fn reinitialize(&mut self) -> Result<bool> {
        Ok(false)
    }
}

/// A reward model made of `M` members (an ensemble; a single model is `M = 1`).
pub trait EnsembleRewardModel: RewardModel {
    /// Number of members `M`.
    fn members(&self) -> usize;

    /// Per-step rewards of every member: `M` vectors laid out `[B, T]` like `batch.mask`.
    fn member_step_rewards(&self, batch: &SegmentBatch) -> Result<Vec<Vec<f32>>>;

    /// Segment scores of every member: `M` vectors of `B` scores.
    fn member_segment_scores(&self, batch: &SegmentBatch) -> Result<Vec<Vec<f64>>>;
}

/// How an ensemble's members are combined into one per-step reward.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum RewardAggregate {
    /// The mean μ(s, a).
    #[default]
    Mean,
    /// The optimistic μ + kσ of Eq. 12 (OPRIDE's bonus; k = 0.1 in the paper).
    Optimistic {
        /// Bonus coefficient k.
        k: f32,
    },
    /// The pessimistic μ − kσ (PT+PDS).
    Pessimistic {
        /// Penalty coefficient k.
        k: f32,
    },
}

impl RewardAggregate {
    /// Combines a mean and a standard deviation.
    pub fn combine(self, mean: f32, std: f32) -> f32 {
        match self {
            RewardAggregate::Mean => mean,
            RewardAggregate::Optimistic { k } => mean + k * std,
            RewardAggregate::Pessimistic { k } => mean - k * std,
        }
    }
}

/// Mean and (population) standard deviation over members of per-step rewards.
#[derive(Debug, Clone, PartialEq)]
pub struct RewardStats {
    /// μ per step, `[B, T]`.
    pub mean: Vec<f32>,
    /// σ per step, `[B, T]`.
    pub std: Vec<f32>,
}

impl RewardStats {
    /// Statistics of `M` member vectors of equal length.
    pub fn from_members(members: &[Vec<f32>]) -> Self {
        let m = members.len().max(1) as f32;
        let n = members.first().map_or(0, Vec::len);
        let mut mean = vec![0.0f32; n];
        for r in members {
            for (a, &b) in mean.iter_mut().zip(r) {
                *a += b / m;
            }
        }
        let mut std = vec![0.0f32; n];
        for r in members {
            for ((s, &b), &mu) in std.iter_mut().zip(r).zip(&mean) {
                *s += (b - mu) * (b - mu) / m;
            }
        }
        std.iter_mut().for_each(|s| *s = s.sqrt());
        Self { mean, std }
    }

    /// The aggregated reward per step.
    pub fn aggregate(&self, how: RewardAggregate) -> Vec<f32> {
        self.mean
            .iter()
            .zip(&self.std)
            .map(|(&m, &s)| how.combine(m, s))
            .collect()
    }
}

/// Every member's `P(first ≻ second)` for each pair: `M` vectors of `P` probabilities (the
/// input of OPRL's disagreement).
pub fn member_preference_probabilities(
    model: &(impl EnsembleRewardModel + ?Sized),
    dataset: &OfflineDataset,
    pairs: &[PreferencePair],
) -> Result<Vec<Vec<f64>>> {
    let items: Vec<WeightedSegment> = pairs
        .iter()
        .flat_map(|p| [p.first.clone(), p.second.clone()])
        .collect();
    let batch = SegmentBatch::gather(dataset, &items)?;
    Ok(model
        .member_segment_scores(&batch)?
        .into_iter()
        .map(|s| {
            s.chunks_exact(2)
                .map(|c| bradley_terry::preference_probability(c[0] - c[1]))
                .collect()
        })
        .collect())
}

/// An ensemble that can train each member on its own weighting of the labels (OPRL's
/// per-member initial queries; bootstrap resamples are the special case of counts).
pub trait EnsembleLearner: PreferenceLearner + EnsembleRewardModel {
    /// Fits with `weights[k][i]`, the weight of label `i` in member `k`'s loss
    /// (`M` vectors of `labels.len()` finite non-negative weights).
    fn fit_members(
        &mut self,
        dataset: &OfflineDataset,
        labels: &PreferenceSet,
        weights: &[Vec<f32>],
    ) -> Result<FitReport>;
}
