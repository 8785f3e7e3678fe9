//! Tests of OPRIDE's selection and of the simulated teachers.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use datasets::{
    DatasetBuilder, OfflineDataset, PreferenceLabel, PreferencePair, PreferenceSet, Segment,
    WeightedSegment,
};
use pref_model::{MlpConfig, MlpRewardModel, NeuralConfig, TrainConfig};

use crate::{
    run_query_loop, value_difference_select, Answer, OprideConfig, OprideStrategy, QueryLoopConfig,
    QueryStrategy, RandomWeights, ScriptedTeacher, SimulatedTeacher, Teacher, VdForm, WeightScheme,
};

fn brute(values: &[Vec<f64>], form: VdForm) -> f64 {
    let (m, n) = (values.len(), values[0].len());
    let mut best = f64::NEG_INFINITY;
    for i in 0..m {
        for j in (i + 1)..m {
            for a in 0..n {
                for b in 0..n {
                    if a == b {
                        continue;
                    }
                    let s = match form {
                        VdForm::Eq9 => {
                            (values[i][a] - values[j][a]) - (values[i][b] - values[j][b])
                        }
                        VdForm::Eq13Printed => {
                            (values[i][a] - values[j][b]) - (values[i][b] - values[j][a])
                        }
                    };
                    best = best.max(s.abs());
                }
            }
        }
    }
    best
}

#[test]
fn vd_selection_equals_brute_force_search() {
    let mut rng = StdRng::seed_from_u64(1);
    for case in 0..200 {
        let m = rng.random_range(2..6);
        let n = rng.random_range(2..25);
        let values: Vec<Vec<f64>> = (0..m)
            .map(|_| (0..n).map(|_| rng.random_range(-3.0..3.0)).collect())
            .collect();
        for form in [VdForm::Eq9, VdForm::Eq13Printed] {
            let c = value_difference_select(&values, form, |_, _| false).unwrap();
            let b = brute(&values, form);
            assert!(
                (c.score - b).abs() < 1e-9,
                "case {case} {form:?}: {} vs brute {b}",
                c.score
            );
            // The reported pair attains the score.
            let (i, j) = c.members;
            let s = match form {
                VdForm::Eq9 => {
                    (values[i][c.first] - values[j][c.first])
                        - (values[i][c.second] - values[j][c.second])
                }
                VdForm::Eq13Printed => {
                    (values[i][c.first] - values[j][c.second])
                        - (values[i][c.second] - values[j][c.first])
                }
            };
            assert!((s.abs() - c.score).abs() < 1e-9);
        }
    }
}

#[test]
fn eq9_and_the_printed_eq13_disagree_where_they_should() {
    // Two members that agree on every value: no disagreement (Eq. 9 = 0), but the printed
    // Eq. 13 still rewards the pair with the largest summed margin.
    let values = vec![vec![0.0, 1.0, 5.0], vec![0.0, 1.0, 5.0]];
    let eq9 = value_difference_select(&values, VdForm::Eq9, |_, _| false).unwrap();
    let eq13 = value_difference_select(&values, VdForm::Eq13Printed, |_, _| false).unwrap();
    assert!(eq9.score.abs() < 1e-12);
    assert!((eq13.score - 10.0).abs() < 1e-12);
    // Members that disagree only about item 1: Eq. 9 picks a pair containing item 1.
    let values = vec![vec![0.0, 4.0, 0.0], vec![0.0, -4.0, 0.0]];
    let c = value_difference_select(&values, VdForm::Eq9, |_, _| false).unwrap();
    assert!(c.first == 1 || c.second == 1);
    assert!((c.score - 8.0).abs() < 1e-12);
    // Exclusions are honoured: with the best pair excluded the next best is returned.
    let values = vec![vec![0.0, 3.0, 1.0], vec![0.0, 0.0, 0.0]];
    let best = value_difference_select(&values, VdForm::Eq9, |_, _| false).unwrap();
    let next = value_difference_select(&values, VdForm::Eq9, |a, b| {
        (a, b) == (best.first, best.second)
    })
    .unwrap();
    assert_ne!((next.first, next.second), (best.first, best.second));
    assert!(next.score <= best.score);
}

/// `episodes` episodes of `len` steps of 2-d observations uniform in [−1, 1]², reward
/// `o₀ − o₁/2` (the fixture of these tests and of `tests_recorded`).
pub(crate) fn dataset(episodes: usize, len: usize, seed: u64) -> OfflineDataset {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut b = DatasetBuilder::new(2, 1, true);
    for _ in 0..episodes {
        for t in 0..len {
            let o = [
                rng.random_range(-1.0f32..1.0),
                rng.random_range(-1.0f32..1.0),
            ];
            b.push(datasets::Transition {
                observation: &o,
                action: &[0.0],
                next_observation: &o,
                reward: Some(o[0] - 0.5 * o[1]),
                terminal: false,
                timeout: t + 1 == len,
            })
            .unwrap();
        }
        b.end_episode();
    }
    b.finish("random-2d-test", serde_json::Value::Null).unwrap()
}

#[test]
fn opride_never_asks_a_pair_twice_and_uses_the_ensemble() {
    let ds = dataset(12, 6, 2);
    let pool: Vec<Segment> = (0..12).map(|e| Segment::new(e, 0, 6)).collect();
    let cfg = NeuralConfig {
        net: MlpConfig {
            hidden: vec![16],
            ..MlpConfig::default()
        },
        members: 3,
        seed: 3,
        aggregate: Default::default(),
        train: TrainConfig {
            steps: 20,
            lr: 1e-2,
            ..TrainConfig::default()
        },
    };
    for config in [
        OprideConfig::default(),
        OprideConfig {
            random_weights: None,
            ..OprideConfig::default()
        },
        OprideConfig {
            value_difference: None,
            ..OprideConfig::default()
        },
        OprideConfig {
            random_weights: Some(RandomWeights {
                scheme: WeightScheme::Rademacher,
                per_segment: 3,
                pool_size: 30,
                unweighted_copy: true,
            }),
            value_difference: Some(VdForm::Eq13Printed),
            optimism: None,
            centred: true,
        },
    ] {
        let mut model = MlpRewardModel::new(cfg.clone(), 2, 1).unwrap();
        let mut strategy = OprideStrategy::new(config).unwrap();
        let mut labels = PreferenceSet::new();
        let mut pairs: Vec<PreferencePair> = Vec::new();
        let summary = run_query_loop(
            &ds,
            &pool,
            &mut strategy,
            &mut ScriptedTeacher::default(),
            &mut model,
            &mut labels,
            &QueryLoopConfig {
                budget: 12,
                seed: 4,
                retrain: crate::RetrainSchedule::ModelDefault,
                ..QueryLoopConfig::default()
            },
            |round, _| {
                pairs.push(round.pair.clone());
                Ok(())
            },
        )
        .unwrap();
        assert_eq!(summary.asked, 12, "{}", strategy.name());
        for (k, p) in pairs.iter().enumerate() {
            assert!(
                !crate::already_asked(&pairs[..k], p),
                "{}: pair {k} repeated",
                strategy.name()
            );
            assert_ne!(p.first, p.second);
            // With unweighted copies in D_aug an item may be either.
            if !config.random_weights.is_some_and(|r| r.unweighted_copy) {
                assert_eq!(
                    p.first.weights.is_some(),
                    config
                        .random_weights
                        .is_some_and(|r| !r.scheme.is_unweighted())
                );
            }
        }
        if config.value_difference.is_some() {
            assert!(strategy.last_choice().is_some());
        }
    }
    assert_eq!(
        OprideStrategy::new(OprideConfig::default()).unwrap().name(),
        "opride:PT (OB + VD + RW)"
    );
}

#[test]
fn vd_without_an_ensemble_is_a_clear_error() {
    let ds = dataset(4, 3, 5);
    let pool: Vec<Segment> = (0..4).map(|e| Segment::new(e, 0, 3)).collect();
    let mut model = pref_model::LinearRewardModel::new(Default::default(), 2, 1).unwrap();
    let e = run_query_loop(
        &ds,
        &pool,
        &mut OprideStrategy::new(OprideConfig::default()).unwrap(),
        &mut ScriptedTeacher::default(),
        &mut model,
        &mut PreferenceSet::new(),
        &QueryLoopConfig {
            budget: 1,
            seed: 0,
            retrain: crate::RetrainSchedule::ModelDefault,
            ..QueryLoopConfig::default()
        },
        |_, _| Ok(()),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("needs an ensemble"), "{e}");
}

/// Fraction of `n` random pairs where the teacher's answer differs from the oracle's.
fn error_rate(
    teacher: &mut dyn Teacher,
    ds: &OfflineDataset,
    n: usize,
    seed: u64,
) -> (f64, f64, f64) {
    let mut rng = StdRng::seed_from_u64(seed);
    let (mut wrong, mut skipped, mut ties) = (0, 0, 0);
    for _ in 0..n {
        let a = rng.random_range(0..ds.num_episodes());
        let mut b = rng.random_range(0..ds.num_episodes() - 1);
        if b >= a {
            b += 1;
        }
        let pair = PreferencePair {
            first: Segment::new(a, 0, 6).into(),
            second: Segment::new(b, 0, 6).into(),
        };
        let truth = ScriptedTeacher::default()
            .answer(ds, &pair, &mut rng)
            .unwrap();
        match teacher.answer(ds, &pair, &mut rng).unwrap() {
            Answer::Skip => skipped += 1,
            Answer::Label(PreferenceLabel::Tie) => ties += 1,
            ans if ans != truth => wrong += 1,
            _ => {}
        }
    }
    (
        wrong as f64 / n as f64,
        skipped as f64 / n as f64,
        ties as f64 / n as f64,
    )
}

#[test]
fn simulated_teachers_err_as_configured() {
    let ds = dataset(200, 6, 6);
    let n = 4000;
    let (e, s, t) = error_rate(&mut SimulatedTeacher::oracle(), &ds, n, 1);
    assert_eq!((e, s, t), (0.0, 0.0, 0.0));
    // Mistake: flips with probability ε (3σ of a binomial with n = 4000 is about 0.02).
    let (e, _, _) = error_rate(&mut SimulatedTeacher::mistake(0.2), &ds, n, 2);
    assert!((e - 0.2).abs() < 0.02, "mistake rate {e}");
    // Stochastic: the expected error is the mean of σ(−β|ΔR|) over pairs.
    let beta = 1.0;
    let mut rng = StdRng::seed_from_u64(3);
    let mut expected = 0.0;
    for _ in 0..n {
        let a = rng.random_range(0..200);
        let b = (a + 1 + rng.random_range(0..199)) % 200;
        let ra = ds
            .true_return(&WeightedSegment::from(Segment::new(a, 0, 6)), "t")
            .unwrap();
        let rb = ds
            .true_return(&WeightedSegment::from(Segment::new(b, 0, 6)), "t")
            .unwrap();
        expected += pref_model::bradley_terry::sigmoid(-beta * (ra - rb).abs()) / n as f64;
    }
    let (e, _, _) = error_rate(&mut SimulatedTeacher::stochastic(beta), &ds, n, 4);
    assert!(
        (e - expected).abs() < 0.03,
        "stochastic error {e}, expected {expected:.3}"
    );
    // Skip: refuses exactly the pairs whose returns are both below the threshold.
    let (_, s, _) = error_rate(&mut SimulatedTeacher::skip(0.0), &ds, n, 5);
    assert!(s > 0.1 && s < 0.4, "skip rate {s}");
    // Equal: ties exactly the close pairs and is otherwise right.
    let (e, _, t) = error_rate(&mut SimulatedTeacher::equal(0.5), &ds, n, 6);
    assert!(e == 0.0 && t > 0.05, "equal: error {e}, ties {t}");
    // Myopic: errs only where discounting reverses the order.
    let (e, _, _) = error_rate(&mut SimulatedTeacher::myopic(0.5), &ds, n, 7);
    assert!(e > 0.05 && e < 0.5, "myopic error {e}");
    assert!(SimulatedTeacher::mistake(1.5).validate().is_err());
    assert_eq!(
        SimulatedTeacher::mistake(0.1).name(),
        "simulated:mistake=0.1"
    );
}

#[test]
fn disagreement_scores_and_picks_the_contested_pair() {
    use crate::{Disagreement, DisagreementStrategy};
    assert!(Disagreement::Variance.score(&[0.5, 0.5, 0.5]).abs() < 1e-15);
    assert!((Disagreement::Variance.score(&[0.0, 1.0]) - 0.25).abs() < 1e-12);
    // Information gain: zero when members agree, ln 2 when they are certain and opposite.
    assert!(Disagreement::InformationGain.score(&[0.9, 0.9]).abs() < 1e-12);
    assert!((Disagreement::InformationGain.score(&[0.0, 1.0]) - 2f64.ln()).abs() < 1e-6);
    // In the loop: never repeats, needs an ensemble.
    let ds = dataset(10, 5, 8);
    let pool: Vec<Segment> = (0..10).map(|e| Segment::new(e, 0, 5)).collect();
    let cfg = NeuralConfig {
        net: MlpConfig {
            hidden: vec![8],
            ..MlpConfig::default()
        },
        members: 4,
        seed: 9,
        aggregate: Default::default(),
        train: TrainConfig {
            steps: 10,
            lr: 1e-2,
            ..TrainConfig::default()
        },
    };
    for measure in [Disagreement::Variance, Disagreement::InformationGain] {
        let mut model = MlpRewardModel::new(cfg.clone(), 2, 1).unwrap();
        let mut pairs = Vec::new();
        let mut strategy = DisagreementStrategy {
            measure,
            candidates: 20,
            ..DisagreementStrategy::default()
        };
        run_query_loop(
            &ds,
            &pool,
            &mut strategy,
            &mut ScriptedTeacher::default(),
            &mut model,
            &mut PreferenceSet::new(),
            &QueryLoopConfig {
                budget: 8,
                seed: 10,
                retrain: crate::RetrainSchedule::ModelDefault,
                ..QueryLoopConfig::default()
            },
            |r, _| {
                pairs.push(r.pair.clone());
                Ok(())
            },
        )
        .unwrap();
        assert_eq!(pairs.len(), 8);
        for (k, p) in pairs.iter().enumerate() {
            assert!(!crate::already_asked(&pairs[..k], p));
        }
    }
}

#[test]
fn oprl_spends_exactly_seven_plus_three_queries() {
    use crate::{run_oprl, OprlSchedule};
    let ds = dataset(20, 5, 11);
    let pool: Vec<Segment> = (0..20).map(|e| Segment::new(e, 0, 5)).collect();
    let cfg = NeuralConfig {
        net: MlpConfig {
            hidden: vec![8],
            ..MlpConfig::default()
        },
        members: 7,
        seed: 12,
        aggregate: Default::default(),
        train: TrainConfig {
            steps: 5,
            lr: 1e-2,
            ..TrainConfig::default()
        },
    };
    let mut model = MlpRewardModel::new(cfg, 2, 1).unwrap();
    let mut labels = PreferenceSet::new();
    let schedule = OprlSchedule {
        disagreement: crate::DisagreementStrategy {
            candidates: 30,
            ..Default::default()
        },
        ..OprlSchedule::default()
    };
    assert_eq!(schedule.budget(7), 10);
    let s = run_oprl(
        &ds,
        &pool,
        &mut model,
        &mut ScriptedTeacher::default(),
        &mut labels,
        &schedule,
    )
    .unwrap();
    assert_eq!((s.asked, s.labelled, s.exhausted), (10, 10, false));
    let strategies: Vec<&str> = labels
        .records()
        .iter()
        .map(|r| r.strategy.as_str())
        .collect();
    assert_eq!(strategies[..7], ["oprl:initial"; 7]);
    assert_eq!(strategies[7..], ["disagreement:variance"; 3]);
    let pairs: Vec<PreferencePair> = labels.records().iter().map(|r| r.pair()).collect();
    for (k, p) in pairs.iter().enumerate() {
        assert!(!crate::already_asked(&pairs[..k], p));
    }
    // Member-specific weights reach the members: with only member 0's label, member 0 moves
    // and the others keep their initial weights.
    let mut fresh = MlpRewardModel::new(
        NeuralConfig {
            net: MlpConfig {
                hidden: vec![4],
                ..MlpConfig::default()
            },
            members: 2,
            seed: 13,
            aggregate: Default::default(),
            train: TrainConfig {
                steps: 3,
                ..TrainConfig::default()
            },
        },
        2,
        1,
    )
    .unwrap();
    let before: Vec<f32> = fresh.params().named()[0]
        .1
        .as_tensor()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let one = {
        let mut s = PreferenceSet::new();
        s.push(labels.records()[0].clone()).unwrap();
        s
    };
    pref_model::EnsembleLearner::fit_members(&mut fresh, &ds, &one, &[vec![1.0], vec![0.0]])
        .unwrap();
    let after: Vec<f32> = fresh.params().named()[0]
        .1
        .as_tensor()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let half = before.len() / 2;
    assert_ne!(before[..half], after[..half], "member 0 trained");
    // Member 1 had zero weight; only AdamW's weight decay touches it.
    let drift = before[half..]
        .iter()
        .zip(&after[half..])
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(drift < 1e-6, "member 1 moved by {drift}");
    assert!(pref_model::EnsembleLearner::fit_members(&mut fresh, &ds, &one, &[vec![1.0]]).is_err());
}

/// A planted per-member offset: member `i`'s per-step rewards are a shared signal, its own
/// small deviation, and a constant `c_i`. Taken literally, VD over randomly weighted items
/// picks the items with the most extreme weight sums (the offset times Σw dominates);
/// centred, it picks exactly what it picks with no offsets, by the members' disagreement.
#[test]
fn centred_vd_ignores_member_offsets_that_literal_vd_follows() {
    let (bases, len, members) = (60, 25, 4);
    let mut rng = StdRng::seed_from_u64(7);
    let pool: Vec<Segment> = (0..bases).map(|b| Segment::new(b, 0, len)).collect();
    let signal: Vec<f32> = (0..bases * len)
        .map(|_| rng.random_range(0.0..1.0))
        .collect();
    let rewards = |offsets: &[f32]| -> Vec<Vec<f32>> {
        let mut r = StdRng::seed_from_u64(11);
        offsets
            .iter()
            .map(|&c| {
                signal
                    .iter()
                    .map(|&g| g + c + 0.05 * r.random_range(-1.0f32..1.0))
                    .collect()
            })
            .collect()
    };
    let strategy = OprideStrategy::new(OprideConfig::default()).unwrap();
    let aug = strategy.augmented_pool(&pool, &mut StdRng::seed_from_u64(3));
    let rows: Vec<usize> = aug.iter().map(|x| x.0).collect();
    let weight_sum = |x: usize| -> f64 {
        aug[x]
            .1
            .as_ref()
            .map_or(len as f64, |w| w.iter().map(|&v| f64::from(v)).sum())
    };
    let choose = |offsets: &[f32], centred: bool| {
        let values = crate::selection_values(
            rewards(offsets),
            len,
            &rows,
            &aug,
            &pool,
            Some(0.1),
            centred,
        );
        value_difference_select(&values, VdForm::Eq9, |_, _| false).unwrap()
    };
    let offsets = [0.0, 2.0, -1.5, 1.0];
    assert_eq!(offsets.len(), members);

    let literal = choose(&offsets, false);
    let mut sums: Vec<f64> = (0..aug.len()).map(|x| weight_sum(x).abs()).collect();
    sums.sort_by(f64::total_cmp);
    let top_5_percent = sums[sums.len() * 95 / 100];
    for x in [literal.first, literal.second] {
        assert!(
            weight_sum(x).abs() >= top_5_percent,
            "item {x}: |Σw| {}",
            weight_sum(x)
        );
    }
    assert!(weight_sum(literal.first) * weight_sum(literal.second) < 0.0);

    let centred = choose(&offsets, true);
    let no_offsets = choose(&[0.0; 4], true);
    assert_eq!(
        (centred.first, centred.second, centred.members),
        (no_offsets.first, no_offsets.second, no_offsets.members)
    );
    assert!((centred.score - no_offsets.score).abs() < 1e-3);
}

#[test]
fn unweighted_copies_and_bernoulli_weights_shape_the_augmented_pool() {
    let pool: Vec<Segment> = (0..20).map(|b| Segment::new(b, 0, 8)).collect();
    let config = |scheme, unweighted_copy| OprideConfig {
        random_weights: Some(RandomWeights {
            scheme,
            per_segment: 4,
            pool_size: 40,
            unweighted_copy,
        }),
        ..OprideConfig::default()
    };
    let s = OprideStrategy::new(config(WeightScheme::ClippedGaussian, true)).unwrap();
    let aug = s.augmented_pool(&pool, &mut StdRng::seed_from_u64(1));
    assert_eq!(aug.len(), 40);
    // Every chosen base segment: its unweighted copy first, then three weightings.
    for chunk in aug.chunks(4) {
        assert!(chunk.iter().all(|x| x.0 == chunk[0].0));
        assert!(chunk[0].1.is_none());
        assert!(chunk[1..].iter().all(|x| x.1.is_some()));
    }
    let s = OprideStrategy::new(config(WeightScheme::Bernoulli, false)).unwrap();
    let aug = s.augmented_pool(&pool, &mut StdRng::seed_from_u64(1));
    let weights: Vec<f32> = aug.iter().flat_map(|x| x.1.clone().unwrap()).collect();
    assert!(weights.iter().all(|&w| w == 0.0 || w == 1.0));
    let ones = weights.iter().filter(|&&w| w == 1.0).count() as f64 / weights.len() as f64;
    assert!((ones - 0.5).abs() < 0.08, "{ones}");
}
