//! The label journal survives a kill between queries: nothing answered is lost, and the
//! session resumes without asking a pair twice.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use rand::rngs::StdRng;

use datasets::{DatasetBuilder, LabelJournal, OfflineDataset, PreferencePair, Segment};
use pref_model::{LinearRewardConfig, LinearRewardModel};

use crate::{
    run_query_loop_journaled, Answer, QueryLoopConfig, ScriptedTeacher, Teacher, UniformStrategy,
    WeightScheme,
};

const CHILD_ENV: &str = "PBRL_JOURNAL_CHILD";

fn dataset() -> OfflineDataset {
    let mut b = DatasetBuilder::new(1, 1, true);
    for e in 0..30 {
        for t in 0..4 {
            let x = ((e * 7 + t * 3) % 11) as f32 - 5.0;
            b.push(datasets::Transition {
                observation: &[x],
                action: &[0.0],
                next_observation: &[x],
                reward: Some(x),
                terminal: false,
                timeout: t == 3,
            })
            .unwrap();
        }
        b.end_episode();
    }
    b.finish("journal-test", serde_json::Value::Null).unwrap()
}

/// A person who takes a while to answer.
struct Slow(ScriptedTeacher);

impl Teacher for Slow {
    fn name(&self) -> String {
        "slow-scripted".into()
    }
    fn answer(
        &mut self,
        d: &OfflineDataset,
        p: &PreferencePair,
        r: &mut StdRng,
    ) -> crate::Result<Answer> {
        std::thread::sleep(Duration::from_millis(30));
        self.0.answer(d, p, r)
    }
}

fn label(path: &Path, budget: usize) -> usize {
    let ds = dataset();
    let pool: Vec<Segment> = (0..30).map(|e| Segment::new(e, 0, 4)).collect();
    let (mut journal, mut labels) = LabelJournal::open(path, &ds).unwrap();
    let mut model = LinearRewardModel::new(LinearRewardConfig::default(), 1, 1).unwrap();
    run_query_loop_journaled(
        &ds,
        &pool,
        &mut UniformStrategy::weighted(WeightScheme::ClippedGaussian),
        &mut Slow(ScriptedTeacher::default()),
        &mut model,
        &mut labels,
        Some(&mut journal),
        &QueryLoopConfig {
            budget,
            seed: 1,
            retrain: crate::RetrainSchedule::ModelDefault,
            ..QueryLoopConfig::default()
        },
        |_, _| Ok(()),
    )
    .unwrap();
    labels.len()
}

/// Run only as the child of the test below.
#[test]
#[ignore = "child process of journal_survives_a_kill_between_queries"]
fn journal_child_labeller() {
    if let Ok(path) = std::env::var(CHILD_ENV) {
        label(Path::new(&path), 10_000);
    }
}

fn lines(path: &Path) -> usize {
    std::fs::read_to_string(path)
        .map(|s| s.matches('\n').count())
        .unwrap_or(0)
}

#[test]
fn journal_survives_a_kill_between_queries() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("labels.jsonl");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "tests_journal::journal_child_labeller",
            "--ignored",
            "--nocapture",
        ])
        .env(CHILD_ENV, &path)
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    while lines(&path) < 1 + 6 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let written = lines(&path) - 1;
    assert!(
        written >= 6,
        "the child answered {written} queries before the kill"
    );
    // Everything the child answered is there and valid.
    let ds = dataset();
    let (_, labels) = LabelJournal::open(&path, &ds).unwrap();
    assert_eq!(labels.len(), written);
    for (i, r) in labels.records().iter().enumerate() {
        assert_eq!(r.round, i);
    }
    // Resume to 20 labels in all: nothing lost, nothing asked twice.
    assert_eq!(label(&path, 20), 20);
    let (_, labels) = LabelJournal::open(&path, &ds).unwrap();
    assert_eq!(labels.len(), 20);
    let pairs: Vec<PreferencePair> = labels.records().iter().map(|r| r.pair()).collect();
    for (k, p) in pairs.iter().enumerate() {
        assert!(
            !crate::already_asked(&pairs[..k], p),
            "pair {k} asked twice"
        );
    }
    // A torn last line (a kill in the middle of a write) is dropped, the rest kept.
    let mut text = std::fs::read_to_string(&path).unwrap();
    text.push_str("{\"first\": {\"episode\": 1");
    std::fs::write(&path, text).unwrap();
    let (_, labels) = LabelJournal::open(&path, &ds).unwrap();
    assert_eq!(labels.len(), 20);
    // A journal for another dataset is refused.
    let other = {
        let mut b = DatasetBuilder::new(1, 1, true);
        b.push(datasets::Transition {
            observation: &[1.0],
            action: &[0.0],
            next_observation: &[1.0],
            reward: Some(1.0),
            terminal: false,
            timeout: true,
        })
        .unwrap();
        b.finish("other", serde_json::Value::Null).unwrap()
    };
    let e = LabelJournal::open(&path, &other).unwrap_err().to_string();
    assert!(
        e.contains("labels.jsonl") && e.contains("journal is for dataset"),
        "{e}"
    );
}

#[test]
fn a_resumed_session_fits_the_model_to_the_labels_it_already_has() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("labels.journal");
    assert_eq!(label(&path, 6), 6);
    // Resume with the budget already spent: no query is asked, yet the model is trained.
    let ds = dataset();
    let pool: Vec<Segment> = (0..30).map(|e| Segment::new(e, 0, 4)).collect();
    let (mut journal, mut labels) = LabelJournal::open(&path, &ds).unwrap();
    let mut model = LinearRewardModel::new(LinearRewardConfig::default(), 1, 1).unwrap();
    let summary = run_query_loop_journaled(
        &ds,
        &pool,
        &mut UniformStrategy::unweighted(),
        &mut ScriptedTeacher::default(),
        &mut model,
        &mut labels,
        Some(&mut journal),
        &QueryLoopConfig {
            budget: 6,
            ..QueryLoopConfig::default()
        },
        |_, _| Ok(()),
    )
    .unwrap();
    assert_eq!((summary.asked, labels.len()), (0, 6));
    // The reward is the observation: a fitted θ is positive, the untrained one is 0.
    assert!(model.theta()[0] > 0.0, "θ = {}", model.theta()[0]);
}
