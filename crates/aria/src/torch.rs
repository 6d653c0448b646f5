//! Reader of `torch.save` files holding tensors, from memory.
//!
//! A `torch.save` file (PyTorch >= 1.6) is a zip archive: `<prefix>/data.pkl` is a pickle
//! (protocol 2) of the saved object in which every tensor is a call of
//! `torch._utils._rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks)`, and
//! each storage is a persistent id `('storage', torch.<Type>Storage, key, location, numel)`
//! whose little-endian bytes are the entry `<prefix>/data/<key>`. This module runs the small
//! subset of the pickle machine that such files use and returns the object as a [`Value`]; it
//! calls no other Python callable, so a file cannot make it do anything but build values.
//!
//! ATEK writes every tensor of a WebDataset sample this way (one tensor per `.pth` member).

use std::collections::HashMap;
use std::io::{Cursor, Read};

/// Element type of a tensor, from its storage class.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    F64,
    F32,
    F16,
    BF16,
    I64,
    I32,
    I16,
    I8,
    U8,
    Bool,
}

impl DType {
    /// The dtype of a `torch.<Name>Storage` class.
    fn of_storage(name: &str) -> Option<DType> {
        Some(match name {
            "DoubleStorage" => DType::F64,
            "FloatStorage" => DType::F32,
            "HalfStorage" => DType::F16,
            "BFloat16Storage" => DType::BF16,
            "LongStorage" => DType::I64,
            "IntStorage" => DType::I32,
            "ShortStorage" => DType::I16,
            "CharStorage" => DType::I8,
            "ByteStorage" => DType::U8,
            "BoolStorage" => DType::Bool,
            _ => return None,
        })
    }

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::F64 | DType::I64 => 8,
            DType::F32 | DType::I32 => 4,
            DType::F16 | DType::BF16 | DType::I16 => 2,
            DType::I8 | DType::U8 | DType::Bool => 1,
        }
    }

    /// torch's name (`float64`, `int64`, ...).
    pub fn name(self) -> &'static str {
        match self {
            DType::F64 => "float64",
            DType::F32 => "float32",
            DType::F16 => "float16",
            DType::BF16 => "bfloat16",
            DType::I64 => "int64",
            DType::I32 => "int32",
            DType::I16 => "int16",
            DType::I8 => "int8",
            DType::U8 => "uint8",
            DType::Bool => "bool",
        }
    }

    fn is_float(self) -> bool {
        matches!(self, DType::F64 | DType::F32 | DType::F16 | DType::BF16)
    }
}

/// A dense tensor: row-major elements (the saved view made contiguous), little-endian.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub dtype: DType,
    pub shape: Vec<usize>,
    data: Vec<u8>,
}

impl Tensor {
    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// The raw little-endian bytes, row-major.
    pub fn bytes(&self) -> &[u8] {
        &self.data
    }

    /// Every element as f64 (float tensors exactly; integer tensors converted).
    pub fn to_f64(&self) -> Vec<f64> {
        let b = &self.data;
        let s = self.dtype.size();
        (0..self.numel())
            .map(|i| {
                let e = &b[i * s..(i + 1) * s];
                match self.dtype {
                    DType::F64 => f64::from_le_bytes(e.try_into().unwrap()),
                    DType::F32 => f64::from(f32::from_le_bytes(e.try_into().unwrap())),
                    DType::F16 => f16_to_f64(u16::from_le_bytes([e[0], e[1]])),
                    DType::BF16 => f64::from(f32::from_bits(
                        u32::from(u16::from_le_bytes([e[0], e[1]])) << 16,
                    )),
                    DType::I64 => i64::from_le_bytes(e.try_into().unwrap()) as f64,
                    DType::I32 => f64::from(i32::from_le_bytes(e.try_into().unwrap())),
                    DType::I16 => f64::from(i16::from_le_bytes([e[0], e[1]])),
                    DType::I8 => f64::from(e[0] as i8),
                    DType::U8 | DType::Bool => f64::from(e[0]),
                }
            })
            .collect()
    }

    /// Every element as i64; an error for floating-point tensors (no silent truncation).
    pub fn to_i64(&self) -> Result<Vec<i64>, TorchError> {
        if self.dtype.is_float() {
            return Err(TorchError::Type(format!(
                "expected an integer tensor, found {}",
                self.dtype.name()
            )));
        }
        let b = &self.data;
        let s = self.dtype.size();
        Ok((0..self.numel())
            .map(|i| {
                let e = &b[i * s..(i + 1) * s];
                match self.dtype {
                    DType::I64 => i64::from_le_bytes(e.try_into().unwrap()),
                    DType::I32 => i64::from(i32::from_le_bytes(e.try_into().unwrap())),
                    DType::I16 => i64::from(i16::from_le_bytes([e[0], e[1]])),
                    DType::I8 => i64::from(e[0] as i8),
                    _ => i64::from(e[0]),
                }
            })
            .collect())
    }

    /// Checks the shape against a pattern (`None` = any extent).
    pub fn expect_shape(&self, pattern: &[Option<usize>]) -> Result<(), TorchError> {
        let ok = self.shape.len() == pattern.len()
            && self
                .shape
                .iter()
                .zip(pattern)
                .all(|(d, p)| p.is_none_or(|p| p == *d));
        if ok {
            Ok(())
        } else {
            let want: Vec<String> = pattern
                .iter()
                .map(|p| p.map_or("*".to_string(), |p| p.to_string()))
                .collect();
            Err(TorchError::Type(format!(
                "shape {:?}, expected [{}]",
                self.shape,
                want.join(", ")
            )))
        }
    }
}

fn f16_to_f64(h: u16) -> f64 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = i32::from((h >> 10) & 0x1f);
    let frac = f64::from(h & 0x3ff);
    sign * match exp {
        0 => frac * 2f64.powi(-24),
        31 if frac == 0.0 => f64::INFINITY,
        31 => f64::NAN,
        e => (1.0 + frac / 1024.0) * 2f64.powi(e - 15),
    }
}

/// What a pickle builds: the Python values torch files use.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    List(Vec<Value>),
    Tuple(Vec<Value>),
    /// Dictionaries (also `OrderedDict`), in insertion order.
    Dict(Vec<(Value, Value)>),
    Tensor(Tensor),
    /// A global (`module.name`) that was referenced but not called.
    Global(String, String),
    /// A storage persistent id, before a tensor is rebuilt from it.
    Storage {
        dtype: DType,
        key: String,
        numel: usize,
    },
}

impl Value {
    /// The tensor, or an error naming what the value is.
    pub fn into_tensor(self) -> Result<Tensor, TorchError> {
        match self {
            Value::Tensor(t) => Ok(t),
            other => Err(TorchError::Type(format!(
                "expected a tensor, found {}",
                other.kind()
            ))),
        }
    }

    fn kind(&self) -> &'static str {
        match self {
            Value::None => "None",
            Value::Bool(_) => "a bool",
            Value::Int(_) => "an int",
            Value::Float(_) => "a float",
            Value::Str(_) => "a string",
            Value::Bytes(_) => "bytes",
            Value::List(_) => "a list",
            Value::Tuple(_) => "a tuple",
            Value::Dict(_) => "a dict",
            Value::Tensor(_) => "a tensor",
            Value::Global(..) => "a global",
            Value::Storage { .. } => "a storage",
        }
    }

    fn as_int(&self) -> Result<i64, TorchError> {
        match self {
            Value::Int(i) => Ok(*i),
            Value::Bool(b) => Ok(i64::from(*b)),
            other => Err(TorchError::Pickle(format!(
                "expected an int, found {}",
                other.kind()
            ))),
        }
    }

    fn as_ints(&self) -> Result<Vec<i64>, TorchError> {
        match self {
            Value::Tuple(v) | Value::List(v) => v.iter().map(Value::as_int).collect(),
            other => Err(TorchError::Pickle(format!(
                "expected a tuple of ints, found {}",
                other.kind()
            ))),
        }
    }
}

/// Why a torch file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum TorchError {
    #[error("not a torch.save zip archive: {0}")]
    Archive(String),
    #[error("pickle: {0}")]
    Pickle(String),
    #[error("{0}")]
    Type(String),
}

/// Reads a `torch.save` file (its bytes) into the saved object.
pub fn load(bytes: &[u8]) -> Result<Value, TorchError> {
    let mut zip =
        zip::ZipArchive::new(Cursor::new(bytes)).map_err(|e| TorchError::Archive(e.to_string()))?;
    let pkl_name = zip
        .file_names()
        .filter_map(Result::ok)
        .find(|n| n.ends_with("data.pkl") && n.matches('/').count() == 1)
        .map(|n| n.to_string())
        .ok_or_else(|| TorchError::Archive("no <archive>/data.pkl entry".into()))?;
    let prefix = pkl_name.trim_end_matches("data.pkl").to_string();
    if let Ok(mut order) = zip.by_name(&format!("{prefix}byteorder")) {
        let mut s = String::new();
        order
            .read_to_string(&mut s)
            .map_err(|e| TorchError::Archive(e.to_string()))?;
        if s.trim() != "little" {
            return Err(TorchError::Archive(format!(
                "byte order `{}` (only little-endian files are read)",
                s.trim()
            )));
        }
    }
    let pickle = read_entry(&mut zip, &pkl_name)?;
    let mut storages: HashMap<String, Vec<u8>> = HashMap::new();
    let mut machine = Machine::default();
    let mut fetch = |key: &str| -> Result<Vec<u8>, TorchError> {
        if let Some(b) = storages.get(key) {
            return Ok(b.clone());
        }
        let b = read_entry(&mut zip, &format!("{prefix}data/{key}"))?;
        storages.insert(key.to_string(), b.clone());
        Ok(b)
    };
    machine.run(&pickle, &mut fetch)
}

/// Reads a `torch.save` file that holds one tensor.
pub fn load_tensor(bytes: &[u8]) -> Result<Tensor, TorchError> {
    load(bytes)?.into_tensor()
}

fn read_entry(zip: &mut zip::ZipArchive<Cursor<&[u8]>>, name: &str) -> Result<Vec<u8>, TorchError> {
    let mut f = zip
        .by_name(name)
        .map_err(|e| TorchError::Archive(format!("entry `{name}`: {e}")))?;
    let mut out = Vec::with_capacity(f.size() as usize);
    f.read_to_end(&mut out)
        .map_err(|e| TorchError::Archive(format!("entry `{name}`: {e}")))?;
    Ok(out)
}

/// The pickle machine: a stack with marks and a memo.
#[derive(Default)]
struct Machine {
    stack: Vec<Value>,
    marks: Vec<usize>,
    memo: HashMap<u32, Value>,
}

/// A cursor over the pickle bytes.
struct Ops<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Ops<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], TorchError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|e| *e <= self.b.len())
            .ok_or_else(|| TorchError::Pickle(format!("truncated at byte {}", self.at)))?;
        let s = &self.b[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, TorchError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, TorchError> {
        let s = self.take(2)?;
        Ok(u16::from_le_bytes([s[0], s[1]]))
    }
    fn u32(&mut self) -> Result<u32, TorchError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    fn line(&mut self) -> Result<String, TorchError> {
        let rest = &self.b[self.at..];
        let n = rest
            .iter()
            .position(|c| *c == b'\n')
            .ok_or_else(|| TorchError::Pickle("unterminated GLOBAL line".into()))?;
        let s = String::from_utf8_lossy(&rest[..n]).to_string();
        self.at += n + 1;
        Ok(s)
    }
    fn utf8(&mut self, n: usize) -> Result<String, TorchError> {
        String::from_utf8(self.take(n)?.to_vec())
            .map_err(|_| TorchError::Pickle("string is not UTF-8".into()))
    }
}

impl Machine {
    fn pop(&mut self) -> Result<Value, TorchError> {
        self.stack
            .pop()
            .ok_or_else(|| TorchError::Pickle("stack underflow".into()))
    }

    fn pop_mark(&mut self) -> Result<Vec<Value>, TorchError> {
        let m = self
            .marks
            .pop()
            .ok_or_else(|| TorchError::Pickle("no MARK on the stack".into()))?;
        if m > self.stack.len() {
            return Err(TorchError::Pickle("MARK above the stack top".into()));
        }
        Ok(self.stack.split_off(m))
    }

    fn top(&mut self) -> Result<&mut Value, TorchError> {
        self.stack
            .last_mut()
            .ok_or_else(|| TorchError::Pickle("stack underflow".into()))
    }

    fn run(
        &mut self,
        b: &[u8],
        fetch: &mut dyn FnMut(&str) -> Result<Vec<u8>, TorchError>,
    ) -> Result<Value, TorchError> {
        let mut ops = Ops { b, at: 0 };
        loop {
            let at = ops.at;
            let op = ops.u8()?;
            match op {
                0x80 => {
                    ops.u8()?; // PROTO n
                }
                0x95 => {
                    ops.take(8)?; // FRAME length
                }
                b'.' => return self.pop(),
                b'(' => self.marks.push(self.stack.len()),
                b'N' => self.stack.push(Value::None),
                0x88 => self.stack.push(Value::Bool(true)),
                0x89 => self.stack.push(Value::Bool(false)),
                b'J' => {
                    let v = i32::from_le_bytes(ops.take(4)?.try_into().unwrap());
                    self.stack.push(Value::Int(i64::from(v)));
                }
                b'K' => {
                    let v = ops.u8()?;
                    self.stack.push(Value::Int(i64::from(v)));
                }
                b'M' => {
                    let v = ops.u16()?;
                    self.stack.push(Value::Int(i64::from(v)));
                }
                0x8a => {
                    // LONG1: n-byte little-endian two's complement
                    let n = ops.u8()? as usize;
                    let s = ops.take(n)?;
                    if n > 8 {
                        return Err(TorchError::Pickle(format!("{n}-byte integer")));
                    }
                    let mut v: i64 = 0;
                    for (i, byte) in s.iter().enumerate() {
                        v |= i64::from(*byte) << (8 * i);
                    }
                    if n > 0 && n < 8 && s[n - 1] & 0x80 != 0 {
                        v -= 1i64 << (8 * n);
                    }
                    self.stack.push(Value::Int(v));
                }
                b'G' => {
                    let v = f64::from_be_bytes(ops.take(8)?.try_into().unwrap());
                    self.stack.push(Value::Float(v));
                }
                b'X' => {
                    let n = ops.u32()? as usize;
                    let s = ops.utf8(n)?;
                    self.stack.push(Value::Str(s));
                }
                0x8c => {
                    let n = ops.u8()? as usize;
                    let s = ops.utf8(n)?;
                    self.stack.push(Value::Str(s));
                }
                b'T' => {
                    let n = ops.u32()? as usize;
                    let s = String::from_utf8_lossy(ops.take(n)?).to_string();
                    self.stack.push(Value::Str(s));
                }
                b'U' => {
                    let n = ops.u8()? as usize;
                    let s = String::from_utf8_lossy(ops.take(n)?).to_string();
                    self.stack.push(Value::Str(s));
                }
                b'B' => {
                    let n = ops.u32()? as usize;
                    self.stack.push(Value::Bytes(ops.take(n)?.to_vec()));
                }
                b'C' => {
                    let n = ops.u8()? as usize;
                    self.stack.push(Value::Bytes(ops.take(n)?.to_vec()));
                }
                b')' => self.stack.push(Value::Tuple(Vec::new())),
                b't' => {
                    let items = self.pop_mark()?;
                    self.stack.push(Value::Tuple(items));
                }
                0x85..=0x87 => {
                    let n = usize::from(op - 0x84);
                    if self.stack.len() < n {
                        return Err(TorchError::Pickle("stack underflow".into()));
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.stack.push(Value::Tuple(items));
                }
                b']' => self.stack.push(Value::List(Vec::new())),
                b'l' => {
                    let items = self.pop_mark()?;
                    self.stack.push(Value::List(items));
                }
                b'a' => {
                    let v = self.pop()?;
                    match self.top()? {
                        Value::List(l) => l.push(v),
                        _ => return Err(TorchError::Pickle("APPEND to a non-list".into())),
                    }
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    match self.top()? {
                        Value::List(l) => l.extend(items),
                        _ => return Err(TorchError::Pickle("APPENDS to a non-list".into())),
                    }
                }
                b'}' => self.stack.push(Value::Dict(Vec::new())),
                b'd' => {
                    let items = self.pop_mark()?;
                    let d = pairs(items)?;
                    self.stack.push(Value::Dict(d));
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    match self.top()? {
                        Value::Dict(d) => d.push((k, v)),
                        _ => return Err(TorchError::Pickle("SETITEM on a non-dict".into())),
                    }
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    let kv = pairs(items)?;
                    match self.top()? {
                        Value::Dict(d) => d.extend(kv),
                        _ => return Err(TorchError::Pickle("SETITEMS on a non-dict".into())),
                    }
                }
                b'q' => {
                    let i = u32::from(ops.u8()?);
                    let v = self.top()?.clone();
                    self.memo.insert(i, v);
                }
                b'r' => {
                    let i = ops.u32()?;
                    let v = self.top()?.clone();
                    self.memo.insert(i, v);
                }
                0x94 => {
                    let i = self.memo.len() as u32;
                    let v = self.top()?.clone();
                    self.memo.insert(i, v);
                }
                b'h' | b'j' => {
                    let i = if op == b'h' {
                        u32::from(ops.u8()?)
                    } else {
                        ops.u32()?
                    };
                    let v = self
                        .memo
                        .get(&i)
                        .cloned()
                        .ok_or_else(|| TorchError::Pickle(format!("memo {i} not set")))?;
                    self.stack.push(v);
                }
                b'c' => {
                    let module = ops.line()?;
                    let name = ops.line()?;
                    self.stack.push(Value::Global(module, name));
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    match (module, name) {
                        (Value::Str(m), Value::Str(n)) => self.stack.push(Value::Global(m, n)),
                        _ => return Err(TorchError::Pickle("STACK_GLOBAL of non-strings".into())),
                    }
                }
                b'Q' => {
                    let pid = self.pop()?;
                    self.stack.push(storage_of(pid)?);
                }
                b'R' | 0x81 => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let v = call(callable, args, fetch)?;
                    self.stack.push(v);
                }
                b'b' => {
                    // BUILD: state onto an object; torch files only set it on OrderedDict-like
                    // values and tensors (an empty state), which are kept as they are.
                    self.pop()?;
                }
                other => {
                    return Err(TorchError::Pickle(format!(
                        "unsupported opcode 0x{other:02x} at byte {at}"
                    )));
                }
            }
        }
    }
}

fn pairs(items: Vec<Value>) -> Result<Vec<(Value, Value)>, TorchError> {
    if !items.len().is_multiple_of(2) {
        return Err(TorchError::Pickle("odd number of items for a dict".into()));
    }
    let mut out = Vec::with_capacity(items.len() / 2);
    let mut it = items.into_iter();
    while let (Some(k), Some(v)) = (it.next(), it.next()) {
        out.push((k, v));
    }
    Ok(out)
}

/// `('storage', torch.<Type>Storage, key, location, numel)` -> a storage reference.
fn storage_of(pid: Value) -> Result<Value, TorchError> {
    let Value::Tuple(items) = pid else {
        return Err(TorchError::Pickle("persistent id is not a tuple".into()));
    };
    match items.as_slice() {
        [
            Value::Str(tag),
            Value::Global(module, class),
            Value::Str(key),
            _loc,
            numel,
        ] if tag == "storage" && module == "torch" => {
            let dtype = DType::of_storage(class)
                .ok_or_else(|| TorchError::Pickle(format!("storage type torch.{class}")))?;
            let numel = usize::try_from(numel.as_int()?)
                .map_err(|_| TorchError::Pickle("negative storage size".into()))?;
            Ok(Value::Storage {
                dtype,
                key: key.clone(),
                numel,
            })
        }
        _ => Err(TorchError::Pickle(
            "persistent id is not a torch storage".into(),
        )),
    }
}

/// The callables torch files use; anything else is refused.
fn call(
    callable: Value,
    args: Value,
    fetch: &mut dyn FnMut(&str) -> Result<Vec<u8>, TorchError>,
) -> Result<Value, TorchError> {
    let Value::Global(module, name) = callable else {
        return Err(TorchError::Pickle(format!(
            "call of {} (not a global)",
            callable.kind()
        )));
    };
    let Value::Tuple(args) = args else {
        return Err(TorchError::Pickle(format!(
            "arguments of {module}.{name} are not a tuple"
        )));
    };
    match (module.as_str(), name.as_str()) {
        ("torch._utils", "_rebuild_tensor_v2") | ("torch._utils", "_rebuild_tensor") => {
            rebuild_tensor(args, fetch)
        }
        ("collections", "OrderedDict") | ("builtins", "dict") => Ok(Value::Dict(Vec::new())),
        _ => Err(TorchError::Pickle(format!(
            "the file calls {module}.{name}, which a tensor file does not need"
        ))),
    }
}

fn rebuild_tensor(
    args: Vec<Value>,
    fetch: &mut dyn FnMut(&str) -> Result<Vec<u8>, TorchError>,
) -> Result<Value, TorchError> {
    if args.len() < 4 {
        return Err(TorchError::Pickle(format!(
            "_rebuild_tensor_v2 with {} arguments",
            args.len()
        )));
    }
    let Value::Storage { dtype, key, numel } = &args[0] else {
        return Err(TorchError::Pickle(
            "_rebuild_tensor_v2 without a storage".into(),
        ));
    };
    let offset = args[1].as_int()?;
    let size = args[2].as_ints()?;
    let stride = args[3].as_ints()?;
    if size.len() != stride.len() || offset < 0 || size.iter().chain(&stride).any(|v| *v < 0) {
        return Err(TorchError::Pickle(format!(
            "tensor view offset {offset}, size {size:?}, stride {stride:?}"
        )));
    }
    let raw = fetch(key)?;
    let es = dtype.size();
    if raw.len() < numel * es {
        return Err(TorchError::Archive(format!(
            "storage {key} holds {} bytes, {numel} elements of {} need {}",
            raw.len(),
            dtype.name(),
            numel * es
        )));
    }
    let shape: Vec<usize> = size.iter().map(|v| *v as usize).collect();
    let n: usize = shape.iter().product();
    let mut data = Vec::with_capacity(n * es);
    let mut idx = vec![0usize; shape.len()];
    for _ in 0..n {
        let el = offset as usize
            + idx
                .iter()
                .zip(&stride)
                .map(|(i, s)| i * *s as usize)
                .sum::<usize>();
        if el >= *numel {
            return Err(TorchError::Pickle(format!(
                "tensor view reads element {el} of a {numel}-element storage"
            )));
        }
        data.extend_from_slice(&raw[el * es..(el + 1) * es]);
        for d in (0..shape.len()).rev() {
            idx[d] += 1;
            if idx[d] < shape[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    Ok(Value::Tensor(Tensor {
        dtype: *dtype,
        shape,
        data,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_floats() {
        assert_eq!(f16_to_f64(0x3c00), 1.0);
        assert_eq!(f16_to_f64(0xc000), -2.0);
        assert_eq!(f16_to_f64(0x0001), 2f64.powi(-24));
        assert!(f16_to_f64(0x7c00).is_infinite());
    }

    #[test]
    fn views_are_made_contiguous() {
        // A 2x3 float32 storage [0..6) read as its 3x2 transpose, then a view past the end.
        let raw: Vec<u8> = (0..6).flat_map(|i| (i as f32).to_le_bytes()).collect();
        let storage = Value::Storage {
            dtype: DType::F32,
            key: "0".into(),
            numel: 6,
        };
        let ints = |v: &[i64]| Value::Tuple(v.iter().map(|i| Value::Int(*i)).collect());
        let mut fetch = |_: &str| Ok(raw.clone());
        let t = rebuild_tensor(
            vec![storage.clone(), Value::Int(0), ints(&[3, 2]), ints(&[1, 3])],
            &mut fetch,
        )
        .unwrap()
        .into_tensor()
        .unwrap();
        assert_eq!(t.shape, [3, 2]);
        assert_eq!(t.to_f64(), [0.0, 3.0, 1.0, 4.0, 2.0, 5.0]);
        let e = rebuild_tensor(
            vec![storage, Value::Int(4), ints(&[3]), ints(&[1])],
            &mut fetch,
        )
        .unwrap_err();
        assert!(e.to_string().contains("element 6"), "{e}");
    }

    #[test]
    fn only_tensor_callables_run() {
        let e = call(
            Value::Global("os".into(), "system".into()),
            Value::Tuple(vec![Value::Str("true".into())]),
            &mut |_: &str| Ok(Vec::new()),
        )
        .unwrap_err();
        assert!(e.to_string().contains("os.system"), "{e}");
    }

    #[test]
    fn garbage_is_an_archive_error() {
        let e = load(b"not a zip").unwrap_err();
        assert!(matches!(e, TorchError::Archive(_)), "{e}");
    }
}
