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

use std::io::{Read, Write};
use std::path::Path;

use hdf5_pure::{DType, File, FileBuilder};

use crate::dataset::{DatasetColumns, OfflineDataset};
use crate::error::{Error, Result};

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

/// The most bytes deflate can expand one byte into (its format's bound is about 1032:1).
const MAX_EXPANSION: u64 = 1032;

/// Refuses a dataset whose declared shape holds more bytes than its file could decompress
/// to, before anything that size is allocated: a corrupt or hostile header (a dimension of
/// 2⁴⁰, say) would otherwise ask for petabytes and abort the process.
fn check_declared_size(
    path: &Path,
    key: &str,
    ds: &hdf5_pure::Dataset,
    shape: &[usize],
    dtype: &DType,
) -> Result<()> {
    let width: u64 = match dtype {
        DType::U8 | DType::I8 | DType::Enum(_) => 1,
        DType::I16 | DType::U16 => 2,
        DType::F32 | DType::I32 | DType::U32 => 4,
        _ => 8,
    };
    let file_len = std::fs::metadata(path).map_or(u64::MAX, |m| m.len());
    let limit = file_len
        .saturating_mul(MAX_EXPANSION)
        .saturating_add(1 << 20);
    let declared = shape
        .iter()
        .try_fold(width, |acc, &d| acc.checked_mul(d as u64));
    let fits = |bytes: Option<u64>| bytes.is_some_and(|b| b <= limit);
    if fits(declared) {
        // A chunk's stored size is read before its bytes: one claiming more than the file
        // holds would otherwise be allocated first (gigabytes, and seconds of zeroing).
        if let Ok(chunks) = ds.chunks() {
            if let Some(c) = chunks.iter().find(|c| {
                c.address
                    .checked_add(c.storage_size)
                    .is_none_or(|end| end > file_len)
            }) {
                return Err(fail(
                    path,
                    format!(
                        "key `{key}`: a chunk at byte {} claims {} stored bytes, past the \
                         file's end at {file_len}; the file is corrupt or truncated",
                        c.address, c.storage_size
                    ),
                ));
            }
        }
        if let Ok(Some(chunk)) = ds.chunk_shape() {
            let chunk_bytes = chunk.iter().try_fold(width, |acc, &d| acc.checked_mul(d));
            if !fits(chunk_bytes) {
                return Err(fail(
                    path,
                    format!(
                        "key `{key}`: chunk shape {chunk:?} declares more bytes than the \
                         {file_len}-byte file can hold (at most {limit}); the file is corrupt"
                    ),
                ));
            }
        }
        return Ok(());
    }
    match declared {
        Some(bytes) if bytes <= limit => Ok(()),
        _ => Err(fail(
            path,
            format!(
                "key `{key}`: shape {shape:?} declares {} bytes, more than a {file_len}-byte \
                 file can hold even compressed (at most {limit}); the file is corrupt",
                declared.map_or("over 2^64".to_string(), |b| b.to_string())
            ),
        )),
    }
}

fn h5_array(path: &Path, file: &File, key: &str) -> Result<Option<Array>> {
    let ds = match file.dataset(key) {
        Ok(d) => d,
        Err(_) => return Ok(None),
    };
    let err = |e: hdf5_pure::Error| fail(path, format!("key `{key}`: {e}"));
    let shape: Vec<usize> = ds
        .shape()
        .map_err(err)?
        .into_iter()
        .map(|d| d as usize)
        .collect();
    let dtype = ds.dtype().map_err(err)?;
    check_declared_size(path, key, &ds, &shape, &dtype)?;
    let values: Vec<f32> = match dtype {
        DType::F32 => ds.read_f32().map_err(err)?,
        DType::F64 => ds
            .read_f64()
            .map_err(err)?
            .into_iter()
            .map(|v| v as f32)
            .collect(),
        DType::U8 | DType::I8 | DType::Enum(_) => ds
            .read_u8()
            .map_err(err)?
            .into_iter()
            .map(f32::from)
            .collect(),
        DType::I32 | DType::I64 | DType::I16 | DType::U16 | DType::U32 => ds
            .read_i64()
            .map_err(err)?
            .into_iter()
            .map(|v| v as f32)
            .collect(),
        other => {
            return Err(fail(
                path,
                format!(
                    "key `{key}`: expected a float, integer or bool dataset, found dtype {other:?}"
                ),
            ))
        }
    };
    let expected: usize = shape.iter().product();
    if values.len() != expected {
        return Err(fail(
            path,
            format!(
                "key `{key}`: shape {shape:?} needs {expected} values, read {}",
                values.len()
            ),
        ));
    }
    Ok(Some(Array { shape, values }))
}

fn open_h5(path: &Path) -> Result<File> {
    if !path.exists() {
        return Err(Error::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        });
    }
    let file = File::open_streaming(path)
        .map_err(|e| fail(path, format!("not a readable HDF5 file: {e}")))?;
    // A cut-off file (an interrupted download or copy) can still parse when the cut falls
    // after the keys a reader visits; libhdf5 refuses it by the end-of-file address the
    // superblock stores, and so do we.
    let sb = file.superblock();
    let stored_end = sb.base_address.get().saturating_add(sb.eof_address);
    let actual = std::fs::metadata(path)
        .map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?
        .len();
    if sb.eof_address != u64::MAX && actual < stored_end {
        return Err(fail(
            path,
            format!(
                "truncated: its superblock says the file ends at byte {stored_end}, but it has \
                 {actual} bytes (an interrupted download or copy?)"
            ),
        ));
    }
    Ok(file)
}

/// The recipe field that says a dataset's rows are already `d4rl.qlearning_dataset`'s
/// transitions (read from a D4RL file without `next_observations`, whose timeout steps and
/// last step were dropped as that function drops them).
pub const QLEARNING_ORDER: &str = "rows_are_qlearning_dataset_order";

/// Reads a D4RL-layout HDF5 file (as `d4rl` or h5py writes it).
pub fn read_d4rl_hdf5(path: impl AsRef<Path>) -> Result<OfflineDataset> {
    let path = path.as_ref();
    let file = open_h5(path)?;
    assemble_d4rl(path, &mut |k| h5_array(path, &file, k), "d4rl-hdf5")
}

/// Rows per chunk of the 2-D datasets pbrl writes. hdf5-pure 0.47 encodes a chunk dimension
/// of 65 536 or more with the wrong byte width in the layout message, and libhdf5 (h5py,
/// D4RL, Minari) then refuses the dataset ("stored chunk dimension encoding length does not
/// match value calculated from chunk dimensions"); below 65 536 its files read everywhere
/// (tested with h5py). 16 384 rows of 39 floats are 2.5 MB per chunk.
pub const HDF5_CHUNK_ROWS: u64 = 16_384;

/// Writes `dataset` in the D4RL HDF5 layout (gzip-compressed chunks of at most
/// [`HDF5_CHUNK_ROWS`] rows; `terminals` and `timeouts` as h5py's booleans, an enum over
/// `int8` with members FALSE = 0 and TRUE = 1, which numpy reads as `bool`), with its source,
/// recipe and content hash as attributes. Written to a temporary file and renamed, so a
/// crash never leaves half a file.
pub fn write_d4rl_hdf5(dataset: &OfflineDataset, path: impl AsRef<Path>) -> Result<()> {
    let path = path.as_ref();
    let c = dataset.columns();
    let n = dataset.len() as u64;
    let mut fb = FileBuilder::new();
    let chunk = n.clamp(1, HDF5_CHUNK_ROWS);
    fb.create_dataset("observations")
        .with_f32_data(&c.observations)
        .with_shape(&[n, c.obs_dim as u64])
        .with_chunks(&[chunk, c.obs_dim as u64])
        .with_deflate(4);
    fb.create_dataset("actions")
        .with_f32_data(&c.actions)
        .with_shape(&[n, c.act_dim as u64])
        .with_chunks(&[chunk, c.act_dim as u64])
        .with_deflate(4);
    fb.create_dataset("next_observations")
        .with_f32_data(&c.next_observations)
        .with_shape(&[n, c.obs_dim as u64])
        .with_chunks(&[chunk, c.obs_dim as u64])
        .with_deflate(4);
    if let Some(r) = &c.rewards {
        fb.create_dataset("rewards")
            .with_f32_data(r)
            .with_shape(&[n]);
    }
    let as_u8 = |v: &[bool]| v.iter().map(|&b| u8::from(b)).collect::<Vec<u8>>();
    let h5py_bool = hdf5_pure::EnumTypeBuilder::with_base(hdf5_pure::make_i8_type())
        .value("FALSE", 0)
        .value("TRUE", 1)
        .build()
        .map_err(|e| fail(path, format!("cannot build the boolean type: {e}")))?;
    fb.create_dataset("terminals")
        .with_enum_u8_data(h5py_bool.clone(), &as_u8(&c.terminals))
        .with_shape(&[n]);
    fb.create_dataset("timeouts")
        .with_enum_u8_data(h5py_bool, &as_u8(&c.timeouts))
        .with_shape(&[n]);
    let meta = dataset.metadata();
    fb.set_attr(
        "pbrl_source",
        hdf5_pure::AttrValue::String(meta.source.clone()),
    );
    fb.set_attr(
        "pbrl_recipe",
        hdf5_pure::AttrValue::String(meta.recipe.to_string()),
    );
    fb.set_attr("pbrl_hash", hdf5_pure::AttrValue::String(meta.hash.clone()));
    let bytes = fb
        .finish()
        .map_err(|e| fail(path, format!("cannot encode HDF5: {e}")))?;
    write_atomic(path, &bytes)
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::atomic::write_atomic(path, bytes).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a Minari dataset file (HDF5, one group `episode_<i>` per episode with
/// `observations [T+1, obs]` — or, for goal-conditioned datasets, an `observations` group of
/// arrays concatenated in [`DICT_OBSERVATION_ORDER`] — `actions [T, act]`, `rewards`, `terminations`, `truncations`).
pub fn read_minari_hdf5(path: impl AsRef<Path>) -> Result<OfflineDataset> {
    let path = path.as_ref();
    let file = open_h5(path)?;
    let root = file.root();
    let mut groups: Vec<(usize, String)> = root
        .groups()
        .map_err(|e| fail(path, e.to_string()))?
        .into_iter()
        .filter_map(|g| {
            g.strip_prefix("episode_")
                .and_then(|i| i.parse().ok())
                .map(|i| (i, g.clone()))
        })
        .collect();
    groups.sort();
    if groups.is_empty() {
        return Err(fail(
            path,
            "no `episode_<i>` groups: not a Minari dataset".into(),
        ));
    }
    let mut c: Option<DatasetColumns> = None;
    for (_, g) in &groups {
        let get = |k: &str| -> Result<Array> {
            h5_array(path, &file, &format!("{g}/{k}"))?
                .ok_or_else(|| fail(path, format!("group `{g}`: missing `{k}`")))
        };
        let (obs, act, rew, term, trunc) = (
            match h5_array(path, &file, &format!("{g}/observations"))? {
                Some(a) => a,
                None => dict_observations(path, &file, g)?,
            },
            get("actions")?,
            get("rewards")?,
            get("terminations")?,
            get("truncations")?,
        );
        let t = act.shape.first().copied().unwrap_or(0);
        let od = obs.shape.get(1).copied().unwrap_or(1);
        let ad = act.shape.get(1).copied().unwrap_or(1);
        if obs.shape.first() != Some(&(t + 1)) || t == 0 {
            return Err(fail(path, format!("group `{g}`: observations must have T + 1 = {} rows for {t} actions, found {:?}", t + 1, obs.shape)));
        }
        for (k, a) in [
            ("rewards", &rew),
            ("terminations", &term),
            ("truncations", &trunc),
        ] {
            if a.values.len() != t {
                return Err(fail(
                    path,
                    format!(
                        "group `{g}`: `{k}` must have {t} values, found {}",
                        a.values.len()
                    ),
                ));
            }
        }
        let cols = c.get_or_insert_with(|| DatasetColumns {
            obs_dim: od,
            act_dim: ad,
            observations: Vec::new(),
            actions: Vec::new(),
            next_observations: Vec::new(),
            rewards: Some(Vec::new()),
            terminals: Vec::new(),
            timeouts: Vec::new(),
            episode_offsets: vec![0],
        });
        if cols.obs_dim != od || cols.act_dim != ad {
            return Err(fail(
                path,
                format!(
                    "group `{g}`: widths {od}/{ad} differ from the first episode's {}/{}",
                    cols.obs_dim, cols.act_dim
                ),
            ));
        }
        cols.observations.extend_from_slice(&obs.values[..t * od]);
        cols.next_observations.extend_from_slice(&obs.values[od..]);
        cols.actions.extend_from_slice(&act.values);
        if let Some(r) = cols.rewards.as_mut() {
            r.extend_from_slice(&rew.values);
        }
        for i in 0..t {
            let te = term.values[i] != 0.0;
            cols.terminals.push(te);
            cols.timeouts
                .push(!te && (trunc.values[i] != 0.0 || i + 1 == t));
        }
        cols.episode_offsets.push(cols.terminals.len());
    }
    let c = c.ok_or_else(|| fail(path, "no episodes".into()))?;
    let recipe =
        serde_json::json!({ "read_from": path.display().to_string(), "format": "minari-hdf5" });
    OfflineDataset::from_columns(c, path.display().to_string(), recipe)
        .map_err(|e| fail(path, e.to_string()))
}

/// The order a Minari episode's Dict observation keys are concatenated in: `achieved_goal`,
/// `observation`, `desired_goal` (the simulator bridge's order for gymnasium-robotics dict
/// observations, so a policy trained on the file sees what the bridge hands it), then any
/// other keys sorted by name.
pub const DICT_OBSERVATION_ORDER: [&str; 3] = ["achieved_goal", "observation", "desired_goal"];

/// A Minari episode's Dict observation (`{g}/observations` a group of `[T+1, d_k]` arrays),
/// concatenated per row in [`DICT_OBSERVATION_ORDER`].
fn dict_observations(path: &Path, file: &File, g: &str) -> Result<Array> {
    let at = format!("{g}/observations");
    let group = file
        .group(&at)
        .map_err(|_| fail(path, format!("group `{g}`: missing `observations`")))?;
    let mut keys = group
        .datasets()
        .map_err(|e| fail(path, format!("`{at}`: {e}")))?;
    if keys.is_empty() {
        return Err(fail(
            path,
            format!("`{at}`: an observation group with no arrays"),
        ));
    }
    keys.sort_by_key(|k| {
        let rank = DICT_OBSERVATION_ORDER
            .iter()
            .position(|o| o == k)
            .unwrap_or(DICT_OBSERVATION_ORDER.len());
        (rank, k.clone())
    });
    let mut parts = Vec::with_capacity(keys.len());
    for k in &keys {
        let a = h5_array(path, file, &format!("{at}/{k}"))?
            .ok_or_else(|| fail(path, format!("`{at}/{k}`: not an array")))?;
        let rows = a.shape.first().copied().unwrap_or(0);
        let width = a
            .shape
            .get(1..)
            .map_or(1, |s| s.iter().product::<usize>().max(1));
        parts.push((k, rows, width, a.values));
    }
    let rows = parts[0].1;
    if let Some((k, r, ..)) = parts.iter().find(|p| p.1 != rows) {
        return Err(fail(
            path,
            format!(
                "`{at}/{k}` has {r} rows where `{at}/{}` has {rows}",
                parts[0].0
            ),
        ));
    }
    let width: usize = parts.iter().map(|p| p.2).sum();
    let mut values = Vec::with_capacity(rows * width);
    for r in 0..rows {
        for (_, _, w, v) in &parts {
            values.extend_from_slice(&v[r * w..(r + 1) * w]);
        }
    }
    Ok(Array {
        shape: vec![rows, width],
        values,
    })
}

/// Parses one `.npy` member.
fn parse_npy(path: &Path, key: &str, bytes: &[u8]) -> Result<Array> {
    let bad = |p: String| fail(path, format!("member `{key}.npy`: {p}"));
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("not an .npy array (bad magic)".into()));
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(bad(format!("unsupported .npy version {v}"))),
    };
    let header = bytes
        .get(start..start + hlen)
        .ok_or_else(|| bad("truncated header".into()))?;
    let header = String::from_utf8_lossy(header);
    let field = |name: &str| -> Option<&str> {
        let i = header.find(&format!("'{name}'"))? + name.len() + 2;
        let rest = header[i..].trim_start().strip_prefix(':')?.trim_start();
        Some(rest)
    };
    let descr = field("descr")
        .and_then(|r| r.strip_prefix('\''))
        .and_then(|r| r.split('\'').next())
        .ok_or_else(|| bad("header without descr".into()))?;
    let fortran = field("fortran_order").is_some_and(|r| r.starts_with("True"));
    let shape_text = field("shape")
        .and_then(|r| r.strip_prefix('('))
        .and_then(|r| r.split(')').next())
        .ok_or_else(|| bad("header without shape".into()))?;
    let shape: Vec<usize> = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse()
                .map_err(|_| bad(format!("bad shape `{shape_text}`")))
        })
        .collect::<Result<_>>()?;
    let data = &bytes[start + hlen..];
    let count: usize = shape.iter().product();
    let arr = crate::pickle::NdArray {
        dtype: match descr.strip_prefix('|') {
            Some(rest) => format!("<{rest}"),
            None => descr.to_string(),
        },
        shape: shape.clone(),
        fortran,
        data: data.to_vec(),
    };
    let values: Vec<f32> = match descr.as_bytes().get(1) {
        Some(b'f') => arr
            .to_f64()
            .map_err(bad)?
            .into_iter()
            .map(|v| v as f32)
            .collect(),
        Some(b'b' | b'u' | b'i') => arr
            .to_i64()
            .map_err(bad)?
            .into_iter()
            .map(|v| v as f32)
            .collect(),
        _ => {
            return Err(bad(format!(
                "expected a float, integer or bool array, found dtype {descr}"
            )))
        }
    };
    if values.len() != count {
        return Err(bad(format!(
            "shape {shape:?} needs {count} values, found {}",
            values.len()
        )));
    }
    Ok(Array { shape, values })
}

/// Reads an `.npz` archive with the D4RL keys (compressed or not).
pub fn read_npz(path: impl AsRef<Path>) -> Result<OfflineDataset> {
    let path = path.as_ref();
    let f = std::fs::File::open(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut zip = zip::ZipArchive::new(f)
        .map_err(|e| fail(path, format!("not a readable .npz (zip) archive: {e}")))?;
    assemble_d4rl(
        path,
        &mut |key| {
            let mut member = match zip.by_name(&format!("{key}.npy")) {
                Ok(m) => m,
                Err(zip::result::ZipError::FileNotFound) => return Ok(None),
                Err(e) => return Err(fail(path, format!("member `{key}.npy`: {e}"))),
            };
            let mut bytes = Vec::new();
            member
                .read_to_end(&mut bytes)
                .map_err(|e| fail(path, format!("member `{key}.npy`: {e}")))?;
            parse_npy(path, key, &bytes).map(Some)
        },
        "npz",
    )
}

fn npy_bytes(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let shape_text = match shape {
        [n] => format!("({n},)"),
        s => format!(
            "({})",
            s.iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_text}, }}");
    // Pad so that the data starts on a 64-byte boundary, ending the header with a newline.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

/// Writes `dataset` as an `.npz` archive of the D4RL keys (`compressed`: numpy's
/// `savez_compressed`; otherwise `savez`), atomically.
pub fn write_npz(dataset: &OfflineDataset, path: impl AsRef<Path>, compressed: bool) -> Result<()> {
    let path = path.as_ref();
    let c = dataset.columns();
    let n = dataset.len();
    let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let bools = |v: &[bool]| v.iter().map(|&b| u8::from(b)).collect::<Vec<u8>>();
    let mut members: Vec<(&str, Vec<u8>)> = vec![
        (
            "observations",
            npy_bytes("<f4", &[n, c.obs_dim], &f32s(&c.observations)),
        ),
        (
            "actions",
            npy_bytes("<f4", &[n, c.act_dim], &f32s(&c.actions)),
        ),
        (
            "next_observations",
            npy_bytes("<f4", &[n, c.obs_dim], &f32s(&c.next_observations)),
        ),
        ("terminals", npy_bytes("|b1", &[n], &bools(&c.terminals))),
        ("timeouts", npy_bytes("|b1", &[n], &bools(&c.timeouts))),
    ];
    if let Some(r) = &c.rewards {
        members.push(("rewards", npy_bytes("<f4", &[n], &f32s(r))));
    }
    let mut buf = std::io::Cursor::new(Vec::new());
    {
        let mut zw = zip::ZipWriter::new(&mut buf);
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(if compressed {
                zip::CompressionMethod::Deflated
            } else {
                zip::CompressionMethod::Stored
            })
            .large_file(true);
        for (key, bytes) in &members {
            zw.start_file(format!("{key}.npy"), opts)
                .and_then(|_| zw.write_all(bytes).map_err(zip::result::ZipError::Io))
                .map_err(|e| fail(path, format!("writing member `{key}.npy`: {e}")))?;
        }
        zw.finish()
            .map_err(|e| fail(path, format!("finishing the archive: {e}")))?;
    }
    write_atomic(path, &buf.into_inner())
}
