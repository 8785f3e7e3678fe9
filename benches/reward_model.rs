//! Reward-model training steps at small sizes (the full grid is `pbrl bench reward-model`).

use criterion::{black_box, Criterion};
use datasets::testing::{synthetic_dataset, synthetic_labels};
use pref_model::{
    MlpConfig, MlpRewardModel, NeuralConfig, PreferenceLearner, TrainConfig, TransformerConfig,
    TransformerRewardModel,
};

fn train() -> TrainConfig {
    TrainConfig {
        steps: 1,
        batch_pairs: 10,
        eval_every: usize::MAX,
        ..TrainConfig::default()
    }
}

/// Registers the reward-model benchmarks.
pub fn bench(c: &mut Criterion) {
    let ds = synthetic_dataset(8, 1).expect("dataset");
    let labels = synthetic_labels(&ds, 10, 50, 2).expect("labels");
    let mut group = c.benchmark_group("reward_model_step_10x50");
    group.sample_size(10);
    for members in [1, 5] {
        let mut mlp = MlpRewardModel::new(
            NeuralConfig {
                net: MlpConfig::default(),
                members,
                seed: 0,
                aggregate: Default::default(),
                train: train(),
            },
            39,
            4,
        )
        .expect("mlp");
        group.bench_function(format!("mlp_3x256_m{members}"), |b| {
            b.iter(|| black_box(mlp.fit(&ds, &labels).expect("fit")))
        });
        let net = TransformerConfig {
            max_episode_steps: 500,
            ..TransformerConfig::small()
        };
        let mut pt = TransformerRewardModel::new(
            NeuralConfig {
                net,
                members,
                seed: 0,
                aggregate: Default::default(),
                train: train(),
            },
            39,
            4,
        )
        .expect("pt");
        group.bench_function(format!("pt_cpu_m{members}"), |b| {
            b.iter(|| black_box(pt.fit(&ds, &labels).expect("fit")))
        });
    }
    group.finish();
}
