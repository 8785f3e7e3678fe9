//! The Meta-World bridge against the real simulator. Needs the pinned venv: `.ci/run` creates
//! it and sets `PBRL_SIM_PYTHON` and `PBRL_REQUIRE_SIM=1`; elsewhere the tests run when
//! `PBRL_SIM_PYTHON` is set and say they were skipped otherwise.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use envs::sim::MetaWorldEnv;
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
    env: &mut MetaWorldEnv,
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
    let mut env = MetaWorldEnv::new("push-v3", 0, &py).unwrap();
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
    let err = MetaWorldEnv::new("no-such-task-v3", 0, &py)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("no-such-task-v3"), "{err}");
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
