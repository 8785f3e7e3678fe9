//! Encoding: protocol-3 pickles of [`PyValue`]s, numpy arrays as `_reconstruct` calls that
//! Python's own `pickle.load` reads back.

use std::path::Path;

use super::{kind_name, NdArray, PyValue};
use crate::error::{Error, Result};

/// Pickles `value` (protocol 3) the way Python writes the values label tools store: `None`,
/// bools, ints, floats, strings, bytes, lists, tuples, dicts and numpy arrays (as numpy's
/// own `_reconstruct` + state, so `pickle.load` with numpy installed returns an
/// `ndarray`). Globals and other objects are refused.
pub fn write_pickle_bytes(value: &PyValue) -> std::result::Result<Vec<u8>, String> {
    let mut out = vec![0x80, 3];
    emit(value, &mut out)?;
    out.push(b'.');
    Ok(out)
}

/// [`write_pickle_bytes`] into `path`, atomically (a temporary file renamed into place).
pub fn write_pickle(value: &PyValue, path: impl AsRef<Path>) -> Result<()> {
    let path = path.as_ref();
    let bytes = write_pickle_bytes(value).map_err(|problem| Error::Format {
        path: path.to_path_buf(),
        problem,
    })?;
    crate::atomic::write_atomic(path, &bytes).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn emit_str(s: &str, out: &mut Vec<u8>) {
    out.push(b'X');
    out.extend_from_slice(&(s.len() as u32).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

fn emit_global(module: &str, name: &str, out: &mut Vec<u8>) {
    out.push(b'c');
    out.extend_from_slice(module.as_bytes());
    out.push(b'\n');
    out.extend_from_slice(name.as_bytes());
    out.push(b'\n');
}

fn emit(value: &PyValue, out: &mut Vec<u8>) -> std::result::Result<(), String> {
    match value {
        PyValue::None => out.push(b'N'),
        PyValue::Bool(b) => out.push(if *b { 0x88 } else { 0x89 }),
        PyValue::Int(i) => match i32::try_from(*i) {
            Ok(small) => {
                out.push(b'J');
                out.extend_from_slice(&small.to_le_bytes());
            }
            Err(_) => {
                // LONG1: 8 little-endian two's-complement bytes.
                out.extend_from_slice(&[0x8a, 8]);
                out.extend_from_slice(&i.to_le_bytes());
            }
        },
        PyValue::Float(f) => {
            out.push(b'G');
            out.extend_from_slice(&f.to_be_bytes());
        }
        PyValue::Str(s) => emit_str(s, out),
        PyValue::Bytes(b) => {
            out.push(b'B');
            out.extend_from_slice(&(b.len() as u32).to_le_bytes());
            out.extend_from_slice(b);
        }
        PyValue::List(items) => {
            out.push(b']');
            if !items.is_empty() {
                out.push(b'(');
                for v in items {
                    emit(v, out)?;
                }
                out.push(b'e');
            }
        }
        PyValue::Tuple(items) => {
            out.push(b'(');
            for v in items {
                emit(v, out)?;
            }
            out.push(b't');
        }
        PyValue::Dict(items) => {
            out.push(b'}');
            if !items.is_empty() {
                out.push(b'(');
                for (k, v) in items {
                    emit(k, out)?;
                    emit(v, out)?;
                }
                out.push(b'u');
            }
        }
        PyValue::Array(a) => {
            let (order, code) = a.dtype.split_at(1);
            let width: usize = code[1..]
                .parse()
                .map_err(|_| format!("unsupported numpy dtype {:?}", a.dtype))?;
            if !matches!(order, "<" | "|" | ">") || a.data.len() != a.len() * width {
                return Err(format!(
                    "numpy array of dtype {:?} and shape {:?} holds {} bytes",
                    a.dtype,
                    a.shape,
                    a.data.len()
                ));
            }
            // numpy.core.multiarray._reconstruct(numpy.ndarray, (0,), b'b')
            emit_global("numpy.core.multiarray", "_reconstruct", out);
            emit_global("numpy", "ndarray", out);
            out.extend_from_slice(b"(J");
            out.extend_from_slice(&0i32.to_le_bytes());
            out.push(b't');
            out.extend_from_slice(&[b'C', 1, b'b']);
            out.push(0x87); // TUPLE3
            out.push(b'R');
            // state: (1, shape, dtype, fortran, data)
            out.push(b'(');
            emit(&PyValue::Int(1), out)?;
            let shape: Vec<PyValue> = a.shape.iter().map(|&d| PyValue::Int(d as i64)).collect();
            emit(&PyValue::Tuple(shape), out)?;
            // numpy.dtype(code, False, True) with state (3, order, None, None, None, -1, -1, 0)
            emit_global("numpy", "dtype", out);
            out.push(b'(');
            emit_str(code, out);
            out.extend_from_slice(&[0x89, 0x88, b't', b'R']);
            out.push(b'(');
            emit(&PyValue::Int(3), out)?;
            emit_str(order, out);
            out.extend_from_slice(b"NNN");
            for v in [-1, -1, 0] {
                emit(&PyValue::Int(v), out)?;
            }
            out.extend_from_slice(b"tb");
            emit(&PyValue::Bool(a.fortran), out)?;
            emit(&PyValue::Bytes(a.data.clone()), out)?;
            out.extend_from_slice(b"tb");
        }
        PyValue::Global(_) | PyValue::Object { .. } => {
            return Err(format!(
                "cannot pickle a {}: only plain values and numpy arrays",
                kind_name(value)
            ))
        }
    }
    Ok(())
}

impl NdArray {
    /// A 1-d array of `<i4` (`wide = false`) or `<i8` integers.
    pub fn from_i64(values: &[i64], wide: bool) -> std::result::Result<NdArray, String> {
        let data = if wide {
            values.iter().flat_map(|v| v.to_le_bytes()).collect()
        } else {
            let mut d = Vec::with_capacity(4 * values.len());
            for &v in values {
                let small = i32::try_from(v).map_err(|_| format!("{v} does not fit in int32"))?;
                d.extend_from_slice(&small.to_le_bytes());
            }
            d
        };
        Ok(NdArray {
            dtype: if wide { "<i8" } else { "<i4" }.into(),
            shape: vec![values.len()],
            fortran: false,
            data,
        })
    }
}
