//! The HDF5 files: D4RL's layout (read and write) and Minari's (read), through `hdf5-pure`.

use std::path::Path;

use hdf5_pure::{DType, File, FileBuilder};

use super::{assemble_d4rl, fail, write_atomic, Array};
use crate::dataset::{DatasetColumns, OfflineDataset};
use crate::error::{Error, Result};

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
