//! A results directory as a list of cells with a state each, whoever computes them: a local
//! sweep, or one Slurm array task per cell.
//!
//! - `cells.json` lists every cell ever asked of the directory, append only, so a cell's
//!   index never changes (a job array may still be queued with old indices when more cells
//!   are added).
//! - A cell being computed holds `.locks/<id>.lock` (an OS `flock`, released when the
//!   process dies); a failed one leaves `.locks/<id>.error` with the message, removed when the
//!   cell later finishes.
//! - Any number of writers share a directory: local sweeps (`pbrl ablate` in several
//!   processes or on several machines over a shared filesystem) and the tasks of job arrays.
//!   The cell locks are the only coordination: each cell is computed once, by whoever takes
//!   its lock first; a local sweep that finds a cell taken moves on and, at its end, waits for
//!   it (and computes it itself if its holder died without a result).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::cell::{run_cell, CellResult, CellSpec};
use crate::error::{Error, Result};
use crate::sweep::{cell_dir, load_cell};

/// The cell list of a results directory.
pub const CELLS_FILE: &str = "cells.json";
/// The directory of per-cell locks and failure notes.
pub const LOCKS_DIR: &str = ".locks";

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CellList {
    version: u32,
    cells: Vec<CellSpec>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The cells listed in `dir` (empty when it has no list yet).
pub fn read_cells(dir: &Path) -> Result<Vec<CellSpec>> {
    let path = dir.join(CELLS_FILE);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => return Err(Error::Io { path, source }),
    };
    let list: CellList = datasets::json::from_str(&text).map_err(|e| Error::Config {
        config: "sweep",
        field: CELLS_FILE,
        problem: format!(
            "{}: {e} (expected {{\"version\": 1, \"cells\": [cell, ...]}})",
            path.display()
        ),
    })?;
    if list.version != 1 {
        return Err(Error::Config {
            config: "sweep",
            field: "version",
            problem: format!("{}: version {}, expected 1", path.display(), list.version),
        });
    }
    Ok(list.cells)
}

/// Adds the cells of `specs` that `dir`'s list lacks (at its end) and returns each spec's
/// index in the list. Safe against concurrent callers (a lock around the rewrite).
pub fn register_cells(dir: &Path, specs: &[CellSpec]) -> Result<Vec<usize>> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let lock_path = dir.join(LOCKS_DIR).join("cells.lock");
    let lock = open_lock(&lock_path)?;
    lock.lock().map_err(io(&lock_path))?;
    let mut cells = read_cells(dir)?;
    let before = cells.len();
    let mut indices = Vec::with_capacity(specs.len());
    for s in specs {
        match cells.iter().position(|c| c == s) {
            Some(i) => indices.push(i),
            None => {
                if cells.iter().any(|c| c.id() == s.id()) {
                    return Err(Error::Config {
                        config: "sweep",
                        field: "cells",
                        problem: format!(
                            "{} already lists a cell `{}` of another configuration; use a \
                             fresh directory",
                            dir.join(CELLS_FILE).display(),
                            s.id()
                        ),
                    });
                }
                indices.push(cells.len());
                cells.push(s.clone());
            }
        }
    }
    if cells.len() != before {
        let text = serde_json::to_string_pretty(&CellList { version: 1, cells })
            .map_err(|e| Error::Worker(format!("serialising the cell list: {e}")))?;
        let path = dir.join(CELLS_FILE);
        datasets::write_atomic(&path, text.as_bytes()).map_err(io(&path))?;
    }
    Ok(indices)
}

/// Opens (creating it and its directory if needed) the lock file at `path`, unlocked.
pub(crate) fn open_lock(path: &Path) -> Result<std::fs::File> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(path)
        .map_err(io(path))
}

fn lock_path(dir: &Path, spec: &CellSpec) -> PathBuf {
    dir.join(LOCKS_DIR).join(format!("{}.lock", spec.id()))
}

fn error_path(dir: &Path, spec: &CellSpec) -> PathBuf {
    dir.join(LOCKS_DIR).join(format!("{}.error", spec.id()))
}

/// A cell's exclusive lock, held while it is computed.
#[derive(Debug)]
pub struct CellLock {
    _file: std::fs::File,
}

impl CellLock {
    /// Takes `spec`'s lock in `dir`, or `None` when another process computes the cell.
    pub fn try_acquire(dir: &Path, spec: &CellSpec) -> Result<Option<CellLock>> {
        let path = lock_path(dir, spec);
        let file = open_lock(&path)?;
        match file.try_lock() {
            Ok(()) => Ok(Some(CellLock { _file: file })),
            Err(std::fs::TryLockError::WouldBlock) => Ok(None),
            Err(std::fs::TryLockError::Error(source)) => Err(Error::Io { path, source }),
        }
    }

    /// Takes `spec`'s lock in `dir`, waiting while another process holds it (until that
    /// process finishes the cell or dies).
    pub fn acquire(dir: &Path, spec: &CellSpec) -> Result<CellLock> {
        let path = lock_path(dir, spec);
        let file = open_lock(&path)?;
        file.lock().map_err(io(&path))?;
        Ok(CellLock { _file: file })
    }
}

/// What [`try_compute_cell`] did with a cell.
#[derive(Debug, Clone, PartialEq)]
pub enum CellOutcome {
    /// This call computed it.
    Computed(CellResult),
    /// It was finished already (perhaps by another process meanwhile).
    Found(CellResult),
    /// Another process holds its lock: it is being computed there.
    Busy,
}

impl CellOutcome {
    /// The result, unless the cell is being computed elsewhere.
    pub fn into_result(self) -> Option<CellResult> {
        match self {
            CellOutcome::Computed(r) | CellOutcome::Found(r) => Some(r),
            CellOutcome::Busy => None,
        }
    }
}

/// Computes `spec` into `dir` under its cell lock unless it is finished or another process
/// holds the lock. A failure is noted beside the lock (for `pbrl sweep status`) and returned.
pub fn try_compute_cell(dir: &Path, spec: &CellSpec) -> Result<CellOutcome> {
    if let Some(r) = load_cell(dir, spec)? {
        return Ok(CellOutcome::Found(r));
    }
    match CellLock::try_acquire(dir, spec)? {
        Some(lock) => compute_locked(dir, spec, lock),
        None => Ok(CellOutcome::Busy),
    }
}

/// [`try_compute_cell`] that waits for a cell another process holds: its result once that
/// process finishes it, or this call's own when the other died before finishing.
pub fn wait_for_cell(dir: &Path, spec: &CellSpec) -> Result<CellOutcome> {
    if let Some(r) = load_cell(dir, spec)? {
        return Ok(CellOutcome::Found(r));
    }
    let lock = CellLock::acquire(dir, spec)?;
    compute_locked(dir, spec, lock)
}

/// Computes `spec` into `dir` under its cell lock: the finished result when there is one
/// (`Some`), `None` when another process is computing it. A failure is noted beside the lock
/// (for `pbrl sweep status`) and returned.
pub fn compute_cell(dir: &Path, spec: &CellSpec) -> Result<Option<CellResult>> {
    Ok(try_compute_cell(dir, spec)?.into_result())
}

/// The cell's computation once its lock is held (`_lock` is released on return).
fn compute_locked(dir: &Path, spec: &CellSpec, _lock: CellLock) -> Result<CellOutcome> {
    // Finished by another process between the check and the lock.
    if let Some(r) = load_cell(dir, spec)? {
        return Ok(CellOutcome::Found(r));
    }
    let note = error_path(dir, spec);
    match run_cell(spec, Some(&cell_dir(dir, spec))) {
        Ok(r) => {
            match std::fs::remove_file(&note) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(source) => return Err(Error::Io { path: note, source }),
            }
            Ok(CellOutcome::Computed(r))
        }
        Err(e) => {
            // The note is best effort: the error itself is what the caller reports.
            let _ = datasets::write_atomic(&note, e.to_string().as_bytes());
            Err(e)
        }
    }
}

/// Computes cell `index` of `dir`'s list, as one task of a job array does: under the cell's
/// lock, or not at all when another process (a task or a local sweep) holds it.
pub fn compute_listed_cell(dir: &Path, index: usize) -> Result<Option<CellResult>> {
    let cells = read_cells(dir)?;
    let spec = cells.get(index).ok_or_else(|| Error::Config {
        config: "sweep",
        field: "index",
        problem: format!(
            "{} lists {} cells (indices 0..{}); found index {index}",
            dir.join(CELLS_FILE).display(),
            cells.len(),
            cells.len()
        ),
    })?;
    compute_cell(dir, spec)
}

/// Where a listed cell stands, from the files alone.
#[derive(Debug, Clone, PartialEq)]
pub enum CellState {
    /// `result.json` is there.
    Finished,
    /// A process holds the cell's lock.
    Running,
    /// The last attempt failed with this message.
    Failed(String),
    /// Never run, or killed before finishing.
    Missing,
}

/// The state of every cell in `dir`'s list, in list order.
pub fn cell_states(dir: &Path) -> Result<Vec<(CellSpec, CellState)>> {
    read_cells(dir)?
        .into_iter()
        .map(|spec| {
            let state = if load_cell(dir, &spec)?.is_some() {
                CellState::Finished
            } else if lock_path(dir, &spec).exists() && CellLock::try_acquire(dir, &spec)?.is_none()
            {
                CellState::Running
            } else {
                match std::fs::read_to_string(error_path(dir, &spec)) {
                    Ok(message) => CellState::Failed(message),
                    Err(_) => CellState::Missing,
                }
            };
            Ok((spec, state))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::MethodConfig;
    use crate::scale::Scale;
    use crate::task::Task;

    fn spec(seed: u64) -> CellSpec {
        CellSpec {
            method: MethodConfig::resolve("true-reward").unwrap(),
            task: Task::parse("maze-umaze").unwrap(),
            seed,
            scale: Scale::Tiny,
            overrides: Default::default(),
        }
    }

    #[test]
    fn the_list_is_append_only_and_indices_stay() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(
            register_cells(dir.path(), &[spec(0), spec(1)]).unwrap(),
            [0, 1]
        );
        // A second sweep adds seed 2 at the end and finds the others where they were.
        assert_eq!(
            register_cells(dir.path(), &[spec(2), spec(0)]).unwrap(),
            [2, 0]
        );
        assert_eq!(read_cells(dir.path()).unwrap(), [spec(0), spec(1), spec(2)]);
        // One id, two configurations: refused.
        let mut other = spec(1);
        other.scale = Scale::Cpu;
        let e = register_cells(dir.path(), &[other])
            .unwrap_err()
            .to_string();
        assert!(e.contains("another configuration"), "{e}");
        let e = compute_listed_cell(dir.path(), 7).unwrap_err().to_string();
        assert!(e.contains("lists 3 cells") && e.contains("index 7"), "{e}");
    }

    #[test]
    fn states_follow_the_files_and_locks() {
        let dir = tempfile::tempdir().unwrap();
        register_cells(dir.path(), &[spec(0), spec(1), spec(2)]).unwrap();
        let held = CellLock::try_acquire(dir.path(), &spec(1))
            .unwrap()
            .unwrap();
        assert!(CellLock::try_acquire(dir.path(), &spec(1))
            .unwrap()
            .is_none());
        std::fs::write(error_path(dir.path(), &spec(2)), "boom").unwrap();
        let r = compute_cell(dir.path(), &spec(0)).unwrap().unwrap();
        // A cell someone else computes is left to them.
        assert!(compute_cell(dir.path(), &spec(1)).unwrap().is_none());
        let states: Vec<CellState> = cell_states(dir.path())
            .unwrap()
            .into_iter()
            .map(|(_, s)| s)
            .collect();
        assert_eq!(
            states,
            [
                CellState::Finished,
                CellState::Running,
                CellState::Failed("boom".into())
            ]
        );
        drop(held);
        assert_eq!(cell_states(dir.path()).unwrap()[1].1, CellState::Missing);
        // Finished is finished: computing again returns the kept result.
        assert_eq!(compute_cell(dir.path(), &spec(0)).unwrap().unwrap(), r);
        assert_eq!(
            try_compute_cell(dir.path(), &spec(0)).unwrap(),
            CellOutcome::Found(r.clone())
        );
        // A waiter on a held cell blocks while the holder works; when the holder lets go
        // without a result (it died), the waiter computes the cell itself.
        let held = CellLock::try_acquire(dir.path(), &spec(1))
            .unwrap()
            .unwrap();
        assert_eq!(
            try_compute_cell(dir.path(), &spec(1)).unwrap(),
            CellOutcome::Busy
        );
        std::thread::scope(|s| {
            let waiter = s.spawn(|| wait_for_cell(dir.path(), &spec(1)).unwrap());
            std::thread::sleep(std::time::Duration::from_millis(200));
            assert!(!waiter.is_finished(), "the waiter waits for the lock");
            drop(held);
            let outcome = waiter.join().unwrap();
            assert!(matches!(outcome, CellOutcome::Computed(ref c) if c.spec == spec(1)));
        });
        // Once finished, waiting returns the kept result at once.
        assert!(matches!(
            wait_for_cell(dir.path(), &spec(1)).unwrap(),
            CellOutcome::Found(_)
        ));
    }
}
