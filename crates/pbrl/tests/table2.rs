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
    let written: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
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

    for (dir, name) in [
        (tmp.path().to_path_buf(), "d4rl"),
        (minari_root.clone(), "minari"),
    ] {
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
    recorded_labels_answer_the_queries(tmp.path(), &minari_root, &written["d4rl"]["labels"]);
}

/// A recorded query: the two segments' `(episode, start)` and the label.
type Recorded = ((u64, u64), (u64, u64), &'static str);

/// The flat-order labels the script wrote, as `(first, second) -> label` over segments
/// `(episode, start)` of the D4RL file (60-step episodes; the reader drops each timeout
/// step as `d4rl.qlearning_dataset` does, so row `r` of the flat order is step `r % 60` of
/// episode `r / 60`).
fn expected_labels(written: &serde_json::Value) -> Vec<Recorded> {
    let flat: Vec<u64> = serde_json::from_value(written["flat"].clone()).unwrap();
    let col = |k: &str| -> Vec<u64> { serde_json::from_value(written[k].clone()).unwrap() };
    let (first, second, labels) = (col("first"), col("second"), col("labels"));
    let seg = |q: u64| (flat[q as usize] / 60, flat[q as usize] % 60);
    (0..11) // the 12th straddles an episode end
        .map(|i| {
            let label = if labels[i] == 0 { "first" } else { "second" };
            (seg(first[i]), seg(second[i]), label)
        })
        .collect()
}

fn recorded_labels_answer_the_queries(dir: &Path, minari_root: &Path, written: &serde_json::Value) {
    let expected = expected_labels(written);
    let check_cell = |cell: &Path, queries: usize| {
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(cell.join("result.json")).unwrap())
                .unwrap();
        let rec = &r["reward"]["recorded"];
        assert_eq!(
            (
                rec["queries"].as_u64(),
                rec["imported"].as_u64(),
                rec["pairs"].as_u64()
            ),
            (Some(12), Some(11), Some(11)),
            "{rec}"
        );
        // The scripted script labelled by the reward: the labels agree with it.
        assert_eq!(rec["reward_agreement"].as_f64(), Some(1.0), "{rec}");
        assert_eq!(r["settings"]["segment_length"], 20);
        let labels: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(cell.join("labels.json")).unwrap())
                .unwrap();
        let labels = labels["labels"].as_array().unwrap();
        assert_eq!(labels.len(), queries, "{}", cell.display());
        for l in labels {
            let seg = |k: &str| {
                (
                    l[k]["episode"].as_u64().unwrap(),
                    l[k]["start"].as_u64().unwrap(),
                )
            };
            let (a, b, label) = (seg("first"), seg("second"), l["label"].as_str().unwrap());
            let hit = expected
                .iter()
                .find(|e| (e.0, e.1) == (a, b) || (e.0, e.1) == (b, a));
            let (ea, _, el) = hit.unwrap_or_else(|| panic!("{a:?} vs {b:?} was never recorded"));
            let flip = |x: &str| if x == "first" { "second" } else { "first" };
            assert_eq!(label, if *ea == a { *el } else { flip(el) }, "{l}");
            assert!(
                l["teacher"].as_str().unwrap().starts_with("imported:"),
                "{l}"
            );
            assert_eq!(l["segment_length"], 20);
        }
    };
    // Table 2 with PT's files: every learned column chose its 10 among the 11 pairs.
    let out = dir.join("table-pt");
    let o = Command::new(env!("CARGO_BIN_EXE_pbrl"))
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
        .args(["--segment-length", "20", "--data-dir"])
        .arg(dir)
        .arg("--labels")
        .arg(format!("pt:{}", dir.join("human_label").display()))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("antmaze-umaze-diverse-v2: not found"),
        "{stderr}"
    );
    for method in ["oprl", "pt", "pt-pds", "opride", "opride-centred-bernoulli"] {
        check_cell(
            &out.join(format!("cells/{method}__antmaze-umaze-v2__s0")),
            10,
        );
    }
    // Uni-RLHF's files: the segment length comes from their names (`len_20`).
    let runs = dir.join("runs");
    let unirlhf = format!("unirlhf:{}", dir.join("unirlhf").display());
    let o = run_umaze("opride", &["--eval-episodes", "2"], dir, &unirlhf, &runs);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    check_cell(&runs.join("opride__antmaze-umaze-v2__s0"), 10);
    // A length the file names contradict, and Minari's re-collected data, are refused.
    let o = run_umaze("pt", &["--segment-length", "30"], dir, &unirlhf, &runs);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && stderr.contains("len_20"), "{stderr}");
    let pt = format!("pt:{}", dir.join("human_label").display());
    let o = run_umaze(
        "pt",
        &["--segment-length", "20"],
        minari_root,
        &pt,
        &dir.join("runs-minari"),
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && stderr.contains("Minari dataset"),
        "{stderr}"
    );
}

/// `pbrl run --method M --task antmaze-umaze-v2 --scale tiny ARGS --data-dir D --labels L --out O`.
fn run_umaze(
    method: &str,
    args: &[&str],
    data_dir: &Path,
    labels: &str,
    out: &Path,
) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pbrl"))
        .args(["run", "--method", method, "--task", "antmaze-umaze-v2"])
        .args(["--scale", "tiny"])
        .args(args)
        .arg("--data-dir")
        .arg(data_dir)
        .args(["--labels", labels])
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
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
