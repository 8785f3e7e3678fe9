//! The `pbrl` binary as a user runs it.
#![allow(clippy::unwrap_used)] // test helpers may panic: a panic is a test failure

use std::path::Path;
use std::process::Command;

fn pbrl(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pbrl"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// `pbrl run --method pt --scale tiny` with `args` after.
fn pt_tiny(args: &[&str]) -> std::process::Output {
    let mut all = vec!["run", "--method", "pt", "--scale", "tiny"];
    all.extend_from_slice(args);
    pbrl(&all)
}

/// The arguments of `pbrl ablate --scale tiny --tasks maze-umaze --seeds SEEDS --methods
/// METHODS --out OUT`.
fn ablate_tiny_args<'a>(methods: &'a str, seeds: &'a str, out: &'a str) -> Vec<&'a str> {
    let mut all = vec!["ablate", "--scale", "tiny", "--tasks", "maze-umaze"];
    all.extend_from_slice(&["--seeds", seeds, "--methods", methods, "--out", out]);
    all
}

/// That sweep run, with `args` after.
fn ablate_tiny(methods: &str, seeds: &str, out: &str, args: &[&str]) -> std::process::Output {
    let mut all = ablate_tiny_args(methods, seeds, out);
    all.extend_from_slice(args);
    pbrl(&all)
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn chain_writes_the_same_four_files_for_the_same_seed() {
    let tmp = tempfile::tempdir().unwrap();
    let small = [
        "--instances",
        "3",
        "--max-queries",
        "8",
        "--rows",
        "4",
        "--horizon",
        "6",
        "--feature-dim",
        "4",
    ];
    let run = |out: &Path, threads: &str| {
        let mut args = vec![
            "chain",
            "--out",
            out.to_str().unwrap(),
            "--threads",
            threads,
        ];
        args.extend_from_slice(&small);
        let o = pbrl(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout).unwrap()
    };
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let stdout = run(&a, "1");
    run(&b, "2");
    let (fa, fb) = (files(&a.join("fig-2d")), files(&b.join("fig-2d")));
    let names: Vec<&str> = fa.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        ["curves.csv", "plot.svg", "results.json", "table.md"]
    );
    assert_eq!(fa, fb, "same seed, same bytes, whatever the thread count");
    assert!(
        stdout.contains("| weighted (clipped_gaussian) |"),
        "{stdout}"
    );
    let json: serde_json::Value = serde_json::from_slice(&fa[2].1).unwrap();
    assert_eq!(json["panels"][0]["results"]["config"]["instances"], 3);
    let csv = String::from_utf8(fa[0].1.clone()).unwrap();
    assert_eq!(
        csv.lines().count(),
        1 + 2 * 9,
        "header + 2 arms × (0..=8 queries)"
    );
    let svg = String::from_utf8(fa[1].1.clone()).unwrap();
    assert_eq!(svg.matches("<polyline").count(), 2);
}

#[test]
fn bad_flags_and_config_files_fail_with_a_clear_message() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("chain.json");
    std::fs::write(&cfg, r#"{ "instances": 2, "max_querys": 5 }"#).unwrap();
    let o = pbrl(&[
        "chain",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        tmp.path().to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("chain.json") && err.contains("unknown field `max_querys`"),
        "{err}"
    );

    let o = pbrl(&[
        "chain",
        "--rows",
        "1",
        "--out",
        tmp.path().to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("`rows`") && err.contains("found 1"),
        "{err}"
    );

    // Two method files under one name, differing: refused (they would share cells).
    let pt = include_str!("../../oprl-baselines/methods/pt.json");
    let (a, b) = (tmp.path().join("a.json"), tmp.path().join("b.json"));
    std::fs::write(&a, pt).unwrap();
    std::fs::write(&b, pt.replace("\"budget\": 10", "\"budget\": 5")).unwrap();
    assert_ne!(
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        "the files differ"
    );
    let methods = format!("{},{}", a.display(), b.display());
    let o = ablate_tiny(&methods, "1", tmp.path().join("dup").to_str().unwrap(), &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("both named `pt`") && err.contains("rename"),
        "{err}"
    );

    let o = pbrl(&["chain", "--figure", "3"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("possible values"));
}

#[test]
fn settings_overrides_are_checked_saved_and_shown() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().to_str().unwrap();
    let file = tmp.path().join("settings.json");
    std::fs::write(&file, r#"{ "iql_step": 5 }"#).unwrap();
    let o = pt_tiny(&["--settings", file.to_str().unwrap(), "--out", out]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("settings.json") && err.contains("iql_step"),
        "{err}"
    );
    let o = pt_tiny(&["--segment-length", "1", "--out", out]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("segment_length") && err.contains("found 1"),
        "{err}"
    );
    if !cfg!(feature = "cuda") {
        // A device this build cannot give stops the cell before it writes anything.
        let dir = tmp.path().join("on-gpu");
        let o = pt_tiny(&["--device", "cuda:1", "--out", dir.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains("cuda:1") && err.contains("--features cuda"),
            "{err}"
        );
        assert!(!dir.exists());
    }
    let o = pt_tiny(&["--device", "gpu"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("cuda:N"), "{err}");
    let o = pbrl(&["run", "--method", "pt", "--scale", "huge"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("cpu, cpu-v1, paper, tiny"),
        "{err}"
    );

    // The file sets one knob, a flag another (and wins where both do); the run directory's
    // config and result carry them, and the report names them in its header.
    std::fs::write(&file, r#"{ "iql_steps": 50, "segment_length": 12 }"#).unwrap();
    let o = pt_tiny(&[
        "--settings",
        file.to_str().unwrap(),
        "--segment-length",
        "10",
        "--out",
        out,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let config =
        std::fs::read_to_string(tmp.path().join("pt__maze-umaze__s0/config.json")).unwrap();
    let config: serde_json::Value = serde_json::from_str(&config).unwrap();
    assert_eq!(config["overrides"]["iql_steps"], 50);
    assert_eq!(config["overrides"]["segment_length"], 10);
    let o = pbrl(&["report", "--dir", out]);
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("scale `tiny with iql_steps=50, segment_length=10`"),
        "{table}"
    );
    // Two directories of one method at two settings: a row for each, named by what differs.
    let other = tmp.path().join("other");
    let other = other.to_str().unwrap();
    let o = pt_tiny(&["--settings", file.to_str().unwrap(), "--out", other]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = pbrl(&["report", "--dir", out, "--dir", other]);
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success()
            && table.contains("| pt [segment_length=10] |")
            && table.contains("| pt [segment_length=12] |"),
        "{table}"
    );
}

#[test]
fn a_closed_pipe_ends_quietly_and_a_full_disk_is_a_plain_error() {
    use std::process::Stdio;
    // The reader goes away before the writer writes (as `head` closes the pipe once it has
    // its line): the write fails with a broken pipe, which must end the command quietly.
    let mut child = Command::new(env!("CARGO_BIN_EXE_pbrl"))
        .arg("methods")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success() && err.is_empty(),
        "{:?}: {err}",
        o.status
    );

    if std::path::Path::new("/dev/full").exists() {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_pbrl"))
            .arg("methods")
            .stdout(full)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{err}");
        assert!(
            err.contains("writing to standard output") && !err.contains("panicked"),
            "{err}"
        );
    }
}

#[test]
fn a_sweep_with_its_progress_stream_closed_still_finishes_and_keeps_its_table() {
    use std::process::Stdio;
    // `pbrl demo … 2>&1 | head`: stderr goes away while cells are computed. Progress lines
    // that cannot be printed are dropped; the cells and table.md are still written.
    let tmp = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_pbrl"))
        .args(["demo", "--scale", "tiny", "--tasks", "maze-umaze"])
        .args(["--methods", "pt,true-reward", "--seeds", "1", "--out"])
        .arg(tmp.path())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stderr.take());
    let status = child.wait().unwrap();
    assert!(status.success(), "{status:?}");
    let table = std::fs::read_to_string(tmp.path().join("table.md")).unwrap();
    assert!(
        table.contains("| pt |") && table.contains("| true-reward |"),
        "{table}"
    );
}

#[test]
fn the_report_refuses_misplaced_and_unreadable_results() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().to_str().unwrap();
    let o = pbrl(&[
        "run",
        "--method",
        "true-reward",
        "--scale",
        "tiny",
        "--out",
        out,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The result names the commit the binary was built from (the workspace is a checkout)
    // and the report says it.
    let result: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tmp.path().join("true-reward__maze-umaze__s0/result.json"))
            .unwrap(),
    )
    .unwrap();
    let commit = result["provenance"]["commit"].as_str().unwrap_or_default();
    assert!(
        commit.len() == 40 && commit.bytes().all(|b| b.is_ascii_hexdigit()),
        "{}",
        result["provenance"]
    );
    let o = pbrl(&["report", "--dir", out]);
    assert!(o.status.success());
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains(&format!("Computed at {}", &commit[..7])),
        "{table}"
    );

    // A page's report block is rewritten from the cells, the rest of the page kept.
    let page = tmp.path().join("page.md");
    let before = format!(
        "# Page\n\n<!-- pbrl report --dir {out} -->\nstale\n<!-- end pbrl report -->\n\nkept\n"
    );
    std::fs::write(&page, &before).unwrap();
    let o = pbrl(&["report", "--update", page.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let after = std::fs::read_to_string(&page).unwrap();
    let expected = format!(
        "# Page\n\n<!-- pbrl report --dir {out} -->\n\n{}\n\n<!-- end pbrl report -->\n\nkept\n",
        table.trim_end()
    );
    assert_eq!(after, expected);
    let o = pbrl(&["report", "--update", page.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("already in step"));
    // --update takes its directories from the page, not from --dir.
    let o = pbrl(&["report", "--update", page.to_str().unwrap(), "--dir", out]);
    assert!(!o.status.success());

    // A result copied into another cell's folder.
    let wrong = tmp.path().join("pt__maze-umaze__s0");
    std::fs::create_dir(&wrong).unwrap();
    std::fs::copy(
        tmp.path().join("true-reward__maze-umaze__s0/result.json"),
        wrong.join("result.json"),
    )
    .unwrap();
    let o = pbrl(&["report", "--dir", out]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("not of its folder `pt__maze-umaze__s0`"),
        "{err}"
    );
    std::fs::remove_dir_all(&wrong).unwrap();

    // A result.json that cannot be read is an error, not a silently missing row.
    let odd = tmp.path().join("pt__maze-umaze__s1");
    std::fs::create_dir_all(odd.join("result.json")).unwrap();
    let o = pbrl(&["report", "--dir", out]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("reading"), "{err}");
}

#[test]
fn help_texts_match_their_snapshots() {
    let o = pbrl(&["chain", "--help"]);
    insta::assert_snapshot!("chain_help", String::from_utf8(o.stdout).unwrap());
    let o = pbrl(&["--help"]);
    insta::assert_snapshot!("top_help", String::from_utf8(o.stdout).unwrap());
}

#[test]
fn an_os_error_is_reported_once() {
    let o = pbrl(&[
        "datagen",
        "maze",
        "--layout",
        "umaze",
        "--episodes",
        "2",
        "--out",
        "/proc/pbrl-cannot-write-here.hdf5",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("/proc/pbrl-cannot-write-here.hdf5") && err.matches("os error").count() == 1,
        "{err}"
    );
}

#[test]
fn two_sweeps_share_one_directory_and_compute_each_cell_once() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("sweep");
    let out_text = out.to_str().unwrap();
    let mut args = ablate_tiny_args("pt,true-reward", "6", out_text);
    args.extend_from_slice(&["--workers", "1"]);
    let spawn = || {
        Command::new(env!("CARGO_BIN_EXE_pbrl"))
            .args(&args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let first = spawn();
    // The cell list is written once the first sweep has started.
    let start = std::time::Instant::now();
    while !out.join("cells.json").exists() {
        assert!(
            start.elapsed().as_secs() < 60,
            "the first sweep never started"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let second = spawn();
    let (first, second) = (
        first.wait_with_output().unwrap(),
        second.wait_with_output().unwrap(),
    );
    let computed_here = |o: &std::process::Output| -> usize {
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{err}");
        let line = err
            .lines()
            .find(|l| l.contains("cells computed here"))
            .unwrap_or_else(|| panic!("no summary line in {err}"));
        line.split(": ")
            .nth(1)
            .and_then(|rest| rest.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no count in {line:?}"))
    };
    // Together they computed each of the 12 cells once, whoever took it first.
    assert_eq!(computed_here(&first) + computed_here(&second), 12);
    assert_eq!(std::fs::read_dir(out.join("cells")).unwrap().count(), 12);
    // Both print the same table, and so does the same sweep run again over the finished cells.
    let scores = |t: &str| -> Vec<String> {
        t.lines()
            .filter(|l| l.starts_with("| pt |") || l.starts_with("| true-reward |"))
            .take(2)
            .map(|l| l.rsplit_once(" | ").map_or(l, |(a, _)| a).to_string())
            .collect()
    };
    let stdout = |o: &std::process::Output| String::from_utf8_lossy(&o.stdout).into_owned();
    assert_eq!(scores(&stdout(&first)), scores(&stdout(&second)));
    assert_eq!(scores(&stdout(&first)).len(), 2);
    let again = pbrl(&args);
    assert_eq!(computed_here(&again), 0);
    assert_eq!(scores(&stdout(&first)), scores(&stdout(&again)));
}

#[test]
fn a_sweep_resumed_with_other_methods_keeps_every_finished_cell_in_its_table_and_a_report_selects()
{
    // A directory grows over several invocations (one method, then another); its table.md is
    // the directory's, exactly what `pbrl report --dir` prints, not the last invocation's.
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().to_str().unwrap();
    for method in ["true-reward", "pt"] {
        let o = ablate_tiny(method, "1", out, &["--workers", "1"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let table = std::fs::read_to_string(tmp.path().join("table.md")).unwrap();
    assert!(
        table.contains("| pt |") && table.contains("| true-reward |"),
        "{table}"
    );
    let report = pbrl(&["report", "--dir", out]);
    assert!(report.status.success());
    assert_eq!(String::from_utf8_lossy(&report.stdout), table);
    // A report of some of the cells (a figure sharing another's): only the methods named ...
    let some = pbrl(&[
        "report",
        "--dir",
        out,
        "--methods",
        "pt",
        "--tasks",
        "maze-umaze",
    ]);
    assert!(some.status.success());
    let some = String::from_utf8_lossy(&some.stdout);
    assert!(
        some.contains("| pt |") && !some.contains("| true-reward |"),
        "{some}"
    );
    // ... listed in the order named (the cells' own order puts pt first) ...
    let ordered = pbrl(&["report", "--dir", out, "--methods", "true-reward,pt"]);
    let ordered = String::from_utf8_lossy(&ordered.stdout);
    let at = |text: &str, row: &str| text.find(row).unwrap();
    assert!(
        at(&table, "| pt |") < at(&table, "| true-reward |"),
        "{table}"
    );
    assert!(
        at(&ordered, "| true-reward |") < at(&ordered, "| pt |"),
        "{ordered}"
    );
    // ... and a name no cell has is an error naming what the cells have, not an empty row.
    let typo = pbrl(&["report", "--dir", out, "--methods", "pt,ppt"]);
    let err = String::from_utf8_lossy(&typo.stderr);
    assert!(!typo.status.success());
    assert!(
        err.contains("--methods: no cell of `ppt`") && err.contains("have: pt, true-reward"),
        "{err}"
    );
    let typo = pbrl(&["report", "--dir", out, "--tasks", "maze-large"]);
    let err = String::from_utf8_lossy(&typo.stderr);
    assert!(err.contains("--tasks: no cell of `maze-large`"), "{err}");
    // Seeds select the same way (the only seed here is 0).
    let seeds = pbrl(&["report", "--dir", out, "--only-seeds", "0"]);
    assert_eq!(String::from_utf8_lossy(&seeds.stdout), table);
    let typo = pbrl(&["report", "--dir", out, "--only-seeds", "0,7"]);
    let err = String::from_utf8_lossy(&typo.stderr);
    assert!(
        err.contains("--only-seeds: no cell of `7`") && err.contains("have: 0"),
        "{err}"
    );
    // A paired difference between two methods, and a contrast naming a method no cell has.
    let paired = pbrl(&["report", "--dir", out, "--contrast", "pt:true-reward"]);
    let paired = String::from_utf8_lossy(&paired.stdout);
    assert!(
        paired.contains("Paired differences A − B") && paired.contains("| pt − true-reward | "),
        "{paired}"
    );
    let typo = pbrl(&["report", "--dir", out, "--contrast", "pt:oprl"]);
    let err = String::from_utf8_lossy(&typo.stderr);
    assert!(
        !typo.status.success() && err.contains("contrast `pt:oprl`: no cell of method `oprl`"),
        "{err}"
    );
}
