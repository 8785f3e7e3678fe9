//! IQL on the native point maze, end to end: generate data with the noisy waypoint
//! controller, train IQL on the true sparse reward, evaluate with the
//! harness.
#![allow(clippy::unwrap_used)]

use envs::{evaluate, generate_maze_dataset, EvalConfig, MazeConfig, MazeDatagenConfig, PointMaze};
use offline_rl::{
    train, Iql, IqlConfig, IqlData, NoHooks, OfflineAlgorithm, RewardSource, TrainLoopConfig,
};

// ANCHOR: maze_iql
fn score(config: IqlConfig, steps: u64) -> f64 {
    let data = generate_maze_dataset(&MazeDatagenConfig {
        episodes: 150,
        seed: 1,
        ..MazeDatagenConfig::default()
    })
    .unwrap();
    assert!(
        data.success_rate > 0.3 && data.success_rate < 0.9,
        "{}",
        data.success_rate
    );
    let config = IqlConfig {
        hidden: vec![64, 64],
        steps,
        ..config
    };
    let iql_data = IqlData::new(&data.dataset, RewardSource::Dataset, &config).unwrap();
    let mut iql = Iql::new(config, iql_data, 1).unwrap();
    let loop_config = TrainLoopConfig {
        steps,
        log_every: 0,
        ..TrainLoopConfig::default()
    };
    train(&mut iql, &loop_config, &mut NoHooks).unwrap();
    let eval = EvalConfig {
        episodes: 20,
        ..EvalConfig::default()
    };
    evaluate(
        || PointMaze::new(MazeConfig::default()),
        &iql.policy(0),
        &eval,
    )
    .unwrap()
    .score
}
// ANCHOR_END: maze_iql

#[test]
fn iql_solves_the_umaze_from_mixed_data_where_behaviour_cloning_does_not() {
    let iql = score(IqlConfig::maze(), 10_000);
    // Advantage weights ≈ 1: behaviour cloning of the mixed data.
    let bc = score(
        IqlConfig {
            temperature: 1e-4,
            ..IqlConfig::maze()
        },
        10_000,
    );
    println!("IQL {iql}, BC {bc}");
    assert!(iql >= 80.0, "IQL score {iql}");
    assert!(bc <= 50.0, "BC score {bc}");
}
