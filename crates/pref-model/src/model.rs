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
}
