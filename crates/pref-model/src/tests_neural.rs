//! Tests of the neural reward models: learning, ensembles, gradients, save/load, errors.

use datasets::{OfflineDataset, PreferenceSet, Segment, SegmentBatch, WeightedSegment};

use crate::mlp::{MlpConfig, MlpRewardModel};
use crate::model::{EnsembleRewardModel, PreferenceLearner, RewardModel};
use crate::neural::{NeuralConfig, TrainConfig};
use crate::test_support::{correlation, labels_with, planted_with};

fn nonlinear(s: &[f32]) -> f64 {
    f64::from(s[0].sin() + 0.5 * s[1] * s[1] - s[2])
}

fn all_steps(ds: &OfflineDataset) -> SegmentBatch {
    let items: Vec<WeightedSegment> = (0..ds.num_episodes())
        .map(|e| Segment::new(e, 0, ds.episode_len(e)).into())
        .collect();
    SegmentBatch::gather(ds, &items).unwrap()
}

/// Backpropagates `Σ scores²` of `model` on `batch` and asserts that every parameter got a
/// nonzero gradient (`context` names the case in the message).
pub(crate) fn assert_every_parameter_gets_a_gradient<N: crate::MemberNet>(
    model: &mut crate::NeuralRewardModel<N>,
    batch: &SegmentBatch,
    context: &str,
) {
    let out = model.forward_train(batch).unwrap();
    let grads = out
        .scores
        .sqr()
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    for (name, v) in model.params().named() {
        let g = grads
            .get(v.as_tensor())
            .unwrap_or_else(|| panic!("{name} has no gradient ({context})"));
        let norm: f32 = g.sqr().unwrap().sum_all().unwrap().to_scalar().unwrap();
        assert!(norm > 0.0, "{name} has a zero gradient ({context})");
    }
}

pub(crate) fn split(set: &PreferenceSet, n_train: usize) -> (PreferenceSet, PreferenceSet) {
    let (mut a, mut b) = (PreferenceSet::new(), PreferenceSet::new());
    for (i, r) in set.records().iter().enumerate() {
        if i < n_train {
            a.push(r.clone()).unwrap()
        } else {
            b.push(r.clone()).unwrap()
        }
    }
    (a, b)
}

pub(crate) fn mlp(members: usize, steps: usize, seed: u64) -> NeuralConfig<MlpConfig> {
    NeuralConfig {
        net: MlpConfig {
            hidden: vec![64, 64],
            ..MlpConfig::default()
        },
        members,
        seed,
        aggregate: Default::default(),
        train: TrainConfig {
            steps,
            lr: 3e-3,
            batch_pairs: 64,
            ..TrainConfig::default()
        },
    }
}

#[test]
fn mlp_recovers_a_planted_nonlinear_reward() {
    let ds = planted_with(4, 60, 10, 1, nonlinear);
    let all = labels_with(&ds, 500, 10, 2, false, false);
    let (train, test) = split(&all, 400);
    let mut model = MlpRewardModel::new(mlp(1, 400, 3), 4, 1).unwrap();
    let report = model.fit(&ds, &train).unwrap();
    let (_, test_acc) = model.evaluate(&ds, &test).unwrap();
    let batch = all_steps(&ds);
    let r = model.step_rewards(&batch).unwrap();
    let corr = correlation(&r, ds.columns().rewards.as_ref().unwrap());
    eprintln!(
        "mlp: train acc {:.3}, held-out acc {test_acc:.3}, reward correlation {corr:.3}",
        report.accuracy
    );
    assert!(test_acc >= 0.9, "held-out accuracy {test_acc}");
    assert!(corr > 0.8, "correlation {corr}");
}

#[test]
fn only_weighted_labels_identify_a_reward_that_sums_to_zero() {
    // r(s) = s₀ − mean over the episode is invisible to whole-episode comparisons, but
    // weighted comparisons reveal it. Build it as r = s₀ on episodes whose s₀ sums to ~0 by
    // construction (mirror every step).
    let base = planted_with(3, 40, 6, 4, |s| f64::from(s[0]));
    let mut cols = base.columns().clone();
    // Make each episode's second half the negation of its first half: unweighted returns are 0.
    for e in 0..base.num_episodes() {
        for t in 3..6 {
            let (dst, src) = (e * 6 + t, e * 6 + t - 3);
            for k in 0..3 {
                cols.observations[dst * 3 + k] = -cols.observations[src * 3 + k];
            }
            cols.actions[dst] = -cols.actions[src];
            cols.rewards.as_mut().unwrap()[dst] = -cols.rewards.as_ref().unwrap()[src];
        }
    }
    let ds = OfflineDataset::from_columns(cols, "mirrored", serde_json::Value::Null).unwrap();
    let truth = ds.columns().rewards.clone().unwrap();
    let fit = |weighted: bool| {
        let set = labels_with(&ds, 300, 6, 5, weighted, false);
        let mut model = MlpRewardModel::new(mlp(1, 300, 6), 3, 1).unwrap();
        model.fit(&ds, &set).unwrap();
        correlation(&model.step_rewards(&all_steps(&ds)).unwrap(), &truth)
    };
    let (weighted, unweighted) = (fit(true), fit(false));
    eprintln!(
        "correlation with the planted reward: weighted {weighted:.3}, unweighted {unweighted:.3}"
    );
    assert!(
        weighted > 0.9,
        "weighted labels should identify the reward: {weighted}"
    );
    // Every unweighted comparison is a tie (both returns are 0), so they cannot tell r from
    // −r: whatever sign the unweighted model ends with is an accident of initialisation.
    let ties = labels_with(&ds, 300, 6, 5, false, false);
    assert!(ties
        .records()
        .iter()
        .all(|r| r.label == datasets::PreferenceLabel::Tie));
}

#[test]
fn batched_ensemble_equals_separate_members_with_the_same_weights() {
    let ds = planted_with(3, 4, 5, 7, nonlinear);
    let ensemble = MlpRewardModel::new(mlp(3, 10, 8), 3, 1).unwrap();
    let batch = all_steps(&ds);
    let together = ensemble.member_step_rewards(&batch).unwrap();
    for k in 0..3 {
        let single = MlpRewardModel::new(mlp(1, 10, 99), 3, 1).unwrap();
        for ((_, v1), (_, vm)) in single
            .params()
            .named()
            .iter()
            .zip(ensemble.params().named())
        {
            v1.set(&vm.as_tensor().narrow(0, k, 1).unwrap()).unwrap();
        }
        let alone = single.member_step_rewards(&batch).unwrap();
        let diff = alone[0]
            .iter()
            .zip(&together[k])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(diff < 1e-5, "member {k} differs by {diff}");
    }
}

#[test]
fn ensemble_std_is_larger_away_from_the_labelled_data() {
    // Label only states near the origin; query states far away.
    let ds = planted_with(2, 30, 8, 9, |s| f64::from(s[0]));
    let set = labels_with(&ds, 200, 8, 10, true, false);
    let mut cfg = mlp(5, 200, 11);
    cfg.train.bootstrap = true;
    let mut model = MlpRewardModel::new(cfg, 2, 1).unwrap();
    model.fit(&ds, &set).unwrap();
    let near =
        crate::RewardStats::from_members(&model.member_step_rewards(&all_steps(&ds)).unwrap());
    let mut far_cols = ds.columns().clone();
    far_cols
        .observations
        .iter_mut()
        .for_each(|x| *x = *x * 6.0 + 12.0);
    far_cols.next_observations = far_cols.observations.clone();
    let far_ds = OfflineDataset::from_columns(far_cols, "far", serde_json::Value::Null).unwrap();
    let far =
        crate::RewardStats::from_members(&model.member_step_rewards(&all_steps(&far_ds)).unwrap());
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    let (sn, sf) = (mean(&near.std), mean(&far.std));
    eprintln!("ensemble σ: on data {sn:.3}, away from data {sf:.3}");
    assert!(sf > 2.0 * sn, "σ near {sn}, far {sf}");
    // Optimistic and pessimistic rewards bracket the mean by kσ.
    let opt = near.aggregate(crate::RewardAggregate::Optimistic { k: 0.1 });
    let pes = near.aggregate(crate::RewardAggregate::Pessimistic { k: 0.1 });
    for i in 0..opt.len() {
        assert!((opt[i] - near.mean[i] - 0.1 * near.std[i]).abs() < 1e-5);
        assert!(pes[i] <= near.mean[i] && near.mean[i] <= opt[i]);
    }
}

#[test]
fn every_parameter_gets_a_gradient() {
    let ds = planted_with(3, 6, 5, 12, nonlinear);
    let set = labels_with(&ds, 8, 5, 13, true, false);
    let mut model = MlpRewardModel::new(mlp(2, 1, 14), 3, 1).unwrap();
    let items: Vec<WeightedSegment> = set
        .records()
        .iter()
        .flat_map(|r| [r.first.clone(), r.second.clone()])
        .collect();
    assert_every_parameter_gets_a_gradient(
        &mut model,
        &SegmentBatch::gather(&ds, &items).unwrap(),
        "MLP",
    );
}

#[test]
fn save_load_round_trips_exactly_and_rejects_other_architectures() {
    let ds = planted_with(3, 5, 4, 15, nonlinear);
    let model = MlpRewardModel::new(mlp(2, 1, 16), 3, 1).unwrap();
    let dir = tempfile::tempdir().unwrap();
    model.save(dir.path()).unwrap();
    let loaded = MlpRewardModel::load(dir.path()).unwrap();
    let batch = all_steps(&ds);
    assert_eq!(
        model.member_step_rewards(&batch).unwrap(),
        loaded.member_step_rewards(&batch).unwrap()
    );
    assert_eq!(loaded.config(), model.config());
    // A model with other widths saved in the same place: shapes differ.
    let other = MlpRewardModel::new(
        NeuralConfig {
            net: MlpConfig {
                hidden: vec![8, 8],
                ..MlpConfig::default()
            },
            ..mlp(2, 1, 16)
        },
        3,
        1,
    )
    .unwrap();
    let odir = tempfile::tempdir().unwrap();
    other.save(odir.path()).unwrap();
    std::fs::copy(
        odir.path().join("model.safetensors"),
        dir.path().join("model.safetensors"),
    )
    .unwrap();
    let e = MlpRewardModel::load(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("model.safetensors") && e.contains("shape"),
        "{e}"
    );
    // Another kind in the header.
    let header = std::fs::read_to_string(odir.path().join("model.json"))
        .unwrap()
        .replace("\"mlp\"", "\"transformer\"");
    std::fs::write(odir.path().join("model.json"), header).unwrap();
    let e = MlpRewardModel::load(odir.path()).unwrap_err().to_string();
    assert!(
        e.contains("model.json") && e.contains("`transformer`"),
        "{e}"
    );
}

#[test]
fn malformed_inputs_give_clear_errors() {
    let ds = planted_with(3, 3, 4, 17, nonlinear);
    let model = MlpRewardModel::new(mlp(1, 1, 18), 5, 1).unwrap();
    let e = model.step_rewards(&all_steps(&ds)).unwrap_err().to_string();
    assert!(e.contains("obs_dim 5") && e.contains("obs_dim 3"), "{e}");
    let e = MlpRewardModel::new(
        NeuralConfig {
            members: 0,
            ..mlp(1, 1, 0)
        },
        3,
        1,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("`members`"), "{e}");
    let bad = NeuralConfig {
        train: TrainConfig {
            lr: -1.0,
            ..TrainConfig::default()
        },
        ..mlp(1, 1, 0)
    };
    assert!(MlpRewardModel::new(bad, 3, 1)
        .unwrap_err()
        .to_string()
        .contains("`lr`"));
    // Labels for another dataset.
    let other = planted_with(3, 3, 4, 19, nonlinear);
    let set = labels_with(&other, 3, 4, 20, false, false);
    let mut m = MlpRewardModel::new(mlp(1, 1, 21), 3, 1).unwrap();
    assert!(m
        .fit(&ds, &set)
        .unwrap_err()
        .to_string()
        .contains("does not match"));
}

#[test]
fn training_is_reproducible_for_a_seed() {
    let ds = planted_with(3, 10, 5, 22, nonlinear);
    let set = labels_with(&ds, 30, 5, 23, true, false);
    let run = || {
        let mut cfg = mlp(2, 20, 24);
        cfg.net.dropout = 0.1;
        cfg.train.bootstrap = true;
        let mut m = MlpRewardModel::new(cfg, 3, 1).unwrap();
        m.fit(&ds, &set).unwrap();
        m.member_step_rewards(&all_steps(&ds)).unwrap()
    };
    assert_eq!(run(), run());
}

#[test]
fn reinitialize_restores_the_initial_weights_and_the_step_budget_is_settable() {
    let ds = planted_with(3, 10, 5, 25, nonlinear);
    let set = labels_with(&ds, 20, 5, 26, true, false);
    let fresh = MlpRewardModel::new(mlp(2, 15, 27), 3, 1).unwrap();
    let mut m = MlpRewardModel::new(mlp(2, 15, 27), 3, 1).unwrap();
    assert!(m.set_training_steps(5));
    assert_eq!(m.config().train.steps, 5);
    let report = m.fit(&ds, &set).unwrap();
    assert_eq!(report.iterations, 5);
    let batch = all_steps(&ds);
    assert_ne!(
        m.member_step_rewards(&batch).unwrap(),
        fresh.member_step_rewards(&batch).unwrap()
    );
    assert!(m.reinitialize().unwrap());
    assert_eq!(
        m.member_step_rewards(&batch).unwrap(),
        fresh.member_step_rewards(&batch).unwrap()
    );
    // The linear model has no step budget and a convex fit.
    let mut lin = crate::LinearRewardModel::new(Default::default(), 3, 1).unwrap();
    assert!(!lin.set_training_steps(5) && !lin.reinitialize().unwrap());
}

pub(crate) fn pt(
    members: usize,
    steps: usize,
    seed: u64,
) -> NeuralConfig<crate::TransformerConfig> {
    NeuralConfig {
        net: crate::TransformerConfig {
            embed_dim: 32,
            heads: 2,
            ff_dim: 64,
            pref_attn_dim: 32,
            max_episode_steps: 20,
            ..crate::TransformerConfig::paper()
        },
        members,
        seed,
        aggregate: Default::default(),
        train: TrainConfig {
            steps,
            lr: 1e-3,
            batch_pairs: 64,
            ..TrainConfig::default()
        },
    }
}

#[test]
fn transformer_recovers_a_planted_reward() {
    let ds = planted_with(4, 60, 10, 31, nonlinear);
    let all = labels_with(&ds, 500, 10, 32, false, false);
    let (train, test) = split(&all, 400);
    let mut model = crate::TransformerRewardModel::new(pt(1, 500, 33), 4, 1).unwrap();
    let report = model.fit(&ds, &train).unwrap();
    let (_, test_acc) = model.evaluate(&ds, &test).unwrap();
    let r = model.step_rewards(&all_steps(&ds)).unwrap();
    let corr = correlation(&r, ds.columns().rewards.as_ref().unwrap());
    eprintln!("transformer: train acc {:.3}, held-out acc {test_acc:.3}, per-step reward correlation {corr:.3}", report.accuracy);
    // Chance is 0.5. Over seeds 33 to 36 this run scores 0.87 to 0.94 held out (the step's
    // rounding alone moves a run within that spread), so the bar sits below it.
    assert!(test_acc >= 0.85, "held-out accuracy {test_acc}");
}

#[test]
fn transformer_learns_from_weighted_labels() {
    // OPRIDE's queries compare Σ_h w_h r(s_h, a_h) with random signed weights. The model's
    // score for a weighted segment must weight each step's reward, not the attention output
    // at that step: attention mixes steps, so weighting after the mix smooths the weights
    // away (near-uniform attention turns every w_h into mean(w) ≈ 0) and the labels look like
    // noise to the model. Measured here: weighting after the mix 0.72 held-out accuracy and
    // a per-step correlation of −0.54; weighting the rewards 0.80 and 0.81 (the plain head,
    // whose score is exactly the teacher's Σ w r form, 0.85 and 0.90).
    let ds = planted_with(4, 60, 10, 41, nonlinear);
    let all = labels_with(&ds, 500, 10, 42, true, false);
    let (train, test) = split(&all, 400);
    let mut model = crate::TransformerRewardModel::new(pt(1, 500, 43), 4, 1).unwrap();
    let report = model.fit(&ds, &train).unwrap();
    let (_, test_acc) = model.evaluate(&ds, &test).unwrap();
    let r = model.step_rewards(&all_steps(&ds)).unwrap();
    let corr = correlation(&r, ds.columns().rewards.as_ref().unwrap());
    eprintln!(
        "transformer, weighted labels: train acc {:.3}, held-out acc {test_acc:.3}, per-step reward correlation {corr:.3}",
        report.accuracy
    );
    assert!(
        test_acc >= 0.78,
        "held-out accuracy on weighted pairs {test_acc}"
    );
    assert!(corr > 0.7, "per-step reward correlation {corr}");
}

#[test]
fn transformer_parameters_all_get_gradients_and_members_batch_exactly() {
    let ds = planted_with(3, 6, 5, 34, nonlinear);
    let set = labels_with(&ds, 6, 5, 35, true, false);
    for weighted_sum in [true, false] {
        let mut cfg = pt(2, 1, 36);
        cfg.net.use_weighted_sum = weighted_sum;
        let mut model = crate::TransformerRewardModel::new(cfg.clone(), 3, 1).unwrap();
        let items: Vec<WeightedSegment> = set
            .records()
            .iter()
            .flat_map(|r| [r.first.clone(), r.second.clone()])
            .collect();
        assert_every_parameter_gets_a_gradient(
            &mut model,
            &SegmentBatch::gather(&ds, &items).unwrap(),
            &format!("weighted_sum = {weighted_sum}"),
        );
        // Member 1 alone gives the same outputs as member 1 of the batched pair.
        let batch = all_steps(&ds);
        let together = model.member_segment_scores(&batch).unwrap();
        let single =
            crate::TransformerRewardModel::new(NeuralConfig { members: 1, ..cfg }, 3, 1).unwrap();
        for ((_, v1), (_, vm)) in single.params().named().iter().zip(model.params().named()) {
            v1.set(&vm.as_tensor().narrow(0, 1, 1).unwrap()).unwrap();
        }
        let alone = single.member_segment_scores(&batch).unwrap();
        for (a, b) in alone[0].iter().zip(&together[1]) {
            assert!((a - b).abs() < 1e-4, "{a} vs {b}");
        }
    }
}

#[test]
fn transformer_handles_padding_and_round_trips() {
    let ds = planted_with(3, 4, 6, 37, nonlinear);
    let model = crate::TransformerRewardModel::new(pt(1, 1, 38), 3, 1).unwrap();
    // A short segment padded in a batch scores as it does alone.
    let short: WeightedSegment = Segment::new(0, 0, 3).into();
    let long: WeightedSegment = Segment::new(1, 0, 6).into();
    let alone = model
        .segment_scores(&SegmentBatch::gather(&ds, std::slice::from_ref(&short)).unwrap())
        .unwrap();
    let padded = model
        .segment_scores(&SegmentBatch::gather(&ds, &[long, short]).unwrap())
        .unwrap();
    assert!(
        (alone[0] - padded[1]).abs() < 1e-5,
        "{} vs {}",
        alone[0],
        padded[1]
    );
    let dir = tempfile::tempdir().unwrap();
    model.save(dir.path()).unwrap();
    let loaded = crate::TransformerRewardModel::load(dir.path()).unwrap();
    let batch = all_steps(&ds);
    assert_eq!(
        model.member_step_rewards(&batch).unwrap(),
        loaded.member_step_rewards(&batch).unwrap()
    );
    let e = MlpRewardModel::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("holds a `transformer` reward model"), "{e}");
    // Timesteps beyond the embedding table are an error, not a panic.
    let far = planted_with(3, 1, 30, 39, nonlinear);
    let e = model
        .step_rewards(&all_steps(&far))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("timestep") && e.contains("max_episode_steps"),
        "{e}"
    );
}

#[test]
fn relabelling_streams_blocks_and_sliding_windows() {
    use crate::relabel::{relabel_rewards, RelabelConfig, RelabelWindow};
    let ds = planted_with(3, 5, 13, 40, nonlinear);
    // Markovian MLP: blocks of any length and chunking give the per-step rewards exactly.
    let model = MlpRewardModel::new(mlp(2, 1, 41), 3, 1).unwrap();
    let whole = model.step_rewards(&all_steps(&ds)).unwrap();
    for (length, chunk) in [(4, 3), (13, 1), (100, 256)] {
        let cfg = RelabelConfig {
            window: RelabelWindow::Blocks { length },
            chunk,
        };
        let r = relabel_rewards(&model, &ds, &cfg).unwrap();
        assert_eq!(r.len(), ds.len());
        for (a, b) in r.iter().zip(&whole) {
            assert!((a - b).abs() < 1e-5);
        }
    }
    // Transformer with sliding context: step t's reward is the last position of the window
    // ending at t.
    let pt_model = crate::TransformerRewardModel::new(pt(1, 1, 42), 3, 1).unwrap();
    let cfg = RelabelConfig {
        window: RelabelWindow::Sliding { length: 5 },
        chunk: 7,
    };
    let r = relabel_rewards(&pt_model, &ds, &cfg).unwrap();
    for (e, t) in [(0usize, 0usize), (0, 3), (2, 9), (4, 12)] {
        let start = (t + 1).saturating_sub(5);
        let seg: WeightedSegment = Segment::new(e, start, t + 1 - start).into();
        let direct = pt_model
            .step_rewards(&SegmentBatch::gather(&ds, &[seg]).unwrap())
            .unwrap();
        let got = r[e * 13 + t];
        assert!(
            (got - direct[t - start]).abs() < 1e-5,
            "episode {e} step {t}: {got} vs {}",
            direct[t - start]
        );
    }
    let bad = RelabelConfig {
        window: RelabelWindow::Blocks { length: 0 },
        chunk: 1,
    };
    assert!(relabel_rewards(&model, &ds, &bad)
        .unwrap_err()
        .to_string()
        .contains("length"));
}

#[test]
fn the_schedule_warms_up_to_the_peak_and_decays_back() {
    let c = TrainConfig {
        steps: 100,
        lr: 1e-4,
        warmup_fraction: 0.1,
        peak_factor: 10.0,
        ..TrainConfig::default()
    };
    assert!((c.lr_at(0) - 1e-4).abs() < 1e-12);
    assert!((c.lr_at(10) - 1e-3).abs() < 1e-12);
    assert!(c.lr_at(5) > c.lr_at(0) && c.lr_at(5) < c.lr_at(10));
    assert!(c.lr_at(55) < c.lr_at(20) && c.lr_at(99) < 1.1e-4);
    let flat = TrainConfig {
        schedule: crate::LrSchedule::Constant,
        ..c.clone()
    };
    assert_eq!(flat.lr_at(50), 1e-4);
    assert!(TrainConfig {
        peak_factor: 0.5,
        ..c
    }
    .validate()
    .is_err());
}

#[test]
fn bf16_reward_models_learn_a_planted_reward_as_well_as_fp32() {
    // Learning quality at bf16: held-out accuracy of a PT and an MLP on a planted reward,
    // bf16 against fp32 over the same seeds; the bf16 mean must lie within the fp32 runs'
    // range widened by their spread (the seed-to-seed spread is the noise floor).
    let ds = planted_with(4, 60, 10, 31, nonlinear);
    let all = labels_with(&ds, 500, 10, 32, false, false);
    let (train, test) = split(&all, 400);
    let held_out = |precision: nn_kernels::Precision, seed: u64, transformer: bool| -> f64 {
        if transformer {
            let mut c = pt(1, 300, seed);
            c.net.precision = precision;
            let mut m = crate::TransformerRewardModel::new(c, 4, 1).unwrap();
            m.fit(&ds, &train).unwrap();
            m.evaluate(&ds, &test).unwrap().1
        } else {
            let mut c = mlp(1, 300, seed);
            c.net.precision = precision;
            let mut m = MlpRewardModel::new(c, 4, 1).unwrap();
            m.fit(&ds, &train).unwrap();
            m.evaluate(&ds, &test).unwrap().1
        }
    };
    for transformer in [true, false] {
        let runs = |p| [33, 34, 35].map(|s| held_out(p, s, transformer));
        let (fp32, bf16) = (
            runs(nn_kernels::Precision::Fp32),
            runs(nn_kernels::Precision::Bf16),
        );
        let lo = fp32.iter().cloned().fold(f64::MAX, f64::min);
        let hi = fp32.iter().cloned().fold(f64::MIN, f64::max);
        let mean = bf16.iter().sum::<f64>() / 3.0;
        eprintln!("transformer={transformer}: fp32 {fp32:?}, bf16 {bf16:?}");
        assert!(
            mean >= lo - (hi - lo) - 0.02 && mean <= hi + (hi - lo) + 0.02,
            "transformer={transformer}: bf16 held-out {bf16:?} vs fp32 {fp32:?}"
        );
    }
}
