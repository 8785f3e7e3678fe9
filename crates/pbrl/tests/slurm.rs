//! `--executor slurm` against a real Slurm: the single-node cluster `.ci/slurm-up` starts.
//! Skipped where no cluster answers, unless `PBRL_REQUIRE_SLURM` is set (CI sets it).
#![allow(clippy::unwrap_used)] // test helpers may panic: a panic is a test failure

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

fn pbrl(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_pbrl"))
        .args(args)
        .output()
        .expect("the binary runs");
    assert!(
        o.status.success(),
        "pbrl {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

fn slurm_answers() -> bool {
    Command::new("sinfo")
        .args(["-h", "-o", "%T"])
        .output()
        .is_ok_and(|o| o.status.success() && !o.stdout.is_empty())
}

fn run(cmd: &str, args: &[&str]) {
    let o = Command::new(cmd).args(args).output().unwrap();
    assert!(
        o.status.success(),
        "{cmd} {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Waits until Slurm no longer lists any task of `job`.
fn wait_for(job: &str) {
    let start = Instant::now();
    loop {
        let o = Command::new("squeue")
            .args(["-h", "-r", "-j", job, "-o", "%i %T"])
            .output()
            .unwrap();
        let listed = String::from_utf8_lossy(&o.stdout);
        if !o.status.success() || listed.trim().is_empty() {
            return;
        }
        assert!(
            start.elapsed() < Duration::from_secs(600),
            "job {job} still queued after 10 minutes:\n{listed}"
        );
        std::thread::sleep(Duration::from_millis(500));
    }
}

fn job_id(stdout: &str, after: &str) -> String {
    let rest = &stdout[stdout
        .find(after)
        .unwrap_or_else(|| panic!("`{after}` in {stdout}"))
        + after.len()..];
    rest.chars().take_while(char::is_ascii_digit).collect()
}

/// Score, curve and reward diagnostics of every cell (what a table is made of; timings differ).
fn outcomes(dir: &Path) -> Vec<(String, serde_json::Value)> {
    let mut v: Vec<_> = std::fs::read_dir(dir.join("cells"))
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            let r: serde_json::Value =
                serde_json::from_slice(&std::fs::read(e.path().join("result.json")).unwrap())
                    .unwrap();
            let mut reward = r["reward"].clone();
            if let Some(o) = reward.as_object_mut() {
                o.retain(|k, _| !k.contains("seconds"));
            }
            (
                e.file_name().to_string_lossy().into_owned(),
                serde_json::json!([r["score"], r["curve"], reward]),
            )
        })
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn a_slurm_sweep_survives_a_cancelled_task_and_equals_the_local_sweep() {
    if !slurm_answers() {
        assert!(
            std::env::var_os("PBRL_REQUIRE_SLURM").is_none(),
            "PBRL_REQUIRE_SLURM is set but no Slurm cluster answers `sinfo` (run .ci/slurm-up)"
        );
        eprintln!("skipped: no Slurm cluster (start one with .ci/slurm-up)");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let (on_slurm, local) = (tmp.path().join("slurm"), tmp.path().join("local"));
    let extra = tmp.path().join("extra.sbatch");
    // Held at submission, so a task can be cancelled before any runs.
    std::fs::write(&extra, "#SBATCH --hold\n").unwrap();
    let sweep = [
        "ablate",
        "--scale",
        "tiny",
        "--tasks",
        "maze-umaze",
        "--seeds",
        "2",
        "--methods",
        "pt,true-reward",
    ];
    let with = |extra_args: &[&str]| -> Vec<String> {
        sweep
            .iter()
            .chain(extra_args)
            .map(|s| s.to_string())
            .collect()
    };
    let args = with(&[
        "--out",
        on_slurm.to_str().unwrap(),
        "--executor",
        "slurm",
        "--slurm-extra",
        extra.to_str().unwrap(),
    ]);
    let out = pbrl(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(out.contains("4 of 4 cells as array tasks 0-3"), "{out}");
    let job = job_id(&out, "submitted job ");
    let script = std::fs::read_to_string(on_slurm.join("slurm/array-0.sbatch")).unwrap();
    assert!(
        script.contains("#SBATCH --array=0-3") && script.contains("#SBATCH --hold"),
        "{script}"
    );

    // Task 1 (pt, seed 1) is cancelled; the others run.
    run("scancel", &[&format!("{job}_1")]);
    run("scontrol", &["release", &job]);
    wait_for(&job);
    let status = pbrl(&["sweep", "status", on_slurm.to_str().unwrap()]);
    assert!(
        status.contains("4 cells: 3 finished, 0 running, 0 queued, 0 failed, 1 missing"),
        "{status}"
    );
    assert!(status.contains("pt__maze-umaze__s1"), "{status}");
    // Submitting the same sweep again asks only for what is missing.
    let resubmitted = pbrl(&["sweep", "resubmit", on_slurm.to_str().unwrap()]);
    assert!(
        resubmitted.contains("resubmitted 1 cells") && resubmitted.contains("(array tasks 1)"),
        "{resubmitted}"
    );
    let second = job_id(&resubmitted, "as job ");
    let script = std::fs::read_to_string(on_slurm.join("slurm/array-1.sbatch")).unwrap();
    assert!(
        script.contains("#SBATCH --hold"),
        "the options are kept: {script}"
    );
    run("scontrol", &["release", &second]);
    wait_for(&second);
    let status = pbrl(&["sweep", "status", on_slurm.to_str().unwrap()]);
    assert!(status.contains("4 cells: 4 finished"), "{status}");
    let again = pbrl(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(again.contains("nothing to submit"), "{again}");

    // The same sweep computed here: the same cells, the same numbers.
    let local_args = with(&["--out", local.to_str().unwrap()]);
    pbrl(&local_args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(outcomes(&on_slurm), outcomes(&local));
    let report = |d: &Path| -> Vec<String> {
        pbrl(&["report", "--dir", d.to_str().unwrap()])
            .lines()
            // The score table (the aggregate table after it holds wall times).
            .take_while(|l| !l.starts_with("| method | IQM"))
            // Its last column is the wall time per cell.
            .map(|l| l.rsplit_once(" | ").map_or(l, |(a, _)| a).to_string())
            .collect()
    };
    assert_eq!(report(&on_slurm), report(&local));
}
