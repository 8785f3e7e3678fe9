//! Tests of teachers, strategies and the query loop on small hand-made datasets.

use rand::rngs::StdRng;
use rand::SeedableRng;

use datasets::{
    DatasetBuilder, OfflineDataset, PreferenceLabel, PreferencePair, PreferenceSet, Segment,
    WeightedSegment,
};
use pref_model::{LinearRewardConfig, LinearRewardModel, RewardModel};

use crate::{
    run_query_loop, Answer, QueryContext, QueryLoopConfig, QueryStrategy, ScriptedTeacher, Teacher,
    UniformStrategy, WeightScheme,
};

/// `episodes` episodes of length `len`; observation = [reward], reward of step t of episode e
/// = (e + 1) · (t − 1).
fn dataset(episodes: usize, len: usize) -> OfflineDataset {
    let mut b = DatasetBuilder::new(1, 1, true);
    for e in 0..episodes {
        for t in 0..len {
            let r = (e as f32 + 1.0) * (t as f32 - 1.0);
            b.push(datasets::Transition {
                observation: &[r],
                action: &[0.0],
                next_observation: &[0.0],
                reward: Some(r),
                terminal: false,
                timeout: t + 1 == len,
            })
            .unwrap();
        }
        b.end_episode();
    }
    b.finish("query-test", serde_json::Value::Null).unwrap()
}

fn whole_episodes(ds: &OfflineDataset) -> Vec<Segment> {
    (0..ds.num_episodes())
        .map(|e| Segment::new(e, 0, ds.episode_len(e)))
        .collect()
}

#[test]
fn scripted_teacher_answers_with_weighted_true_returns() {
    let ds = dataset(3, 3);
    let mut rng = StdRng::seed_from_u64(0);
    let mut teacher = ScriptedTeacher::default();
    // Episode 2 has rewards (-3, 0, 3), episode 0 has (-1, 0, 1).
    let ep = |e, w: Option<Vec<f32>>| WeightedSegment {
        segment: Segment::new(e, 0, 3),
        weights: w,
    };
    let ask = |t: &mut ScriptedTeacher, a, b| {
        let pair = PreferencePair {
            first: a,
            second: b,
        };
        t.answer(&ds, &pair, &mut StdRng::seed_from_u64(0)).unwrap()
    };
    // Unweighted both sum to 0: an exact tie.
    assert_eq!(
        ask(&mut teacher, ep(2, None), ep(0, None)),
        Answer::Label(PreferenceLabel::Tie)
    );
    // Weights (0, 0, 1) favour the larger final reward: 3 > 1.
    let late = Some(vec![0.0, 0.0, 1.0]);
    assert_eq!(
        ask(&mut teacher, ep(2, late.clone()), ep(0, late.clone())),
        Answer::Label(PreferenceLabel::First)
    );
    // Weights (1, 0, 0) reverse it: -3 < -1.
    let early = Some(vec![1.0, 0.0, 0.0]);
    assert_eq!(
        ask(&mut teacher, ep(2, early.clone()), ep(0, early)),
        Answer::Label(PreferenceLabel::Second)
    );
    // Over many random weighted pairs the label always follows the weighted return.
    let mut strategy = UniformStrategy::weighted(WeightScheme::ClippedGaussian);
    let pool = whole_episodes(&ds);
    let labels = PreferenceSet::new();
    for _ in 0..200 {
        let ctx = QueryContext {
            dataset: &ds,
            pool: &pool,
            labels: &labels,
            asked: &[],
            model: None,
        };
        let pair = strategy.select(&ctx, &mut rng).unwrap().unwrap();
        let (a, b) = (
            ds.true_return(&pair.first, "t").unwrap(),
            ds.true_return(&pair.second, "t").unwrap(),
        );
        // Clipping puts weights at exactly ±1 often enough for exact ties to happen.
        let want = if a == b {
            PreferenceLabel::Tie
        } else if a > b {
            PreferenceLabel::First
        } else {
            PreferenceLabel::Second
        };
        assert_eq!(
            teacher.answer(&ds, &pair, &mut rng).unwrap(),
            Answer::Label(want)
        );
    }
    // A tie threshold turns close returns into ties.
    let mut lenient = ScriptedTeacher::new(10.0).unwrap();
    assert_eq!(
        ask(&mut lenient, ep(2, late.clone()), ep(0, late)),
        Answer::Label(PreferenceLabel::Tie)
    );
    assert!(ScriptedTeacher::new(-1.0).is_err());
}

#[test]
fn teacher_needs_rewards_and_says_so() {
    let mut b = DatasetBuilder::new(1, 1, false);
    for _ in 0..2 {
        b.push(datasets::Transition {
            observation: &[0.0],
            action: &[0.0],
            next_observation: &[0.0],
            reward: None,
            terminal: false,
            timeout: true,
        })
        .unwrap();
        b.end_episode();
    }
    let ds = b.finish("reward-free", serde_json::Value::Null).unwrap();
    let pair = PreferencePair {
        first: Segment::new(0, 0, 1).into(),
        second: Segment::new(1, 0, 1).into(),
    };
    let e = ScriptedTeacher::default()
        .answer(&ds, &pair, &mut StdRng::seed_from_u64(0))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("reward-free") && e.contains("no reward column"),
        "{e}"
    );
}

#[test]
fn uniform_unweighted_never_repeats_and_exhausts_the_pool() {
    let ds = dataset(5, 3);
    let pool = whole_episodes(&ds);
    let mut strategy = UniformStrategy::unweighted();
    let mut rng = StdRng::seed_from_u64(9);
    let labels = PreferenceSet::new();
    let mut asked: Vec<PreferencePair> = Vec::new();
    for _ in 0..10 {
        let ctx = QueryContext {
            dataset: &ds,
            pool: &pool,
            labels: &labels,
            asked: &asked,
            model: None,
        };
        let pair = strategy
            .select(&ctx, &mut rng)
            .unwrap()
            .expect("10 pairs exist");
        assert_ne!(pair.first.segment, pair.second.segment);
        assert!(pair.first.weights.is_none() && pair.second.weights.is_none());
        assert!(!crate::already_asked(&asked, &pair));
        asked.push(pair);
    }
    let ctx = QueryContext {
        dataset: &ds,
        pool: &pool,
        labels: &labels,
        asked: &asked,
        model: None,
    };
    assert_eq!(
        strategy.select(&ctx, &mut rng).unwrap(),
        None,
        "all 5·4/2 pairs asked"
    );
    let one = [pool[0]];
    let ctx = QueryContext {
        dataset: &ds,
        pool: &one,
        labels: &labels,
        asked: &[],
        model: None,
    };
    assert!(strategy
        .select(&ctx, &mut rng)
        .unwrap_err()
        .to_string()
        .contains("at least 2"));
}

#[test]
fn weighted_items_carry_one_weight_per_step_from_their_scheme() {
    let ds = dataset(4, 6);
    let pool = whole_episodes(&ds);
    let labels = PreferenceSet::new();
    for scheme in [
        WeightScheme::ClippedGaussian,
        WeightScheme::Rademacher,
        WeightScheme::Uniform,
    ] {
        let mut s = UniformStrategy::weighted(scheme);
        let ctx = QueryContext {
            dataset: &ds,
            pool: &pool,
            labels: &labels,
            asked: &[],
            model: None,
        };
        let pair = s
            .select(&ctx, &mut StdRng::seed_from_u64(1))
            .unwrap()
            .unwrap();
        let w = pair.first.weights.unwrap();
        assert_eq!(w.len(), 6);
        assert!(w.iter().all(|x| (-1.0..=1.0).contains(x)));
        assert!(s.name().contains(scheme.name()));
    }
    assert_eq!(
        UniformStrategy::weighted(WeightScheme::Ones).name(),
        "uniform"
    );
}

#[test]
fn query_loop_records_provenance_retrains_and_stops_when_exhausted() {
    let ds = dataset(4, 3);
    let pool = whole_episodes(&ds);
    let mut model = LinearRewardModel::new(LinearRewardConfig::default(), 1, 1).unwrap();
    let mut labels = PreferenceSet::new();
    let mut seen = Vec::new();
    let summary = run_query_loop(
        &ds,
        &pool,
        &mut UniformStrategy::unweighted(),
        &mut ScriptedTeacher::default(),
        &mut model,
        &mut labels,
        &QueryLoopConfig {
            budget: 10,
            seed: 5,
            retrain: crate::RetrainSchedule::ModelDefault,
            ..QueryLoopConfig::default()
        },
        |round, model| {
            seen.push((round.round, round.fit.clone(), model.theta()[0]));
            Ok(())
        },
    )
    .unwrap();
    // 4 episodes give 6 distinct pairs; the budget of 10 cannot be spent.
    assert_eq!(
        (summary.asked, summary.labelled, summary.exhausted),
        (6, 6, true)
    );
    assert_eq!(labels.len(), 6);
    for (i, r) in labels.records().iter().enumerate() {
        assert_eq!((r.round, r.seed, r.segment_length), (i, 5, 3));
        assert_eq!(
            (r.teacher.as_str(), r.strategy.as_str()),
            ("scripted", "uniform")
        );
        assert_eq!(r.dataset_hash, ds.hash());
    }
    labels.validate_for(&ds).unwrap();
    assert!(seen.iter().all(|(_, fit, _)| fit.is_some()));
    // Unweighted returns are (e + 1)·0 = 0 for every episode: all ties, θ stays 0.
    assert!(labels
        .records()
        .iter()
        .all(|r| r.label == PreferenceLabel::Tie));
    assert!(model.theta()[0].abs() < 1e-9);
    // The same seed gives the same labels.
    let mut again = PreferenceSet::new();
    let mut m2 = LinearRewardModel::new(LinearRewardConfig::default(), 1, 1).unwrap();
    run_query_loop(
        &ds,
        &pool,
        &mut UniformStrategy::unweighted(),
        &mut ScriptedTeacher::default(),
        &mut m2,
        &mut again,
        &QueryLoopConfig {
            budget: 10,
            seed: 5,
            retrain: crate::RetrainSchedule::ModelDefault,
            ..QueryLoopConfig::default()
        },
        |_, _| Ok(()),
    )
    .unwrap();
    assert_eq!(again, labels);
}

#[test]
fn weighted_queries_teach_the_model_the_sign_of_the_reward() {
    // Reward = observation: θ* = 1. Weighted queries reveal it; the model must learn θ > 0.
    let ds = dataset(6, 4);
    let pool = whole_episodes(&ds);
    let mut model = LinearRewardModel::new(LinearRewardConfig::default(), 1, 1).unwrap();
    let mut labels = PreferenceSet::new();
    run_query_loop(
        &ds,
        &pool,
        &mut UniformStrategy::weighted(WeightScheme::ClippedGaussian),
        &mut ScriptedTeacher::default(),
        &mut model,
        &mut labels,
        &QueryLoopConfig {
            budget: 20,
            seed: 3,
            retrain: crate::RetrainSchedule::ModelDefault,
            ..QueryLoopConfig::default()
        },
        |_, _| Ok(()),
    )
    .unwrap();
    assert_eq!(labels.len(), 20);
    assert!(model.theta()[0] > 0.5, "θ̂ = {}", model.theta()[0]);
    let batch = datasets::SegmentBatch::gather(&ds, &[pool[5].into()]).unwrap();
    let r = model.step_rewards(&batch).unwrap();
    assert!(
        r[3] > r[0],
        "learned rewards increase with the true reward: {r:?}"
    );
}

/// A linear learner that records how the loop drives its training budget.
struct Recording {
    inner: LinearRewardModel,
    steps: Vec<usize>,
    reinits: usize,
}

impl RewardModel for Recording {
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }
    fn act_dim(&self) -> usize {
        self.inner.act_dim()
    }
    fn step_rewards(&self, batch: &datasets::SegmentBatch) -> pref_model::Result<Vec<f32>> {
        self.inner.step_rewards(batch)
    }
}

impl pref_model::PreferenceLearner for Recording {
    fn fit(
        &mut self,
        dataset: &OfflineDataset,
        labels: &PreferenceSet,
    ) -> pref_model::Result<pref_model::FitReport> {
        self.inner.fit(dataset, labels)
    }
    fn set_training_steps(&mut self, steps: usize) -> bool {
        self.steps.push(steps);
        true
    }
    fn reinitialize(&mut self) -> pref_model::Result<bool> {
        self.reinits += 1;
        Ok(true)
    }
}

#[test]
fn the_retrain_schedule_scales_with_the_labels_and_cold_starts_on_request() {
    let ds = dataset(5, 3);
    let pool = whole_episodes(&ds);
    for (retrain, warm, want_steps, want_reinits) in [
        (
            crate::RetrainSchedule::PerLabel { steps_per_label: 7 },
            true,
            vec![7, 14, 21, 28],
            0,
        ),
        (crate::RetrainSchedule::ModelDefault, false, vec![], 4),
    ] {
        let mut model = Recording {
            inner: LinearRewardModel::new(LinearRewardConfig::default(), 1, 1).unwrap(),
            steps: Vec::new(),
            reinits: 0,
        };
        run_query_loop(
            &ds,
            &pool,
            &mut UniformStrategy::unweighted(),
            &mut ScriptedTeacher::default(),
            &mut model,
            &mut PreferenceSet::new(),
            &QueryLoopConfig {
                budget: 4,
                seed: 2,
                retrain,
                warm_start: warm,
            },
            |_, _| Ok(()),
        )
        .unwrap();
        assert_eq!(model.steps, want_steps);
        assert_eq!(model.reinits, want_reinits);
    }
    assert_eq!(crate::RetrainSchedule::PAPER.steps(3), Some(30_000));
    assert_eq!(
        QueryLoopConfig::default().retrain,
        crate::RetrainSchedule::REDUCED
    );
}
