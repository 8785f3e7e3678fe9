//! Decoding: the pickle virtual machine's opcodes run on a value stack, with nothing executed
//! (globals stay names; numpy's `_reconstruct` + state becomes an [`NdArray`]).

use std::path::Path;

use super::{kind_name, sign_extend, NdArray, PyValue};
use crate::error::{Error, Result};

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
    // A map, as Python's own memo: an index is a key, not a size (`LONG_BINPUT 2³²−1` must
    // not allocate four billion slots).
    let mut memo: std::collections::HashMap<usize, PyValue> = std::collections::HashMap::new();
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
    let put = |memo: &mut std::collections::HashMap<usize, PyValue>, i: usize, v: PyValue| {
        memo.insert(i, v);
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
                    .get(&i)
                    .cloned()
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
