//! One IQL update at the Meta-World sizes, K = 1 and K = 5 batched agents (the full
//! comparison with ratios and the PyTorch reference is `pbrl bench iql`).

use criterion::Criterion;
use datasets::testing::synthetic_dataset;
use offline_rl::{Iql, IqlConfig, IqlData, OfflineAlgorithm, RewardSource};

/// Registers the IQL benchmarks.
pub fn bench(c: &mut Criterion) {
    let ds = synthetic_dataset(20, 7).expect("dataset");
    let config = IqlConfig::metaworld();
    let data = IqlData::new(&ds, RewardSource::Dataset, &config).expect("data");
    let mut group = c.benchmark_group("iql_update_obs39_act4_b256");
    group.sample_size(20);
    for agents in [1, 5] {
        let mut iql = Iql::new(config.clone(), data.clone(), agents).expect("iql");
        group.bench_function(format!("k{agents}"), |b| {
            b.iter(|| iql.step().expect("step"))
        });
    }
    group.finish();
}
