//! `pbrl table 2` end to end on AntMaze files a test writes: short episodes recorded in
//! gymnasium-robotics' AntMaze through h5py (D4RL's layout) and through Minari's own
//! DataCollector, read, labelled, trained on and evaluated in the matching environment.
#![allow(clippy::unwrap_used)] // test helpers may panic: a panic is a test failure

use std::path::{Path, PathBuf};
use std::process::Command;

use envs::Env;
use oprl_baselines::{AntMazeLayout, ANTMAZE_DATASETS};

/// The simulator venv with h5py and Minari, or `None` (skipped) where CI does not demand it.
fn python() -> Option<PathBuf> {
    let python = PathBuf::from(std::env::var_os("PBRL_SIM_PYTHON").or_else(|| {
        assert!(
            std::env::var_os("PBRL_REQUIRE_SIM").is_none(),
            "PBRL_REQUIRE_SIM is set without PBRL_SIM_PYTHON"
        );
        None
    })?);
    let ok = Command::new(&python)
        .args(["-c", "import minari, h5py, gymnasium_robotics"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os("PBRL_REQUIRE_SIM").is_none(),
            "PBRL_REQUIRE_SIM is set but {python:?} lacks minari, h5py or gymnasium_robotics"
        );
        return None;
    }
    Some(python)
}

fn table2(data_dir: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pbrl"))
        .args([
            "table",
            "2",
            "--scale",
            "tiny",
            "--seeds",
            "1",
            "--eval-episodes",
            "2",
        ])
        .arg("--data-dir")
        .arg(data_dir)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn table_2_runs_on_d4rl_and_minari_antmaze_files() {
    let Some(python) = python() else {
        eprintln!("skipped: no simulator venv with minari and h5py");
        return;
    };
    let umaze = ANTMAZE_DATASETS[0];
    let tmp = tempfile::tempdir().unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/antmaze_record.py");
    let o = Command::new(&python)
        .arg(&script)
        .arg(tmp.path())
        .arg(umaze.gym_maze_map().to_string())
        .arg(serde_json::to_string(&umaze.d4rl_origin()).unwrap())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let minari_root = tmp.path().join("minari");

    // Both layouts are found where the help says, and read with their widths.
    let d4rl = umaze.find(tmp.path()).unwrap();
    assert_eq!(d4rl.layout, AntMazeLayout::D4rl);
    let minari = umaze.find(&minari_root).unwrap();
    assert!(matches!(minari.layout, AntMazeLayout::Minari { .. }));
    let (d, m) = (d4rl.read().unwrap(), minari.read().unwrap());
    assert_eq!((d.columns().obs_dim, m.columns().obs_dim), (29, 31));

    // One frame: the D4RL-layout environment starts the ant at D4RL's origin (the reset
    // cell's centre, within gymnasium-robotics' ±1 m reset noise), as D4RL's own data does.
    let mut env = d4rl.env(&python).unwrap();
    assert_eq!(env.observation_space().dim(), 29);
    for seed in 0..3 {
        let obs = env.reset(seed).unwrap();
        assert_eq!(obs.len(), 29);
        assert!(
            obs[0].abs() <= 1.01 && obs[1].abs() <= 1.01,
            "{:?}",
            &obs[..2]
        );
    }
    let first = &d.columns().observations[..2];
    assert!(
        first[0].abs() <= 1.01 && first[1].abs() <= 1.01,
        "{first:?}"
    );
    // The Minari dataset's own environment, as it recorded it (60-step episodes).
    let mut env = minari.env(&python).unwrap();
    assert_eq!(
        (env.observation_space().dim(), env.max_episode_steps()),
        (31, 60)
    );
    assert_eq!(env.reset(0).unwrap().len(), 31);

    for (dir, name) in [(tmp.path().to_path_buf(), "d4rl"), (minari_root, "minari")] {
        let out = tmp.path().join(format!("table-{name}"));
        let o = table2(&dir, &out);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{name}: {stderr}");
        // The five datasets that are not there are named, with where they were looked for.
        assert!(
            stderr.contains("antmaze-large-diverse-v2: not found (looked for"),
            "{stderr}"
        );
        let table = std::fs::read_to_string(out.join("table.md")).unwrap();
        assert!(table.contains("| antmaze-umaze-v2 |"), "{table}");
        // The paper's Table 2 beside ours (True Reward on umaze: 87.5 ± 4.3).
        assert!(table.contains("(87.5 ± 4.3)"), "{table}");
        for method in [
            "oprl",
            "pt",
            "pt-pds",
            "opride",
            "opride-centred-bernoulli",
            "true-reward",
        ] {
            let cell = out.join(format!("cells/{method}__antmaze-umaze-v2__s0/result.json"));
            let r: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(&cell).unwrap()).unwrap();
            let score = r["score"].as_f64().unwrap();
            assert!((0.0..=100.0).contains(&score), "{name} {method}: {score}");
            assert_eq!(r["spec"]["task"], "antmaze-umaze-v2");
        }
    }
}

#[test]
fn table_2_without_files_says_what_it_needs() {
    let o = Command::new(env!("CARGO_BIN_EXE_pbrl"))
        .args(["table", "2", "--scale", "tiny"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--data-dir DIR"));
    let empty = tempfile::tempdir().unwrap();
    let out = empty.path().join("out");
    let o = table2(empty.path(), &out);
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("none of Table 2's six AntMaze datasets is there"),
        "{stderr}"
    );
    let missing = empty.path().join("nowhere");
    let o = table2(&missing, &out);
    assert!(String::from_utf8_lossy(&o.stderr).contains("nowhere"));
}
