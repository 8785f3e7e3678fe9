//! The methods and the runner: configs, one tiny cell end to end on the point maze, and a
//! sweep that resumes after its process is killed.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use oprl_baselines::workers::OnFailure;
use oprl_baselines::{
    load_cell, run_cell, run_sweep, summarize, CellSpec, MethodConfig, RewardSpec, Scale,
    SweepSpec, Task,
};

#[test]
fn built_in_methods_match_their_snapshot() {
    let methods = MethodConfig::built_in().unwrap();
    insta::assert_json_snapshot!("built_in_methods", methods);
}

#[test]
fn unknown_task_and_scale_names_list_the_valid_ones() {
    let err = Task::parse("push-v2").unwrap_err().to_string();
    assert!(err.contains("maze-umaze, maze-medium, maze-large"), "{err}");
    assert!(
        err.contains("push-v3") && err.contains("window-open-v3"),
        "{err}"
    );
    // Tasks are written by name, and earlier results' tagged form still reads.
    let t = Task::parse("coffee-push-v3").unwrap();
    assert_eq!(serde_json::to_string(&t).unwrap(), "\"coffee-push-v3\"");
    let old: Task = serde_json::from_str(r#"{"kind": "maze", "layout": "umaze"}"#).unwrap();
    assert_eq!(old, Task::parse("maze-umaze").unwrap());
    let err = "huge".parse::<Scale>().unwrap_err().to_string();
    assert!(err.contains("cpu, cpu-v1, paper, tiny"), "{err}");
}

#[test]
fn a_tiny_cell_runs_end_to_end_and_writes_its_run_directory() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["opride", "oprl", "true-reward"] {
        let spec = CellSpec {
            method: MethodConfig::resolve(name).unwrap(),
            task: Task::parse("maze-umaze").unwrap(),
            seed: 3,
            scale: Scale::Tiny,
            overrides: Default::default(),
        };
        let t = Instant::now();
        let run_dir = dir.path().join(spec.id());
        let r = run_cell(&spec, Some(&run_dir)).unwrap();
        assert!(t.elapsed() < Duration::from_secs(60));
        assert!((0.0..=100.0).contains(&r.score));
        assert_eq!(r.curve.len(), 3, "evaluations at 100, 200, 300 steps");
        assert!(run_dir.join("config.json").exists() && run_dir.join("result.json").exists());
        match spec.method.reward {
            RewardSpec::TrueReward => assert!(r.reward.is_none()),
            RewardSpec::Learned { budget, .. } => {
                let d = r.reward.as_ref().unwrap();
                assert_eq!(d.labels, budget);
                assert!(d.reward_correlation.abs() <= 1.0);
                let labels = datasets::PreferenceSet::load(run_dir.join("labels.json")).unwrap();
                assert_eq!(labels.len(), budget);
            }
        }
        // Same spec, same numbers.
        let again = run_cell(&spec, None).unwrap();
        assert_eq!((again.score, &again.curve), (r.score, &r.curve));
    }
}

fn sweep() -> SweepSpec {
    SweepSpec {
        methods: ["pt", "true-reward", "pt-pds"]
            .iter()
            .map(|m| MethodConfig::resolve(m).unwrap())
            .collect(),
        tasks: vec![Task::parse("maze-umaze").unwrap()],
        seeds: vec![0, 1],
        scale: Scale::Tiny,
        overrides: Default::default(),
    }
}

/// Run by the kill test in a child process: a sweep into `PBRL_SWEEP_DIR`.
#[test]
#[ignore = "child process of a_killed_sweep_resumes_without_recomputing_finished_cells"]
fn sweep_child() {
    let dir = std::env::var("PBRL_SWEEP_DIR").unwrap();
    run_sweep(&sweep(), Path::new(&dir), 1, OnFailure::Stop, &|_| {}).unwrap();
}

#[test]
fn a_killed_sweep_resumes_without_recomputing_finished_cells() {
    let dir = tempfile::tempdir().unwrap();
    let spec = sweep();
    let cells = spec.cells();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--ignored", "--exact", "sweep_child", "--nocapture"])
        .env("PBRL_SWEEP_DIR", dir.path())
        .spawn()
        .unwrap();
    // Kill it once at least one cell is finished but before all are.
    let start = Instant::now();
    loop {
        let finished = cells
            .iter()
            .filter(|c| load_cell(dir.path(), c).unwrap().is_some())
            .count();
        if finished >= 1 {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "child made no progress"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let before: Vec<_> = cells
        .iter()
        .filter_map(|c| load_cell(dir.path(), c).unwrap().map(|r| (c.id(), r)))
        .collect();
    assert!(!before.is_empty());
    let computed = std::sync::atomic::AtomicUsize::new(0);
    let resumed = run_sweep(&spec, dir.path(), 2, OnFailure::Stop, &|p| {
        computed.store(p.computed, std::sync::atomic::Ordering::SeqCst);
    })
    .unwrap();
    assert_eq!(resumed.len(), cells.len());
    // Finished cells were loaded, not recomputed: their results (timings included) are unchanged.
    for (id, r) in &before {
        let now = resumed.iter().find(|x| &x.spec.id() == id).unwrap();
        assert_eq!(now, r);
    }
    assert!(computed.load(std::sync::atomic::Ordering::SeqCst) <= cells.len() - before.len());
    // And the scores equal those of an uninterrupted sweep.
    let fresh_dir = tempfile::tempdir().unwrap();
    let fresh = run_sweep(&spec, fresh_dir.path(), 2, OnFailure::Stop, &|_| {}).unwrap();
    let scores = |rs: &[oprl_baselines::CellResult]| {
        summarize(rs)
            .into_iter()
            .map(|s| (s.method, s.task, s.mean, s.std))
            .collect::<Vec<_>>()
    };
    assert_eq!(scores(&resumed), scores(&fresh));
}

#[test]
fn a_failed_cell_stops_the_sweep_or_with_keep_going_the_others_still_run() {
    // An AntMaze cell without `data_dir` fails at once; the maze cell after it is sound.
    let spec = SweepSpec {
        methods: vec![MethodConfig::resolve("pt").unwrap()],
        tasks: vec![
            Task::parse("antmaze-umaze-v2").unwrap(),
            Task::parse("maze-umaze").unwrap(),
        ],
        seeds: vec![0],
        scale: Scale::Tiny,
        overrides: Default::default(),
    };
    let cells = spec.cells();
    let (broken, sound) = (&cells[0], &cells[1]);
    let dir = tempfile::tempdir().unwrap();
    let err = run_sweep(&spec, dir.path(), 1, OnFailure::Stop, &|_| {})
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("1 of 2 cells failed (1 not started after the first failure)")
            && err.contains(&format!("cell {}", broken.id()))
            && err.contains("data_dir")
            && err.contains("a re-run computes the others"),
        "{err}"
    );
    assert!(load_cell(dir.path(), sound).unwrap().is_none());
    // Keep going: the sound cell runs and is kept; the error names only the broken one.
    let err = run_sweep(&spec, dir.path(), 1, OnFailure::KeepGoing, &|_| {})
        .unwrap_err()
        .to_string();
    assert!(
        err.starts_with("1 of 2 cells failed: ") && err.contains(&broken.id()),
        "{err}"
    );
    let kept = load_cell(dir.path(), sound)
        .unwrap()
        .expect("the sound cell ran");
    assert!(load_cell(dir.path(), broken).unwrap().is_none());
    // A re-run loads the finished cell, never recomputing it (its timing is unchanged).
    let computed = std::sync::atomic::AtomicUsize::new(0);
    run_sweep(&spec, dir.path(), 1, OnFailure::KeepGoing, &|p| {
        computed.store(p.computed, std::sync::atomic::Ordering::SeqCst);
    })
    .unwrap_err();
    assert_eq!(load_cell(dir.path(), sound).unwrap(), Some(kept));
    assert_eq!(computed.into_inner(), 0);
}
