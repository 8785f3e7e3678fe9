//! IQL tests: hand-computed loss pieces, learning on a continuous task with known rewards,
//! exact resume, batched = separate.

use datasets::{DatasetBuilder, OfflineDataset, Transition};
use nn_kernels::SplitMix64;

use crate::algorithm::{train, NoHooks, OfflineAlgorithm, Policy, TrainLoopConfig};
use crate::iql::{advantage_weight, expectile_loss, Iql, IqlConfig, IqlData, RewardSource};
use crate::reward_normalization::RewardNormalization;

/// A 2-D point that moves by `0.1·a` inside `[-1, 1]²`; reward `−‖s′‖` (reach the origin).
struct PointNav;

impl PointNav {
    const HORIZON: usize = 30;

    fn step(s: &[f32], a: &[f32]) -> (Vec<f32>, f32) {
        let next: Vec<f32> = s
            .iter()
            .zip(a)
            .map(|(x, u)| (x + 0.1 * u.clamp(-1.0, 1.0)).clamp(-1.0, 1.0))
            .collect();
        let r = -(next[0] * next[0] + next[1] * next[1]).sqrt();
        (next, r)
    }

    fn start(rng: &mut SplitMix64) -> Vec<f32> {
        vec![rng.uniform() * 2.0 - 1.0, rng.uniform() * 2.0 - 1.0]
    }

    /// Uniformly random actions: the behaviour policy.
    fn dataset(episodes: usize, seed: u64) -> OfflineDataset {
        let mut rng = SplitMix64::new(seed);
        let mut b = DatasetBuilder::new(2, 2, true);
        for _ in 0..episodes {
            let mut s = Self::start(&mut rng);
            for t in 0..Self::HORIZON {
                let a = vec![rng.uniform() * 2.0 - 1.0, rng.uniform() * 2.0 - 1.0];
                let (next, r) = Self::step(&s, &a);
                b.push(Transition {
                    observation: &s,
                    action: &a,
                    next_observation: &next,
                    reward: Some(r),
                    terminal: false,
                    timeout: t + 1 == Self::HORIZON,
                })
                .unwrap();
                s = next;
            }
            b.end_episode();
        }
        b.finish(
            "point-nav",
            serde_json::json!({ "episodes": episodes, "seed": seed }),
        )
        .unwrap()
    }

    fn mean_return(mut act: impl FnMut(&[f32], &mut SplitMix64) -> Vec<f32>) -> f32 {
        let mut rng = SplitMix64::new(12345);
        let episodes = 30;
        let mut total = 0.0;
        for _ in 0..episodes {
            let mut s = Self::start(&mut rng);
            for _ in 0..Self::HORIZON {
                let a = act(&s, &mut rng);
                let (next, r) = Self::step(&s, &a);
                total += r;
                s = next;
            }
        }
        total / episodes as f32
    }
}

fn small_config() -> IqlConfig {
    IqlConfig {
        hidden: vec![64, 64],
        batch_size: 64,
        steps: 3000,
        reward_normalization: RewardNormalization::None,
        seed: 3,
        ..IqlConfig::default()
    }
}

#[test]
fn expectile_loss_and_advantage_weights_match_hand_values() {
    let (l, d) = expectile_loss(2.0, 0.7);
    assert!((l - 2.8).abs() < 1e-6 && (d - 2.8).abs() < 1e-6);
    let (l, d) = expectile_loss(-1.0, 0.7);
    assert!((l - 0.3).abs() < 1e-6 && (d + 0.6).abs() < 1e-6);
    assert!((advantage_weight(0.5, 3.0, 100.0) - 1.5f32.exp()).abs() < 1e-4);
    assert_eq!(advantage_weight(2.0, 3.0, 100.0), 100.0);
    assert!((advantage_weight(-1.0, 3.0, 100.0) - (-3.0f32).exp()).abs() < 1e-6);
}

#[test]
fn iql_on_true_rewards_clearly_beats_the_behaviour_policy() {
    let ds = PointNav::dataset(100, 1);
    let config = small_config();
    let data = IqlData::new(&ds, RewardSource::Dataset, &config).unwrap();
    let mut iql = Iql::new(config, data, 1).unwrap();
    let summary = train(
        &mut iql,
        &TrainLoopConfig {
            steps: 3000,
            log_every: 0,
            ..TrainLoopConfig::default()
        },
        &mut NoHooks,
    )
    .unwrap();
    assert_eq!(summary.steps_run, 3000);
    let policy = iql.policy(0);
    let learned = PointNav::mean_return(|s, _| policy.act(s).unwrap());
    let behaviour =
        PointNav::mean_return(|_, r| vec![r.uniform() * 2.0 - 1.0, r.uniform() * 2.0 - 1.0]);
    println!("IQL return {learned:.2}, behaviour {behaviour:.2}");
    // Heading straight for the origin from a uniform start scores about −6; random about −20.
    assert!(
        learned > behaviour + 5.0,
        "IQL return {learned} vs behaviour {behaviour}"
    );
}

#[test]
fn a_resumed_checkpoint_continues_with_bit_identical_losses() {
    let ds = PointNav::dataset(20, 2);
    let config = IqlConfig {
        hidden: vec![32, 32],
        batch_size: 32,
        steps: 200,
        ..small_config()
    };
    let dir = tempfile::tempdir().unwrap();
    let data = IqlData::new(&ds, RewardSource::Dataset, &config).unwrap();
    let mut a = Iql::new(config.clone(), data.clone(), 2).unwrap();
    train(
        &mut a,
        &TrainLoopConfig {
            steps: 50,
            log_every: 0,
            checkpoint_every: 25,
            checkpoint_dir: Some(dir.path().to_path_buf()),
            ..TrainLoopConfig::default()
        },
        &mut NoHooks,
    )
    .unwrap();
    let after: Vec<_> = (0..20).map(|_| a.step().unwrap()).collect();
    let mut b = Iql::resume(dir.path(), data).unwrap();
    assert_eq!(b.steps_done(), 50);
    let resumed: Vec<_> = (0..20).map(|_| b.step().unwrap()).collect();
    assert_eq!(after, resumed);
    let obs = [0.3, -0.2];
    assert_eq!(
        a.policy(1).act(&obs).unwrap(),
        b.policy(1).act(&obs).unwrap()
    );
    // Only the latest two checkpoints are kept.
    let ckpts = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".json")
        })
        .count();
    assert!(ckpts <= 2, "{ckpts} checkpoints kept");
}

#[test]
fn resuming_on_other_data_is_refused_with_a_clear_error() {
    let config = IqlConfig {
        hidden: vec![8],
        batch_size: 8,
        ..small_config()
    };
    let dir = tempfile::tempdir().unwrap();
    let data = IqlData::new(&PointNav::dataset(5, 3), RewardSource::Dataset, &config).unwrap();
    let mut a = Iql::new(config.clone(), data, 1).unwrap();
    a.step().unwrap();
    a.save_checkpoint(dir.path()).unwrap();
    let other = IqlData::new(&PointNav::dataset(5, 4), RewardSource::Dataset, &config).unwrap();
    let err = Iql::resume(dir.path(), other).unwrap_err().to_string();
    assert!(err.contains("same dataset and rewards"), "{err}");
    let empty = tempfile::tempdir().unwrap();
    let err = Iql::resume(empty.path(), a.data_for_tests())
        .unwrap_err()
        .to_string();
    assert!(err.contains("not a checkpoint directory"), "{err}");
}

#[test]
fn batched_agents_equal_separate_agents_with_the_same_seeds() {
    let ds = PointNav::dataset(10, 5);
    let config = IqlConfig {
        hidden: vec![16, 16],
        batch_size: 16,
        ..small_config()
    };
    let rewards: Vec<Vec<f32>> = (0..3)
        .map(|k| {
            ds.columns()
                .rewards
                .as_ref()
                .unwrap()
                .iter()
                .map(|r| r * (k + 1) as f32)
                .collect()
        })
        .collect();
    let seeds = vec![11, 22, 33];
    let data = IqlData::new(&ds, RewardSource::PerAgent(&rewards), &config).unwrap();
    let mut batched = Iql::with_seeds(config.clone(), data, seeds.clone()).unwrap();
    let batched_losses: Vec<_> = (0..15).map(|_| batched.step().unwrap()).collect();
    for k in 0..3 {
        let data = IqlData::new(&ds, RewardSource::Shared(&rewards[k]), &config).unwrap();
        let mut alone = Iql::with_seeds(config.clone(), data, vec![seeds[k]]).unwrap();
        for (step, batched) in batched_losses.iter().enumerate() {
            let l = alone.step().unwrap();
            assert_eq!(l.critic[0], batched.critic[k], "agent {k} step {step}");
            assert_eq!(l.actor[0], batched.actor[k]);
            assert_eq!(l.value[0], batched.value[k]);
        }
        let obs = [0.1, 0.9];
        assert_eq!(
            alone.policy(0).act(&obs).unwrap(),
            batched.policy(k).act(&obs).unwrap()
        );
    }
}

#[test]
fn bad_inputs_give_errors_naming_the_problem() {
    let ds = PointNav::dataset(3, 6);
    let config = small_config();
    let err = IqlData::new(&ds, RewardSource::Shared(&[1.0, 2.0]), &config).unwrap_err();
    assert!(err.to_string().contains("expected 90 rewards"), "{err}");
    let bad = IqlConfig {
        expectile: 1.5,
        ..small_config()
    };
    let err = IqlData::new(&ds, RewardSource::Dataset, &bad).unwrap_err();
    assert!(err.to_string().contains("`expectile`"), "{err}");
    let two = vec![vec![0.0; 90]; 2];
    let data = IqlData::new(&ds, RewardSource::PerAgent(&two), &config).unwrap();
    let err = Iql::new(config.clone(), data, 3).unwrap_err();
    assert!(
        err.to_string().contains("2 reward columns for 3 agents"),
        "{err}"
    );
    let data = IqlData::new(&ds, RewardSource::Dataset, &config).unwrap();
    let iql = Iql::new(config, data, 1).unwrap();
    let err = iql.policy(0).act(&[1.0]).unwrap_err();
    assert!(err.to_string().contains("expected 2"), "{err}");
}

#[test]
fn sampled_actions_are_seeded_and_within_bounds() {
    let ds = PointNav::dataset(3, 7);
    let config = small_config();
    let data = IqlData::new(&ds, RewardSource::Dataset, &config).unwrap();
    let iql = Iql::new(config, data, 1).unwrap();
    let p = iql.policy(0);
    let mut r1 = SplitMix64::new(9);
    let mut r2 = SplitMix64::new(9);
    let a = p.sample(&[0.5, 0.5], &mut r1).unwrap();
    assert_eq!(a, p.sample(&[0.5, 0.5], &mut r2).unwrap());
    assert!(a.iter().all(|x| (-1.0..=1.0).contains(x)));
    assert_ne!(a, p.act(&[0.5, 0.5]).unwrap());
}

#[test]
fn threads_and_chunked_steps_do_not_change_results() {
    let ds = PointNav::dataset(10, 8);
    let config = IqlConfig {
        hidden: vec![16, 16],
        batch_size: 16,
        ..small_config()
    };
    let data = IqlData::new(&ds, RewardSource::Dataset, &config).unwrap();
    let mut one = Iql::new(config.clone(), data.clone(), 3).unwrap();
    let mut last = None;
    for _ in 0..40 {
        last = Some(one.step().unwrap());
    }
    let mut two = Iql::new(config, data, 3).unwrap();
    two.set_threads(2);
    let chunked = two.steps(40).unwrap();
    assert_eq!(last.unwrap(), chunked);
    assert_eq!(two.steps_done(), 40);
    let obs = [0.2, 0.4];
    for k in 0..3 {
        assert_eq!(
            one.policy(k).act(&obs).unwrap(),
            two.policy(k).act(&obs).unwrap()
        );
    }
}

#[test]
fn one_update_moves_every_trained_parameter_tensor() {
    // Adam moves a parameter by about the learning rate whenever its gradient is nonzero, so
    // an entry that did not move after one update got no gradient. ReLU units that are off
    // for the whole minibatch legitimately pass none (the entries wired to them), so each
    // weight and bias block must have moved mostly, not necessarily everywhere (measured
    // here: 66–100% per block at width 16; a broken backward leaves a block at 0%).
    let ds = PointNav::dataset(20, 3);
    let (od, ad) = (ds.obs_dim(), ds.act_dim());
    let config = IqlConfig {
        hidden: vec![16, 16],
        batch_size: 256,
        // Centred inputs: on raw positions far from the origin a unit is on or off for the
        // whole cloud, and about half start dead.
        normalize_observations: true,
        ..small_config()
    };
    let data = IqlData::new(&ds, RewardSource::Dataset, &config).unwrap();
    let mut iql = Iql::new(config.clone(), data, 1).unwrap();
    let before = iql.trained_parameters_for_tests(0);
    iql.step().unwrap();
    let after = iql.trained_parameters_for_tests(0);
    let shapes = [
        (
            "twin critics",
            2,
            nn_kernels::MlpShape::new(od + ad, &config.hidden, 1),
        ),
        ("value", 1, nn_kernels::MlpShape::new(od, &config.hidden, 1)),
        (
            "actor",
            1,
            nn_kernels::MlpShape::new(od, &config.hidden, ad),
        ),
    ];
    for ((name, b), (_, a)) in before.iter().zip(&after) {
        let blocks: Vec<(String, usize)> = match shapes.iter().find(|s| s.0 == *name) {
            Some((_, members, shape)) => {
                let widths = shape.widths();
                let mut v = Vec::new();
                for k in 0..*members {
                    for (l, w) in widths.windows(2).enumerate() {
                        v.push((format!("member {k} layer {l} weight"), w[0] * w[1]));
                        v.push((format!("member {k} layer {l} bias"), w[1]));
                    }
                }
                v
            }
            None => vec![(name.to_string(), b.len())],
        };
        assert_eq!(
            blocks.iter().map(|x| x.1).sum::<usize>(),
            b.len(),
            "{name} layout"
        );
        let mut at = 0;
        for (block, len) in blocks {
            let moved = (at..at + len).filter(|&i| a[i] != b[i]).count();
            assert!(
                moved as f64 >= 0.6 * len as f64,
                "{name}, {block}: only {moved} of {len} entries got a gradient"
            );
            at += len;
        }
    }
}

#[test]
fn agent_seeds_are_the_splitmix_derivation_they_always_were() {
    // The formula before seed derivation moved to `datasets::seed`: results stay the same.
    use rand::RngCore;
    for (seed, k) in [(0u64, 0usize), (7, 1), (u64::MAX, 4)] {
        let old =
            nn_kernels::SplitMix64::new(seed ^ (k as u64).wrapping_mul(0xd605_bbb5_8c8a_bbd9))
                .next_u64();
        assert_eq!(crate::iql::agent_seed(seed, k), old);
    }
}
