//! Padded batches of (weighted) segments, the input layout of every reward model.

use crate::dataset::OfflineDataset;
use crate::error::Result;
use crate::segment::WeightedSegment;

/// `B` segments gathered from a dataset and padded to a common length `T`.
///
/// Row-major layouts: `observations` is `[B, T, obs_dim]`, `actions` `[B, T, act_dim]`,
/// `timesteps`, `mask` and `weights` are `[B, T]`. Padding steps have mask 0, weight 0 and
/// zero inputs. Timesteps are positions within the episode (for timestep embeddings).
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentBatch {
    /// Number of segments `B`.
    pub batch: usize,
    /// Padded length `T`.
    pub steps: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// `[B, T, obs_dim]`.
    pub observations: Vec<f32>,
    /// `[B, T, act_dim]`.
    pub actions: Vec<f32>,
    /// `[B, T]` step index within the episode.
    pub timesteps: Vec<u32>,
    /// `[B, T]` 1 for real steps, 0 for padding.
    pub mask: Vec<f32>,
    /// `[B, T]` per-step weights (1 for unweighted items, 0 for padding).
    pub weights: Vec<f32>,
}

impl SegmentBatch {
    /// Copies the items' steps out of `dataset` into one padded batch.
    pub fn gather(dataset: &OfflineDataset, items: &[WeightedSegment]) -> Result<Self> {
        let steps = items.iter().map(|i| i.len()).max().unwrap_or(0);
        let (od, ad) = (dataset.obs_dim(), dataset.act_dim());
        let b = items.len();
        let mut out = Self {
            batch: b,
            steps,
            obs_dim: od,
            act_dim: ad,
            observations: vec![0.0; b * steps * od],
            actions: vec![0.0; b * steps * ad],
            timesteps: vec![0; b * steps],
            mask: vec![0.0; b * steps],
            weights: vec![0.0; b * steps],
        };
        for (i, item) in items.iter().enumerate() {
            item.check()?;
            let view = dataset.segment(&item.segment)?;
            let l = view.len();
            let row = i * steps;
            out.observations[row * od..(row + l) * od].copy_from_slice(view.observations());
            out.actions[row * ad..(row + l) * ad].copy_from_slice(view.actions());
            for h in 0..l {
                out.timesteps[row + h] = u32::try_from(item.segment.start + h).unwrap_or(u32::MAX);
                out.mask[row + h] = 1.0;
                out.weights[row + h] = item.weight(h);
            }
        }
        Ok(out)
    }

    /// Observation of step `h` of segment `b`.
    pub fn observation(&self, b: usize, h: usize) -> &[f32] {
        let i = (b * self.steps + h) * self.obs_dim;
        &self.observations[i..i + self.obs_dim]
    }

    /// Action of step `h` of segment `b`.
    pub fn action(&self, b: usize, h: usize) -> &[f32] {
        let i = (b * self.steps + h) * self.act_dim;
        &self.actions[i..i + self.act_dim]
    }

    /// `Σ_h w_h x_h` over the real steps of segment `b`, for per-step values `x` laid out
    /// `[B, T]` like the mask.
    pub fn weighted_sum(&self, values: &[f32], b: usize) -> f64 {
        let r = b * self.steps..(b + 1) * self.steps;
        values[r.clone()]
            .iter()
            .zip(&self.weights[r])
            .map(|(&v, &w)| f64::from(v) * f64::from(w))
            .sum()
    }
}
