//! A query strategy of your own, plugged into the existing query loop: uncertainty
//! sampling, which asks the pair whose outcome the current reward model is least sure of.
//! It is compared with uniform queries on the u-maze by how well each learned reward ranks
//! held-out segment pairs. `cargo run --release -p custom-strategy [-- SEEDS]`.

use anyhow::Context;
use rand::rngs::StdRng;
use rand::Rng;

use datasets::{OfflineDataset, PreferencePair, PreferenceSet, Segment, WeightedSegment};
use envs::{generate_maze_dataset, MazeConfig, MazeDatagenConfig, MazeLayout, MazeStart};
use pref_model::{
    model_pair_accuracy, preference_probabilities, MlpConfig, MlpRewardModel, NeuralConfig,
    RewardAggregate, TrainConfig,
};
use query_strategy::{
    already_asked, run_query_loop, QueryContext, QueryLoopConfig, QueryStrategy, RetrainSchedule,
    ScriptedTeacher, UniformStrategy,
};

// ANCHOR: strategy
/// Uncertainty sampling: draw `candidates` random unasked pairs and ask the one whose
/// predicted preference `P(first ≻ second)` is closest to ½.
struct MostUncertain {
    candidates: usize,
    last: Option<f64>,
}

impl QueryStrategy for MostUncertain {
    fn name(&self) -> String {
        format!("most-uncertain:{}", self.candidates)
    }

    fn select(
        &mut self,
        ctx: &QueryContext<'_>,
        rng: &mut StdRng,
    ) -> query_strategy::Result<Option<PreferencePair>> {
        // Without a model (or with a pool too small to sample from) ask uniformly.
        let Some(model) = ctx.model else {
            return UniformStrategy::unweighted().select(ctx, rng);
        };
        let n = ctx.pool.len();
        let mut pairs = Vec::with_capacity(self.candidates);
        for _ in 0..4 * self.candidates {
            if pairs.len() == self.candidates || n < 2 {
                break;
            }
            let (i, j) = (rng.random_range(0..n), rng.random_range(0..n));
            let pair = PreferencePair {
                first: WeightedSegment::unweighted(ctx.pool[i]),
                second: WeightedSegment::unweighted(ctx.pool[j]),
            };
            if i != j && !already_asked(ctx.asked, &pair) {
                pairs.push(pair);
            }
        }
        if pairs.is_empty() {
            return UniformStrategy::unweighted().select(ctx, rng);
        }
        let p = preference_probabilities(model, ctx.dataset, &pairs)?;
        let Some((best, score)) = p
            .iter()
            .map(|p| (p - 0.5).abs())
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(&b.1))
        else {
            return UniformStrategy::unweighted().select(ctx, rng);
        };
        self.last = Some(score);
        Ok(Some(pairs.swap_remove(best)))
    }

    fn last_score(&self) -> Option<f64> {
        self.last
    }
}
// ANCHOR_END: strategy

fn learned_accuracy(
    dataset: &OfflineDataset,
    pool: &[Segment],
    strategy: &mut dyn QueryStrategy,
    seed: u64,
) -> anyhow::Result<f64> {
    // ANCHOR: plug
    let mut model = MlpRewardModel::new(
        NeuralConfig {
            net: MlpConfig {
                hidden: vec![64, 64],
                ..MlpConfig::default()
            },
            members: 1,
            seed,
            train: TrainConfig {
                batch_pairs: 16,
                ..TrainConfig::default()
            },
            aggregate: RewardAggregate::Mean,
        },
        dataset.obs_dim(),
        dataset.act_dim(),
    )?;
    let mut labels = PreferenceSet::new();
    run_query_loop(
        dataset,
        pool,
        strategy, // any `QueryStrategy`: the loop does not know which
        &mut ScriptedTeacher::default(),
        &mut model,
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
    Ok(model_pair_accuracy(&model, dataset, pool, 25, 99)?)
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
    let pool: Vec<Segment> = dataset.windows(25, 12);
    let (mut uniform, mut uncertain) = (Vec::new(), Vec::new());
    for seed in 0..seeds {
        uniform.push(learned_accuracy(
            &dataset,
            &pool,
            &mut UniformStrategy::unweighted(),
            seed,
        )?);
        uncertain.push(learned_accuracy(
            &dataset,
            &pool,
            &mut MostUncertain {
                candidates: 256,
                last: None,
            },
            seed,
        )?);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    println!(
        "held-out pair accuracy after 10 queries, mean of {seeds} seeds: uniform {:.3}, most-uncertain {:.3}",
        mean(&uniform),
        mean(&uncertain)
    );
    Ok(())
}
