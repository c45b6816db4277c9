//! Scalar element types shared by the PLY and PCD readers: sizes and byte decoding.

use anyhow::{Result, bail};

/// A scalar property or field type of a PLY or PCD file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Scalar {
    /// Bytes per value.
    pub(crate) fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::I64 | Self::U64 | Self::F64 => 8,
        }
    }

    /// True for `F32` and `F64`.
    pub(crate) fn is_float(self) -> bool {
        matches!(self, Self::F32 | Self::F64)
    }

    /// Decodes one value from exactly `self.size()` bytes as `f64`.
    pub(crate) fn decode_f64(self, b: &[u8], little: bool) -> Result<f64> {
        Ok(match self {
            Self::F32 => f64::from(f32::from_bits(u32_of(b, little)?)),
            Self::F64 => f64::from_bits(u64_of(b, little)?),
            _ => self.decode_i128(b, little)? as f64,
        })
    }

    /// Decodes one value as an integer (floats are truncated towards zero; NaN gives 0).
    pub(crate) fn decode_i128(self, b: &[u8], little: bool) -> Result<i128> {
        Ok(match self {
            Self::I8 => i128::from(*b.first().unwrap_or(&0) as i8),
            Self::U8 => i128::from(*b.first().unwrap_or(&0)),
            Self::I16 => i128::from(u16_of(b, little)? as i16),
            Self::U16 => i128::from(u16_of(b, little)?),
            Self::I32 => i128::from(u32_of(b, little)? as i32),
            Self::U32 => i128::from(u32_of(b, little)?),
            Self::I64 => i128::from(u64_of(b, little)? as i64),
            Self::U64 => i128::from(u64_of(b, little)?),
            Self::F32 | Self::F64 => self.decode_f64(b, little)? as i128,
        })
    }

    /// Parses one value written as text, as `f64` (integers keep their exact value up to 2^53).
    pub(crate) fn parse_f64(self, tok: &str) -> Result<f64> {
        if self.is_float() {
            match tok.parse::<f64>() {
                Ok(v) => Ok(v),
                Err(_) => bail!("bad float value {tok:?}"),
            }
        } else {
            Ok(self.parse_int(tok)? as f64)
        }
    }

    /// Parses one value written as text as an integer. Integer types must hold an integer
    /// literal; float types are parsed as floats and truncated.
    pub(crate) fn parse_int(self, tok: &str) -> Result<i128> {
        if self.is_float() {
            match tok.parse::<f64>() {
                Ok(v) => Ok(v as i128),
                Err(_) => bail!("bad float value {tok:?}"),
            }
        } else {
            match tok.parse::<i128>() {
                Ok(v) => Ok(v),
                Err(_) => bail!("bad integer value {tok:?}"),
            }
        }
    }
}

fn u16_of(b: &[u8], little: bool) -> Result<u16> {
    let a: [u8; 2] = match b.get(..2).and_then(|s| s.try_into().ok()) {
        Some(a) => a,
        None => bail!("truncated value"),
    };
    Ok(if little {
        u16::from_le_bytes(a)
    } else {
        u16::from_be_bytes(a)
    })
}

fn u32_of(b: &[u8], little: bool) -> Result<u32> {
    let a: [u8; 4] = match b.get(..4).and_then(|s| s.try_into().ok()) {
        Some(a) => a,
        None => bail!("truncated value"),
    };
    Ok(if little {
        u32::from_le_bytes(a)
    } else {
        u32::from_be_bytes(a)
    })
}

fn u64_of(b: &[u8], little: bool) -> Result<u64> {
    let a: [u8; 8] = match b.get(..8).and_then(|s| s.try_into().ok()) {
        Some(a) => a,
        None => bail!("truncated value"),
    };
    Ok(if little {
        u64::from_le_bytes(a)
    } else {
        u64::from_be_bytes(a)
    })
}

/// A raw label value reduced to the semantic id (low 16 bits), as for `.label` files.
/// Negative values (e.g. -1 for "unlabelled" in some tools) wrap like a `u32` would.
pub(crate) fn semantic_of(v: i128) -> u32 {
    (v as u32) & 0xFFFF
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_both_byte_orders() {
        let b = 1.5f32.to_be_bytes();
        assert_eq!(Scalar::F32.decode_f64(&b, false).unwrap(), 1.5);
        let b = (-3i16).to_le_bytes();
        assert_eq!(Scalar::I16.decode_i128(&b, true).unwrap(), -3);
        assert!(Scalar::U32.decode_i128(&[1, 2], true).is_err());
        assert_eq!(semantic_of(-1), 0xFFFF);
        assert_eq!(semantic_of(0x0005_0028), 40);
    }
}
