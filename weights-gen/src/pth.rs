//! PyTorch checkpoints as `torch.save(model.state_dict(), path)` writes them (torch >= 1.6):
//! a zip archive `<top>/data.pkl`, `<top>/data/<key>`, `<top>/version`, `<top>/byteorder`,
//! where the top folder name varies. The pickle goes through the strict VM of
//! [`crate::pickle`]; tensors are materialised row-major from their storage, offset and
//! strides, and converted to `f32`.
//!
//! Accepted layouts: a bare state dict, a dict that wraps one (`{'state_dict': sd, 'epoch':
//! ...}`, `{'model': sd}`, ...), and `module.`-prefixed keys (`nn.DataParallel`). Integer
//! `num_batches_tracked` buffers are skipped; each of these steps is recorded in
//! [`Loaded::notes`].

use std::collections::{BTreeMap, HashMap};
use std::io::{Cursor, Read};
use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};

use crate::checkpoint::{Checkpoint, Tensor};
use crate::load::{Format, Loaded};
use crate::pickle::{self, Pickle, TensorRef, Value};

/// Keys of a training checkpoint dict under which the state dict is looked for, in order.
pub const WRAPPER_KEYS: [&str; 7] = [
    "state_dict",
    "model_state_dict",
    "model",
    "net",
    "network",
    "module",
    "weights",
];

/// The prefix `nn.DataParallel` adds to every key.
pub const DATA_PARALLEL_PREFIX: &str = "module.";

/// Reads a `.pth` file.
pub fn read(path: &Path) -> Result<Loaded> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    parse(&bytes).with_context(|| format!("loading {}", path.display()))
}

/// Parses the bytes of a `.pth` zip archive.
pub fn parse(bytes: &[u8]) -> Result<Loaded> {
    let mut zip = zip::ZipArchive::new(Cursor::new(bytes))
        .context("not a readable zip archive (truncated or corrupt .pth?)")?;
    let names: Vec<String> = zip.file_names().map(str::to_owned).collect();
    let pkl: Vec<&String> = names
        .iter()
        .filter(|n| n.ends_with("/data.pkl") && n.matches('/').count() == 1)
        .collect();
    let pkl_name = match pkl.as_slice() {
        [one] => (*one).clone(),
        [] if names.iter().any(|n| n.ends_with("constants.pkl")) => {
            bail!("this is a TorchScript archive; save model.state_dict() instead")
        }
        [] => bail!("no <folder>/data.pkl in the archive: not a torch.save checkpoint"),
        _ => bail!("several data.pkl entries in the archive"),
    };
    let top = pkl_name.trim_end_matches("data.pkl").to_owned();

    let little_endian = match read_entry(&mut zip, &format!("{top}byteorder"), 16) {
        Ok(b) => match b.trim_ascii() {
            b"little" => true,
            b"big" => false,
            other => bail!("unknown byteorder {:?}", String::from_utf8_lossy(other)),
        },
        // Archives written before torch 1.11 carry no byteorder entry: little-endian.
        Err(_) => true,
    };

    let pkl_bytes = read_entry(&mut zip, &pkl_name, 1 << 30)?;
    let pk = pickle::parse(&pkl_bytes).with_context(|| format!("unpickling {pkl_name}"))?;
    let mut notes = Vec::new();
    let entries = find_state_dict(&pk, &mut notes)?;

    let all_prefixed = !entries.is_empty()
        && entries
            .iter()
            .all(|(k, _)| k.starts_with(DATA_PARALLEL_PREFIX));
    if all_prefixed {
        notes.push(format!(
            "stripped the DataParallel prefix `{DATA_PARALLEL_PREFIX}` from every key"
        ));
    }

    let mut storages: HashMap<String, Vec<u8>> = HashMap::new();
    let mut checkpoint = Checkpoint::default();
    let mut dtypes = BTreeMap::new();
    let mut skipped = Vec::new();
    for (key, t) in entries {
        let key = if all_prefixed {
            key[DATA_PARALLEL_PREFIX.len()..].to_owned()
        } else {
            key
        };
        let dtype = t.storage.dtype;
        if !dtype.is_float() {
            if key.ends_with("num_batches_tracked") {
                skipped.push(key);
                continue;
            }
            bail!("tensor `{key}` has integer type {dtype}; only float tensors are supported");
        }
        if !storages.contains_key(&t.storage.key) {
            let expected = usize::try_from(t.storage.numel)
                .ok()
                .and_then(|n| n.checked_mul(dtype.size()))
                .ok_or_else(|| anyhow!("storage {} too large", t.storage.key))?;
            let name = format!("{top}data/{}", t.storage.key);
            let data = read_entry(&mut zip, &name, expected)?;
            if data.len() != expected {
                bail!(
                    "storage {name} holds {} bytes, expected {expected} ({} x {dtype})",
                    data.len(),
                    t.storage.numel
                );
            }
            storages.insert(t.storage.key.clone(), data);
        }
        let data = storages
            .get(&t.storage.key)
            .map(Vec::as_slice)
            .unwrap_or_default();
        let values =
            materialise(t, data, little_endian).with_context(|| format!("tensor `{key}`"))?;
        if checkpoint.get(&key).is_some() {
            bail!("duplicate key `{key}`");
        }
        dtypes.insert(key.clone(), dtype);
        checkpoint.insert(key, Tensor::new(t.size.clone(), values));
    }
    if !skipped.is_empty() {
        notes.push(format!(
            "skipped {} integer num_batches_tracked buffers",
            skipped.len()
        ));
    }
    Ok(Loaded {
        checkpoint,
        dtypes,
        notes,
        metadata: BTreeMap::new(),
        format: Format::Pth,
    })
}

/// Reads one zip entry, refusing entries larger than `limit` bytes.
fn read_entry(
    zip: &mut zip::ZipArchive<Cursor<&[u8]>>,
    name: &str,
    limit: usize,
) -> Result<Vec<u8>> {
    let f = zip
        .by_name(name)
        .with_context(|| format!("archive entry {name}"))?;
    if f.size() > limit as u64 {
        bail!(
            "archive entry {name} is {} bytes, more than the expected {limit}",
            f.size()
        );
    }
    let mut out = Vec::with_capacity(usize::try_from(f.size()).unwrap_or(0));
    f.take(limit as u64 + 1)
        .read_to_end(&mut out)
        .with_context(|| format!("reading archive entry {name} (corrupt archive?)"))?;
    Ok(out)
}

/// True when every value of the dict is a tensor (and there is at least one).
fn is_tensor_dict(pk: &Pickle, v: &Value) -> bool {
    pk.dict(v)
        .is_some_and(|d| !d.is_empty() && d.iter().all(|(_, x)| pk.tensor(x).is_some()))
}

/// The state dict in the pickle: the root, or one entry of a wrapping dict.
fn find_state_dict<'p>(
    pk: &'p Pickle,
    notes: &mut Vec<String>,
) -> Result<Vec<(String, &'p TensorRef)>> {
    let root = &pk.root;
    let sd = if is_tensor_dict(pk, root) {
        root
    } else {
        let d = pk
            .dict(root)
            .ok_or_else(|| anyhow!("the checkpoint is not a dict"))?;
        let key_str = |k: &Value| match k {
            Value::Str(s) => Some(s.to_string()),
            _ => None,
        };
        let named = WRAPPER_KEYS.iter().find_map(|w| {
            d.iter()
                .find(|(k, v)| key_str(k).as_deref() == Some(*w) && is_tensor_dict(pk, v))
        });
        let candidates: Vec<&(Value, Value)> =
            d.iter().filter(|(_, v)| is_tensor_dict(pk, v)).collect();
        let (k, v) = match (named, candidates.as_slice()) {
            (Some(e), _) => e,
            (None, [e]) => *e,
            _ => {
                let keys: Vec<String> = d.iter().filter_map(|(k, _)| key_str(k)).collect();
                bail!(
                    "no state dict found: the checkpoint is a dict with keys {keys:?}, none of \
                     which (or several of which) is a dict of tensors"
                );
            }
        };
        let others: Vec<String> = d
            .iter()
            .filter_map(|(kk, _)| key_str(kk))
            .filter(|kk| Some(kk) != key_str(k).as_ref())
            .collect();
        notes.push(format!(
            "unwrapped the state dict from entry `{}` of the checkpoint dict (ignored: {})",
            key_str(k).unwrap_or_default(),
            if others.is_empty() {
                "nothing".to_owned()
            } else {
                others.join(", ")
            }
        ));
        v
    };
    let d = pk
        .dict(sd)
        .ok_or_else(|| anyhow!("state dict is not a dict"))?;
    d.iter()
        .map(|(k, v)| {
            let Value::Str(k) = k else {
                bail!("state dict key is not a str")
            };
            let t = pk
                .tensor(v)
                .ok_or_else(|| anyhow!("state dict entry `{k}` is not a tensor"))?;
            Ok((k.to_string(), t))
        })
        .collect()
}

/// The elements of a strided tensor view, row-major, as `f32`.
pub fn materialise(t: &TensorRef, storage: &[u8], little_endian: bool) -> Result<Vec<f32>> {
    let dtype = t.storage.dtype;
    let numel = t
        .size
        .iter()
        .try_fold(1usize, |a, &s| a.checked_mul(s))
        .ok_or_else(|| anyhow!("shape {:?} overflows", t.size))?;
    let storage_numel = storage.len() / dtype.size();
    if numel == 0 {
        return Ok(Vec::new());
    }
    // Largest storage index the view touches.
    let mut last = u128::from(t.offset);
    for (&s, &st) in t.size.iter().zip(&t.stride) {
        last += (s as u128 - 1) * u128::from(st);
    }
    if last >= storage_numel as u128 {
        bail!(
            "view (offset {}, size {:?}, stride {:?}) reaches element {last} of a storage of {storage_numel}",
            t.offset,
            t.size,
            t.stride
        );
    }
    // Contiguous (the usual case): decode the range in one pass.
    let mut expect = 1u64;
    let contiguous = t.size.iter().zip(&t.stride).rev().all(|(&s, &st)| {
        let ok = s == 1 || st == expect;
        expect = expect.saturating_mul(s as u64);
        ok
    });
    if contiguous {
        let n = dtype.size();
        let start = usize::try_from(t.offset).map_err(|_| anyhow!("offset too large"))? * n;
        let bytes = storage
            .get(start..start + numel * n)
            .ok_or_else(|| anyhow!("view out of the storage"))?;
        return dtype
            .decode_all_f32(bytes, little_endian)
            .ok_or_else(|| anyhow!("not a float view"));
    }
    let decode = |i: u64| {
        usize::try_from(i)
            .ok()
            .and_then(|i| dtype.decode_f32(storage, i, little_endian))
            .ok_or_else(|| anyhow!("element {i} out of the storage"))
    };
    let mut out = Vec::with_capacity(numel);
    let rank = t.size.len();
    let mut idx = vec![0usize; rank];
    let mut pos = t.offset;
    for _ in 0..numel {
        out.push(decode(pos)?);
        // Odometer increment, innermost dimension fastest.
        // Wrapping: a size-1 dimension may carry any stride; positions actually read are
        // bounded by `last`, checked above.
        for d in (0..rank).rev() {
            idx[d] += 1;
            pos = pos.wrapping_add(t.stride[d]);
            if idx[d] < t.size[d] {
                break;
            }
            pos = pos.wrapping_sub(t.stride[d].wrapping_mul(t.size[d] as u64));
            idx[d] = 0;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dtype::DType;
    use crate::pickle::tests::P;
    use std::io::Write;

    pub(crate) fn zip_of(entries: &[(&str, &[u8])], method: zip::CompressionMethod) -> Vec<u8> {
        let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let opt = zip::write::SimpleFileOptions::default().compression_method(method);
        for (n, b) in entries {
            w.start_file(*n, opt).unwrap();
            w.write_all(b).unwrap();
        }
        w.finish().unwrap().into_inner()
    }

    fn f32s(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn sample_pickle(prefix: &str) -> Vec<u8> {
        P::default()
            .odict()
            .s(&format!("{prefix}conv.kernel"))
            .tensor("FloatStorage", "0", 6, 0, &[2, 3], &[1, 2]) // transposed view
            .s(&format!("{prefix}bn.bn.weight"))
            .tensor("HalfStorage", "1", 3, 1, &[2], &[1])
            .s(&format!("{prefix}bn.bn.num_batches_tracked"))
            .tensor("LongStorage", "2", 1, 0, &[], &[])
            .end_odict()
    }

    fn sample_archive(top: &str, pkl: &[u8], method: zip::CompressionMethod) -> Vec<u8> {
        let f16: Vec<u8> = [0x3C00u16, 0xC000, 0x3800]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        zip_of(
            &[
                (&format!("{top}/data.pkl"), pkl),
                (&format!("{top}/byteorder"), b"little"),
                (
                    &format!("{top}/data/0"),
                    &f32s(&[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]),
                ),
                (&format!("{top}/data/1"), &f16),
                (&format!("{top}/data/2"), &7i64.to_le_bytes()),
                (&format!("{top}/version"), b"3\n"),
            ],
            method,
        )
    }

    #[test]
    fn reads_hand_built_archives_stored_and_deflated() {
        for method in [
            zip::CompressionMethod::Stored,
            zip::CompressionMethod::Deflated,
        ] {
            let l = parse(&sample_archive("anything", &sample_pickle(""), method)).unwrap();
            let k = l.checkpoint.get("conv.kernel").unwrap();
            assert_eq!(k.shape, vec![2, 3]);
            // Storage [0..6) viewed with strides (1, 2): rows [0, 2, 4] and [1, 3, 5].
            assert_eq!(k.data, vec![0.0, 2.0, 4.0, 1.0, 3.0, 5.0]);
            let w = l.checkpoint.get("bn.bn.weight").unwrap();
            assert_eq!(w.data, vec![-2.0, 0.5]);
            assert_eq!(l.dtypes["bn.bn.weight"], DType::F16);
            assert!(l.checkpoint.get("bn.bn.num_batches_tracked").is_none());
            assert!(
                l.notes.iter().any(|n| n.contains("num_batches_tracked")),
                "{:?}",
                l.notes
            );
        }
    }

    #[test]
    fn strips_data_parallel_prefix() {
        let l = parse(&sample_archive(
            "a",
            &sample_pickle("module."),
            zip::CompressionMethod::Stored,
        ))
        .unwrap();
        assert!(l.checkpoint.get("conv.kernel").is_some());
        assert!(l.notes.iter().any(|n| n.contains("module.")));
    }

    #[test]
    fn storage_overrun_and_integer_tensors_are_errors() {
        let p = P::default()
            .odict()
            .s("x")
            .tensor("FloatStorage", "0", 6, 4, &[2, 3], &[3, 1])
            .end_odict();
        let e = format!(
            "{:#}",
            parse(&sample_archive("a", &p, zip::CompressionMethod::Stored)).unwrap_err()
        );
        assert!(e.contains("reaches element"), "{e}");
        let p = P::default()
            .odict()
            .s("x")
            .tensor("LongStorage", "2", 1, 0, &[], &[])
            .end_odict();
        let e = format!(
            "{:#}",
            parse(&sample_archive("a", &p, zip::CompressionMethod::Stored)).unwrap_err()
        );
        assert!(e.contains("integer type int64"), "{e}");
        // numel claims more elements than the storage entry has.
        let p = P::default()
            .odict()
            .s("x")
            .tensor("FloatStorage", "0", 60, 0, &[2], &[1])
            .end_odict();
        let e = format!(
            "{:#}",
            parse(&sample_archive("a", &p, zip::CompressionMethod::Stored)).unwrap_err()
        );
        assert!(e.contains("holds 24 bytes, expected 240"), "{e}");
    }

    #[test]
    fn huge_stride_on_a_size_one_dimension_is_harmless() {
        let p = P::default()
            .odict()
            .s("x")
            .tensor("FloatStorage", "0", 6, 1, &[1, 2], &[i32::MAX as u32, 2])
            .end_odict();
        let l = parse(&sample_archive("a", &p, zip::CompressionMethod::Stored)).unwrap();
        assert_eq!(l.checkpoint.get("x").unwrap().data, vec![1.0, 3.0]);
    }

    /// Single-byte mutations of a valid pickle and of a valid archive: errors or values,
    /// never a panic.
    #[test]
    fn mutated_inputs_never_panic() {
        let pkl = sample_pickle("");
        let zipped = sample_archive("a", &pkl, zip::CompressionMethod::Deflated);
        let mut state = 1u64;
        for _ in 0..3000 {
            state = crate::synthetic::splitmix64(state);
            let mut p = pkl.clone();
            let at = (state as usize) % p.len();
            p[at] = (state >> 32) as u8;
            let _ = pickle::parse(&p);
            let stored = sample_archive("a", &p, zip::CompressionMethod::Stored);
            let _ = parse(&stored);
            let mut z = zipped.clone();
            let at = ((state >> 16) as usize) % z.len();
            z[at] = (state >> 40) as u8;
            let _ = parse(&z);
        }
    }

    #[test]
    fn truncated_or_corrupt_zip_is_an_error() {
        let z = sample_archive("a", &sample_pickle(""), zip::CompressionMethod::Deflated);
        for cut in [0, 10, z.len() / 2, z.len() - 10] {
            assert!(parse(&z[..cut]).is_err(), "cut at {cut}");
        }
        let mut bad = z.clone();
        // Flip bytes in the middle of the deflated streams.
        for b in bad.iter_mut().skip(60).take(40) {
            *b ^= 0x5A;
        }
        assert!(parse(&bad).is_err());
        let no_pkl = zip_of(&[("a/version", b"3")], zip::CompressionMethod::Stored);
        assert!(format!("{:#}", parse(&no_pkl).unwrap_err()).contains("data.pkl"));
    }
}
