//! The one training loop of the neural reward models ([`NeuralRewardModel::fit`] and the
//! bootstrap/explicit-weight variants all end here) and its settings: [`TrainConfig`] and the
//! learning-rate schedule.

use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use datasets::{OfflineDataset, PreferenceSet, SegmentBatch};

use super::{pair_items, LabelWeights, MemberNet, NeuralRewardModel};
use crate::error::{Error, Result};
use crate::model::FitReport;
use crate::optim::AdamW;

/// The learning-rate schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// The same rate throughout.
    Constant,
    /// The Preference Transformer's schedule (optax `warmup_cosine_decay_schedule` as its
    /// official code configures it): start at `lr`, rise linearly to `peak_factor × lr` over
    /// `warmup_fraction` of the steps, then cosine-decay back to `lr`.
    #[default]
    WarmupCosine,
}

/// The training loop's settings (shared by every neural model).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Gradient steps per fit.
    pub steps: usize,
    /// Pairs per minibatch (all labels when there are fewer).
    pub batch_pairs: usize,
    /// Peak learning rate of AdamW.
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// The schedule.
    pub schedule: LrSchedule,
    /// Fraction of steps spent warming up (for `warmup_cosine`).
    pub warmup_fraction: f64,
    /// Peak learning rate as a multiple of `lr` (for `warmup_cosine`; 10 in PT's code).
    pub peak_factor: f64,
    /// Fraction of labels held out for early stopping (0: none; needs at least 5 labels).
    pub holdout_fraction: f64,
    /// Steps between held-out evaluations.
    pub eval_every: usize,
    /// Stop after this many evaluations without improvement (0: never stop early).
    pub patience: usize,
    /// Train each member on its own bootstrap resample of the labels.
    pub bootstrap: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            steps: 500,
            batch_pairs: 64,
            lr: 1e-4,
            weight_decay: 1e-4,
            schedule: LrSchedule::WarmupCosine,
            warmup_fraction: 0.1,
            peak_factor: 10.0,
            holdout_fraction: 0.0,
            eval_every: 50,
            patience: 0,
            bootstrap: false,
        }
    }
}

impl TrainConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let fail = |field: &'static str, problem: String| Error::Config {
            config: "training",
            field,
            problem,
        };
        if self.batch_pairs == 0 {
            return Err(fail("batch_pairs", "must be at least 1, found 0".into()));
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(fail("lr", format!("must be positive, found {}", self.lr)));
        }
        if !(self.peak_factor >= 1.0 && self.peak_factor.is_finite()) {
            return Err(fail(
                "peak_factor",
                format!("must be a finite number >= 1, found {}", self.peak_factor),
            ));
        }
        if !(0.0..1.0).contains(&self.warmup_fraction) {
            return Err(fail(
                "warmup_fraction",
                format!("must be in [0, 1), found {}", self.warmup_fraction),
            ));
        }
        if !(0.0..0.9).contains(&self.holdout_fraction) {
            return Err(fail(
                "holdout_fraction",
                format!("must be in [0, 0.9), found {}", self.holdout_fraction),
            ));
        }
        if self.eval_every == 0 {
            return Err(fail("eval_every", "must be at least 1, found 0".into()));
        }
        Ok(())
    }

    /// Learning rate at `step` of `self.steps`.
    pub fn lr_at(&self, step: usize) -> f64 {
        match self.schedule {
            LrSchedule::Constant => self.lr,
            LrSchedule::WarmupCosine => {
                let total = self.steps.max(1) as f64;
                let warm = (self.warmup_fraction * total).floor();
                let s = step as f64;
                let rise = self.lr * (self.peak_factor - 1.0);
                if s < warm {
                    self.lr + rise * s / warm
                } else {
                    let t = (s - warm) / (total - warm).max(1.0);
                    self.lr + rise * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
                }
            }
        }
    }
}

impl<N: MemberNet> NeuralRewardModel<N> {
    /// The one training loop; `explicit[k][i]` (when given) weighs label `i` in member `k`'s
    /// loss instead of the bootstrap or uniform weights.
    pub(super) fn fit_weighted(
        &mut self,
        dataset: &OfflineDataset,
        labels: &PreferenceSet,
        explicit: Option<&[Vec<f32>]>,
    ) -> Result<FitReport> {
        // Denormal weights and gradients otherwise slow a long fit down by half (see
        // nn_kernels::denormals); this thread flushes them for the fit's duration.
        let _flush = nn_kernels::FlushDenormals::new();
        let n = labels.len();
        if n == 0 {
            return Ok(FitReport {
                loss: 0.0,
                accuracy: 1.0,
                iterations: 0,
                converged: true,
            });
        }
        labels.validate_for(dataset)?;
        let cfg = self.config.train.clone();
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut self.rng);
        let n_hold = if cfg.holdout_fraction > 0.0 && n >= 5 {
            ((n as f64 * cfg.holdout_fraction).round() as usize).clamp(1, n - 1)
        } else {
            0
        };
        let (held, train) = order.split_at(n_hold);
        let (held, train) = (held.to_vec(), train.to_vec());
        let mut held_set = PreferenceSet::new();
        for &i in &held {
            held_set.push(labels.records()[i].clone())?;
        }
        let weights = match explicit {
            Some(w) => LabelWeights {
                counts: w
                    .iter()
                    .map(|wk| train.iter().map(|&i| wk[i]).collect())
                    .collect(),
            },
            None => self.label_weights(train.len()),
        };
        let mut opt = AdamW::new(self.params.vars(), cfg.lr_at(0), cfg.weight_decay)?;
        let m = self.config.members;
        let p = cfg.batch_pairs.min(train.len());
        let mut cursor = train.len();
        let mut perm: Vec<usize> = (0..train.len()).collect();
        let (mut best, mut best_loss, mut stale) = (None, f64::INFINITY, 0usize);
        let mut steps_run = 0;
        let mut last_loss = f64::NAN;
        for step in 0..cfg.steps {
            if cursor + p > train.len() {
                perm.shuffle(&mut self.rng);
                cursor = 0;
            }
            let chosen: Vec<usize> = perm[cursor..cursor + p].to_vec();
            cursor += p;
            let idx: Vec<usize> = chosen.iter().map(|&k| train[k]).collect();
            let batch = SegmentBatch::gather(dataset, &pair_items(labels, &idx))?;
            let targets: Vec<f32> = idx
                .iter()
                .map(|&i| labels.records()[i].label.target() as f32)
                .collect();
            let w: Vec<f32> = (0..m)
                .flat_map(|k| {
                    chosen
                        .iter()
                        .map(|&c| weights.counts[k][c])
                        .collect::<Vec<_>>()
                })
                .collect();
            let out = self.forward_train(&batch)?;
            let loss = self.pair_loss(&out.scores, &targets, &w)?;
            opt.set_learning_rate(cfg.lr_at(step));
            opt.backward_step(&loss)?;
            last_loss = f64::from(loss.to_scalar::<f32>()?) / m as f64;
            steps_run = step + 1;
            if n_hold > 0 && (steps_run % cfg.eval_every == 0 || steps_run == cfg.steps) {
                let (hl, ha) = self.evaluate(dataset, &held_set)?;
                tracing::debug!(
                    step = steps_run,
                    train_loss = last_loss,
                    heldout_loss = hl,
                    heldout_accuracy = ha,
                    "reward-model training"
                );
                if hl < best_loss - 1e-6 {
                    best_loss = hl;
                    best = Some(self.snapshot()?);
                    stale = 0;
                } else {
                    stale += 1;
                    if cfg.patience > 0 && stale >= cfg.patience {
                        tracing::info!(
                            step = steps_run,
                            best_heldout_loss = best_loss,
                            "early stop"
                        );
                        break;
                    }
                }
            } else if steps_run % cfg.eval_every == 0 {
                tracing::debug!(
                    step = steps_run,
                    train_loss = last_loss,
                    "reward-model training"
                );
            }
        }
        if let Some(snap) = best {
            self.restore(&snap)?;
        }
        let mut train_set = PreferenceSet::new();
        for &i in &train {
            train_set.push(labels.records()[i].clone())?;
        }
        let (loss, accuracy) = self.evaluate(dataset, &train_set)?;
        tracing::info!(
            kind = N::KIND,
            labels = n,
            steps = steps_run,
            loss,
            accuracy,
            last_minibatch_loss = last_loss,
            "reward-model fit"
        );
        Ok(FitReport {
            loss,
            accuracy,
            iterations: steps_run,
            converged: loss.is_finite(),
        })
    }
}
