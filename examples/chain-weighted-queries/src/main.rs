//! Weighted against unweighted random queries on the didactic chain MDP, through the library
//! API: `cargo run --release -p chain-weighted-queries [-- INSTANCES]`.
//!
//! The book's tutorial includes the anchored parts of this file.

use anyhow::Context;

// ANCHOR: config
use envs::ChainConfig;
use oprl_baselines::{run_chain_experiment, ChainExperimentConfig};
use query_strategy::WeightScheme;

fn config(instances: usize) -> ChainExperimentConfig {
    ChainExperimentConfig {
        // A harder instance than Fig. 2d: more feature dimensions than trajectories.
        chain: ChainConfig {
            rows: 8,
            horizon: 32,
            feature_dim: 32,
        },
        instances,
        max_queries: 64,
        reference_queries: 64,
        // Compare three arms: unweighted, the paper's clipped Gaussian, Rademacher signs.
        arms: vec![
            WeightScheme::Ones,
            WeightScheme::ClippedGaussian,
            WeightScheme::Rademacher,
        ],
        ..ChainExperimentConfig::default()
    }
}
// ANCHOR_END: config

fn main() -> anyhow::Result<()> {
    let instances = match std::env::args().nth(1) {
        Some(a) => a
            .parse()
            .with_context(|| format!("INSTANCES must be a number, got {a:?}"))?,
        None => 50,
    };
    // ANCHOR: run
    let results = run_chain_experiment(&config(instances), 0)?;
    for arm in &results.arms {
        println!(
            "{:<28} sub-optimality after 16 / 32 / 64 queries: {:7.2} {:7.2} {:7.2}",
            arm.label, arm.mean[16], arm.mean[32], arm.mean[64]
        );
    }
    for c in &results.comparisons {
        match c.queries_to_match {
            Some(q) => println!(
                "{} weights reach the unweighted 64-query level after {q} queries",
                c.scheme
            ),
            None => println!(
                "{} weights do not reach the unweighted 64-query level",
                c.scheme
            ),
        }
    }
    // ANCHOR_END: run
    Ok(())
}
