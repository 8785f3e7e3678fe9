//! A reward model of your own, plugged into the existing query loop: a linear model on
//! Gaussian radial-basis features of the agent's position, `r(s) = θᵀφ(x, y)`, fitted by
//! gradient descent on the Bradley–Terry loss. On the u-maze, whose true reward is a
//! function of position alone, this small model is compared with pbrl's MLP reward on the
//! same queries. `cargo run --release -p custom-reward-model [-- SEEDS]`.

use anyhow::Context;

use datasets::{OfflineDataset, PreferenceSet, Segment, SegmentBatch, WeightedSegment};
use envs::{generate_maze_dataset, MazeConfig, MazeDatagenConfig, MazeLayout, MazeStart};
use pref_model::bradley_terry::{cross_entropy_grad, loss_and_accuracy};
use pref_model::model::check_batch;
use pref_model::{
    model_pair_accuracy, FitReport, MlpConfig, MlpRewardModel, NeuralConfig, PreferenceLearner,
    RewardAggregate, RewardModel, TrainConfig,
};
use query_strategy::{
    run_query_loop, QueryLoopConfig, RetrainSchedule, ScriptedTeacher, UniformStrategy,
};

// ANCHOR: model
/// `r(s) = θᵀφ(s)`, φ a grid of Gaussian bumps over observation dimensions 0 and 1.
struct RbfReward {
    obs_dim: usize,
    act_dim: usize,
    centres: Vec<[f32; 2]>,
    width: f32,
    theta: Vec<f64>,
    steps: usize,
    learning_rate: f64,
    l2: f64,
}

impl RbfReward {
    /// A `grid × grid` lattice of centres spanning the dataset's positions.
    fn new(dataset: &OfflineDataset, grid: usize) -> Self {
        let (od, obs) = (dataset.obs_dim(), &dataset.columns().observations);
        let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
        for row in obs.chunks_exact(od) {
            for d in 0..2 {
                lo[d] = lo[d].min(row[d]);
                hi[d] = hi[d].max(row[d]);
            }
        }
        let at = |d: usize, k: usize| lo[d] + (hi[d] - lo[d]) * k as f32 / (grid - 1) as f32;
        let centres: Vec<[f32; 2]> = (0..grid * grid)
            .map(|k| [at(0, k % grid), at(1, k / grid)])
            .collect();
        Self {
            obs_dim: od,
            act_dim: dataset.act_dim(),
            theta: vec![0.0; centres.len()],
            width: (hi[0] - lo[0]).max(hi[1] - lo[1]) / (grid - 1) as f32,
            centres,
            steps: 300,
            learning_rate: 0.5,
            l2: 1e-3,
        }
    }

    fn features(&self, obs: &[f32]) -> impl Iterator<Item = f64> + '_ {
        let (x, y) = (obs[0], obs[1]);
        self.centres.iter().map(move |c| {
            let d2 = (x - c[0]).powi(2) + (y - c[1]).powi(2);
            f64::from((-d2 / (2.0 * self.width * self.width)).exp())
        })
    }

    /// `Σ_h w_h φ(s_h)` of every item in the batch.
    fn segment_features(&self, batch: &SegmentBatch) -> Vec<Vec<f64>> {
        (0..batch.batch)
            .map(|b| {
                let mut sum = vec![0.0; self.centres.len()];
                for h in 0..batch.steps {
                    let w = f64::from(batch.weights[b * batch.steps + h]);
                    if w != 0.0 {
                        for (s, f) in sum.iter_mut().zip(self.features(batch.observation(b, h))) {
                            *s += w * f;
                        }
                    }
                }
                sum
            })
            .collect()
    }
}

impl RewardModel for RbfReward {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn act_dim(&self) -> usize {
        self.act_dim
    }

    fn step_rewards(&self, batch: &SegmentBatch) -> pref_model::Result<Vec<f32>> {
        check_batch(self, batch)?;
        let mut out = vec![0.0; batch.batch * batch.steps];
        for b in 0..batch.batch {
            for h in 0..batch.steps {
                let i = b * batch.steps + h;
                if batch.mask[i] > 0.0 {
                    let r: f64 = self
                        .features(batch.observation(b, h))
                        .zip(&self.theta)
                        .map(|(f, t)| f * t)
                        .sum();
                    out[i] = r as f32;
                }
            }
        }
        Ok(out)
    }
}

impl PreferenceLearner for RbfReward {
    fn fit(
        &mut self,
        dataset: &OfflineDataset,
        labels: &PreferenceSet,
    ) -> pref_model::Result<FitReport> {
        let items: Vec<WeightedSegment> = labels
            .records()
            .iter()
            .flat_map(|r| [r.first.clone(), r.second.clone()])
            .collect();
        let batch = SegmentBatch::gather(dataset, &items)?;
        check_batch(self, &batch)?;
        let phi = self.segment_features(&batch);
        // Each label compares Φ(x¹) − Φ(x²); the model's margin is θ · (Φ(x¹) − Φ(x²)).
        let diffs: Vec<Vec<f64>> = phi
            .chunks_exact(2)
            .map(|p| p[0].iter().zip(&p[1]).map(|(a, b)| a - b).collect())
            .collect();
        let targets: Vec<f64> = labels.records().iter().map(|r| r.label.target()).collect();
        let margin = |theta: &[f64], d: &[f64]| d.iter().zip(theta).map(|(x, t)| x * t).sum();
        let n = diffs.len().max(1) as f64;
        for _ in 0..self.steps {
            let mut grad: Vec<f64> = self.theta.iter().map(|t| self.l2 * t).collect();
            for (d, &y) in diffs.iter().zip(&targets) {
                let g = cross_entropy_grad(margin(&self.theta, d), y) / n;
                for (gk, dk) in grad.iter_mut().zip(d) {
                    *gk += g * dk;
                }
            }
            for (t, g) in self.theta.iter_mut().zip(&grad) {
                *t -= self.learning_rate * g;
            }
        }
        let (loss, accuracy) =
            loss_and_accuracy(diffs.iter().map(|d| margin(&self.theta, d)), &targets);
        Ok(FitReport {
            loss,
            accuracy,
            iterations: self.steps,
            converged: false,
        })
    }
}
// ANCHOR_END: model

fn accuracy_after_queries<M: PreferenceLearner>(
    dataset: &OfflineDataset,
    pool: &[Segment],
    model: &mut M,
    seed: u64,
) -> anyhow::Result<f64> {
    // ANCHOR: plug
    let mut labels = PreferenceSet::new();
    run_query_loop(
        dataset,
        pool,
        &mut UniformStrategy::unweighted(),
        &mut ScriptedTeacher::default(),
        model, // any `PreferenceLearner`: the loop does not know which
        &mut labels,
        &QueryLoopConfig {
            budget: 10,
            seed,
            retrain: RetrainSchedule::PerLabel {
                steps_per_label: 20,
            },
            warm_start: true,
        },
        |_, _| Ok(()),
    )?;
    // ANCHOR_END: plug
    Ok(model_pair_accuracy(&*model, dataset, pool, 25, 99)?)
}

fn main() -> anyhow::Result<()> {
    let seeds: u64 = match std::env::args().nth(1) {
        Some(a) => a
            .parse()
            .with_context(|| format!("SEEDS must be a number, got {a:?}"))?,
        None => 3,
    };
    let dataset = generate_maze_dataset(&MazeDatagenConfig {
        maze: MazeConfig {
            layout: MazeLayout::Umaze,
            start: MazeStart::Random,
            ..MazeConfig::default()
        },
        episodes: 150,
        ..MazeDatagenConfig::default()
    })?
    .dataset;
    let pool = dataset.windows(25, 12);
    let (mut rbf, mut mlp) = (Vec::new(), Vec::new());
    for seed in 0..seeds {
        let mut model = RbfReward::new(&dataset, 6);
        rbf.push(accuracy_after_queries(&dataset, &pool, &mut model, seed)?);
        let mut model = MlpRewardModel::new(
            NeuralConfig {
                net: MlpConfig {
                    hidden: vec![64, 64],
                    ..MlpConfig::default()
                },
                members: 1,
                seed,
                aggregate: RewardAggregate::Mean,
                train: TrainConfig {
                    batch_pairs: 16,
                    ..TrainConfig::default()
                },
            },
            dataset.obs_dim(),
            dataset.act_dim(),
        )?;
        mlp.push(accuracy_after_queries(&dataset, &pool, &mut model, seed)?);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    println!(
        "held-out pair accuracy after 10 uniform queries, mean of {seeds} seeds: RBF {:.3}, MLP {:.3}",
        mean(&rbf),
        mean(&mlp)
    );
    Ok(())
}
