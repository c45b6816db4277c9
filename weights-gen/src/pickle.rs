//! A small, strict pickle VM for the `data.pkl` of PyTorch checkpoints.
//!
//! It understands the opcodes `torch.save` emits (protocol 2, its default, plus the few that
//! protocols 3 and 4 add: `FRAME`, `MEMOIZE`, `SHORT_BINUNICODE`, `STACK_GLOBAL`, bytes) and
//! rejects every other opcode with its name and position. It never imports or calls
//! anything: the only globals it accepts are `collections.OrderedDict`,
//! `torch._utils._rebuild_tensor_v2`, `torch._utils._rebuild_parameter` and the torch
//! storage classes (`torch.FloatStorage`, ...), each interpreted by hand. Persistent ids
//! must be torch's `('storage', StorageClass, key, location, numel)`.
//!
//! Containers live in an arena ([`Pickle::objects`]) and values refer to them by index, so
//! memo sharing behaves as in Python (a memoised dict filled later is the same dict), cycles
//! cannot leak, and dropping a deeply nested pickle does not recurse.

use std::collections::HashMap;
use std::rc::Rc;

use anyhow::{Context, Result, anyhow, bail};

use crate::dtype::DType;

/// A global the VM knows how to interpret.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Global {
    /// `collections.OrderedDict`.
    OrderedDict,
    /// `torch._utils._rebuild_tensor_v2`.
    RebuildTensorV2,
    /// `torch._utils._rebuild_parameter`.
    RebuildParameter,
    /// `torch.<Type>Storage`.
    Storage(DType),
}

impl Global {
    /// The whitelisted global of this module and name, if any.
    pub fn resolve(module: &str, name: &str) -> Option<Self> {
        match (module, name) {
            ("collections", "OrderedDict") => Some(Self::OrderedDict),
            ("torch._utils", "_rebuild_tensor_v2") => Some(Self::RebuildTensorV2),
            ("torch._utils", "_rebuild_parameter") => Some(Self::RebuildParameter),
            ("torch", n) => DType::from_torch_storage_name(n).map(Self::Storage),
            _ => None,
        }
    }
}

/// A pickle value. Containers are [`Value::Obj`] indices into [`Pickle::objects`].
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    /// `None`.
    None,
    /// `True` / `False`.
    Bool(bool),
    /// An integer that fits `i64`.
    Int(i64),
    /// A float.
    Float(f64),
    /// A `str`.
    Str(Rc<str>),
    /// A `bytes` (or protocol-0 string) value.
    Bytes(Rc<[u8]>),
    /// A whitelisted global (a class or function, not yet called).
    Global(Global),
    /// A container or rebuilt object in the arena.
    Obj(usize),
}

/// A storage named by a persistent id: the zip entry `data/<key>` holds `numel` elements.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StorageRef {
    /// Element type.
    pub dtype: DType,
    /// Entry name under `data/`.
    pub key: String,
    /// Device the storage was saved from (`cpu`, `cuda:0`); informational.
    pub location: String,
    /// Number of elements.
    pub numel: u64,
}

/// A tensor as `_rebuild_tensor_v2` describes it: a strided view into a storage.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorRef {
    /// The storage it views.
    pub storage: StorageRef,
    /// Offset of element `[0, ..., 0]` in the storage, in elements.
    pub offset: u64,
    /// Shape.
    pub size: Vec<usize>,
    /// Strides in elements, one per dimension.
    pub stride: Vec<u64>,
}

/// An arena object.
#[derive(Clone, Debug, PartialEq)]
pub enum Obj {
    /// A tuple.
    Tuple(Vec<Value>),
    /// A list.
    List(Vec<Value>),
    /// A dict or `OrderedDict`, in insertion order.
    Dict(Vec<(Value, Value)>),
    /// A storage (the result of a persistent load).
    Storage(StorageRef),
    /// A tensor (the result of `_rebuild_tensor_v2`).
    Tensor(TensorRef),
}

/// A parsed pickle: the arena and the value `STOP` returned.
#[derive(Clone, Debug)]
pub struct Pickle {
    /// Every container, indexed by [`Value::Obj`].
    pub objects: Vec<Obj>,
    /// The unpickled value.
    pub root: Value,
}

impl Pickle {
    /// The arena object a value refers to, if it is one.
    pub fn obj(&self, v: &Value) -> Option<&Obj> {
        match v {
            Value::Obj(i) => self.objects.get(*i),
            _ => None,
        }
    }

    /// The entries of a dict value.
    pub fn dict(&self, v: &Value) -> Option<&[(Value, Value)]> {
        match self.obj(v) {
            Some(Obj::Dict(d)) => Some(d),
            _ => None,
        }
    }

    /// The tensor a value refers to.
    pub fn tensor(&self, v: &Value) -> Option<&TensorRef> {
        match self.obj(v) {
            Some(Obj::Tensor(t)) => Some(t),
            _ => None,
        }
    }
}

/// Upper bound on memo indices, so a hostile `LONG_BINPUT` cannot allocate gigabytes.
const MAX_MEMO: u32 = 1 << 24;

/// Parses a pickle produced by `torch.save`.
pub fn parse(bytes: &[u8]) -> Result<Pickle> {
    Vm {
        r: Reader { b: bytes, pos: 0 },
        ..Vm::default()
    }
    .run()
}

#[derive(Default)]
struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or_else(|| {
                anyhow!(
                    "pickle truncated: needs {n} more bytes at offset {}",
                    self.pos
                )
            })?;
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    fn arr<const N: usize>(&mut self) -> Result<[u8; N]> {
        let s = self.take(N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.arr()?))
    }

    fn len_u64(&mut self) -> Result<usize> {
        let n = u64::from_le_bytes(self.arr()?);
        usize::try_from(n).map_err(|_| anyhow!("pickle length {n} too large"))
    }

    fn line(&mut self) -> Result<&'a str> {
        let rest = &self.b[self.pos..];
        let nl = rest
            .iter()
            .position(|&c| c == b'\n')
            .ok_or_else(|| anyhow!("pickle truncated: unterminated line at offset {}", self.pos))?;
        let s = std::str::from_utf8(&rest[..nl]).context("GLOBAL name is not UTF-8")?;
        self.pos += nl + 1;
        Ok(s)
    }
}

#[derive(Default)]
struct Vm<'a> {
    r: Reader<'a>,
    stack: Vec<Value>,
    marks: Vec<usize>,
    memo: HashMap<u32, Value>,
    objects: Vec<Obj>,
}

/// Name of an opcode byte, for error messages.
fn opcode_name(op: u8) -> String {
    let known = match op {
        b'(' => "MARK",
        b'.' => "STOP",
        b'0' => "POP",
        b'1' => "POP_MARK",
        b'2' => "DUP",
        b'F' => "FLOAT",
        b'I' => "INT",
        b'L' => "LONG",
        b'S' => "STRING",
        b'V' => "UNICODE",
        b'P' => "PERSID",
        b'g' => "GET",
        b'p' => "PUT",
        b'i' => "INST",
        b'o' => "OBJ",
        b'l' => "LIST",
        b'd' => "DICT",
        b'\x81' => "NEWOBJ",
        b'\x92' => "NEWOBJ_EX",
        b'\x82' => "EXT1",
        b'\x83' => "EXT2",
        b'\x84' => "EXT4",
        b'\x8b' => "LONG4",
        b'\x8e' => "BINBYTES8",
        b'\x8f' => "EMPTY_SET",
        b'\x90' => "ADDITEMS",
        b'\x91' => "FROZENSET",
        b'\x96' => "BYTEARRAY8",
        b'\x97' => "NEXT_BUFFER",
        b'\x98' => "READONLY_BUFFER",
        _ => "",
    };
    if known.is_empty() {
        format!("0x{op:02x}")
    } else {
        format!("{known} (0x{op:02x})")
    }
}

impl Vm<'_> {
    fn run(mut self) -> Result<Pickle> {
        loop {
            let at = self.r.pos;
            let op = self.r.u8().context("pickle ended without STOP")?;
            if self
                .step(op)
                .with_context(|| format!("pickle opcode at offset {at}"))?
            {
                let root = self.pop()?;
                if !self.stack.is_empty() || !self.marks.is_empty() {
                    bail!(
                        "pickle STOP with {} values left on the stack",
                        self.stack.len()
                    );
                }
                return Ok(Pickle {
                    objects: self.objects,
                    root,
                });
            }
        }
    }

    fn pop(&mut self) -> Result<Value> {
        self.stack
            .pop()
            .ok_or_else(|| anyhow!("pickle stack underflow"))
    }

    fn top(&self) -> Result<&Value> {
        self.stack
            .last()
            .ok_or_else(|| anyhow!("pickle stack underflow"))
    }

    fn pop_mark(&mut self) -> Result<Vec<Value>> {
        let m = self
            .marks
            .pop()
            .ok_or_else(|| anyhow!("pickle MARK expected"))?;
        if m > self.stack.len() {
            bail!("pickle MARK above the stack");
        }
        Ok(self.stack.split_off(m))
    }

    fn alloc(&mut self, o: Obj) -> Value {
        self.objects.push(o);
        Value::Obj(self.objects.len() - 1)
    }

    fn put(&mut self, idx: u32) -> Result<()> {
        if idx >= MAX_MEMO {
            bail!("pickle memo index {idx} too large");
        }
        let v = self.top()?.clone();
        self.memo.insert(idx, v);
        Ok(())
    }

    fn get(&mut self, idx: u32) -> Result<()> {
        let v = self
            .memo
            .get(&idx)
            .cloned()
            .ok_or_else(|| anyhow!("pickle memo {idx} unset"))?;
        self.stack.push(v);
        Ok(())
    }

    fn push_str(&mut self, b: &[u8]) -> Result<()> {
        let s = std::str::from_utf8(b).context("pickle string is not UTF-8")?;
        self.stack.push(Value::Str(Rc::from(s)));
        Ok(())
    }

    fn global(&mut self, module: &str, name: &str) -> Result<()> {
        let g = Global::resolve(module, name).ok_or_else(|| {
            anyhow!(
                "pickle global `{module}.{name}` is not allowed (only collections.OrderedDict, \
                 torch._utils._rebuild_tensor_v2/_rebuild_parameter and torch storage types; \
                 save model.state_dict(), not the model object)"
            )
        })?;
        self.stack.push(Value::Global(g));
        Ok(())
    }

    fn tuple(&mut self, items: Vec<Value>) {
        let v = self.alloc(Obj::Tuple(items));
        self.stack.push(v);
    }

    /// Executes one opcode; true on `STOP`.
    fn step(&mut self, op: u8) -> Result<bool> {
        match op {
            0x80 => {
                let p = self.r.u8()?;
                if !(2..=5).contains(&p) {
                    bail!("unsupported pickle protocol {p}");
                }
            }
            0x95 => {
                // FRAME: a length hint only.
                self.r.take(8)?;
            }
            b'.' => return Ok(true),
            b'}' => {
                let v = self.alloc(Obj::Dict(Vec::new()));
                self.stack.push(v);
            }
            b']' => {
                let v = self.alloc(Obj::List(Vec::new()));
                self.stack.push(v);
            }
            b')' => self.tuple(Vec::new()),
            b'(' => self.marks.push(self.stack.len()),
            b'q' => {
                let i = self.r.u8()?;
                self.put(u32::from(i))?;
            }
            b'r' => {
                let i = self.r.u32()?;
                self.put(i)?;
            }
            0x94 => {
                let i = u32::try_from(self.memo.len()).unwrap_or(u32::MAX);
                self.put(i)?;
            }
            b'h' => {
                let i = self.r.u8()?;
                self.get(u32::from(i))?;
            }
            b'j' => {
                let i = self.r.u32()?;
                self.get(i)?;
            }
            b'X' => {
                let n = self.r.u32()? as usize;
                let b = self.r.take(n)?;
                self.push_str(b)?;
            }
            0x8c => {
                let n = usize::from(self.r.u8()?);
                let b = self.r.take(n)?;
                self.push_str(b)?;
            }
            0x8d => {
                let n = self.r.len_u64()?;
                let b = self.r.take(n)?;
                self.push_str(b)?;
            }
            b'U' | b'C' => {
                let n = usize::from(self.r.u8()?);
                let b = self.r.take(n)?;
                self.stack.push(Value::Bytes(Rc::from(b)));
            }
            b'T' | b'B' => {
                let n = self.r.u32()? as usize;
                let b = self.r.take(n)?;
                self.stack.push(Value::Bytes(Rc::from(b)));
            }
            b'c' => {
                let module = self.r.line()?;
                let name = self.r.line()?;
                self.global(module, name)?;
            }
            0x93 => {
                let name = self.pop()?;
                let module = self.pop()?;
                match (module, name) {
                    (Value::Str(m), Value::Str(n)) => self.global(&m, &n)?,
                    _ => bail!("STACK_GLOBAL needs two strings"),
                }
            }
            b'Q' => {
                let pid = self.pop()?;
                let s = self.persistent_load(&pid)?;
                let v = self.alloc(Obj::Storage(s));
                self.stack.push(v);
            }
            b'J' => {
                let v = i32::from_le_bytes(self.r.arr()?);
                self.stack.push(Value::Int(i64::from(v)));
            }
            b'K' => {
                let v = self.r.u8()?;
                self.stack.push(Value::Int(i64::from(v)));
            }
            b'M' => {
                let v = u16::from_le_bytes(self.r.arr()?);
                self.stack.push(Value::Int(i64::from(v)));
            }
            0x8a => {
                let n = usize::from(self.r.u8()?);
                let b = self.r.take(n)?;
                if n > 8 {
                    bail!("LONG1 integer of {n} bytes does not fit i64");
                }
                let mut v: i64 = 0;
                if let Some(&last) = b.last() {
                    // Sign-extend from the most significant byte.
                    let fill = if last & 0x80 != 0 { 0xFF } else { 0 };
                    let mut a = [fill; 8];
                    a[..n].copy_from_slice(b);
                    v = i64::from_le_bytes(a);
                }
                self.stack.push(Value::Int(v));
            }
            b'G' => {
                let v = f64::from_be_bytes(self.r.arr()?);
                self.stack.push(Value::Float(v));
            }
            b'N' => self.stack.push(Value::None),
            0x88 => self.stack.push(Value::Bool(true)),
            0x89 => self.stack.push(Value::Bool(false)),
            b't' => {
                let items = self.pop_mark()?;
                self.tuple(items);
            }
            0x85..=0x87 => {
                let n = usize::from(op - 0x84);
                if self.stack.len() < n {
                    bail!("pickle stack underflow");
                }
                let items = self.stack.split_off(self.stack.len() - n);
                self.tuple(items);
            }
            b'R' => {
                let args = self.pop()?;
                let f = self.pop()?;
                let v = self.reduce(&f, &args)?;
                self.stack.push(v);
            }
            b'b' => {
                let state = self.pop()?;
                let target = self.top()?.clone();
                match (self.obj(&target), &state) {
                    // OrderedDict.__reduce__ state: the instance `__dict__` (`_metadata` of
                    // a state dict), which carries no tensors.
                    (Some(Obj::Dict(_)), Value::None) => {}
                    (Some(Obj::Dict(_)), s) if matches!(self.obj(s), Some(Obj::Dict(_))) => {}
                    _ => bail!("BUILD is only supported on an OrderedDict with a dict state"),
                }
            }
            b's' => {
                let v = self.pop()?;
                let k = self.pop()?;
                self.set_items(vec![k, v])?;
            }
            b'u' => {
                let items = self.pop_mark()?;
                self.set_items(items)?;
            }
            b'a' => {
                let v = self.pop()?;
                self.append(vec![v])?;
            }
            b'e' => {
                let items = self.pop_mark()?;
                self.append(items)?;
            }
            other => bail!("unsupported pickle opcode {}", opcode_name(other)),
        }
        Ok(false)
    }

    fn obj(&self, v: &Value) -> Option<&Obj> {
        match v {
            Value::Obj(i) => self.objects.get(*i),
            _ => None,
        }
    }

    fn target_index(&self) -> Result<usize> {
        match self.top()? {
            Value::Obj(i) => Ok(*i),
            _ => bail!("pickle container expected on the stack"),
        }
    }

    fn set_items(&mut self, items: Vec<Value>) -> Result<()> {
        if !items.len().is_multiple_of(2) {
            bail!("SETITEMS with an odd number of values");
        }
        let i = self.target_index()?;
        let Some(Obj::Dict(d)) = self.objects.get_mut(i) else {
            bail!("SETITEM(S) target is not a dict");
        };
        let mut it = items.into_iter();
        while let (Some(k), Some(v)) = (it.next(), it.next()) {
            if !matches!(
                k,
                Value::Str(_) | Value::Int(_) | Value::Bool(_) | Value::None
            ) {
                bail!("dict key must be a str, int, bool or None");
            }
            match d.iter_mut().find(|(ek, _)| *ek == k) {
                Some(e) => e.1 = v,
                None => d.push((k, v)),
            }
        }
        Ok(())
    }

    fn append(&mut self, items: Vec<Value>) -> Result<()> {
        let i = self.target_index()?;
        let Some(Obj::List(l)) = self.objects.get_mut(i) else {
            bail!("APPEND(S) target is not a list");
        };
        l.extend(items);
        Ok(())
    }

    fn tuple_items(&self, v: &Value, what: &str) -> Result<Vec<Value>> {
        match self.obj(v) {
            Some(Obj::Tuple(t)) => Ok(t.clone()),
            _ => bail!("{what} must be a tuple"),
        }
    }

    fn ints(&self, v: &Value, what: &str) -> Result<Vec<u64>> {
        self.tuple_items(v, what)?
            .iter()
            .map(|x| match x {
                Value::Int(i) => u64::try_from(*i).map_err(|_| anyhow!("{what}: negative {i}")),
                _ => bail!("{what} must hold integers"),
            })
            .collect()
    }

    fn persistent_load(&self, pid: &Value) -> Result<StorageRef> {
        let t = self.tuple_items(pid, "persistent id")?;
        match t.as_slice() {
            [
                Value::Str(tag),
                Value::Global(Global::Storage(dtype)),
                key,
                Value::Str(loc),
                numel,
            ] if &**tag == "storage" => {
                let key = match key {
                    Value::Str(s) => s.to_string(),
                    Value::Int(i) => i.to_string(),
                    _ => bail!("storage key must be a str"),
                };
                let numel = match numel {
                    Value::Int(n) => u64::try_from(*n).map_err(|_| anyhow!("negative numel"))?,
                    _ => bail!("storage numel must be an int"),
                };
                Ok(StorageRef {
                    dtype: *dtype,
                    key,
                    location: loc.to_string(),
                    numel,
                })
            }
            _ => bail!(
                "persistent id is not torch's ('storage', torch.<Type>Storage, key, location, numel)"
            ),
        }
    }

    fn reduce(&mut self, f: &Value, args: &Value) -> Result<Value> {
        let a = self.tuple_items(args, "REDUCE arguments")?;
        match f {
            Value::Global(Global::OrderedDict) => {
                if !a.is_empty() {
                    bail!("OrderedDict(...) with arguments is not supported");
                }
                Ok(self.alloc(Obj::Dict(Vec::new())))
            }
            Value::Global(Global::RebuildTensorV2) => {
                if !(6..=7).contains(&a.len()) {
                    bail!("_rebuild_tensor_v2 takes 6 or 7 arguments, got {}", a.len());
                }
                let storage = match self.obj(&a[0]) {
                    Some(Obj::Storage(s)) => s.clone(),
                    _ => bail!("_rebuild_tensor_v2: first argument is not a storage"),
                };
                let offset = match a[1] {
                    Value::Int(o) => u64::try_from(o).map_err(|_| anyhow!("negative offset"))?,
                    _ => bail!("_rebuild_tensor_v2: offset must be an int"),
                };
                let size = self
                    .ints(&a[2], "tensor size")?
                    .into_iter()
                    .map(|s| usize::try_from(s).map_err(|_| anyhow!("tensor size {s} too large")))
                    .collect::<Result<Vec<_>>>()?;
                let stride = self.ints(&a[3], "tensor stride")?;
                if size.len() != stride.len() {
                    bail!("tensor size {size:?} and stride {stride:?} differ in rank");
                }
                if !matches!(a[4], Value::Bool(_)) {
                    bail!("_rebuild_tensor_v2: requires_grad must be a bool");
                }
                Ok(self.alloc(Obj::Tensor(TensorRef {
                    storage,
                    offset,
                    size,
                    stride,
                })))
            }
            Value::Global(Global::RebuildParameter) => {
                if a.len() != 3 {
                    bail!("_rebuild_parameter takes 3 arguments, got {}", a.len());
                }
                match self.obj(&a[0]) {
                    Some(Obj::Tensor(_)) => Ok(a[0].clone()),
                    _ => bail!("_rebuild_parameter: data is not a tensor"),
                }
            }
            Value::Global(Global::Storage(d)) => {
                bail!("calling torch.{} is not supported", d.torch_storage_name())
            }
            _ => bail!("REDUCE on a value that is not a whitelisted global"),
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Builds protocol-2 pickles by hand, as `torch.save` writes them.
    #[derive(Default)]
    pub(crate) struct P(pub Vec<u8>);

    impl P {
        pub(crate) fn op(mut self, b: &[u8]) -> Self {
            self.0.extend_from_slice(b);
            self
        }
        pub(crate) fn s(mut self, s: &str) -> Self {
            self.0.push(b'X');
            self.0.extend_from_slice(&(s.len() as u32).to_le_bytes());
            self.0.extend_from_slice(s.as_bytes());
            self
        }
        pub(crate) fn int(mut self, i: u32) -> Self {
            self.0.push(b'J');
            self.0.extend_from_slice(&(i as i32).to_le_bytes());
            self
        }
        pub(crate) fn global(self, m: &str, n: &str) -> Self {
            self.op(format!("c{m}\n{n}\n").as_bytes())
        }
        pub(crate) fn ints(self, v: &[u32]) -> Self {
            let mut p = self.op(b"(");
            for &i in v {
                p = p.int(i);
            }
            p.op(b"t")
        }
        /// A `_rebuild_tensor_v2` call on storage `key`.
        pub(crate) fn tensor(
            self,
            storage: &str,
            key: &str,
            numel: u32,
            offset: u32,
            size: &[u32],
            stride: &[u32],
        ) -> Self {
            self.global("torch._utils", "_rebuild_tensor_v2")
                .op(b"((")
                .s("storage")
                .global("torch", storage)
                .s(key)
                .s("cpu")
                .int(numel)
                .op(b"tQ")
                .int(offset)
                .ints(size)
                .ints(stride)
                .op(b"\x89")
                .global("collections", "OrderedDict")
                .op(b")Rt")
                .op(b"R")
        }
        /// `OrderedDict` start: push it and open a MARK for SETITEMS.
        pub(crate) fn odict(self) -> Self {
            self.op(b"\x80\x02")
                .global("collections", "OrderedDict")
                .op(b")Rq\x00(")
        }
        pub(crate) fn end_odict(self) -> Vec<u8> {
            self.op(b"u.").0
        }
    }

    #[test]
    fn parses_an_ordered_dict_of_tensors_with_memo_sharing() {
        let p = P::default()
            .odict()
            .s("a")
            .tensor("FloatStorage", "0", 6, 0, &[2, 3], &[3, 1])
            .s("b")
            .tensor("HalfStorage", "1", 4, 1, &[3], &[1])
            .end_odict();
        let pk = parse(&p).unwrap();
        let d = pk.dict(&pk.root).unwrap();
        assert_eq!(d.len(), 2);
        assert_eq!(d[0].0, Value::Str(Rc::from("a")));
        let t = pk.tensor(&d[0].1).unwrap();
        assert_eq!(t.size, vec![2, 3]);
        assert_eq!(t.stride, vec![3, 1]);
        assert_eq!(t.storage.dtype, DType::F32);
        let t = pk.tensor(&d[1].1).unwrap();
        assert_eq!(
            (t.offset, t.storage.dtype, t.storage.key.as_str()),
            (1, DType::F16, "1")
        );
    }

    #[test]
    fn memoised_dict_filled_later_is_the_same_dict() {
        // d = {}; memo[0] = d; d['x'] = 1; return [memo[0]]
        let p = P::default()
            .op(b"\x80\x02](}q\x00")
            .s("x")
            .op(b"K\x01sh\x00e.")
            .0;
        let pk = parse(&p).unwrap();
        let Some(Obj::List(l)) = pk.obj(&pk.root) else {
            panic!()
        };
        assert_eq!(l[0], l[1]);
        assert_eq!(pk.dict(&l[1]).unwrap().len(), 1);
    }

    #[test]
    fn rejects_unknown_globals_and_opcodes() {
        let p = P::default()
            .op(b"\x80\x02")
            .global("os", "system")
            .op(b".")
            .0;
        let e = format!("{:#}", parse(&p).unwrap_err());
        assert!(e.contains("`os.system` is not allowed"), "{e}");
        let p = P::default()
            .op(b"\x80\x02")
            .global("builtins", "eval")
            .op(b".")
            .0;
        assert!(parse(&p).is_err());
        // INST (0x69) is never emitted by torch.
        let e = format!("{:#}", parse(b"\x80\x02i").unwrap_err());
        assert!(e.contains("unsupported pickle opcode INST (0x69)"), "{e}");
        let e = format!("{:#}", parse(b"\x80\x02\xff").unwrap_err());
        assert!(e.contains("0xff") && e.contains("offset 2"), "{e}");
    }

    #[test]
    fn rejects_truncated_and_malformed_pickles() {
        let p = P::default()
            .odict()
            .s("a")
            .tensor("FloatStorage", "0", 6, 0, &[2, 3], &[3, 1])
            .end_odict();
        for cut in [1, 5, 40, p.len() - 1] {
            assert!(parse(&p[..cut]).is_err(), "cut at {cut}");
        }
        assert!(parse(b"\x80\x02h\x05.").is_err(), "unset memo");
        assert!(parse(b"\x80\x02t.").is_err(), "TUPLE without MARK");
        assert!(parse(b"\x80\x02N(.").is_err(), "MARK left open");
        assert!(parse(b"\x80\x01N.").is_err(), "protocol 1");
        assert!(parse(b"\x80\x02NN.").is_err(), "two values at STOP");
        // A persistent id that is not a storage tuple.
        let p = P::default().op(b"\x80\x02").s("x").op(b"Q.").0;
        assert!(parse(&p).is_err());
        // Storage class called as a function.
        let p = P::default()
            .op(b"\x80\x02")
            .global("torch", "FloatStorage")
            .op(b")R.")
            .0;
        assert!(parse(&p).is_err());
    }

    #[test]
    fn long1_and_floats() {
        let pk = parse(b"\x80\x02\x8a\x02\xff\x7fG\x3f\xf8\x00\x00\x00\x00\x00\x00\x86.").unwrap();
        let Some(Obj::Tuple(t)) = pk.obj(&pk.root) else {
            panic!()
        };
        assert_eq!(t[0], Value::Int(0x7fff));
        assert_eq!(t[1], Value::Float(1.5));
        let pk = parse(b"\x80\x02\x8a\x01\xfe.").unwrap();
        assert_eq!(pk.root, Value::Int(-2));
        assert!(parse(b"\x80\x02\x8a\x09\x00\x00\x00\x00\x00\x00\x00\x00\x01.").is_err());
    }
}
