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

/// The runner promises that a cell's numbers do not depend on the threads its kernels get
/// (one per worker, or every core for a lone worker). At the paper's widths and batch the
/// products are large enough to be split over the pool's threads, so this runs the same
/// agent on a one-thread and a two-thread pool and compares the losses bit for bit.
#[test]
fn the_pool_size_does_not_change_results_at_the_paper_widths() {
    let ds = PointNav::dataset(20, 8);
    let config = IqlConfig {
        hidden: vec![256, 256],
        batch_size: 256,
        ..small_config()
    };
    let data = IqlData::new(&ds, RewardSource::Dataset, &config).unwrap();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            assert_eq!(nn_kernels::gemm_threads(256 * 256 * 256), threads);
            let mut agent = Iql::new(config.clone(), data.clone(), 3).unwrap();
            let losses: Vec<_> = (0..12).map(|_| agent.step().unwrap()).collect();
            (losses, agent.policy(0).act(&[0.2, 0.4]).unwrap())
        })
    };
    assert_eq!(run(1), run(2));
}
#[test]
fn one_update_moves_every_trained_parameter_tensor() {
    one_update_moves_every_parameter(false);
}

#[test]
fn one_update_on_the_composed_candle_path_moves_every_trained_parameter_tensor() {
    one_update_moves_every_parameter(true);
}

fn one_update_moves_every_parameter(composed: bool) {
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
    if composed {
        iql.use_candle_device(candle_core::Device::Cpu).unwrap();
    }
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

/// Largest absolute difference between two parameter sets of the same layout.
fn max_diff(a: &[(&'static str, Vec<f32>)], b: &[(&'static str, Vec<f32>)]) -> f32 {
    a.iter()
        .zip(b)
        .flat_map(|((_, x), (_, y))| x.iter().zip(y).map(|(p, q)| (p - q).abs()))
        .fold(0.0, f32::max)
}

#[test]
fn the_composed_candle_path_takes_the_fused_kernels_steps() {
    // The path a CUDA GPU runs (candle's ops, autograd), here on candle's CPU device,
    // against the fused kernels: same initial weights, same minibatches, same losses. The
    // two differ only in the order of floating-point sums (gemm blocking, autograd's
    // accumulation), about 1e-7 relative per product. Adam's first step moves every entry
    // by lr·g/(|g| + ε) ≈ ±lr, so after one step the parameters agree to rounding unless
    // a gradient entry is itself at the rounding level (its sign can then differ: a move of
    // 2·lr at most); later steps compound such entries, so the comparison after 60 steps is
    // on what training produced (losses, the policy's actions), not entry by entry.
    // Measured: step-1 losses 1.6e-7 apart (relative), parameters 3e-8 (no entry over 1e-6);
    // after 60 steps losses 4e-7, actions 1.1e-5. The bounds below leave ≥ 10× of margin.
    let ds = PointNav::dataset(20, 5);
    let config = IqlConfig {
        hidden: vec![32, 32],
        batch_size: 64,
        normalize_observations: true,
        ..small_config()
    };
    let data = IqlData::new(&ds, RewardSource::Dataset, &config).unwrap();
    let mut fused = Iql::new(config.clone(), data.clone(), 2).unwrap();
    let mut composed = Iql::new(config.clone(), data, 2).unwrap();
    composed
        .use_candle_device(candle_core::Device::Cpu)
        .unwrap();
    let close = |a: &[f32], b: &[f32], rel: f32| {
        a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= rel * x.abs().max(y.abs()).max(1e-3))
    };
    let (f, c) = (fused.step().unwrap(), composed.step().unwrap());
    for (name, a, b) in [
        ("value", &f.value, &c.value),
        ("critic", &f.critic, &c.critic),
        ("actor", &f.actor, &c.actor),
        ("weight", &f.mean_weight, &c.mean_weight),
    ] {
        assert!(
            close(a, b, 1e-5),
            "step 1 {name}: fused {a:?}, composed {b:?}"
        );
    }
    for k in 0..2 {
        let (a, b) = (
            fused.trained_parameters_for_tests(k),
            composed.trained_parameters_for_tests(k),
        );
        let d = max_diff(&a, &b);
        assert!(d <= 2.0 * config.critic_lr, "agent {k}: {d}");
        let total: usize = a.iter().map(|(_, v)| v.len()).sum();
        let apart = a
            .iter()
            .zip(&b)
            .flat_map(|((_, x), (_, y))| x.iter().zip(y))
            .filter(|(p, q)| (*p - *q).abs() > 1e-6)
            .count();
        assert!(
            apart * 1000 <= total,
            "agent {k}: {apart} of {total} entries apart"
        );
    }
    let (f, c) = (fused.steps(59).unwrap(), composed.steps(59).unwrap());
    assert_eq!(composed.steps_done(), 60);
    for (name, a, b) in [
        ("value", &f.value, &c.value),
        ("critic", &f.critic, &c.critic),
        ("actor", &f.actor, &c.actor),
    ] {
        assert!(
            close(a, b, 1e-4),
            "step 60 {name}: fused {a:?}, composed {b:?}"
        );
    }
    for obs in [[0.3, -0.2], [-0.8, 0.5]] {
        for k in 0..2 {
            let (a, b) = (
                fused.policy(k).act(&obs).unwrap(),
                composed.policy(k).act(&obs).unwrap(),
            );
            assert!(close(&a, &b, 2e-4), "agent {k} at {obs:?}: {a:?} vs {b:?}");
        }
    }
}

#[test]
fn the_composed_path_resumes_from_a_checkpoint_and_refuses_bf16() {
    let ds = PointNav::dataset(10, 6);
    let config = IqlConfig {
        hidden: vec![16, 16],
        batch_size: 16,
        ..small_config()
    };
    let dir = tempfile::tempdir().unwrap();
    let data = IqlData::new(&ds, RewardSource::Dataset, &config).unwrap();
    let mut a = Iql::new(config.clone(), data.clone(), 1).unwrap();
    a.use_candle_device(candle_core::Device::Cpu).unwrap();
    a.steps(10).unwrap();
    a.save_checkpoint(dir.path()).unwrap();
    let after: Vec<_> = (0..5).map(|_| a.step().unwrap()).collect();
    let mut b = Iql::resume(dir.path(), data.clone()).unwrap();
    b.use_candle_device(candle_core::Device::Cpu).unwrap();
    let resumed: Vec<_> = (0..5).map(|_| b.step().unwrap()).collect();
    assert_eq!(after, resumed);

    let bf16 = IqlConfig {
        precision: nn_kernels::Precision::Bf16,
        ..config.clone()
    };
    let mut c = Iql::new(bf16, data.clone(), 1).unwrap();
    let e = c
        .use_candle_device(candle_core::Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(e.contains("precision") && e.contains("bf16"), "{e}");
    if !candle_core::utils::cuda_is_available() {
        let cuda = IqlConfig {
            device: nn_kernels::ComputeDevice::Cuda(0),
            ..config
        };
        let e = Iql::new(cuda, data, 1).unwrap_err().to_string();
        assert!(e.contains("device") && e.contains("--features cuda"), "{e}");
    }
}

/// How far `steps` steps of the composed candle path on `device` end from the fused
/// kernels' (two agents, the same seeds): the largest relative difference of the last
/// step's losses, and the largest absolute difference of the policies' actions (in
/// [−1, 1]) at a few observations.
pub(crate) fn composed_divergence(device: candle_core::Device, steps: u64) -> (f32, f32) {
    let ds = PointNav::dataset(20, 5);
    let config = IqlConfig {
        hidden: vec![64, 64],
        batch_size: 64,
        normalize_observations: true,
        ..small_config()
    };
    let data = IqlData::new(&ds, RewardSource::Dataset, &config).unwrap();
    let mut fused = Iql::new(config.clone(), data.clone(), 2).unwrap();
    let mut composed = Iql::new(config, data, 2).unwrap();
    composed.use_candle_device(device).unwrap();
    let (f, c) = (fused.steps(steps).unwrap(), composed.steps(steps).unwrap());
    let rel = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs() / x.abs().max(y.abs()).max(1e-3))
            .fold(0.0f32, f32::max)
    };
    let losses = [
        rel(&f.value, &c.value),
        rel(&f.critic, &c.critic),
        rel(&f.actor, &c.actor),
    ]
    .into_iter()
    .fold(0.0f32, f32::max);
    let mut actions = 0.0f32;
    for obs in [[0.3, -0.2], [-0.8, 0.5], [0.0, 0.9]] {
        for k in 0..2 {
            let (a, b) = (
                fused.policy(k).act(&obs).unwrap(),
                composed.policy(k).act(&obs).unwrap(),
            );
            for (x, y) in a.iter().zip(&b) {
                actions = actions.max((x - y).abs());
            }
        }
    }
    (losses, actions)
}

/// The bound on [`composed_divergence`] after 1 000 steps: two paths that differ only in the
/// order of fp32 sums (the composed path on the CPU against the fused kernels) measured
/// 0.0071 on the losses and 0.0032 on the actions there (1.1e-6 and 8e-8 after 60 steps,
/// 3e-5 and 7e-7 after 300: rounding grows through training, it does not stay at 1e-7).
/// A GPU's rounding differs from the CPU's by the same order, so it gets the same bound:
/// about 7× and 9× the CPU measurement.
const DIVERGENCE_AT_1000: (f32, f32) = (5e-2, 3e-2);

#[test]
fn the_composed_path_stays_within_its_bound_over_1000_steps_on_the_cpu() {
    let (losses, actions) = composed_divergence(candle_core::Device::Cpu, 1000);
    assert!(
        losses <= DIVERGENCE_AT_1000.0 && actions <= DIVERGENCE_AT_1000.1,
        "losses {losses}, actions {actions}"
    );
}

#[cfg(feature = "cuda")]
#[test]
fn iql_on_cuda_stays_within_the_bound_of_the_fused_cpu_kernels_over_1000_steps() {
    let device = match candle_core::Device::new_cuda(0) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("no CUDA device ({e}): skipped");
            return;
        }
    };
    let (losses, actions) = composed_divergence(device, 1000);
    eprintln!(
        "cuda:0 against the fused CPU kernels after 1000 steps: losses {losses}, actions {actions}"
    );
    assert!(
        losses <= DIVERGENCE_AT_1000.0 && actions <= DIVERGENCE_AT_1000.1,
        "losses {losses}, actions {actions}"
    );
}
