//! Tests of the recorded teacher and of choosing among recorded pairs.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use datasets::{
    LabelRecord, OfflineDataset, PreferenceLabel, PreferencePair, PreferenceSet, Segment,
    SegmentBatch, WeightedSegment,
};
use pref_model::{EnsembleLearner, MlpConfig, MlpRewardModel, NeuralConfig, TrainConfig};

use crate::tests_opride::dataset;
use crate::{
    choose, pair_value_difference, run_oprl, run_query_loop, value_difference_select, Answer,
    DisagreementStrategy, OprideConfig, OprideStrategy, OprlSchedule, QueryContext,
    QueryLoopConfig, QueryStrategy, RecordedSummary, RecordedTeacher, ScriptedTeacher, Teacher,
    UniformStrategy, VdForm,
};

fn record(ds: &OfflineDataset, a: Segment, b: Segment, label: PreferenceLabel) -> LabelRecord {
    LabelRecord {
        first: a.into(),
        second: b.into(),
        label,
        dataset_hash: ds.hash().to_string(),
        segment_length: a.length,
        teacher: "imported:pt-human".into(),
        strategy: "imported".into(),
        round: 0,
        seed: 0,
    }
}

/// `n` recorded pairs of whole episodes, answered by the true returns (a perfect labeller).
fn recorded(ds: &OfflineDataset, n: usize, seed: u64) -> PreferenceSet {
    let mut rng = StdRng::seed_from_u64(seed);
    let episodes = ds.num_episodes();
    let mut set = PreferenceSet::new();
    let mut seen = Vec::new();
    while set.len() < n {
        let (a, b) = (rng.random_range(0..episodes), rng.random_range(0..episodes));
        if a == b || seen.contains(&(a.min(b), a.max(b))) {
            continue;
        }
        seen.push((a.min(b), a.max(b)));
        let (sa, sb) = (
            Segment::new(a, 0, ds.episode_len(a)),
            Segment::new(b, 0, ds.episode_len(b)),
        );
        let ra = ds.true_return(&sa.into(), "test").unwrap();
        let rb = ds.true_return(&sb.into(), "test").unwrap();
        set.push(record(
            ds,
            sa,
            sb,
            ScriptedTeacher::default().label_for(ra, rb),
        ))
        .unwrap();
    }
    set
}

fn ensemble(members: usize) -> MlpRewardModel {
    MlpRewardModel::new(
        NeuralConfig {
            net: MlpConfig {
                hidden: vec![16],
                ..MlpConfig::default()
            },
            members,
            seed: 3,
            aggregate: Default::default(),
            train: TrainConfig {
                steps: 20,
                lr: 1e-2,
                ..TrainConfig::default()
            },
        },
        2,
        1,
    )
    .unwrap()
}

fn loop_config(budget: usize) -> QueryLoopConfig {
    QueryLoopConfig {
        budget,
        seed: 4,
        retrain: crate::RetrainSchedule::ModelDefault,
        ..QueryLoopConfig::default()
    }
}

#[test]
fn a_recorded_teacher_answers_its_pairs_in_either_order_and_no_other() {
    let ds = dataset(4, 3, 1);
    let s = |e| Segment::new(e, 0, 3);
    let mut set = PreferenceSet::new();
    for r in [
        record(&ds, s(0), s(1), PreferenceLabel::First),
        record(&ds, s(1), s(0), PreferenceLabel::Second), // the same answer, reversed
        record(&ds, s(2), s(3), PreferenceLabel::First),
        record(&ds, s(3), s(2), PreferenceLabel::First), // contradicts the one before
        record(&ds, s(0), s(2), PreferenceLabel::Tie),
    ] {
        set.push(r).unwrap();
    }
    let mut t = RecordedTeacher::new(&set).unwrap();
    assert_eq!(
        t.summary(),
        RecordedSummary {
            pairs: 3,
            repeated: 1,
            conflicting: 1
        }
    );
    assert_eq!(t.name(), "imported:pt-human");
    assert_eq!(t.answerable().map(<[_]>::len), Some(3));
    let pair = |a, b| PreferencePair {
        first: s(a).into(),
        second: s(b).into(),
    };
    let mut rng = StdRng::seed_from_u64(0);
    let mut ask = |a, b| t.answer(&ds, &pair(a, b), &mut rng);
    assert_eq!(ask(0, 1).unwrap(), Answer::Label(PreferenceLabel::First));
    assert_eq!(ask(1, 0).unwrap(), Answer::Label(PreferenceLabel::Second));
    assert_eq!(ask(2, 3).unwrap(), Answer::Label(PreferenceLabel::Tie));
    assert_eq!(ask(2, 0).unwrap(), Answer::Label(PreferenceLabel::Tie));
    let e = ask(1, 3).unwrap_err().to_string();
    assert!(e.contains("not among the 3 recorded pairs"), "{e}");
    // A weighted item is a different comparison from the recorded unweighted one.
    let weighted = PreferencePair {
        first: WeightedSegment::weighted(s(0), vec![1.0, 0.5, 0.0]).unwrap(),
        second: s(1).into(),
    };
    assert!(t.lookup(&weighted).is_none());
    assert!(RecordedTeacher::new(&PreferenceSet::new()).is_err());
}

#[test]
fn every_strategy_asks_only_recorded_pairs_once_each_with_their_answers() {
    let ds = dataset(12, 6, 2);
    let pool: Vec<Segment> = (0..12).map(|e| Segment::new(e, 0, 6)).collect();
    let set = recorded(&ds, 8, 5);
    let check = |labels: &PreferenceSet, asked: usize| {
        assert_eq!(labels.len(), asked);
        let t = RecordedTeacher::new(&set).unwrap();
        let mut pairs: Vec<PreferencePair> = Vec::new();
        for r in labels.records() {
            assert_eq!(t.lookup(&r.pair()), Some(r.label), "{r:?}");
            assert_eq!(r.teacher, "imported:pt-human");
            assert!(!crate::already_asked(&pairs, &r.pair()), "asked twice");
            pairs.push(r.pair());
        }
    };
    // Uniform and OPRIDE (RW + OB + VD) run out of recorded pairs before the budget.
    let strategies: Vec<Box<dyn QueryStrategy>> = vec![
        Box::new(UniformStrategy::unweighted()),
        Box::new(OprideStrategy::new(OprideConfig::default()).unwrap()),
    ];
    for mut strategy in strategies {
        let mut teacher = RecordedTeacher::new(&set).unwrap();
        let mut model = ensemble(3);
        let mut labels = PreferenceSet::new();
        let summary = run_query_loop(
            &ds,
            &pool,
            strategy.as_mut(),
            &mut teacher,
            &mut model,
            &mut labels,
            &loop_config(10),
            |_, _| Ok(()),
        )
        .unwrap();
        assert_eq!((summary.asked, summary.exhausted), (8, true));
        check(&labels, 8);
    }
    // OPRL's schedule: 3 initial queries, then disagreement over the recorded pairs.
    let mut model = ensemble(3);
    let mut labels = PreferenceSet::new();
    let summary = run_oprl(
        &ds,
        &pool,
        &mut model,
        &mut RecordedTeacher::new(&set).unwrap(),
        &mut labels,
        &OprlSchedule {
            active_rounds: 2,
            ..OprlSchedule::default()
        },
    )
    .unwrap();
    assert_eq!(summary.asked, 5);
    check(&labels, 5);
}

#[test]
fn vd_and_disagreement_take_the_recorded_pair_their_criterion_ranks_first() {
    let ds = dataset(12, 6, 3);
    let pool: Vec<Segment> = (0..12).map(|e| Segment::new(e, 0, 6)).collect();
    let set = recorded(&ds, 10, 7);
    let mut model = ensemble(4);
    // Members trained on different labels disagree.
    let weights: Vec<Vec<f32>> = (0..4)
        .map(|k| (0..10).map(|i| f32::from(u8::from(i % 4 == k))).collect())
        .collect();
    model.fit_members(&ds, &set, &weights).unwrap();
    let teacher = RecordedTeacher::new(&set).unwrap();
    let candidates = teacher.answerable().unwrap().to_vec();
    let asked = vec![candidates[0].clone()];
    let ctx = QueryContext {
        dataset: &ds,
        pool: &pool,
        labels: &set,
        asked: &asked,
        model: Some(&model),
    };
    let remaining = &candidates[1..];

    // VD (Eq. 9, no OB, no centring), from the members' own step rewards.
    let items: Vec<WeightedSegment> = remaining
        .iter()
        .flat_map(|p| [p.first.clone(), p.second.clone()])
        .collect();
    let batch = SegmentBatch::gather(&ds, &items).unwrap();
    let steps = pref_model::EnsembleRewardModel::member_step_rewards(&model, &batch).unwrap();
    let value = |m: usize, x: usize| -> f64 {
        steps[m][x * batch.steps..x * batch.steps + 6]
            .iter()
            .map(|&v| f64::from(v))
            .sum()
    };
    let mut expected = (0, f64::NEG_INFINITY);
    for k in 0..remaining.len() {
        let mut s = 0.0f64;
        for i in 0..4 {
            for j in (i + 1)..4 {
                let d = (value(i, 2 * k) - value(j, 2 * k))
                    - (value(i, 2 * k + 1) - value(j, 2 * k + 1));
                s = s.max(d.abs());
            }
        }
        if s > expected.1 {
            expected = (k, s);
        }
    }
    let mut vd = OprideStrategy::new(OprideConfig {
        optimism: None,
        random_weights: None,
        value_difference: Some(VdForm::Eq9),
        centred: false,
    })
    .unwrap();
    let mut rng = StdRng::seed_from_u64(0);
    let (pair, score) = choose(&mut vd, &ctx, &teacher, &mut rng).unwrap().unwrap();
    assert_eq!(pair, remaining[expected.0]);
    let score = score.unwrap();
    assert!(
        (score - expected.1).abs() < 1e-4 * expected.1.max(1.0),
        "{score} vs {}",
        expected.1
    );
    assert!(expected.1 > 0.0);

    // Disagreement: the variance of the members' P(first ≻ second).
    let probs = pref_model::member_preference_probabilities(&model, &ds, remaining).unwrap();
    let var = |k: usize| {
        let p: Vec<f64> = probs.iter().map(|m| m[k]).collect();
        crate::Disagreement::Variance.score(&p)
    };
    let best = (0..remaining.len())
        .max_by(|&a, &b| var(a).total_cmp(&var(b)))
        .unwrap();
    let (pair, _) = choose(
        &mut DisagreementStrategy::default(),
        &ctx,
        &teacher,
        &mut rng,
    )
    .unwrap()
    .unwrap();
    assert_eq!(pair, remaining[best]);

    // A strategy without a criterion on given pairs refuses rather than draw uniformly.
    struct PoolOnly;
    impl QueryStrategy for PoolOnly {
        fn name(&self) -> String {
            "pool-only".into()
        }
        fn select(
            &mut self,
            _: &QueryContext<'_>,
            _: &mut StdRng,
        ) -> crate::Result<Option<PreferencePair>> {
            Ok(None)
        }
    }
    let e = choose(&mut PoolOnly, &ctx, &teacher, &mut rng)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`pool-only` strategy cannot choose among recorded pairs"),
        "{e}"
    );
}

#[test]
fn the_pair_score_is_what_vd_maximises_over_all_pairs() {
    let mut rng = StdRng::seed_from_u64(11);
    for _ in 0..100 {
        let m = rng.random_range(1..5);
        let n = rng.random_range(2..12);
        let values: Vec<Vec<f64>> = (0..m)
            .map(|_| (0..n).map(|_| rng.random_range(-2.0..2.0)).collect())
            .collect();
        for form in [VdForm::Eq9, VdForm::Eq13Printed] {
            let best = value_difference_select(&values, form, |_, _| false).unwrap();
            let brute = (0..n)
                .flat_map(|a| (0..n).filter(move |&b| b != a).map(move |b| (a, b)))
                .map(|(a, b)| pair_value_difference(&values, form, a, b))
                .fold(f64::NEG_INFINITY, f64::max);
            assert!(
                (best.score - brute).abs() < 1e-9,
                "{} vs {brute}",
                best.score
            );
        }
    }
}
