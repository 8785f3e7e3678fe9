//! Sweeps on a Slurm cluster: `--executor slurm` writes the sweep's cell list and a job-array
//! script into the results directory (one array task per unfinished cell, each running
//! `pbrl cell DIR INDEX`), submits it and returns; `pbrl sweep status` and `pbrl sweep
//! resubmit` read the directory's files and the scheduler's queue. No scheduler of our own:
//! a cell is atomic and resumable, so the array is all it takes.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;
use clap::{Args, Subcommand};
use serde::{Deserialize, Serialize};

use oprl_baselines::cells::{self, CellState};

/// Who computes a sweep's cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Executor {
    /// This process, one worker per core (`--workers`).
    #[default]
    Local,
    /// A Slurm job array, one task per cell; the command returns once it is submitted.
    Slurm,
}

/// `--executor` and the Slurm job's resources.
#[derive(Debug, Clone, Default, Args)]
pub struct ExecutorArgs {
    /// `local` (this process) or `slurm` (submit a job array and return).
    #[arg(long, value_enum, default_value = "local")]
    pub executor: Executor,
    /// After a cell fails, go on computing the others (local executor); without it no new
    /// cell starts after the first failure. Either way the failed cells are named, the
    /// finished ones kept, and a re-run computes only what is missing. (A Slurm array's
    /// tasks are independent: one failing never stops the others.)
    #[arg(long)]
    pub keep_going: bool,
    /// The job's resources (with `--executor slurm`).
    #[command(flatten)]
    pub slurm: SlurmArgs,
}

/// The resources of each array task.
#[derive(Debug, Clone, Default, Args, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SlurmArgs {
    /// Partition (`#SBATCH --partition`); the cluster's default without it.
    #[arg(long = "slurm-partition")]
    pub partition: Option<String>,
    /// Time limit per cell (`#SBATCH --time`, e.g. `02:00:00`).
    #[arg(long = "slurm-time")]
    pub time: Option<String>,
    /// CPUs per cell (`#SBATCH --cpus-per-task`; the cell's kernels use that many threads).
    #[arg(long = "slurm-cpus", default_value_t = 1)]
    pub cpus: usize,
    /// Memory per cell (`#SBATCH --mem`, e.g. `4G`).
    #[arg(long = "slurm-mem")]
    pub mem: Option<String>,
    /// A file of extra `#SBATCH` lines (account, QOS, constraints, …), copied into the script.
    #[arg(long = "slurm-extra")]
    #[serde(skip)]
    pub extra_file: Option<PathBuf>,
    /// The extra lines, read from `--slurm-extra` at the first submission and kept for
    /// resubmissions.
    #[arg(skip)]
    #[serde(default)]
    pub extra: Vec<String>,
}

/// `pbrl sweep …`: a results directory's cells.
#[derive(Debug, Subcommand)]
pub enum SweepCommand {
    /// Finished, running, queued, failed and missing cells, from the directory's files and
    /// from `squeue`/`sacct` where Slurm is there.
    Status {
        /// The results directory.
        dir: PathBuf,
    },
    /// Submits the cells that are neither finished, running nor queued, with the resources
    /// of the last submission.
    Resubmit {
        /// The results directory.
        dir: PathBuf,
    },
}

/// The directory's Slurm files.
const SLURM_DIR: &str = "slurm";
/// The resources of the last submission.
const OPTIONS_FILE: &str = "options.json";
/// Job ids, one per line, in submission order.
const JOBS_FILE: &str = "jobs.txt";
/// The largest array index Slurm accepts by default (`MaxArraySize` 1001).
const MAX_ARRAY_INDEX: usize = 1000;

impl SlurmArgs {
    /// Reads `--slurm-extra` and checks every value that goes into the script, so that a
    /// value cannot end one `#SBATCH` line and start a command.
    fn resolved(&self) -> anyhow::Result<SlurmArgs> {
        let mut out = self.clone();
        if let Some(path) = &self.extra_file {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading --slurm-extra {}", path.display()))?;
            out.extra = Vec::new();
            for (i, line) in text.lines().enumerate() {
                let line = line.trim();
                if line.is_empty() {
                    continue;
                }
                anyhow::ensure!(
                    line.starts_with("#SBATCH ") && safe(line),
                    "{} line {}: expected `#SBATCH --option=value`, found {line:?}",
                    path.display(),
                    i + 1
                );
                out.extra.push(line.to_string());
            }
            out.extra_file = None;
        }
        for (flag, value) in [
            ("--slurm-partition", &out.partition),
            ("--slurm-time", &out.time),
            ("--slurm-mem", &out.mem),
        ] {
            if let Some(v) = value {
                anyhow::ensure!(
                    !v.is_empty()
                        && v.chars()
                            .all(|c| c.is_ascii_alphanumeric() || "-_:.,+".contains(c)),
                    "{flag}: expected letters, digits and -_:.,+ only, found {v:?}"
                );
            }
        }
        anyhow::ensure!(
            (1..=1024).contains(&out.cpus),
            "--slurm-cpus: expected 1 to 1024, found {}",
            out.cpus
        );
        Ok(out)
    }
}

fn safe(line: &str) -> bool {
    !line.chars().any(|c| c.is_control() || c == '`' || c == '$')
}

/// `0-3,5,7-9`: Slurm's `--array` list of sorted, distinct indices.
fn array_ranges(indices: &[usize]) -> String {
    let mut out = String::new();
    let mut i = 0;
    while i < indices.len() {
        let start = indices[i];
        let mut end = start;
        while i + 1 < indices.len() && indices[i + 1] == end + 1 {
            i += 1;
            end = indices[i];
        }
        if !out.is_empty() {
            out.push(',');
        }
        if start == end {
            let _ = write!(out, "{start}");
        } else {
            let _ = write!(out, "{start}-{end}");
        }
        i += 1;
    }
    out
}

fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The job-array script for `indices` of `dir`'s cell list.
fn script(dir: &Path, exe: &Path, indices: &[usize], opts: &SlurmArgs) -> anyhow::Result<String> {
    let dir_text = dir
        .to_str()
        .context("the results directory's path is not UTF-8")?;
    let exe_text = exe
        .to_str()
        .context("the pbrl binary's path is not UTF-8")?;
    let name: String = dir
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("sweep")
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let mut s =
        String::from("#!/bin/bash\n# Written by pbrl: one array task per cell of the sweep in\n");
    let _ = writeln!(s, "# {dir_text} (task i computes cell i of cells.json).");
    let _ = writeln!(s, "#SBATCH --job-name=pbrl-{name}");
    let _ = writeln!(s, "#SBATCH --array={}", array_ranges(indices));
    let _ = writeln!(s, "#SBATCH --output={dir_text}/{SLURM_DIR}/logs/%A_%a.out");
    let _ = writeln!(s, "#SBATCH --cpus-per-task={}", opts.cpus);
    let _ = writeln!(s, "#SBATCH --ntasks=1");
    for (flag, value) in [
        ("partition", &opts.partition),
        ("time", &opts.time),
        ("mem", &opts.mem),
    ] {
        if let Some(v) = value {
            let _ = writeln!(s, "#SBATCH --{flag}={v}");
        }
    }
    for line in &opts.extra {
        let _ = writeln!(s, "{line}");
    }
    s.push_str("set -euo pipefail\n");
    s.push_str("export RAYON_NUM_THREADS=\"${SLURM_CPUS_PER_TASK:-1}\"\n");
    let _ = writeln!(
        s,
        "exec {} cell {} \"$SLURM_ARRAY_TASK_ID\"",
        quote(exe_text),
        quote(dir_text)
    );
    Ok(s)
}

/// Job ids submitted for `dir`, oldest first.
fn job_ids(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join(SLURM_DIR).join(JOBS_FILE))
        .map(|t| {
            t.lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .map(String::from)
                .collect()
        })
        .unwrap_or_default()
}

/// What Slurm says of each array index of `jobs` (`PENDING`, `RUNNING`, …), the latest
/// submission last, so it wins; `None` when `squeue` cannot be run. With `finished`, also
/// `sacct`'s end states where accounting is on (`CANCELLED`, `TIMEOUT`, `FAILED`, …).
fn scheduler_states(jobs: &[String], finished: bool) -> Option<Vec<(usize, String)>> {
    if jobs.is_empty() {
        return Some(Vec::new());
    }
    let list = jobs.join(",");
    let mut out = Vec::new();
    let parse = |text: &str, out: &mut Vec<(usize, String)>| {
        for line in text.lines() {
            let mut parts = line.trim().split('|');
            let (Some(id), Some(state)) = (parts.next(), parts.next()) else {
                continue;
            };
            // Array tasks read `<job>_<index>`; a pending range reads `<job>_[3-5]`.
            let Some((_, index)) = id.split_once('_') else {
                continue;
            };
            let state = state.split_whitespace().next().unwrap_or("").to_string();
            if let Ok(i) = index.parse::<usize>() {
                out.push((i, state));
            }
        }
    };
    if finished {
        if let Ok(o) = Command::new("sacct")
            .args(["-n", "-P", "-X", "-o", "JobID,State", "-j", &list])
            .output()
        {
            if o.status.success() {
                parse(&String::from_utf8_lossy(&o.stdout), &mut out);
            }
        }
    }
    let o = Command::new("squeue")
        .args(["-h", "-r", "-o", "%i|%T", "-j", &list])
        .output()
        .ok()?;
    // squeue fails for job ids it no longer knows: nothing is queued then.
    if o.status.success() {
        parse(&String::from_utf8_lossy(&o.stdout), &mut out);
    }
    Some(out)
}

fn queued(states: &[(usize, String)], index: usize) -> bool {
    states
        .iter()
        .rev()
        .find(|(i, _)| *i == index)
        .is_some_and(|(_, s)| {
            matches!(
                s.as_str(),
                "PENDING" | "RUNNING" | "CONFIGURING" | "COMPLETING" | "REQUEUED" | "SUSPENDED"
            )
        })
}

/// Submits `indices` of `dir`'s cell list as one job array; returns the job id.
fn submit(dir: &Path, indices: &[usize], opts: &SlurmArgs) -> anyhow::Result<String> {
    anyhow::ensure!(!indices.is_empty(), "no cells to submit");
    if let Some(&too_big) = indices.iter().find(|&&i| i > MAX_ARRAY_INDEX) {
        anyhow::bail!(
            "cell index {too_big} is above Slurm's default largest array index {MAX_ARRAY_INDEX}: \
             split the sweep into several directories"
        );
    }
    let dir = std::path::absolute(dir).with_context(|| format!("resolving {}", dir.display()))?;
    let slurm = dir.join(SLURM_DIR);
    std::fs::create_dir_all(slurm.join("logs"))
        .with_context(|| format!("creating {}", slurm.join("logs").display()))?;
    let exe = std::env::current_exe().context("locating the pbrl binary")?;
    let text = script(&dir, &exe, indices, opts)?;
    let n = job_ids(&dir).len();
    let path = slurm.join(format!("array-{n}.sbatch"));
    datasets::write_atomic(&path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    let options = serde_json::to_string_pretty(opts)?;
    datasets::write_atomic(&slurm.join(OPTIONS_FILE), options.as_bytes())
        .with_context(|| format!("writing {}", slurm.join(OPTIONS_FILE).display()))?;
    let o = Command::new("sbatch")
        .arg("--parsable")
        .arg(&path)
        .output()
        .map_err(|e| {
            anyhow::anyhow!(
                "running sbatch: {e} (is this a Slurm submit host with sbatch on PATH?)"
            )
        })?;
    anyhow::ensure!(
        o.status.success(),
        "sbatch {} failed: {}",
        path.display(),
        String::from_utf8_lossy(&o.stderr).trim()
    );
    let out = String::from_utf8_lossy(&o.stdout);
    let job = out
        .trim()
        .split(';')
        .next()
        .filter(|j| !j.is_empty() && j.bytes().all(|b| b.is_ascii_digit()))
        .with_context(|| {
            format!(
                "sbatch --parsable printed {:?}, expected a job id",
                out.trim()
            )
        })?
        .to_string();
    let mut jobs = job_ids(&dir);
    jobs.push(job.clone());
    datasets::write_atomic(&slurm.join(JOBS_FILE), (jobs.join("\n") + "\n").as_bytes())
        .with_context(|| format!("writing {}", slurm.join(JOBS_FILE).display()))?;
    Ok(job)
}

/// The cells of `specs` still to compute: neither finished, nor running, nor queued.
fn to_submit(dir: &Path, indices: &[usize]) -> anyhow::Result<Vec<usize>> {
    let states = cells::cell_states(dir)?;
    let queue = scheduler_states(&job_ids(dir), false).unwrap_or_default();
    let mut out: Vec<usize> = indices
        .iter()
        .copied()
        .filter(|&i| {
            matches!(states[i].1, CellState::Missing | CellState::Failed(_)) && !queued(&queue, i)
        })
        .collect();
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// `--executor slurm`: lists the sweep's cells in `dir` and submits those still to compute.
pub(super) fn submit_sweep(
    command: &str,
    dir: &Path,
    cells: &[oprl_baselines::CellSpec],
    opts: &SlurmArgs,
) -> anyhow::Result<()> {
    let opts = opts.resolved()?;
    let indices = cells::register_cells(dir, cells)?;
    let todo = to_submit(dir, &indices)?;
    if todo.is_empty() {
        say!(
            "pbrl {command}: all {} cells are finished, running or queued; nothing to submit",
            cells.len()
        );
        return Ok(());
    }
    let job = submit(dir, &todo, &opts)?;
    say!(
        "pbrl {command}: submitted job {job}: {} of {} cells as array tasks {}; logs in {}",
        todo.len(),
        cells.len(),
        array_ranges(&todo),
        dir.join(SLURM_DIR).join("logs").display()
    );
    say!("follow it with `pbrl sweep status {}`", dir.display());
    Ok(())
}

/// `pbrl cell DIR INDEX`: one cell of a listed sweep (one array task).
pub(super) fn cell(dir: &Path, index: usize) -> anyhow::Result<()> {
    match cells::compute_listed_cell(dir, index)? {
        Some(r) => say!(
            "cell {index}: {} on {} (seed {}): score {:.1}",
            r.spec.method.name,
            r.spec.task.name(),
            r.spec.seed,
            r.score
        ),
        None => say!("cell {index} is being computed by another process; nothing to do"),
    }
    Ok(())
}

/// `pbrl sweep status|resubmit`.
pub(super) fn sweep_command(cmd: &SweepCommand) -> anyhow::Result<()> {
    match cmd {
        SweepCommand::Status { dir } => status(dir),
        SweepCommand::Resubmit { dir } => {
            let path = dir.join(SLURM_DIR).join(OPTIONS_FILE);
            let text = std::fs::read_to_string(&path).with_context(|| {
                format!(
                    "reading {} (was this sweep submitted with --executor slurm?)",
                    path.display()
                )
            })?;
            let opts: SlurmArgs = serde_json::from_str(&text)
                .with_context(|| format!("{}: not a Slurm options file", path.display()))?;
            let all: Vec<usize> = (0..cells::read_cells(dir)?.len()).collect();
            let todo = to_submit(dir, &all)?;
            if todo.is_empty() {
                say!("nothing to resubmit: every cell is finished, running or queued");
                return Ok(());
            }
            let job = submit(dir, &todo, &opts)?;
            say!(
                "resubmitted {} cells as job {job} (array tasks {})",
                todo.len(),
                array_ranges(&todo)
            );
            Ok(())
        }
    }
}

fn status(dir: &Path) -> anyhow::Result<()> {
    let states = cells::cell_states(dir)?;
    anyhow::ensure!(
        !states.is_empty(),
        "{} lists no cells (no {}): not a sweep directory of this version",
        dir.display(),
        cells::CELLS_FILE
    );
    let jobs = job_ids(dir);
    let scheduler = scheduler_states(&jobs, true);
    let sched = scheduler.clone().unwrap_or_default();
    let mut counts = [0usize; 5];
    let mut lines = Vec::new();
    let mut queued_cells = Vec::new();
    for (i, (spec, state)) in states.iter().enumerate() {
        let slurm = sched
            .iter()
            .rev()
            .find(|(j, _)| *j == i)
            .map(|(_, s)| s.as_str());
        let (k, word, detail) = match state {
            CellState::Finished => (0, "finished", String::new()),
            CellState::Running => (1, "running", String::new()),
            _ if queued(&sched, i) => (2, "queued", String::new()),
            CellState::Failed(m) => (3, "failed", format!(": {}", m.lines().next().unwrap_or(""))),
            CellState::Missing => (
                4,
                "missing",
                slurm.map(|s| format!(" (slurm: {s})")).unwrap_or_default(),
            ),
        };
        counts[k] += 1;
        if k == 2 {
            queued_cells.push(i);
        } else if k != 0 {
            lines.push(format!("  {i:>4}  {word:<8}  {}{detail}", spec.id()));
        }
    }
    say!(
        "{}: {} cells: {} finished, {} running, {} queued, {} failed, {} missing",
        dir.display(),
        states.len(),
        counts[0],
        counts[1],
        counts[2],
        counts[3],
        counts[4]
    );
    if !jobs.is_empty() {
        say!(
            "slurm jobs: {}{}",
            jobs.join(", "),
            if scheduler.is_none() {
                " (squeue not found: queue state unknown)"
            } else {
                ""
            }
        );
    }
    if !queued_cells.is_empty() {
        say!("queued: cells {}", array_ranges(&queued_cells));
    }
    for l in lines {
        say!("{l}");
    }
    if counts[3] + counts[4] > 0 {
        say!(
            "`pbrl sweep resubmit {}` submits the failed and missing cells",
            dir.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_lists_compress_runs() {
        assert_eq!(array_ranges(&[0, 1, 2, 3, 5, 7, 8, 9]), "0-3,5,7-9");
        assert_eq!(array_ranges(&[4]), "4");
        assert_eq!(array_ranges(&[]), "");
    }

    #[test]
    fn the_script_runs_one_cell_per_task_and_values_cannot_inject() {
        let opts = SlurmArgs {
            partition: Some("short".into()),
            time: Some("01:00:00".into()),
            cpus: 2,
            mem: Some("4G".into()),
            extra: vec!["#SBATCH --qos=low".into()],
            ..SlurmArgs::default()
        };
        let s = script(
            Path::new("/r/my sweep"),
            Path::new("/bin/pbrl"),
            &[0, 1, 4],
            &opts,
        )
        .unwrap();
        for want in [
            "#SBATCH --array=0-1,4",
            "#SBATCH --partition=short",
            "#SBATCH --time=01:00:00",
            "#SBATCH --cpus-per-task=2",
            "#SBATCH --mem=4G",
            "#SBATCH --qos=low",
            "#SBATCH --output=/r/my sweep/slurm/logs/%A_%a.out",
            "exec '/bin/pbrl' cell '/r/my sweep' \"$SLURM_ARRAY_TASK_ID\"",
        ] {
            assert!(s.contains(want), "{want} missing from\n{s}");
        }
        let bad = SlurmArgs {
            time: Some("1:00\nrm -rf /".into()),
            cpus: 1,
            ..SlurmArgs::default()
        };
        let e = bad.resolved().unwrap_err().to_string();
        assert!(e.contains("--slurm-time"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let extra = dir.path().join("extra.txt");
        std::fs::write(&extra, "#SBATCH --account=x\necho hi\n").unwrap();
        let e = SlurmArgs {
            extra_file: Some(extra.clone()),
            cpus: 1,
            ..SlurmArgs::default()
        }
        .resolved()
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("extra.txt line 2") && e.contains("#SBATCH"),
            "{e}"
        );
    }

    #[test]
    fn queue_states_name_array_tasks() {
        let states = vec![(3, "PENDING".to_string()), (4, "CANCELLED".to_string())];
        assert!(queued(&states, 3));
        assert!(!queued(&states, 4));
        assert!(!queued(&states, 5));
    }
}
