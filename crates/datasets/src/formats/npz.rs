//! numpy `.npz` archives of the D4RL keys (read and write, compressed or not).

use std::io::{Read, Write};
use std::path::Path;

use super::{assemble_d4rl, fail, write_atomic, Array};
use crate::dataset::OfflineDataset;
use crate::error::{Error, Result};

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
