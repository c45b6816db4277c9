//! NumPy `.npy` (format 1.0/2.0) reading and writing of little-endian arrays.
//!
//! Used for golden fixtures and for `trav features` / `trav infer` outputs. Only C-order
//! arrays of `f32`, `f64`, `i32`, `u32`, `u8`, `i8`, `i64` and `f16` (read as `f32`) are
//! supported; anything else is an error.

use anyhow::{Context, Result, bail};
use std::io::Write;
use std::path::Path;

/// Element type of an array, as in the header's `descr`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    /// `<f4`
    F32,
    /// `<f8`
    F64,
    /// `<f2`
    F16,
    /// `<i4`
    I32,
    /// `<u4`
    U32,
    /// `<i8`
    I64,
    /// `|u1`
    U8,
    /// `|i1`
    I8,
}

impl Dtype {
    fn from_descr(d: &str) -> Result<Self> {
        Ok(match d {
            "<f4" => Self::F32,
            "<f8" => Self::F64,
            "<f2" => Self::F16,
            "<i4" => Self::I32,
            "<u4" => Self::U32,
            "<i8" => Self::I64,
            "|u1" | "<u1" => Self::U8,
            "|i1" | "<i1" => Self::I8,
            other => bail!("unsupported npy dtype {other:?}"),
        })
    }

    fn descr(self) -> &'static str {
        match self {
            Self::F32 => "<f4",
            Self::F64 => "<f8",
            Self::F16 => "<f2",
            Self::I32 => "<i4",
            Self::U32 => "<u4",
            Self::I64 => "<i8",
            Self::U8 => "|u1",
            Self::I8 => "|i1",
        }
    }

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            Self::U8 | Self::I8 => 1,
            Self::F16 => 2,
            Self::F32 | Self::I32 | Self::U32 => 4,
            Self::F64 | Self::I64 => 8,
        }
    }
}

/// An array read from a `.npy` file: shape, dtype and the raw little-endian bytes.
#[derive(Clone, Debug)]
pub struct Array {
    /// Shape (C order).
    pub shape: Vec<usize>,
    /// Element type.
    pub dtype: Dtype,
    /// Raw element bytes, little-endian.
    pub data: Vec<u8>,
}

fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h >> 15) << 31;
    let exp = u32::from((h >> 10) & 0x1f);
    let mant = u32::from(h & 0x3ff);
    let bits = match (exp, mant) {
        (0, 0) => sign,
        (0, m) => {
            // subnormal: value = m * 2^-24
            let v = m as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        (0x1f, 0) => sign | 0x7f80_0000,
        (0x1f, m) => sign | 0x7fc0_0000 | (m << 13),
        (e, m) => sign | ((e + 127 - 15) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

impl Array {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// True when the array has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Elements as `f32` (from `f32`, `f16` or `f64`).
    ///
    /// # Errors
    /// Other dtypes.
    pub fn to_f32(&self) -> Result<Vec<f32>> {
        Ok(match self.dtype {
            Dtype::F32 => self
                .data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            Dtype::F16 => self
                .data
                .chunks_exact(2)
                .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
            Dtype::F64 => self.to_f64()?.into_iter().map(|v| v as f32).collect(),
            d => bail!("expected a float array, found {d:?}"),
        })
    }

    /// Elements as `f64` (from `f64` or `f32`).
    ///
    /// # Errors
    /// Other dtypes.
    pub fn to_f64(&self) -> Result<Vec<f64>> {
        Ok(match self.dtype {
            Dtype::F64 => self
                .data
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                .collect(),
            Dtype::F32 => self.to_f32()?.into_iter().map(f64::from).collect(),
            d => bail!("expected a float array, found {d:?}"),
        })
    }

    /// Elements as `i64` (from any integer dtype).
    ///
    /// # Errors
    /// Float dtypes.
    pub fn to_i64(&self) -> Result<Vec<i64>> {
        Ok(match self.dtype {
            Dtype::I32 => self
                .data
                .chunks_exact(4)
                .map(|c| i64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            Dtype::U32 => self
                .data
                .chunks_exact(4)
                .map(|c| i64::from(u32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            Dtype::I64 => self
                .data
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                .collect(),
            Dtype::U8 => self.data.iter().map(|&b| i64::from(b)).collect(),
            Dtype::I8 => self.data.iter().map(|&b| i64::from(b as i8)).collect(),
            d => bail!("expected an integer array, found {d:?}"),
        })
    }
}

/// Parses `.npy` bytes.
///
/// # Errors
/// Bad magic, unsupported version or dtype, Fortran order, or a data length that does not
/// match the shape.
pub fn parse(bytes: &[u8]) -> Result<Array> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        bail!("not an .npy file (bad magic)");
    }
    let (header_len, start) = match bytes[6] {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 => {
            if bytes.len() < 12 {
                bail!("truncated .npy header");
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => bail!("unsupported .npy version {v}"),
    };
    let end = start + header_len;
    let header = std::str::from_utf8(bytes.get(start..end).context("truncated .npy header")?)?;
    let field = |name: &str| -> Result<&str> {
        let key = format!("'{name}':");
        let at = header
            .find(&key)
            .with_context(|| format!("npy header lacks {name}"))?;
        Ok(header[at + key.len()..].trim_start())
    };
    let descr_rest = field("descr")?;
    let descr = descr_rest
        .strip_prefix('\'')
        .and_then(|s| s.split('\'').next())
        .context("bad descr")?;
    let dtype = Dtype::from_descr(descr)?;
    if field("fortran_order")?.starts_with("True") {
        bail!("Fortran-order arrays are not supported");
    }
    let shape_rest = field("shape")?;
    let inner = shape_rest
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .context("bad shape")?;
    let shape = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().context("bad shape entry"))
        .collect::<Result<Vec<_>>>()?;
    let n: usize = shape.iter().product();
    let data = bytes.get(end..).context("truncated .npy data")?;
    if data.len() != n * dtype.size() {
        bail!(
            "npy data holds {} bytes, shape {:?} needs {}",
            data.len(),
            shape,
            n * dtype.size()
        );
    }
    Ok(Array {
        shape,
        dtype,
        data: data.to_vec(),
    })
}

/// Reads a `.npy` file.
///
/// # Errors
/// I/O errors and everything [`parse`] rejects.
pub fn read(path: &Path) -> Result<Array> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    parse(&bytes).with_context(|| format!("parsing {}", path.display()))
}

/// Serialises raw little-endian element bytes with a header.
pub fn to_bytes(shape: &[usize], dtype: Dtype, data: &[u8]) -> Vec<u8> {
    let shape_s = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape_s}, }}",
        dtype.descr()
    );
    // Pad so that the data starts at a multiple of 64 bytes, header ends with '\n'.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

/// Writes an `f32` array of the given shape.
///
/// # Errors
/// I/O errors, or a shape that does not match the data length.
pub fn write_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    if shape.iter().product::<usize>() != data.len() {
        bail!("shape {shape:?} does not match {} elements", data.len());
    }
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    write_raw(path, shape, Dtype::F32, &bytes)
}

/// Writes a `u8` array of the given shape.
///
/// # Errors
/// I/O errors, or a shape that does not match the data length.
pub fn write_u8(path: &Path, shape: &[usize], data: &[u8]) -> Result<()> {
    if shape.iter().product::<usize>() != data.len() {
        bail!("shape {shape:?} does not match {} elements", data.len());
    }
    write_raw(path, shape, Dtype::U8, data)
}

fn write_raw(path: &Path, shape: &[usize], dtype: Dtype, data: &[u8]) -> Result<()> {
    let mut f =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    f.write_all(&to_bytes(shape, dtype, data))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_f32_2d() {
        let data = [1.0f32, -2.5, f32::NAN, 4.0, 5.0, 6.0];
        let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        let a = parse(&to_bytes(&[3, 2], Dtype::F32, &bytes)).unwrap();
        assert_eq!(a.shape, vec![3, 2]);
        let v = a.to_f32().unwrap();
        assert_eq!(v[1], -2.5);
        assert!(v[2].is_nan());
    }

    #[test]
    fn header_is_64_byte_aligned_and_1d_shape_has_trailing_comma() {
        let b = to_bytes(&[5], Dtype::U8, &[1, 2, 3, 4, 5]);
        assert_eq!((b.len() - 5) % 64, 0);
        assert!(
            std::str::from_utf8(&b[10..b.len() - 5])
                .unwrap()
                .contains("(5,)")
        );
    }

    #[test]
    fn f16_values_decode() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
    }

    #[test]
    fn rejects_truncated_data_and_bad_magic() {
        let mut b = to_bytes(&[4], Dtype::F32, &[0u8; 16]);
        b.truncate(b.len() - 1);
        assert!(parse(&b).is_err());
        assert!(parse(b"hello world!").is_err());
    }
}
