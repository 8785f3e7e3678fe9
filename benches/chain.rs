//! The chain experiment's hot path: refitting the linear Bradley–Terry model and planning.

use criterion::{black_box, Criterion};
use datasets::{PreferenceSet, SegmentBatch, WeightedSegment};
use envs::{ChainConfig, ChainMdp};
use oprl_baselines::{run_chain_experiment, ChainExperimentConfig};
use pref_model::{LinearRewardConfig, LinearRewardModel, PreferenceLearner, RewardModel};
use query_strategy::{
    run_query_loop, QueryLoopConfig, ScriptedTeacher, UniformStrategy, WeightScheme,
};

/// Registers the chain benchmarks.
pub fn bench(c: &mut Criterion) {
    let mdp = ChainMdp::generate(ChainConfig::default(), 0).expect("valid config");
    let ds = mdp.dataset().expect("valid dataset");
    let pool = mdp.trajectories();
    let mut labels = PreferenceSet::new();
    let mut model = LinearRewardModel::new(LinearRewardConfig::default(), 16, 16).expect("valid");
    run_query_loop(
        &ds,
        &pool,
        &mut UniformStrategy::weighted(WeightScheme::ClippedGaussian),
        &mut ScriptedTeacher::default(),
        &mut model,
        &mut labels,
        &QueryLoopConfig {
            budget: 64,
            seed: 1,
            ..QueryLoopConfig::default()
        },
        |_, _| Ok(()),
    )
    .expect("query loop");

    c.bench_function("linear_fit_64_weighted_labels_d16", |b| {
        b.iter(|| {
            let mut m =
                LinearRewardModel::new(LinearRewardConfig::default(), 16, 16).expect("valid");
            black_box(m.fit(&ds, &labels).expect("fit"))
        })
    });

    let items: Vec<WeightedSegment> = pool.iter().copied().map(WeightedSegment::from).collect();
    let batch = SegmentBatch::gather(&ds, &items).expect("gather");
    c.bench_function("rewards_and_plan_chain_16x32", |b| {
        b.iter(|| {
            let r = model.step_rewards(&batch).expect("rewards");
            let est = mdp.rewards_from_dataset_layout(&r).expect("layout");
            black_box(mdp.suboptimality(&mdp.plan(&est)))
        })
    });

    let mut group = c.benchmark_group("chain_experiment");
    group.sample_size(10);
    let config = ChainExperimentConfig {
        instances: 4,
        max_queries: 64,
        ..ChainExperimentConfig::default()
    };
    group.bench_function("4_instances_64_queries_1_thread", |b| {
        b.iter(|| black_box(run_chain_experiment(&config, 1).expect("run")))
    });
    group.finish();
}
