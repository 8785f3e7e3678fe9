//! The chain experiment end to end, through the public APIs of every crate.
#![allow(clippy::unwrap_used)] // test helpers may panic: a panic is a test failure

use envs::{ChainConfig, ChainMdp};
use oprl_baselines::{run_chain_experiment, run_chain_figure, ChainExperimentConfig, ChainFigure};
use pbrl_tests::round_floats;
use query_strategy::WeightScheme;

fn small() -> ChainExperimentConfig {
    ChainExperimentConfig {
        chain: ChainConfig {
            rows: 4,
            horizon: 5,
            feature_dim: 3,
        },
        instances: 4,
        max_queries: 6,
        reference_queries: 4,
        seed: 7,
        ..ChainExperimentConfig::default()
    }
}

#[test]
fn small_seeded_run_matches_its_snapshot() {
    let results = run_chain_experiment(&small(), 2).unwrap();
    let value = round_floats(&serde_json::to_value(&results).unwrap(), 4);
    insta::assert_json_snapshot!("chain_small_seeded_run", value);
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let one = run_chain_experiment(&small(), 1).unwrap();
    let two = run_chain_experiment(&small(), 2).unwrap();
    assert_eq!(one, two);
    let other_seed =
        run_chain_experiment(&ChainExperimentConfig { seed: 8, ..small() }, 2).unwrap();
    assert_ne!(one.arms[0].mean, other_seed.arms[0].mean);
}

#[test]
fn weighted_queries_beat_unweighted_ones_when_the_dataset_spans_few_directions() {
    // N = 4 trajectories give only 6 distinct unweighted pairs whose feature differences span
    // 3 of d = 8 directions, so unweighted queries cannot identify θ; weighted ones can.
    let config = ChainExperimentConfig {
        chain: ChainConfig {
            rows: 4,
            horizon: 8,
            feature_dim: 8,
        },
        instances: 20,
        max_queries: 40,
        reference_queries: 40,
        ..ChainExperimentConfig::default()
    };
    let r = run_chain_experiment(&config, 0).unwrap();
    let (unweighted, weighted) = (&r.arms[0], &r.arms[1]);
    assert_eq!(unweighted.scheme, WeightScheme::Ones);
    assert_eq!(
        unweighted.exhausted_instances, 20,
        "6 pairs cannot fill 40 queries"
    );
    assert!(
        weighted.mean[40] < 0.5 * unweighted.mean[40],
        "{:?} vs {:?}",
        weighted.mean[40],
        unweighted.mean[40]
    );
    // Learning helps at all: both arms end below the zero-knowledge policy.
    assert!(unweighted.mean[40] < unweighted.mean[0] && weighted.mean[40] < weighted.mean[0]);
    let c = &r.comparisons[0];
    assert!(
        c.queries_to_match.unwrap() < 40 && c.query_savings.unwrap() > 1.0,
        "{c:?}"
    );
}

#[test]
fn the_learned_policy_is_optimal_once_theta_is_known() {
    // Planning on the true rewards gives zero sub-optimality; on the negated rewards, a large one.
    let mdp = ChainMdp::generate(ChainConfig::default(), 3).unwrap();
    let truth = mdp.true_rewards();
    assert!(mdp.suboptimality(&mdp.plan(&truth)).abs() < 1e-9);
    let theta: Vec<f64> = mdp.theta().iter().map(|&t| -f64::from(t)).collect();
    let worst = mdp.plan(&mdp.rewards_for(&theta).unwrap());
    assert!(mdp.suboptimality(&worst) > 10.0);
}

#[test]
fn figures_derive_their_panels_from_the_base_config() {
    let base = ChainExperimentConfig {
        instances: 2,
        max_queries: 3,
        reference_queries: 3,
        ..small()
    };
    let fig = run_chain_figure(ChainFigure::Fig7a, &base, 2).unwrap();
    let dims: Vec<usize> = fig
        .panels
        .iter()
        .map(|p| p.results.config.chain.feature_dim)
        .collect();
    assert_eq!(dims, vec![4, 8, 16, 32, 64]);
    assert!(fig.panels.iter().all(|p| p.results.config.chain.rows == 4));
    let panels = ChainFigure::Fig10b.panels(&base);
    assert_eq!(panels[0].1.arms.len(), 5);
    assert_eq!("10a".parse::<ChainFigure>().unwrap(), ChainFigure::Fig10a);
    assert!("11"
        .parse::<ChainFigure>()
        .unwrap_err()
        .contains("expected one of"));
}

#[test]
fn invalid_configs_are_rejected_with_the_field_named() {
    let bad = ChainExperimentConfig {
        reference_queries: 10,
        ..small()
    };
    let e = run_chain_experiment(&bad, 1).unwrap_err().to_string();
    assert!(
        e.contains("`reference_queries`") && e.contains("found 10"),
        "{e}"
    );
    let bad = ChainExperimentConfig {
        arms: vec![WeightScheme::Ones, WeightScheme::Ones],
        ..small()
    };
    assert!(run_chain_experiment(&bad, 1)
        .unwrap_err()
        .to_string()
        .contains("twice"));
    let e = serde_json::from_str::<ChainExperimentConfig>(r#"{"instance": 3}"#)
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown field `instance`"), "{e}");
}

#[test]
fn the_default_config_is_the_papers() {
    // d = 16, N = 16, H = 32, 100 instances, clipped-Gaussian weights against unweighted.
    insta::assert_json_snapshot!("chain_default_config", ChainExperimentConfig::default());
}

#[test]
fn active_strategies_learn_and_never_repeat_a_pair() {
    use oprl_baselines::ChainStrategy;
    let config = ChainExperimentConfig {
        chain: ChainConfig {
            rows: 6,
            horizon: 8,
            feature_dim: 6,
        },
        instances: 12,
        max_queries: 30,
        reference_queries: 30,
        arms: vec![WeightScheme::Ones],
        strategies: vec![ChainStrategy::OPRIDE_VD, ChainStrategy::EXPLORATION],
        ..ChainExperimentConfig::default()
    };
    let r = run_chain_experiment(&config, 0).unwrap();
    assert_eq!(r.arms.len(), 3);
    for arm in &r.arms[1..] {
        assert!(arm.strategy.is_some());
        assert_eq!(arm.exhausted_instances, 0, "{}", arm.label);
        // Weighted active queries identify θ well: at most a tenth of the start.
        assert!(
            arm.mean[30] < 0.1 * arm.mean[0],
            "{}: {} -> {}",
            arm.label,
            arm.mean[0],
            arm.mean[30]
        );
        assert!(
            arm.mean[30] < r.arms[0].mean[30],
            "{} vs unweighted",
            arm.label
        );
    }
    assert_eq!(r.comparisons.len(), 2);
    assert!(r.comparisons[1].label.starts_with("Algorithm 2"));
}

#[test]
fn exploration_asks_distinct_pairs_from_pevi_greedy_trajectories() {
    use datasets::PreferenceSet;
    use offline_rl::ChainFeatures;
    use pref_model::{LinearRewardConfig, LinearRewardModel};
    use query_strategy::{
        run_query_loop, ExplorationConfig, PairwiseExploration, QueryLoopConfig, ScriptedTeacher,
    };
    let mdp = ChainMdp::generate(
        ChainConfig {
            rows: 5,
            horizon: 6,
            feature_dim: 4,
        },
        3,
    )
    .unwrap();
    let ds = mdp.dataset().unwrap();
    let pool = mdp.trajectories();
    let f = ChainFeatures::new(&mdp);
    let mut strategy = PairwiseExploration::new(
        ExplorationConfig::default(),
        &f,
        f.dataset_transitions(),
        &ds,
    )
    .unwrap();
    let mut model = LinearRewardModel::new(LinearRewardConfig::default(), 4, 5).unwrap();
    let mut labels = PreferenceSet::new();
    let mut rounds = Vec::new();
    run_query_loop(
        &ds,
        &pool,
        &mut strategy,
        &mut ScriptedTeacher::default(),
        &mut model,
        &mut labels,
        &QueryLoopConfig {
            budget: 15,
            seed: 1,
            ..QueryLoopConfig::default()
        },
        |round, _| {
            rounds.push(round.pair.clone());
            Ok(())
        },
    )
    .unwrap();
    assert_eq!(rounds.len(), 15);
    for (i, a) in rounds.iter().enumerate() {
        assert_ne!(
            a.first.segment, a.second.segment,
            "a trajectory against itself"
        );
        for b in &rounds[..i] {
            assert!(a != b, "pair asked twice");
        }
    }
    let choice = strategy.last_choice().unwrap();
    assert!(choice.score > 0.0 && choice.distinct_policies >= 1);
    // Bad construction input is an error naming the field.
    let err = PairwiseExploration::new(
        ExplorationConfig {
            candidates: 1,
            ..ExplorationConfig::default()
        },
        &f,
        f.dataset_transitions(),
        &ds,
    )
    .unwrap_err();
    assert!(err.to_string().contains("candidates"), "{err}");
}
