//! safetensors, read and written by hand: an 8-byte little-endian header length `N`, a JSON
//! header of `N` bytes `{key: {"dtype", "shape", "data_offsets": [begin, end]}, ...,
//! "__metadata__": {str: str}}` (space-padded), then the tensor bytes, little-endian,
//! row-major, the offsets relative to the end of the header.
//!
//! Reads F32, F16, BF16 and F64 (converted to `f32`; integer `num_batches_tracked` skipped);
//! writes F32 or F16 (what the shipped model uses). Reading is strict: offsets must tile the
//! data exactly (no gaps, no overlaps), sizes must match shapes.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use serde_json::{Map, Value as Json};

use crate::checkpoint::{Checkpoint, Tensor};
use crate::dtype::DType;
use crate::load::{Format, Loaded};

/// Largest header accepted, as the reference implementation does.
pub const MAX_HEADER: u64 = 100_000_000;

/// Reads a safetensors file.
pub fn read(path: &Path) -> Result<Loaded> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    parse(&bytes).with_context(|| format!("loading {}", path.display()))
}

/// Parses safetensors bytes.
pub fn parse(bytes: &[u8]) -> Result<Loaded> {
    let len_bytes: [u8; 8] = bytes
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .ok_or_else(|| anyhow!("safetensors file shorter than its 8-byte header length"))?;
    let n = u64::from_le_bytes(len_bytes);
    if n > MAX_HEADER || n > (bytes.len() as u64 - 8) {
        bail!(
            "safetensors header length {n} exceeds the file ({} bytes) or the limit",
            bytes.len()
        );
    }
    let n = n as usize;
    let header =
        std::str::from_utf8(&bytes[8..8 + n]).context("safetensors header is not UTF-8")?;
    if !header.starts_with('{') {
        bail!("safetensors header is not a JSON object");
    }
    let json: Json = serde_json::from_str(header.trim_end()).context("safetensors header JSON")?;
    let Json::Object(map) = json else {
        bail!("safetensors header is not a JSON object")
    };
    let data = &bytes[8 + n..];

    let mut metadata = BTreeMap::new();
    let mut entries = Vec::new();
    for (key, v) in &map {
        if key == "__metadata__" {
            let Json::Object(m) = v else {
                bail!("__metadata__ is not an object")
            };
            for (mk, mv) in m {
                let Json::String(s) = mv else {
                    bail!("__metadata__ value `{mk}` is not a string")
                };
                metadata.insert(mk.clone(), s.clone());
            }
            continue;
        }
        entries.push(parse_entry(key, v).with_context(|| format!("safetensors entry `{key}`"))?);
    }

    // Offsets must tile the data buffer exactly.
    let mut spans: Vec<(usize, usize, &str)> = entries
        .iter()
        .map(|e| (e.begin, e.end, e.key.as_str()))
        .collect();
    spans.sort();
    let mut at = 0usize;
    for (b, e, k) in &spans {
        if *b != at {
            bail!("safetensors entry `{k}` starts at {b}, expected {at} (gap or overlap)");
        }
        at = *e;
    }
    if at != data.len() {
        bail!(
            "safetensors data is {} bytes, the header describes {at}",
            data.len()
        );
    }

    let mut checkpoint = Checkpoint::default();
    let mut dtypes = BTreeMap::new();
    let mut skipped = 0usize;
    for e in entries {
        if !e.dtype.is_float() {
            if e.key.ends_with("num_batches_tracked") {
                skipped += 1;
                continue;
            }
            bail!(
                "tensor `{}` has integer type {}; only float tensors are supported",
                e.key,
                e.dtype
            );
        }
        let values = e
            .dtype
            .decode_all_f32(&data[e.begin..e.end], true)
            .ok_or_else(|| anyhow!("tensor `{}`: ragged data", e.key))?;
        dtypes.insert(e.key.clone(), e.dtype);
        checkpoint.insert(e.key, Tensor::new(e.shape, values));
    }
    let mut notes = Vec::new();
    if skipped > 0 {
        notes.push(format!(
            "skipped {skipped} integer num_batches_tracked buffers"
        ));
    }
    Ok(Loaded {
        checkpoint,
        dtypes,
        notes,
        metadata,
        format: Format::Safetensors,
    })
}

struct Entry {
    key: String,
    dtype: DType,
    shape: Vec<usize>,
    begin: usize,
    end: usize,
}

fn parse_entry(key: &str, v: &Json) -> Result<Entry> {
    let Json::Object(o) = v else {
        bail!("not an object")
    };
    let dtype = o
        .get("dtype")
        .and_then(Json::as_str)
        .ok_or_else(|| anyhow!("no dtype"))?;
    let dtype =
        DType::from_safetensors_name(dtype).ok_or_else(|| anyhow!("unsupported dtype {dtype}"))?;
    let usizes = |name: &str| -> Result<Vec<usize>> {
        o.get(name)
            .and_then(Json::as_array)
            .ok_or_else(|| anyhow!("no {name} array"))?
            .iter()
            .map(|x| {
                x.as_u64()
                    .and_then(|x| usize::try_from(x).ok())
                    .ok_or_else(|| anyhow!("{name} holds a non-integer"))
            })
            .collect()
    };
    let shape = usizes("shape")?;
    let offs = usizes("data_offsets")?;
    let [begin, end] = offs[..] else {
        bail!("data_offsets must hold two integers")
    };
    if end < begin {
        bail!("data_offsets [{begin}, {end}] decrease");
    }
    let bytes = shape
        .iter()
        .try_fold(dtype.size(), |a, &s| a.checked_mul(s))
        .ok_or_else(|| anyhow!("shape {shape:?} overflows"))?;
    if end - begin != bytes {
        bail!(
            "data_offsets span {} bytes, shape {shape:?} of {dtype} needs {bytes}",
            end - begin
        );
    }
    Ok(Entry {
        key: key.to_owned(),
        dtype,
        shape,
        begin,
        end,
    })
}

/// The safetensors bytes of a checkpoint, every tensor stored as `dtype` (F32 or F16), in
/// key order, with `metadata` as `__metadata__`.
///
/// A finite value too large for f16 (|x| > 65504) is an error naming the tensor.
pub fn to_bytes(
    ckpt: &Checkpoint,
    dtype: DType,
    metadata: &BTreeMap<String, String>,
) -> Result<Vec<u8>> {
    if !matches!(dtype, DType::F32 | DType::F16) {
        bail!("safetensors output supports float32 and float16, not {dtype}");
    }
    let mut header = Map::new();
    if !metadata.is_empty() {
        let m: Map<String, Json> = metadata
            .iter()
            .map(|(k, v)| (k.clone(), Json::String(v.clone())))
            .collect();
        header.insert("__metadata__".to_owned(), Json::Object(m));
    }
    let mut data: Vec<u8> = Vec::new();
    for (key, t) in &ckpt.tensors {
        if !t.is_consistent() {
            bail!(
                "tensor `{key}` has {} values for shape {:?}",
                t.data.len(),
                t.shape
            );
        }
        let begin = data.len();
        match dtype {
            DType::F16 => {
                for &x in &t.data {
                    let h = half::f16::from_f32(x);
                    if x.is_finite() && !h.is_finite() {
                        bail!("tensor `{key}` holds {x}, out of the float16 range");
                    }
                    data.extend_from_slice(&h.to_bits().to_le_bytes());
                }
            }
            _ => t
                .data
                .iter()
                .for_each(|x| data.extend_from_slice(&x.to_le_bytes())),
        }
        let mut e = Map::new();
        e.insert("dtype".to_owned(), Json::from(dtype.safetensors_name()));
        e.insert("shape".to_owned(), Json::from(t.shape.clone()));
        e.insert(
            "data_offsets".to_owned(),
            Json::from(vec![begin, data.len()]),
        );
        header.insert(key.clone(), Json::Object(e));
    }
    let mut h = serde_json::to_vec(&Json::Object(header))?;
    // Pad with spaces so the data starts 8-byte aligned, as the reference writer does.
    while h.len() % 8 != 0 {
        h.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + h.len() + data.len());
    out.extend_from_slice(&(h.len() as u64).to_le_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(&data);
    Ok(out)
}

/// Writes a checkpoint as a safetensors file, see [`to_bytes`].
pub fn write(
    ckpt: &Checkpoint,
    path: &Path,
    dtype: DType,
    metadata: &BTreeMap<String, String>,
) -> Result<()> {
    let bytes = to_bytes(ckpt, dtype, metadata)?;
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Checkpoint {
        let mut c = Checkpoint::default();
        c.insert(
            "a.kernel",
            Tensor::new(vec![2, 1, 3], vec![0.5, -1.0, 2.0, 1e-3, 3.25, -7.0]),
        );
        c.insert("b", Tensor::new(vec![], vec![42.0]));
        c.insert("c.empty", Tensor::new(vec![0, 4], vec![]));
        c
    }

    #[test]
    fn round_trips_f32_and_f16() {
        let md = BTreeMap::from([("arch".to_owned(), "x".to_owned())]);
        let b = to_bytes(&sample(), DType::F32, &md).unwrap();
        assert_eq!(u64::from_le_bytes(b[..8].try_into().unwrap()) % 8, 0);
        let l = parse(&b).unwrap();
        assert_eq!(l.checkpoint, sample());
        assert_eq!(l.metadata, md);
        assert_eq!(l.dtypes["a.kernel"], DType::F32);

        let l = parse(&to_bytes(&sample(), DType::F16, &md).unwrap()).unwrap();
        let k = l.checkpoint.get("a.kernel").unwrap();
        assert_eq!(k.shape, vec![2, 1, 3]);
        for (x, y) in k.data.iter().zip(&sample().tensors["a.kernel"].data) {
            assert!((x - y).abs() <= y.abs() * 1e-3, "{x} vs {y}");
        }
        assert_eq!(l.dtypes["b"], DType::F16);
    }

    #[test]
    fn f16_overflow_is_named() {
        let mut c = Checkpoint::default();
        c.insert("bn.bn.running_var", Tensor::new(vec![1], vec![1e6]));
        let e = format!(
            "{:#}",
            to_bytes(&c, DType::F16, &BTreeMap::new()).unwrap_err()
        );
        assert!(e.contains("bn.bn.running_var"), "{e}");
        assert!(to_bytes(&c, DType::BF16, &BTreeMap::new()).is_err());
    }

    fn raw(header: &str, data: &[u8]) -> Vec<u8> {
        let mut b = (header.len() as u64).to_le_bytes().to_vec();
        b.extend_from_slice(header.as_bytes());
        b.extend_from_slice(data);
        b
    }

    #[test]
    fn reads_bf16_and_skips_num_batches_tracked() {
        let h = r#"{"w":{"dtype":"BF16","shape":[2],"data_offsets":[0,4]},"n.num_batches_tracked":{"dtype":"I64","shape":[],"data_offsets":[4,12]}}"#;
        let mut d = vec![0xC0, 0x3F, 0x00, 0xC0];
        d.extend_from_slice(&3i64.to_le_bytes());
        let l = parse(&raw(h, &d)).unwrap();
        assert_eq!(l.checkpoint.get("w").unwrap().data, vec![1.5, -2.0]);
        assert_eq!(l.checkpoint.tensors.len(), 1);
        assert_eq!(l.notes.len(), 1);
    }

    #[test]
    fn mutated_files_never_panic() {
        let good = to_bytes(&sample(), DType::F16, &BTreeMap::new()).unwrap();
        let mut state = 7u64;
        for _ in 0..3000 {
            state = crate::synthetic::splitmix64(state);
            let mut b = good.clone();
            let at = (state as usize) % b.len();
            b[at] = (state >> 32) as u8;
            let _ = parse(&b);
            let _ = parse(&good[..at]);
        }
    }

    #[test]
    fn rejects_malformed_files() {
        let f = |h: &str, d: &[u8]| parse(&raw(h, d)).is_err();
        let ok = r#"{"w":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#;
        assert!(!f(ok, &[0; 4]));
        assert!(f(ok, &[0; 3]), "data too short");
        assert!(f(ok, &[0; 5]), "trailing data");
        assert!(
            f(
                r#"{"w":{"dtype":"F32","shape":[2],"data_offsets":[0,4]}}"#,
                &[0; 4]
            ),
            "shape"
        );
        assert!(
            f(
                r#"{"w":{"dtype":"F8","shape":[1],"data_offsets":[0,1]}}"#,
                &[0; 1]
            ),
            "dtype"
        );
        assert!(
            f(
                r#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"b":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#,
                &[0; 4]
            ),
            "overlap"
        );
        assert!(f(r#"[1,2]"#, &[]), "not an object");
        assert!(f(r#"{"w":1"#, &[]), "bad json");
        assert!(f(r#"{"__metadata__":{"a":1}}"#, &[]), "metadata value");
        assert!(parse(&[1, 0]).is_err());
        let mut b = raw(ok, &[0; 4]);
        b[..8].copy_from_slice(&1000u64.to_le_bytes());
        assert!(parse(&b).is_err(), "header length past the end");
    }
}
