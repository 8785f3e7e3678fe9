//! Resumable sweeps of cells: each cell writes its `result.json` atomically when done, a
//! re-run skips finished cells, and cells run on all cores (one single-threaded worker per
//! core). A killed sweep loses at most the cells in flight.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::cell::{CellResult, CellSpec};
use crate::error::{Error, Result};
use crate::method::MethodConfig;
use crate::scale::{Scale, SettingsOverride};
use crate::task::Task;
use crate::workers::parallel_map;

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

/// The lock file of a results directory.
pub const LOCK_FILE: &str = ".sweep.lock";

/// An OS advisory lock (`flock`) on a results directory, held while a sweep writes to it and
/// released when dropped or when the process dies, so two sweeps never compute the same
/// cells side by side.
#[derive(Debug)]
pub struct SweepLock {
    _file: std::fs::File,
}

impl SweepLock {
    /// Creates `dir` if needed and takes its lock exclusively (a local sweep), or fails at
    /// once with [`Error::Busy`].
    pub fn acquire(dir: &Path) -> Result<SweepLock> {
        Self::take(dir, false)
    }

    /// Takes the lock shared (one cell task of a job array: other tasks may hold it too, a
    /// local sweep may not), or fails at once with [`Error::Busy`].
    pub fn acquire_shared(dir: &Path) -> Result<SweepLock> {
        Self::take(dir, true)
    }

    fn take(dir: &Path, shared: bool) -> Result<SweepLock> {
        let lock = dir.join(LOCK_FILE);
        let file = crate::cells::open_lock(&lock)?;
        let taken = if shared {
            file.try_lock_shared()
        } else {
            file.try_lock()
        };
        match taken {
            Ok(()) => Ok(SweepLock { _file: file }),
            Err(std::fs::TryLockError::WouldBlock) => Err(Error::Busy {
                dir: dir.to_path_buf(),
                lock,
            }),
            Err(std::fs::TryLockError::Error(source)) => Err(Error::Io { path: lock, source }),
        }
    }
}

/// Runs every unfinished cell of `spec` under `dir` on `workers` threads (0: one per core)
/// and returns all results in cell order. Holds the directory's [`SweepLock`] throughout.
pub fn run_sweep(
    spec: &SweepSpec,
    dir: &Path,
    workers: usize,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Vec<CellResult>> {
    let _lock = SweepLock::acquire(dir)?;
    let cells = spec.cells();
    crate::cells::register_cells(dir, &cells)?;
    let total = cells.len();
    let mut done_before = 0;
    for c in &cells {
        if load_cell(dir, c)?.is_some() {
            done_before += 1;
        }
    }
    let start = Instant::now();
    let done = AtomicUsize::new(done_before);
    let computed = AtomicUsize::new(0);
    parallel_map(total, workers, |i| {
        let c = &cells[i];
        if let Some(r) = load_cell(dir, c)? {
            return Ok(r);
        }
        // Under the directory's exclusive lock no other process computes a cell here.
        let r = crate::cells::compute_cell(dir, c)?.ok_or_else(|| Error::Busy {
            dir: dir.to_path_buf(),
            lock: dir.join(crate::cells::LOCKS_DIR),
        })?;
        let d = done.fetch_add(1, Ordering::SeqCst) + 1;
        let n = computed.fetch_add(1, Ordering::SeqCst) + 1;
        let per = start.elapsed().as_secs_f64() / n as f64;
        progress(Progress {
            done: d,
            total,
            computed: n,
            eta_seconds: per * (total - d) as f64,
        });
        Ok(r)
    })
}

#[cfg(test)]
mod lock_tests {
    use super::*;

    #[test]
    fn a_second_sweep_on_one_directory_is_refused_until_the_first_ends() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("results");
        let first = SweepLock::acquire(&out).unwrap();
        let err = SweepLock::acquire(&out).unwrap_err().to_string();
        assert!(
            err.contains("another sweep") && err.contains(LOCK_FILE),
            "{err}"
        );
        drop(first);
        assert!(
            SweepLock::acquire(&out).is_ok(),
            "released when the first ends"
        );
    }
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
