//! Element types of stored tensors, as PyTorch storages and safetensors name them, and their
//! conversion to `f32`.

use std::fmt;

/// The element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum DType {
    /// IEEE binary64.
    F64,
    /// IEEE binary32.
    F32,
    /// IEEE binary16.
    F16,
    /// bfloat16 (the upper half of a binary32).
    BF16,
    /// Signed 64-bit integer (`num_batches_tracked`).
    I64,
    /// Signed 32-bit integer.
    I32,
    /// Signed 16-bit integer.
    I16,
    /// Signed 8-bit integer.
    I8,
    /// Unsigned 8-bit integer.
    U8,
    /// Boolean, one byte.
    Bool,
}

impl DType {
    /// Every element type, for lookups.
    pub const ALL: [Self; 10] = [
        Self::F64,
        Self::F32,
        Self::F16,
        Self::BF16,
        Self::I64,
        Self::I32,
        Self::I16,
        Self::I8,
        Self::U8,
        Self::Bool,
    ];

    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            Self::F64 | Self::I64 => 8,
            Self::F32 | Self::I32 => 4,
            Self::F16 | Self::BF16 | Self::I16 => 2,
            Self::I8 | Self::U8 | Self::Bool => 1,
        }
    }

    /// True for the floating-point types, which convert to `f32` tensors.
    pub const fn is_float(self) -> bool {
        matches!(self, Self::F64 | Self::F32 | Self::F16 | Self::BF16)
    }

    /// The name of this type in a safetensors header (`"F32"`, `"BF16"`, ...).
    pub const fn safetensors_name(self) -> &'static str {
        match self {
            Self::F64 => "F64",
            Self::F32 => "F32",
            Self::F16 => "F16",
            Self::BF16 => "BF16",
            Self::I64 => "I64",
            Self::I32 => "I32",
            Self::I16 => "I16",
            Self::I8 => "I8",
            Self::U8 => "U8",
            Self::Bool => "BOOL",
        }
    }

    /// The type of a safetensors header name.
    pub fn from_safetensors_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|d| d.safetensors_name() == name)
    }

    /// The legacy PyTorch storage class of this type (`FloatStorage`, `HalfStorage`, ...),
    /// as it appears in a checkpoint's pickle (`torch.FloatStorage`).
    pub const fn torch_storage_name(self) -> &'static str {
        match self {
            Self::F64 => "DoubleStorage",
            Self::F32 => "FloatStorage",
            Self::F16 => "HalfStorage",
            Self::BF16 => "BFloat16Storage",
            Self::I64 => "LongStorage",
            Self::I32 => "IntStorage",
            Self::I16 => "ShortStorage",
            Self::I8 => "CharStorage",
            Self::U8 => "ByteStorage",
            Self::Bool => "BoolStorage",
        }
    }

    /// The type of a PyTorch storage class name (without the `torch.` module).
    pub fn from_torch_storage_name(name: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|d| d.torch_storage_name() == name)
    }

    /// Decodes element `i` of `bytes` (laid out in this type, little- or big-endian) as
    /// `f32`; `None` when out of range or for a non-float type.
    pub fn decode_f32(self, bytes: &[u8], i: usize, little_endian: bool) -> Option<f32> {
        let n = self.size();
        let start = i.checked_mul(n)?;
        let b = bytes.get(start..start.checked_add(n)?)?;
        let v = match self {
            Self::F32 => {
                let a: [u8; 4] = b.try_into().ok()?;
                if little_endian {
                    f32::from_le_bytes(a)
                } else {
                    f32::from_be_bytes(a)
                }
            }
            Self::F64 => {
                let a: [u8; 8] = b.try_into().ok()?;
                let v = if little_endian {
                    f64::from_le_bytes(a)
                } else {
                    f64::from_be_bytes(a)
                };
                v as f32
            }
            Self::F16 | Self::BF16 => {
                let a: [u8; 2] = b.try_into().ok()?;
                let bits = if little_endian {
                    u16::from_le_bytes(a)
                } else {
                    u16::from_be_bytes(a)
                };
                if self == Self::F16 {
                    half::f16::from_bits(bits).to_f32()
                } else {
                    half::bf16::from_bits(bits).to_f32()
                }
            }
            _ => return None,
        };
        Some(v)
    }

    /// Decodes every element of `bytes` (a whole number of elements of this type) as `f32`;
    /// `None` for a non-float type or a ragged length.
    pub fn decode_all_f32(self, bytes: &[u8], little_endian: bool) -> Option<Vec<f32>> {
        let n = self.size();
        if !self.is_float() || !bytes.len().is_multiple_of(n) {
            return None;
        }
        bytes
            .chunks_exact(n)
            .map(|c| self.decode_f32(c, 0, little_endian))
            .collect()
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::F64 => "float64",
            Self::F32 => "float32",
            Self::F16 => "float16",
            Self::BF16 => "bfloat16",
            Self::I64 => "int64",
            Self::I32 => "int32",
            Self::I16 => "int16",
            Self::I8 => "int8",
            Self::U8 => "uint8",
            Self::Bool => "bool",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for d in DType::ALL {
            assert_eq!(DType::from_safetensors_name(d.safetensors_name()), Some(d));
            assert_eq!(
                DType::from_torch_storage_name(d.torch_storage_name()),
                Some(d)
            );
        }
        assert_eq!(DType::from_safetensors_name("F8_E4M3"), None);
        assert_eq!(DType::from_torch_storage_name("QInt8Storage"), None);
    }

    #[test]
    fn decodes_every_float_type() {
        assert_eq!(
            DType::F32.decode_f32(&1.5f32.to_le_bytes(), 0, true),
            Some(1.5)
        );
        assert_eq!(
            DType::F32.decode_f32(&1.5f32.to_be_bytes(), 0, false),
            Some(1.5)
        );
        assert_eq!(
            DType::F64.decode_f32(&(-0.25f64).to_le_bytes(), 0, true),
            Some(-0.25)
        );
        // f16 0x3C00 = 1.0, 0xC000 = -2.0; bf16 0x3FC0 = 1.5.
        assert_eq!(
            DType::F16.decode_f32(&[0, 0x3C, 0, 0xC0], 1, true),
            Some(-2.0)
        );
        assert_eq!(DType::BF16.decode_f32(&[0xC0, 0x3F], 0, true), Some(1.5));
        assert_eq!(DType::F32.decode_f32(&[0; 4], 1, true), None);
        assert_eq!(DType::I64.decode_f32(&[0; 8], 0, true), None);
        assert_eq!(
            DType::F16.decode_all_f32(&[0, 0x3C, 0, 0xC0], true),
            Some(vec![1.0, -2.0])
        );
        assert_eq!(DType::F16.decode_all_f32(&[0, 0x3C, 0], true), None);
        assert_eq!(DType::U8.decode_all_f32(&[0], true), None);
    }
}
