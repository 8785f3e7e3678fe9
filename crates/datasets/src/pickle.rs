//! A small, safe reader for Python pickles (protocols 2–5) of the values preference-label
//! tools write: ints, floats, strings, bytes, lists, tuples, dicts and numpy arrays. It never
//! executes anything: globals are kept as names, `REDUCE`/`BUILD` as data, and numpy's
//! `_reconstruct` + state is recognised and decoded into an [`NdArray`].

use std::path::Path;

use crate::error::{Error, Result};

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

fn sign_extend(v: u64, size: usize, signed: bool) -> i64 {
    if !signed || size == 8 {
        return v as i64;
    }
    let shift = 64 - 8 * size as u32;
    ((v << shift) as i64) >> shift
}

/// Reads and decodes a pickle file.
pub fn read_pickle(path: impl AsRef<Path>) -> Result<PyValue> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_pickle(&bytes).map_err(|problem| Error::Format {
        path: path.to_path_buf(),
        problem: format!("not a readable pickle: {problem}"),
    })
}

enum Item {
    Mark,
    Value(PyValue),
}

struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl Reader<'_> {
    fn take(&mut self, n: usize) -> std::result::Result<&[u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or_else(|| {
                format!(
                    "truncated: needs {n} bytes at offset {}, file has {}",
                    self.pos,
                    self.b.len()
                )
            })?;
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u8(&mut self) -> std::result::Result<u8, String> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> std::result::Result<usize, String> {
        let s = self.take(2)?;
        Ok(u16::from_le_bytes([s[0], s[1]]) as usize)
    }
    fn u32(&mut self) -> std::result::Result<usize, String> {
        let s = self.take(4)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as usize)
    }
    fn u64(&mut self) -> std::result::Result<usize, String> {
        let s = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        usize::try_from(u64::from_le_bytes(a)).map_err(|_| "length overflows".to_string())
    }
    fn line(&mut self) -> std::result::Result<String, String> {
        let start = self.pos;
        while self.u8()? != b'\n' {}
        Ok(String::from_utf8_lossy(&self.b[start..self.pos - 1]).into_owned())
    }
}

fn utf8(b: &[u8]) -> std::result::Result<String, String> {
    String::from_utf8(b.to_vec()).map_err(|e| format!("invalid UTF-8 string: {e}"))
}

/// Decodes pickle bytes.
pub fn parse_pickle(bytes: &[u8]) -> std::result::Result<PyValue, String> {
    let mut r = Reader { b: bytes, pos: 0 };
    let mut stack: Vec<Item> = Vec::new();
    let mut memo: Vec<Option<PyValue>> = Vec::new();
    let pop = |stack: &mut Vec<Item>| -> std::result::Result<PyValue, String> {
        match stack.pop() {
            Some(Item::Value(v)) => Ok(v),
            Some(Item::Mark) => Err("unexpected MARK".into()),
            None => Err("stack underflow".into()),
        }
    };
    let pop_mark = |stack: &mut Vec<Item>| -> std::result::Result<Vec<PyValue>, String> {
        let mut out = Vec::new();
        loop {
            match stack.pop() {
                Some(Item::Mark) => break,
                Some(Item::Value(v)) => out.push(v),
                None => return Err("MARK not found".into()),
            }
        }
        out.reverse();
        Ok(out)
    };
    let put = |memo: &mut Vec<Option<PyValue>>, i: usize, v: PyValue| {
        if memo.len() <= i {
            memo.resize(i + 1, None);
        }
        memo[i] = Some(v);
    };
    loop {
        let at = r.pos;
        let op = r.u8()?;
        match op {
            0x80 => {
                let proto = r.u8()?;
                if proto > 5 {
                    return Err(format!("unsupported pickle protocol {proto}"));
                }
            }
            0x95 => {
                r.take(8)?;
            } // FRAME
            b'.' => return pop(&mut stack),
            b'(' => stack.push(Item::Mark),
            b'N' => stack.push(Item::Value(PyValue::None)),
            0x88 => stack.push(Item::Value(PyValue::Bool(true))),
            0x89 => stack.push(Item::Value(PyValue::Bool(false))),
            b'J' => {
                let s = r.take(4)?;
                stack.push(Item::Value(PyValue::Int(i64::from(i32::from_le_bytes([s[0], s[1], s[2], s[3]])))));
            }
            b'K' => {
                let v = r.u8()?;
                stack.push(Item::Value(PyValue::Int(i64::from(v))));
            }
            b'M' => {
                let v = r.u16()?;
                stack.push(Item::Value(PyValue::Int(v as i64)));
            }
            0x8a => {
                let n = r.u8()? as usize;
                let s = r.take(n)?;
                if n > 8 {
                    return Err(format!("LONG1 of {n} bytes does not fit in i64"));
                }
                let mut a = [0u8; 8];
                a[..n].copy_from_slice(s);
                let v = u64::from_le_bytes(a);
                stack.push(Item::Value(PyValue::Int(if n == 0 { 0 } else { sign_extend(v, n, true) })));
            }
            b'G' => {
                let s = r.take(8)?;
                let mut a = [0u8; 8];
                a.copy_from_slice(s);
                stack.push(Item::Value(PyValue::Float(f64::from_be_bytes(a))));
            }
            0x8c => {
                let n = r.u8()? as usize;
                let s = utf8(r.take(n)?)?;
                stack.push(Item::Value(PyValue::Str(s)));
            }
            b'X' => {
                let n = r.u32()?;
                let s = utf8(r.take(n)?)?;
                stack.push(Item::Value(PyValue::Str(s)));
            }
            0x8d => {
                let n = r.u64()?;
                let s = utf8(r.take(n)?)?;
                stack.push(Item::Value(PyValue::Str(s)));
            }
            b'U' => {
                let n = r.u8()? as usize;
                let s = r.take(n)?.iter().map(|&c| char::from(c)).collect();
                stack.push(Item::Value(PyValue::Str(s)));
            }
            b'T' => {
                let n = r.u32()?;
                let s = r.take(n)?.iter().map(|&c| char::from(c)).collect();
                stack.push(Item::Value(PyValue::Str(s)));
            }
            b'C' => {
                let n = r.u8()? as usize;
                stack.push(Item::Value(PyValue::Bytes(r.take(n)?.to_vec())));
            }
            b'B' => {
                let n = r.u32()?;
                stack.push(Item::Value(PyValue::Bytes(r.take(n)?.to_vec())));
            }
            0x8e => {
                let n = r.u64()?;
                stack.push(Item::Value(PyValue::Bytes(r.take(n)?.to_vec())));
            }
            b')' => stack.push(Item::Value(PyValue::Tuple(Vec::new()))),
            b']' => stack.push(Item::Value(PyValue::List(Vec::new()))),
            b'}' => stack.push(Item::Value(PyValue::Dict(Vec::new()))),
            b't' => {
                let items = pop_mark(&mut stack)?;
                stack.push(Item::Value(PyValue::Tuple(items)));
            }
            b'l' => {
                let items = pop_mark(&mut stack)?;
                stack.push(Item::Value(PyValue::List(items)));
            }
            0x85..=0x87 => {
                let n = usize::from(op - 0x84);
                let mut items = Vec::with_capacity(n);
                for _ in 0..n {
                    items.push(pop(&mut stack)?);
                }
                items.reverse();
                stack.push(Item::Value(PyValue::Tuple(items)));
            }
            b'a' | b'e' => {
                let items = if op == b'a' { vec![pop(&mut stack)?] } else { pop_mark(&mut stack)? };
                match stack.last_mut() {
                    Some(Item::Value(PyValue::List(l))) => l.extend(items),
                    _ => return Err(format!("APPEND(S) at offset {at} without a list")),
                }
            }
            b's' | b'u' => {
                let items = if op == b's' {
                    let v = pop(&mut stack)?;
                    let k = pop(&mut stack)?;
                    vec![k, v]
                } else {
                    pop_mark(&mut stack)?
                };
                match stack.last_mut() {
                    Some(Item::Value(PyValue::Dict(d))) => {
                        let mut it = items.into_iter();
                        while let (Some(k), Some(v)) = (it.next(), it.next()) {
                            d.push((k, v));
                        }
                    }
                    _ => return Err(format!("SETITEM(S) at offset {at} without a dict")),
                }
            }
            0x94 => {
                let v = match stack.last() {
                    Some(Item::Value(v)) => v.clone(),
                    _ => return Err("MEMOIZE on an empty stack".into()),
                };
                let i = memo.len();
                put(&mut memo, i, v);
            }
            b'q' | b'r' => {
                let i = if op == b'q' { r.u8()? as usize } else { r.u32()? };
                let v = match stack.last() {
                    Some(Item::Value(v)) => v.clone(),
                    _ => return Err("PUT on an empty stack".into()),
                };
                put(&mut memo, i, v);
            }
            b'h' | b'j' => {
                let i = if op == b'h' { r.u8()? as usize } else { r.u32()? };
                let v = memo
                    .get(i)
                    .cloned()
                    .flatten()
                    .ok_or_else(|| format!("GET of unknown memo entry {i}"))?;
                stack.push(Item::Value(v));
            }
            b'0' => {
                stack.pop();
            }
            b'2' => match stack.last() {
                Some(Item::Value(v)) => {
                    let v = v.clone();
                    stack.push(Item::Value(v));
                }
                _ => return Err("DUP on an empty stack".into()),
            },
            b'c' => {
                let module = r.line()?;
                let name = r.line()?;
                stack.push(Item::Value(PyValue::Global(format!("{module}.{name}"))));
            }
            0x93 => {
                let name = pop(&mut stack)?;
                let module = pop(&mut stack)?;
                match (module, name) {
                    (PyValue::Str(m), PyValue::Str(n)) => stack.push(Item::Value(PyValue::Global(format!("{m}.{n}")))),
                    _ => return Err("STACK_GLOBAL needs two strings".into()),
                }
            }
            b'R' | 0x81 => {
                let args = pop(&mut stack)?;
                let callable = pop(&mut stack)?;
                stack.push(Item::Value(PyValue::Object {
                    callable: Box::new(callable),
                    args: Box::new(args),
                    state: None,
                }));
            }
            b'b' => {
                let state = pop(&mut stack)?;
                let obj = pop(&mut stack)?;
                stack.push(Item::Value(build(obj, state)?));
            }
            other => {
                return Err(format!(
                    "unsupported pickle opcode 0x{other:02x} at offset {at} (this reader handles numbers, strings, containers and numpy arrays)"
                ))
            }
        }
    }
}

fn is_reconstruct(callable: &PyValue) -> bool {
    matches!(callable, PyValue::Global(g) if g.ends_with("multiarray._reconstruct"))
}

fn dtype_string(v: &PyValue) -> Option<String> {
    match v {
        PyValue::Object {
            callable,
            args,
            state,
        } if matches!(&**callable, PyValue::Global(g) if g.ends_with(".dtype")) => {
            let code = match &**args {
                PyValue::Tuple(a) => match a.first() {
                    Some(PyValue::Str(s)) => s.clone(),
                    _ => return None,
                },
                _ => return None,
            };
            let order = match state.as_deref() {
                Some(PyValue::Tuple(s)) => match s.get(1) {
                    Some(PyValue::Str(o)) => o.clone(),
                    _ => "<".into(),
                },
                _ => "<".into(),
            };
            let order = if order == "|" || order == "=" {
                "<".to_string()
            } else {
                order
            };
            let (kind, size) = code.split_at(1);
            Some(format!("{order}{kind}{size}"))
        }
        _ => None,
    }
}

fn build(obj: PyValue, state: PyValue) -> std::result::Result<PyValue, String> {
    match obj {
        PyValue::Object { callable, args, .. } if is_reconstruct(&callable) => {
            let PyValue::Tuple(s) = state else {
                return Err("numpy array state is not a tuple".into());
            };
            if s.len() < 5 {
                return Err(format!(
                    "numpy array state has {} fields, expected 5",
                    s.len()
                ));
            }
            let shape = match &s[1] {
                PyValue::Tuple(d) => d
                    .iter()
                    .map(|x| match x {
                        PyValue::Int(i) if *i >= 0 => Ok(*i as usize),
                        _ => Err("bad numpy shape".to_string()),
                    })
                    .collect::<std::result::Result<Vec<_>, _>>()?,
                _ => return Err("numpy shape is not a tuple".into()),
            };
            let dtype = dtype_string(&s[2]).ok_or("unsupported numpy dtype object")?;
            let fortran = matches!(s[3], PyValue::Bool(true));
            let data = match &s[4] {
                PyValue::Bytes(b) => b.clone(),
                PyValue::Str(st) => st.chars().map(|c| c as u32 as u8).collect(),
                PyValue::List(_) => return Err("object arrays are not supported".into()),
                _ => return Err("numpy data is not bytes".into()),
            };
            let _ = args;
            Ok(PyValue::Array(NdArray {
                dtype,
                shape,
                fortran,
                data,
            }))
        }
        PyValue::Object { callable, args, .. } => Ok(PyValue::Object {
            callable,
            args,
            state: Some(Box::new(state)),
        }),
        other => Err(format!("BUILD on a {}", kind_name(&other))),
    }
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

#[cfg(test)]
mod tests {
    use super::*;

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
