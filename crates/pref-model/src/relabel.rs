//! Relabelling a whole dataset with a reward model, streamed in chunks so that a dataset of
//! a million transitions never needs more than one chunk of model inputs in memory.

use serde::{Deserialize, Serialize};

use datasets::{OfflineDataset, Segment, SegmentBatch, WeightedSegment};

use crate::error::{Error, Result};
use crate::model::RewardModel;

/// Which context each step's reward is computed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "mode", deny_unknown_fields)]
pub enum RelabelWindow {
    /// Consecutive non-overlapping windows of `length` steps (the last one shorter); every
    /// step takes its reward from its own window. One forward pass per step in all: exact for
    /// Markovian models (MLP, linear), whatever the length.
    Blocks {
        /// Window length.
        length: usize,
    },
    /// For every step, the window of up to `length` steps that ends at it (shorter at the
    /// episode start); the step takes the reward at the window's last position, as the
    /// Preference Transformer's relabelling does. Costs `length` times more than `blocks`.
    Sliding {
        /// Context length.
        length: usize,
    },
}

/// How to relabel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RelabelConfig {
    /// The context of each step.
    pub window: RelabelWindow,
    /// Windows per model call (bounds memory).
    pub chunk: usize,
}

impl Default for RelabelConfig {
    fn default() -> Self {
        Self {
            window: RelabelWindow::Blocks { length: 100 },
            chunk: 256,
        }
    }
}

/// One reward per transition of `dataset` under `model`, in dataset order.
pub fn relabel_rewards(
    model: &(impl RewardModel + ?Sized),
    dataset: &OfflineDataset,
    config: &RelabelConfig,
) -> Result<Vec<f32>> {
    let _flush = nn_kernels::FlushDenormals::new();
    let length = match config.window {
        RelabelWindow::Blocks { length } | RelabelWindow::Sliding { length } => length,
    };
    if length == 0 || config.chunk == 0 {
        return Err(Error::Config {
            config: "relabel",
            field: "length / chunk",
            problem: format!("must be at least 1, found {length} / {}", config.chunk),
        });
    }
    let mut out = vec![0.0f32; dataset.len()];
    // (window, global index of its first step, which positions to keep: first..len)
    let mut pending: Vec<(Segment, usize, usize)> = Vec::with_capacity(config.chunk);
    let flush = |pending: &mut Vec<(Segment, usize, usize)>, out: &mut Vec<f32>| -> Result<()> {
        if pending.is_empty() {
            return Ok(());
        }
        let items: Vec<WeightedSegment> = pending.iter().map(|p| p.0.into()).collect();
        let batch = SegmentBatch::gather(dataset, &items)?;
        let r = model.step_rewards(&batch)?;
        for (b, &(seg, first_index, keep_from)) in pending.iter().enumerate() {
            for h in keep_from..seg.length {
                out[first_index + h] = r[b * batch.steps + h];
            }
        }
        pending.clear();
        Ok(())
    };
    let offsets = &dataset.columns().episode_offsets;
    for e in 0..dataset.num_episodes() {
        let len = dataset.episode_len(e);
        match config.window {
            RelabelWindow::Blocks { length } => {
                let mut start = 0;
                while start < len {
                    let l = length.min(len - start);
                    pending.push((Segment::new(e, start, l), offsets[e] + start, 0));
                    start += l;
                    if pending.len() == config.chunk {
                        flush(&mut pending, &mut out)?;
                    }
                }
            }
            RelabelWindow::Sliding { length } => {
                for t in 0..len {
                    let start = (t + 1).saturating_sub(length);
                    let l = t + 1 - start;
                    pending.push((Segment::new(e, start, l), offsets[e] + start, l - 1));
                    if pending.len() == config.chunk {
                        flush(&mut pending, &mut out)?;
                    }
                }
            }
        }
    }
    flush(&mut pending, &mut out)?;
    Ok(out)
}
