//! A small, safe reader for Python pickles (protocols 2–5) of the values preference-label
//! tools write: ints, floats, strings, bytes, lists, tuples, dicts and numpy arrays. It never
//! executes anything: globals are kept as names, `REDUCE`/`BUILD` as data, and numpy's
//! `_reconstruct` + state is recognised and decoded into an [`NdArray`].

mod read;
mod write;

pub use read::{parse_pickle, read_pickle};
pub use write::{write_pickle, write_pickle_bytes};

/// A decoded pickle value.
#[derive(Debug, Clone, PartialEq)]
pub enum PyValue {
    /// `None`.
    None,
    /// A bool.
    Bool(bool),
    /// An int that fits in i64.
    Int(i64),
    /// A float.
    Float(f64),
    /// A str.
    Str(String),
    /// bytes.
    Bytes(Vec<u8>),
    /// A list.
    List(Vec<PyValue>),
    /// A tuple.
    Tuple(Vec<PyValue>),
    /// A dict, in insertion order.
    Dict(Vec<(PyValue, PyValue)>),
    /// A numpy array.
    Array(NdArray),
    /// A global reference `module.name`.
    Global(String),
    /// `callable(*args)`, not executed; `state` from a later `BUILD`.
    Object {
        /// The callable (usually a `Global`).
        callable: Box<PyValue>,
        /// Its arguments.
        args: Box<PyValue>,
        /// The state set by `BUILD`, if any.
        state: Option<Box<PyValue>>,
    },
}

/// A numpy array: dtype string (`<i8`, `<f4`, `|b1`…), shape, raw C- or Fortran-order bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    /// Byte order and type code, e.g. `<i8`.
    pub dtype: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Fortran (column-major) order.
    pub fortran: bool,
    /// The raw element bytes.
    pub data: Vec<u8>,
}

impl NdArray {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// Whether there are no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn item_size(&self) -> Option<usize> {
        self.dtype.get(2..)?.parse().ok()
    }

    fn check(&self) -> std::result::Result<(usize, bool), String> {
        let size = self
            .item_size()
            .ok_or_else(|| format!("unsupported dtype {}", self.dtype))?;
        if self.data.len() != size * self.len() {
            return Err(format!(
                "dtype {} with shape {:?} needs {} bytes, found {}",
                self.dtype,
                self.shape,
                size * self.len(),
                self.data.len()
            ));
        }
        Ok((size, self.dtype.starts_with('>')))
    }

    /// The elements as i64 (integer and bool dtypes), in C order.
    pub fn to_i64(&self) -> std::result::Result<Vec<i64>, String> {
        let (size, big) = self.check()?;
        let kind = self.dtype.as_bytes().get(1).copied().unwrap_or(b'?');
        if !matches!(kind, b'i' | b'u' | b'b') {
            return Err(format!(
                "expected an integer array, found dtype {}",
                self.dtype
            ));
        }
        let vals: Vec<i64> = self
            .data
            .chunks_exact(size)
            .map(|c| {
                let mut b = [0u8; 8];
                if big {
                    b[8 - size..].copy_from_slice(c);
                    let v = u64::from_be_bytes(b);
                    sign_extend(v, size, kind == b'i')
                } else {
                    b[..size].copy_from_slice(c);
                    let v = u64::from_le_bytes(b);
                    sign_extend(v, size, kind == b'i')
                }
            })
            .collect();
        Ok(self.c_order(vals))
    }

    /// The elements as f64 (float and integer dtypes), in C order.
    pub fn to_f64(&self) -> std::result::Result<Vec<f64>, String> {
        let (size, big) = self.check()?;
        match (self.dtype.as_bytes().get(1), size) {
            (Some(b'f'), 8) => Ok(self.c_order(
                self.data
                    .chunks_exact(8)
                    .map(|c| {
                        let a: [u8; 8] = c.try_into().unwrap_or([0; 8]);
                        if big {
                            f64::from_be_bytes(a)
                        } else {
                            f64::from_le_bytes(a)
                        }
                    })
                    .collect(),
            )),
            (Some(b'f'), 4) => Ok(self.c_order(
                self.data
                    .chunks_exact(4)
                    .map(|c| {
                        let a: [u8; 4] = c.try_into().unwrap_or([0; 4]);
                        f64::from(if big {
                            f32::from_be_bytes(a)
                        } else {
                            f32::from_le_bytes(a)
                        })
                    })
                    .collect(),
            )),
            _ => self
                .to_i64()
                .map(|v| v.into_iter().map(|x| x as f64).collect())
                .map_err(|_| format!("expected a numeric array, found dtype {}", self.dtype)),
        }
    }

    fn c_order<T: Copy>(&self, v: Vec<T>) -> Vec<T> {
        if !self.fortran || self.shape.len() < 2 {
            return v;
        }
        // Transpose column-major into row-major.
        let (rows, cols) = (self.shape[0], self.len() / self.shape[0].max(1));
        let mut out = Vec::with_capacity(v.len());
        for r in 0..rows {
            for c in 0..cols {
                out.push(v[c * rows + r]);
            }
        }
        out
    }
}

pub(super) fn sign_extend(v: u64, size: usize, signed: bool) -> i64 {
    if !signed || size == 8 {
        return v as i64;
    }
    let shift = 64 - 8 * size as u32;
    ((v << shift) as i64) >> shift
}

/// A short name of a value's kind, for error messages.
pub fn kind_name(v: &PyValue) -> &'static str {
    match v {
        PyValue::None => "None",
        PyValue::Bool(_) => "bool",
        PyValue::Int(_) => "int",
        PyValue::Float(_) => "float",
        PyValue::Str(_) => "str",
        PyValue::Bytes(_) => "bytes",
        PyValue::List(_) => "list",
        PyValue::Tuple(_) => "tuple",
        PyValue::Dict(_) => "dict",
        PyValue::Array(_) => "numpy array",
        PyValue::Global(_) => "global",
        PyValue::Object { .. } => "object",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_memo_index_is_a_key_not_a_size() {
        // Found by pbrl-fuzz: `LONG_BINPUT 0xffffffff` resized a memo vector to four billion
        // slots (a 54 GB allocation, then an abort). Python's memo is a dict.
        let bytes: &[u8] = &[
            0x80, 0x02, b'K', 0x07, b'r', 0xff, 0xff, 0xff, 0xff, b'j', 0xff, 0xff, 0xff, 0xff,
            0x86, b'.',
        ];
        assert_eq!(
            parse_pickle(bytes).unwrap(),
            PyValue::Tuple(vec![PyValue::Int(7), PyValue::Int(7)])
        );
    }

    #[test]
    fn decodes_a_hand_written_protocol_2_pickle() {
        // pickle.dumps([1, -2, 300, 70000, 1.5, "ab", (True, None)], protocol=2)
        let bytes: &[u8] = &[
            0x80, 0x02, b']', b'q', 0x00, b'(', b'K', 0x01, b'J', 0xfe, 0xff, 0xff, 0xff, b'M',
            0x2c, 0x01, b'J', 0x70, 0x11, 0x01, 0x00, b'G', 0x3f, 0xf8, 0, 0, 0, 0, 0, 0, b'X',
            0x02, 0, 0, 0, b'a', b'b', 0x88, b'N', 0x86, b'e', b'.',
        ];
        let v = parse_pickle(bytes).unwrap();
        assert_eq!(
            v,
            PyValue::List(vec![
                PyValue::Int(1),
                PyValue::Int(-2),
                PyValue::Int(300),
                PyValue::Int(70000),
                PyValue::Float(1.5),
                PyValue::Str("ab".into()),
                PyValue::Tuple(vec![PyValue::Bool(true), PyValue::None]),
            ])
        );
    }

    #[test]
    fn truncated_and_unknown_input_are_errors_not_panics() {
        assert!(parse_pickle(&[0x80, 0x04, 0x95])
            .unwrap_err()
            .contains("truncated"));
        assert!(parse_pickle(&[0x80, 0x02, 0xff])
            .unwrap_err()
            .contains("unsupported pickle opcode"));
        assert!(parse_pickle(&[]).is_err());
        assert!(parse_pickle(b".").unwrap_err().contains("underflow"));
    }

    #[test]
    fn arrays_decode_in_every_layout() {
        let a = NdArray {
            dtype: "<i4".into(),
            shape: vec![2, 2],
            fortran: true,
            data: [1i32, 3, 2, 4]
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect(),
        };
        assert_eq!(a.to_i64().unwrap(), vec![1, 2, 3, 4]);
        let b = NdArray {
            dtype: ">i2".into(),
            shape: vec![2],
            fortran: false,
            data: vec![0xff, 0xfe, 0x00, 0x05],
        };
        assert_eq!(b.to_i64().unwrap(), vec![-2, 5]);
        let f = NdArray {
            dtype: "<f8".into(),
            shape: vec![1],
            fortran: false,
            data: 0.5f64.to_le_bytes().to_vec(),
        };
        assert_eq!(f.to_f64().unwrap(), vec![0.5]);
        assert!(f.to_i64().is_err());
        let bad = NdArray {
            dtype: "<i8".into(),
            shape: vec![3],
            fortran: false,
            data: vec![0; 8],
        };
        assert!(bad.to_i64().unwrap_err().contains("needs 24 bytes"));
    }
}
