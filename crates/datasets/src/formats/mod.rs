//! Dataset files: the D4RL HDF5 layout (read and write), Minari HDF5 (read), and `.npz`
//! archives of the D4RL keys (read and write, compressed or not). Pure Rust: `hdf5-pure`
//! reads what h5py writes (gzip chunks, booleans as h5py's enum over `u8`) and `zip` reads
//! numpy's archives, so a fresh machine needs no system library.
//!
//! D4RL keys: `observations [N, obs]`, `actions [N, act]`, `rewards [N]` (optional here),
//! `terminals [N]`, `timeouts [N]`, optional `next_observations [N, obs]`. Episodes end at a
//! terminal or a timeout (and at the end of the file). Without `next_observations` the next
//! observation is the following row; the last step of an episode that ends by timeout (or at
//! the end of the file) then has no next observation and is dropped, as
//! `d4rl.qlearning_dataset` does; the count is recorded in the dataset's recipe.

use std::path::Path;

use crate::dataset::{DatasetColumns, OfflineDataset};
use crate::error::{Error, Result};

mod hdf5;
mod npz;

pub use hdf5::{
    read_d4rl_hdf5, read_minari_hdf5, write_d4rl_hdf5, DICT_OBSERVATION_ORDER, HDF5_CHUNK_ROWS,
    QLEARNING_ORDER,
};
pub use npz::{read_npz, write_npz};

/// An array read from a file: shape and values as f32 (booleans as 0/1).
#[derive(Debug, Clone, PartialEq)]
struct Array {
    shape: Vec<usize>,
    values: Vec<f32>,
}

fn fail(path: &Path, problem: String) -> Error {
    Error::Format {
        path: path.to_path_buf(),
        problem,
    }
}

/// Builds a dataset from the D4RL arrays; `get(key)` returns the array or None if absent.
fn assemble_d4rl(
    path: &Path,
    get: &mut dyn FnMut(&str) -> Result<Option<Array>>,
    source: &str,
) -> Result<OfflineDataset> {
    let mut require = |key: &str| -> Result<Array> {
        get(key)?.ok_or_else(|| fail(path, format!("missing key `{key}` (the D4RL layout needs observations, actions, terminals, timeouts)")))
    };
    let obs = require("observations")?;
    let act = require("actions")?;
    let terminals = require("terminals")?;
    let timeouts = require("timeouts")?;
    let rewards = get("rewards")?;
    let next = get("next_observations")?;
    let n = obs.shape.first().copied().unwrap_or(0);
    let dim = |a: &Array, key: &str| -> Result<usize> {
        match a.shape.as_slice() {
            [rows, d] if *rows == n => Ok(*d),
            [rows] if *rows == n => Ok(1),
            s => Err(fail(
                path,
                format!("key `{key}`: expected shape [{n}, d], found {s:?}"),
            )),
        }
    };
    let od = dim(&obs, "observations")?;
    let ad = dim(&act, "actions")?;
    for (key, a) in [("terminals", &terminals), ("timeouts", &timeouts)]
        .into_iter()
        .chain(rewards.as_ref().map(|r| ("rewards", r)))
    {
        if a.shape != [n] && a.shape != [n, 1] {
            return Err(fail(
                path,
                format!("key `{key}`: expected shape [{n}], found {:?}", a.shape),
            ));
        }
    }
    if let Some(nx) = &next {
        if nx.shape != [n, od] {
            return Err(fail(
                path,
                format!(
                    "key `next_observations`: expected shape [{n}, {od}], found {:?}",
                    nx.shape
                ),
            ));
        }
    }
    let mut c = DatasetColumns {
        obs_dim: od,
        act_dim: ad,
        observations: Vec::with_capacity(n * od),
        actions: Vec::with_capacity(n * ad),
        next_observations: Vec::with_capacity(n * od),
        rewards: rewards.as_ref().map(|_| Vec::with_capacity(n)),
        terminals: Vec::with_capacity(n),
        timeouts: Vec::with_capacity(n),
        episode_offsets: vec![0],
    };
    let mut dropped = 0usize;
    let zeros = vec![0.0f32; od];
    for i in 0..n {
        let term = terminals.values[i] != 0.0;
        let tout = !term && timeouts.values[i] != 0.0;
        let ends = term || tout || i + 1 == n;
        let next_row: &[f32] = match &next {
            Some(nx) => &nx.values[i * od..(i + 1) * od],
            None if !ends => &obs.values[(i + 1) * od..(i + 2) * od],
            None if term => &zeros,
            None => {
                // A timeout (or the file's end) without a next observation: drop the step.
                dropped += 1;
                if c.terminals.len() > *c.episode_offsets.last().unwrap_or(&0) {
                    if let Some(t) = c.timeouts.last_mut() {
                        *t = true;
                    }
                    c.episode_offsets.push(c.terminals.len());
                }
                continue;
            }
        };
        c.observations
            .extend_from_slice(&obs.values[i * od..(i + 1) * od]);
        c.actions
            .extend_from_slice(&act.values[i * ad..(i + 1) * ad]);
        c.next_observations.extend_from_slice(next_row);
        if let (Some(r), Some(src)) = (c.rewards.as_mut(), &rewards) {
            r.push(src.values[i]);
        }
        c.terminals.push(term);
        c.timeouts.push(tout || (!term && i + 1 == n));
        if ends {
            c.episode_offsets.push(c.terminals.len());
        }
    }
    if c.terminals.is_empty() {
        return Err(fail(path, "no transitions".into()));
    }
    let recipe = serde_json::json!({
        "read_from": path.display().to_string(),
        "format": source,
        "dropped_timeout_steps_without_next_observation": dropped,
        // Without next observations the rows kept are exactly `d4rl.qlearning_dataset`'s
        // transitions, in its order: flat label indices address them directly.
        QLEARNING_ORDER: next.is_none(),
    });
    OfflineDataset::from_columns(c, path.display().to_string(), recipe)
        .map_err(|e| fail(path, e.to_string()))
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::atomic::write_atomic(path, bytes).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}
