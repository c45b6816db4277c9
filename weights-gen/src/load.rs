//! Loading a checkpoint file of either format, chosen by its magic bytes.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};

use crate::checkpoint::Checkpoint;
use crate::dtype::DType;
use crate::{pth, safetensors};

/// The file format of a checkpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// `torch.save` zip archive (`.pth`, `.pt`).
    Pth,
    /// safetensors.
    Safetensors,
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Pth => "PyTorch zip (.pth)",
            Self::Safetensors => "safetensors",
        })
    }
}

/// A checkpoint with what the reader learnt on the way.
#[derive(Clone, Debug, PartialEq)]
pub struct Loaded {
    /// The tensors, converted to `f32`.
    pub checkpoint: Checkpoint,
    /// Stored element type of each tensor of [`Loaded::checkpoint`].
    pub dtypes: BTreeMap<String, DType>,
    /// What was done to get there: an unwrapped `state_dict` entry, a stripped `module.`
    /// prefix, skipped `num_batches_tracked` buffers, ...
    pub notes: Vec<String>,
    /// Key-value metadata (safetensors `__metadata__`; empty for `.pth`).
    pub metadata: BTreeMap<String, String>,
    /// The format read.
    pub format: Format,
}

impl Loaded {
    /// The distinct stored element types, sorted.
    pub fn distinct_dtypes(&self) -> Vec<DType> {
        let mut v: Vec<DType> = self.dtypes.values().copied().collect();
        v.sort();
        v.dedup();
        v
    }
}

/// The format of these file contents, from their magic bytes.
pub fn sniff(bytes: &[u8]) -> Option<Format> {
    if bytes.starts_with(b"PK\x03\x04") || bytes.starts_with(b"PK\x05\x06") {
        return Some(Format::Pth);
    }
    let n = u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?);
    if bytes.get(8) == Some(&b'{') && n >= 2 && n <= (bytes.len() as u64).saturating_sub(8) {
        return Some(Format::Safetensors);
    }
    None
}

/// Parses checkpoint bytes of either format.
pub fn load_bytes(bytes: &[u8]) -> Result<Loaded> {
    match sniff(bytes) {
        Some(Format::Pth) => pth::parse(bytes),
        Some(Format::Safetensors) => safetensors::parse(bytes),
        None => {
            if bytes.first() == Some(&0x80) {
                bail!(
                    "this is a legacy (pre-1.6, non-zip) torch checkpoint, which is not \
                     supported: re-save it with torch.save(state_dict, path) on torch >= 1.6"
                );
            }
            bail!("neither a PyTorch zip checkpoint nor a safetensors file")
        }
    }
}

/// Loads a checkpoint file (`.pth` zip or safetensors, told apart by content) with its
/// notes and stored dtypes.
pub fn load_detailed(path: &Path) -> Result<Loaded> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    load_bytes(&bytes).with_context(|| format!("loading checkpoint {}", path.display()))
}

/// Loads a checkpoint file (`.pth` zip or safetensors, told apart by content).
pub fn load(path: &Path) -> Result<Checkpoint> {
    Ok(load_detailed(path)?.checkpoint)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sniffs_formats() {
        assert_eq!(sniff(b"PK\x03\x04rest"), Some(Format::Pth));
        let mut st = 2u64.to_le_bytes().to_vec();
        st.extend_from_slice(b"{}");
        assert_eq!(sniff(&st), Some(Format::Safetensors));
        assert_eq!(sniff(b"\x80\x02\x8a\x0al\xfc\x9cF\xf9 j\xa8"), None);
        assert_eq!(sniff(b"short"), None);
        let e = format!(
            "{:#}",
            load_bytes(b"\x80\x02\x8a\x0al\xfc\x9cF\xf9 j\xa8P").unwrap_err()
        );
        assert!(e.contains("legacy"), "{e}");
        assert!(load_bytes(b"hello world, not a checkpoint").is_err());
    }
}
