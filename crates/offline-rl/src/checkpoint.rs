//! Crash-safe checkpoint files: every file is written to a temporary name, synced and
//! renamed; a `latest` pointer is switched last, so a run killed at any moment leaves the
//! previous complete checkpoint in place.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};

use crate::error::{Error, Result};

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` to `path` atomically (temporary file, fsync, rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    datasets::write_atomic(path, bytes).map_err(io(path))
}

/// Saves named f32 vectors as a safetensors file (atomically).
pub fn save_tensors(path: &Path, tensors: &[(&str, &[f32])]) -> Result<()> {
    let map: HashMap<String, Tensor> = tensors
        .iter()
        .map(|(name, data)| {
            Ok((
                (*name).to_string(),
                Tensor::from_slice(data, data.len(), &Device::Cpu)?,
            ))
        })
        .collect::<Result<_>>()?;
    let tmp = path.with_extension("safetensors.tmp");
    candle_core::safetensors::save(&map, &tmp)?;
    fs::File::open(&tmp)
        .and_then(|f| f.sync_all())
        .map_err(io(&tmp))?;
    fs::rename(&tmp, path).map_err(io(path))
}

/// Named f32 vectors of a safetensors file.
pub struct TensorFile {
    path: PathBuf,
    tensors: HashMap<String, Tensor>,
}

impl TensorFile {
    /// Reads `path`.
    pub fn load(path: &Path) -> Result<Self> {
        let tensors =
            candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| Error::Checkpoint {
                path: path.to_path_buf(),
                problem: format!("cannot read tensors: {e}"),
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            tensors,
        })
    }

    /// The tensor `name` as a flat vector of `len` values.
    pub fn get(&self, name: &str, len: usize) -> Result<Vec<f32>> {
        let fail = |problem: String| Error::Checkpoint {
            path: self.path.clone(),
            problem,
        };
        let t = self
            .tensors
            .get(name)
            .ok_or_else(|| fail(format!("tensor `{name}` is missing")))?;
        let v: Vec<f32> = t
            .flatten_all()
            .and_then(|t| t.to_vec1())
            .map_err(|e| fail(format!("tensor `{name}`: {e}")))?;
        if v.len() != len {
            return Err(fail(format!(
                "tensor `{name}`: expected {len} values, found {}",
                v.len()
            )));
        }
        Ok(v)
    }
}

/// Points `dir/latest` at checkpoint `name` and deletes checkpoints older than the
/// previous one (files `ckpt-*` not named `name` or `keep`).
pub fn commit_latest(dir: &Path, name: &str, keep: Option<&str>) -> Result<()> {
    write_atomic(&dir.join("latest"), name.as_bytes())?;
    let entries = fs::read_dir(dir).map_err(io(dir))?;
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        let stem = file.split('.').next().unwrap_or_default();
        if file.starts_with("ckpt-") && stem != name && Some(stem) != keep {
            let _ = fs::remove_file(entry.path());
        }
    }
    Ok(())
}

/// The checkpoint name `dir/latest` points at, if any.
pub fn read_latest(dir: &Path) -> Result<Option<String>> {
    let path = dir.join("latest");
    match fs::read_to_string(&path) {
        Ok(s) => Ok(Some(s.trim().to_string())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(Error::Io { path, source: e }),
    }
}
