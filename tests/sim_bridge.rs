//! The Meta-World bridge against the real simulator. Needs the pinned venv: `.ci/run` creates
//! it and sets `PBRL_SIM_PYTHON` and `PBRL_REQUIRE_SIM=1`; elsewhere the tests run when
//! `PBRL_SIM_PYTHON` is set and say they were skipped otherwise.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use envs::sim::{SimEnv, SimTask};
use envs::Env;

fn python() -> Option<PathBuf> {
    match std::env::var_os("PBRL_SIM_PYTHON") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            assert!(
                std::env::var_os("PBRL_REQUIRE_SIM").is_none(),
                "PBRL_REQUIRE_SIM is set but PBRL_SIM_PYTHON is not"
            );
            eprintln!("skipped: set PBRL_SIM_PYTHON to a python with crates/envs/python/requirements.txt (or run `pbrl sim setup`)");
            None
        }
    }
}

/// Runs the scripted expert for one episode; returns (success at any step, steps).
fn expert_episode(
    env: &mut SimEnv,
    seed: u64,
    kill_at: Option<usize>,
) -> envs::Result<(bool, usize)> {
    let mut obs = env.reset(seed)?;
    let mut success = false;
    for t in 0..env.max_episode_steps() {
        if Some(t) == kill_at {
            let pid = env.pid().unwrap();
            std::process::Command::new("kill")
                .arg("-9")
                .arg(pid.to_string())
                .status()
                .unwrap();
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        let a = env.expert_action(&obs)?;
        let s = env.step(&a)?;
        success |= s.success;
        obs = s.observation;
        if success || s.terminated || s.truncated {
            return Ok((success, t + 1));
        }
    }
    Ok((success, env.max_episode_steps()))
}

#[test]
fn a_scripted_push_episode_succeeds_and_a_killed_simulator_is_restarted() {
    let Some(py) = python() else { return };
    let mut env = SimEnv::metaworld("push-v3", 0, &py).unwrap();
    assert_eq!(env.spec().obs_dim, 39);
    assert_eq!(env.spec().act_dim, 4);
    assert_eq!(env.max_episode_steps(), 500);
    let (ok, steps) = expert_episode(&mut env, 0, None).unwrap();
    assert!(ok, "the scripted expert did not succeed in {steps} steps");
    // Kill the server mid-episode: the step fails with a retryable error, and the retried
    // episode runs on a fresh server to the same outcome.
    let err = expert_episode(&mut env, 1, Some(20)).unwrap_err();
    assert!(
        matches!(
            err,
            envs::Error::Simulator {
                retryable: true,
                ..
            }
        ),
        "{err}"
    );
    let (ok, _) = expert_episode(&mut env, 1, None).unwrap();
    assert!(ok);
    assert_eq!(env.restarts, 1);
    // A bad request is an error that names it, not a crash.
    let err = SimEnv::metaworld("no-such-task-v3", 0, &py)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("no-such-task-v3"), "{err}");
}

/// Every task the paper's tables name has a scripted expert that answers over the bridge
/// and acts in its environment (door-close-v3's policy once failed here: it changes its
/// observation in place, and the request's buffer was read-only).
#[test]
fn every_table_task_has_a_working_scripted_expert() {
    let Some(py) = python() else { return };
    let tasks = &oprl_baselines::TABLE_3_TASKS;
    let half = tasks.len().div_ceil(2);
    let failures: Vec<String> = std::thread::scope(|scope| {
        let workers: Vec<_> = tasks
            .chunks(half)
            .map(|chunk| {
                let py = &py;
                scope.spawn(move || {
                    let mut failures = Vec::new();
                    for &task in chunk {
                        if let Err(e) = expert_steps(task, py, 3) {
                            failures.push(format!("{task}: {e}"));
                        }
                    }
                    failures
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().unwrap())
            .collect()
    });
    assert!(failures.is_empty(), "{failures:#?}");
}

/// A few steps of `task`'s scripted expert from a reset: each action of the task's width and
/// finite, each step taken.
fn expert_steps(task: &str, py: &std::path::Path, steps: usize) -> Result<(), String> {
    let mut env = SimEnv::metaworld(task, 0, py).map_err(|e| e.to_string())?;
    let act_dim = env.spec().act_dim;
    let mut obs = env.reset(0).map_err(|e| e.to_string())?;
    for t in 0..steps {
        let a = env
            .expert_action(&obs)
            .map_err(|e| format!("step {t}: {e}"))?;
        if a.len() != act_dim || !a.iter().all(|x| x.is_finite()) {
            return Err(format!(
                "step {t}: action {a:?}, expected {act_dim} finite values"
            ));
        }
        obs = env
            .step(&a)
            .map_err(|e| format!("step {t}: {e}"))?
            .observation;
    }
    Ok(())
}

#[test]
fn generated_metaworld_data_is_seeded_and_reads_back_identically() {
    let Some(py) = python() else { return };
    let cfg = envs::sim::MetaWorldDatagenConfig {
        task: "push-v3".into(),
        episodes: 2,
        seed: 3,
        workers: 2,
        ..Default::default()
    };
    let a = envs::sim::generate_metaworld_dataset(&cfg, &py, &|_, _| {}).unwrap();
    assert_eq!(a.dataset.num_episodes(), 2);
    assert_eq!(a.dataset.len(), 1000);
    assert_eq!(a.dataset.obs_dim(), 39);
    let b = envs::sim::generate_metaworld_dataset(
        &envs::sim::MetaWorldDatagenConfig { workers: 1, ..cfg },
        &py,
        &|_, _| {},
    )
    .unwrap();
    assert_eq!(
        a.dataset.hash(),
        b.dataset.hash(),
        "same seed, same data, whatever the workers"
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("push.hdf5");
    datasets::write_d4rl_hdf5(&a.dataset, &path).unwrap();
    let back = datasets::read_d4rl_hdf5(&path).unwrap();
    assert_eq!(back.columns(), a.dataset.columns());
}

#[test]
fn batched_stepping_matches_one_environment_per_call() {
    let Some(py) = python() else { return };
    let (n, steps) = (3usize, 40usize);
    let mut batched = SimEnv::new(SimTask::metaworld("push-v3", 0), n, &py).unwrap();
    let ad = batched.spec().act_dim;
    let seeds: Vec<u64> = (0..n as u64).map(|i| 10 + i).collect();
    let mut obs = batched.reset_all(&seeds).unwrap();
    let action = |t: usize, i: usize| -> Vec<f32> {
        (0..ad)
            .map(|k| (((t * 7 + i * 3 + k) % 11) as f32 / 5.0) - 1.0)
            .collect()
    };
    let mut trace = vec![Vec::new(); n];
    for t in 0..steps {
        let actions: Vec<f32> = (0..n).flat_map(|i| action(t, i)).collect();
        for (i, s) in batched.step_all(&actions).unwrap().into_iter().enumerate() {
            trace[i].push(s.reward);
        }
    }
    obs.truncate(batched.spec().obs_dim);
    // The Env interface refuses a multi-environment server rather than step one copy.
    assert!(batched.reset(0).is_err());
    for i in 0..n {
        let mut single = SimEnv::metaworld("push-v3", 0, &py).unwrap();
        let o = single.reset(seeds[i]).unwrap();
        if i == 0 {
            assert_eq!(o, obs, "same seed, same first observation");
        }
        let rewards: Vec<f32> = (0..steps)
            .map(|t| single.step(&action(t, i)).unwrap().reward)
            .collect();
        assert_eq!(rewards, trace[i], "copy {i} steps like a lone environment");
    }
}

#[test]
fn gymnasium_robotics_mazes_run_through_the_bridge() {
    let Some(py) = python() else { return };
    for (id, act_dim) in [("PointMaze_UMaze-v3", 2usize), ("AntMaze_UMaze-v4", 8)] {
        let mut env = SimEnv::new(SimTask::gymnasium(id), 2, &py).unwrap();
        let spec = env.spec().clone();
        assert_eq!(spec.act_dim, act_dim, "{id}");
        assert_eq!(
            spec.obs_keys,
            ["achieved_goal", "observation", "desired_goal"],
            "{id}"
        );
        let obs = env.reset_all(&[0, 1]).unwrap();
        assert_eq!(obs.len(), 2 * spec.obs_dim);
        let steps = env.step_all(&vec![0.1; 2 * act_dim]).unwrap();
        assert_eq!(steps.len(), 2);
        assert!(steps
            .iter()
            .all(|s| s.observation.len() == spec.obs_dim
                && s.observation.iter().all(|x| x.is_finite())));
        // No scripted expert outside Meta-World: a clear error, and the server lives on.
        let err = env.expert_action(&obs).unwrap_err().to_string();
        assert!(err.contains("no scripted expert"), "{err}");
        assert_eq!(env.step_all(&vec![0.0; 2 * act_dim]).unwrap().len(), 2);
    }
}

#[test]
fn rendering_gives_frames_of_the_requested_size() {
    let Some(py) = python() else { return };
    for task in [
        SimTask::gymnasium("PointMaze_UMaze-v3"),
        SimTask::metaworld("push-v3", 0),
    ] {
        let mut env = SimEnv::new_rendering(task.clone(), 1, (64, 48), &py).unwrap();
        env.reset(0).unwrap();
        let frame = env.render(0).unwrap();
        assert_eq!((frame.width, frame.height), (64, 48), "{task:?}");
        assert_eq!(frame.rgb.len(), 64 * 48 * 3);
        // A picture, not a blank buffer.
        let (lo, hi) = frame
            .rgb
            .iter()
            .fold((255u8, 0u8), |(lo, hi), &p| (lo.min(p), hi.max(p)));
        assert!(hi > lo + 30, "{task:?}: pixel range {lo}..{hi}");
        assert!(frame.to_ppm().starts_with(b"P6\n64 48\n255\n"));
        assert!(env.render(1).is_err(), "only one copy");
    }
    // Without a render size the server says how to get one, and lives on.
    let mut env = SimEnv::new(SimTask::gymnasium("PointMaze_UMaze-v3"), 1, &py).unwrap();
    env.reset(0).unwrap();
    let err = env.render(0).unwrap_err().to_string();
    assert!(err.contains("render size"), "{err}");
    env.step(&[0.0, 0.0]).unwrap();
}
