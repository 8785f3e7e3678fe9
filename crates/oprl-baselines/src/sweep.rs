//! Resumable sweeps of cells: each cell writes its `result.json` atomically when done, a
//! re-run skips finished cells, and cells run on all cores (one single-threaded worker per
//! core). A killed sweep loses at most the cells in flight.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::cell::{CellResult, CellSpec};
use crate::cells::CellOutcome;
use crate::error::{Error, Result};
use crate::method::MethodConfig;
use crate::scale::{Scale, SettingsOverride};
use crate::task::Task;
use crate::workers::{collect_outcomes, parallel_outcomes, OnFailure};

/// Methods × tasks × seeds at one scale.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepSpec {
    /// Methods (rows).
    pub methods: Vec<MethodConfig>,
    /// Tasks (columns).
    pub tasks: Vec<Task>,
    /// Seeds per cell.
    pub seeds: Vec<u64>,
    /// Scale.
    pub scale: Scale,
    /// Changes to the scale's settings, the same for every cell.
    #[serde(default, skip_serializing_if = "SettingsOverride::is_empty")]
    pub overrides: SettingsOverride,
}

impl SweepSpec {
    /// Every cell, method-major.
    pub fn cells(&self) -> Vec<CellSpec> {
        let mut out = Vec::new();
        for m in &self.methods {
            for &task in &self.tasks {
                for &seed in &self.seeds {
                    out.push(CellSpec {
                        method: m.clone(),
                        task,
                        seed,
                        scale: self.scale,
                        overrides: self.overrides.clone(),
                    });
                }
            }
        }
        out
    }
}

/// Progress of a sweep, reported after every finished cell.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Cells finished (including those found done).
    pub done: usize,
    /// Cells in all.
    pub total: usize,
    /// Cells computed by this call so far.
    pub computed: usize,
    /// Cells found finished by another process sharing the directory (after waiting for
    /// it, or between this call's start and its turn).
    pub elsewhere: usize,
    /// Estimated seconds left.
    pub eta_seconds: f64,
}

/// The directory of a cell inside a sweep directory.
pub fn cell_dir(dir: &Path, spec: &CellSpec) -> PathBuf {
    dir.join("cells").join(spec.id())
}

/// A finished cell's result, if its `result.json` exists and matches `spec`.
pub fn load_cell(dir: &Path, spec: &CellSpec) -> Result<Option<CellResult>> {
    let path = cell_dir(dir, spec).join("result.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(Error::Io { path, source }),
    };
    let r = CellResult::from_json(&text).map_err(|e| Error::Config {
        config: "sweep",
        field: "result",
        problem: format!("{}: {e} (delete it to recompute the cell)", path.display()),
    })?;
    let settings_differ = match &r.settings {
        Some(s) => s != &spec.settings()?,
        None => false,
    };
    if &r.spec != spec || settings_differ {
        return Err(Error::Config {
            config: "sweep",
            field: "result",
            problem: format!(
                "{} was produced by another configuration of this cell; use a fresh directory",
                path.display()
            ),
        });
    }
    Ok(Some(r))
}

/// Runs every unfinished cell of `spec` under `dir` on `workers` threads (0: one per core)
/// and returns all results in cell order.
///
/// A failed cell leaves no result (a re-run computes it again). Under [`OnFailure::Stop`]
/// no new cell starts after it; under [`OnFailure::KeepGoing`] every other cell still runs.
/// Either way the error names every failed cell.
///
/// Other writers may share `dir` (another local sweep, on this machine or another one over a
/// shared filesystem, or the tasks of a job array): a cell is computed by whoever takes its
/// lock first. Cells another process holds are skipped in a first pass and waited for in a
/// second, which computes any whose holder died before finishing.
pub fn run_sweep(
    spec: &SweepSpec,
    dir: &Path,
    workers: usize,
    on_failure: OnFailure,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Vec<CellResult>> {
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let cells = spec.cells();
    crate::cells::register_cells(dir, &cells)?;
    let total = cells.len();
    let mut before = Vec::with_capacity(total);
    for c in &cells {
        before.push(load_cell(dir, c)?);
    }
    let done_before = before.iter().filter(|r| r.is_some()).count();
    let start = Instant::now();
    let done = AtomicUsize::new(done_before);
    let computed = AtomicUsize::new(0);
    let elsewhere = AtomicUsize::new(0);
    let settle = |outcome: CellOutcome| -> Option<CellResult> {
        let (r, here) = match outcome {
            CellOutcome::Computed(r) => (r, true),
            CellOutcome::Found(r) => (r, false),
            CellOutcome::Busy => return None,
        };
        let n = if here {
            computed.fetch_add(1, Ordering::SeqCst) + 1
        } else {
            elsewhere.fetch_add(1, Ordering::SeqCst);
            computed.load(Ordering::SeqCst)
        };
        let d = done.fetch_add(1, Ordering::SeqCst) + 1;
        let per = start.elapsed().as_secs_f64() / n.max(1) as f64;
        progress(Progress {
            done: d,
            total,
            computed: n,
            elsewhere: elsewhere.load(Ordering::SeqCst),
            eta_seconds: per * (total - d) as f64,
        });
        Some(r)
    };
    let mut outcomes = parallel_outcomes(total, workers, on_failure, |i| match &before[i] {
        Some(r) => Ok(Some(r.clone())),
        None => Ok(settle(crate::cells::try_compute_cell(dir, &cells[i])?)),
    })?;
    let failed = outcomes.iter().any(|o| matches!(o, Some(Err(_))));
    // Cells another process held: waited for, unless the sweep stops at its first failure.
    let waiting: Vec<usize> = (0..total)
        .filter(|&i| matches!(outcomes[i], Some(Ok(None))))
        .collect();
    if !(failed && on_failure == OnFailure::Stop) {
        let second = parallel_outcomes(waiting.len(), workers, on_failure, |k| {
            let outcome = crate::cells::wait_for_cell(dir, &cells[waiting[k]])?;
            settle(outcome)
                .map(Some)
                .ok_or_else(|| Error::Worker("a waited-for cell stayed busy".into()))
        })?;
        for (&i, o) in waiting.iter().zip(second) {
            outcomes[i] = o;
        }
    } else {
        for &i in &waiting {
            outcomes[i] = None;
        }
    }
    let results = collect_outcomes(outcomes)
        .map_err(|f| Error::Cells(f.describe("cells", |i| format!("cell {}", cells[i].id()))))?;
    results
        .into_iter()
        .map(|r| r.ok_or_else(|| Error::Worker("a cell finished without a result".into())))
        .collect()
}

/// Mean, standard deviation and count of the scores of one method on one task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreSummary {
    /// Method name.
    pub method: String,
    /// Task name.
    pub task: String,
    /// Mean score over seeds.
    pub mean: f64,
    /// Sample standard deviation over seeds (0 for one seed).
    pub std: f64,
    /// Seeds.
    pub seeds: usize,
    /// Mean wall time per cell.
    pub seconds: f64,
}

/// Summaries per (method, task), in first-seen order.
pub fn summarize(results: &[CellResult]) -> Vec<ScoreSummary> {
    let mut keys: Vec<(String, String)> = Vec::new();
    for r in results {
        let k = (r.spec.method.label(), r.spec.task.name());
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    keys.into_iter()
        .map(|(method, task)| {
            let xs: Vec<&CellResult> = results
                .iter()
                .filter(|r| r.spec.method.label() == method && r.spec.task.name() == task)
                .collect();
            let n = xs.len() as f64;
            let scores: Vec<f64> = xs.iter().map(|r| r.score).collect();
            let (mean, std, _) = crate::stats::mean_std_se(&scores);
            ScoreSummary {
                seeds: xs.len(),
                seconds: xs.iter().map(|r| r.timings.total).sum::<f64>() / n,
                method,
                task,
                mean,
                std,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::run_cell;

    #[test]
    fn results_of_the_old_cpu_scale_and_of_other_settings_are_not_resumed() {
        let dir = std::env::temp_dir().join(format!("pbrl-sweep-test-{}", std::process::id()));
        let spec = CellSpec {
            method: MethodConfig::resolve("true-reward").expect("built in"),
            task: Task::parse("maze-umaze").expect("a task"),
            seed: 0,
            scale: Scale::Tiny,
            overrides: SettingsOverride::default(),
        };
        let cell = cell_dir(&dir, &spec);
        let result = run_cell(&spec, Some(&cell)).expect("a tiny cell");
        assert_eq!(result.settings, Some(Scale::Tiny.settings()));
        assert_eq!(
            load_cell(&dir, &spec).expect("readable"),
            Some(result.clone())
        );

        // Same spec, other settings (as a later build's definition of the scale would give).
        let mut other = serde_json::to_value(&result).expect("serialisable");
        other["settings"]["iql_steps"] = 7.into();
        let path = cell.join("result.json");
        std::fs::write(&path, other.to_string()).expect("writable");
        let e = load_cell(&dir, &spec).expect_err("other settings");
        assert!(e.to_string().contains("another configuration"), "{e}");

        // A result written before the calibration: `cpu`, no settings.
        let mut old = serde_json::to_value(&result).expect("serialisable");
        old["spec"]["scale"] = "cpu".into();
        old.as_object_mut().expect("an object").remove("settings");
        let read = CellResult::from_json(&old.to_string()).expect("readable");
        assert_eq!(read.spec.scale, Scale::CpuV1);

        // The same cell reruns in its own directory (its config.json reads back equal) ...
        run_cell(&spec, Some(&cell)).expect("the same cell reruns in place");
        // ... and another cell's directory is refused before anything in it is touched.
        let labels_before = std::fs::read_dir(&cell).expect("listable").count();
        let seed1 = CellSpec {
            seed: 1,
            ..spec.clone()
        };
        let e = run_cell(&seed1, Some(&cell)).expect_err("another cell's directory");
        assert!(
            e.to_string().contains("holds another cell") && e.to_string().contains("seed 0"),
            "{e}"
        );
        assert_eq!(
            std::fs::read_dir(&cell).expect("listable").count(),
            labels_before
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
