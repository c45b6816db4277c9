//! PCD (Point Cloud Library) point clouds.
//!
//! Reader: header `VERSION`, `FIELDS`, `SIZE`, `TYPE`, `COUNT` (default 1), `WIDTH`, `HEIGHT`,
//! `VIEWPOINT` (ignored: points are taken as they are stored), `POINTS` (default
//! `WIDTH * HEIGHT`), then `DATA ascii`, `DATA binary` (row-major) or
//! `DATA binary_compressed` (LZF-compressed, column-major, as PCL writes it). `x`, `y`, `z`
//! may be any numeric type (usually `F 4` or `F 8`); optional `label` (else `labels`, else
//! `class`; low 16 bits kept like a `.label` semantic id) and `intensity` (or `reflectance`,
//! `remission`, `scalar_intensity`). Other fields (`rgb`, normals, `_` padding, fields with
//! `COUNT` > 1) are skipped. NaN points of organised clouds are kept as NaN, in order.
//!
//! Writer: [`pcd_bytes`] / [`write_pcd`] write `x y z` (`F 4`) and optional `label` (`U 4`)
//! as ascii or binary; enough for tests and for handing clouds to PCL tools.

use super::ply::{INTENSITY_NAMES, LABEL_NAMES};
use super::scalar::{Scalar, semantic_of};
use super::scan::Scan;
use anyhow::{Context, Result, bail};
use std::io::Write;
use std::path::Path;
use trav_core::Point;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Data {
    Ascii,
    Binary,
    BinaryCompressed,
}

/// Largest `COUNT` of one field. PCL's widest descriptors have a few hundred values (VFH 308,
/// SHOT 352, ESF 640); the bound keeps every size computed from the header (bytes per
/// point, values per row) far from overflow and from header-sized allocations.
const MAX_FIELD_COUNT: usize = 1 << 16;

#[derive(Clone, Debug)]
struct Field {
    name: String,
    ty: Scalar,
    count: usize,
}

impl Field {
    fn bytes(&self) -> usize {
        self.ty.size() * self.count
    }
}

#[derive(Debug)]
struct Header {
    fields: Vec<Field>,
    points: usize,
    data: Data,
    body_start: usize,
}

fn scalar_of(ty: &str, size: usize) -> Result<Scalar> {
    Ok(match (ty, size) {
        ("F", 4) => Scalar::F32,
        ("F", 8) => Scalar::F64,
        ("I", 1) => Scalar::I8,
        ("I", 2) => Scalar::I16,
        ("I", 4) => Scalar::I32,
        ("I", 8) => Scalar::I64,
        ("U", 1) => Scalar::U8,
        ("U", 2) => Scalar::U16,
        ("U", 4) => Scalar::U32,
        ("U", 8) => Scalar::U64,
        _ => bail!("unsupported PCD field type {ty} of size {size}"),
    })
}

fn parse_usize(s: &str, what: &str) -> Result<usize> {
    s.parse::<usize>()
        .with_context(|| format!("bad PCD {what} value {s:?}"))
}

fn parse_header(bytes: &[u8]) -> Result<Header> {
    let mut pos = 0usize;
    let mut names: Option<Vec<String>> = None;
    let mut sizes: Option<Vec<usize>> = None;
    let mut types: Option<Vec<String>> = None;
    let mut counts: Option<Vec<usize>> = None;
    let (mut width, mut height, mut points) = (None, None, None);
    let data = loop {
        let Some(nl) = bytes
            .get(pos..)
            .and_then(|r| r.iter().position(|&b| b == b'\n'))
        else {
            bail!("PCD header has no DATA line");
        };
        let raw = &bytes[pos..pos + nl];
        pos += nl + 1;
        let Ok(line) = std::str::from_utf8(raw) else {
            bail!("PCD header is not text");
        };
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut words = line.split_ascii_whitespace();
        let key = words.next().unwrap_or_default().to_ascii_uppercase();
        let rest: Vec<&str> = words.collect();
        let one = |what: &str| -> Result<usize> {
            match rest.as_slice() {
                [v] => parse_usize(v, what),
                _ => bail!("PCD {what} line needs one value: {line:?}"),
            }
        };
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" => names = Some(rest.iter().map(|s| s.to_string()).collect()),
            "SIZE" => {
                sizes = Some(
                    rest.iter()
                        .map(|s| parse_usize(s, "SIZE"))
                        .collect::<Result<_>>()?,
                )
            }
            "TYPE" => types = Some(rest.iter().map(|s| s.to_ascii_uppercase()).collect()),
            "COUNT" => {
                counts = Some(
                    rest.iter()
                        .map(|s| parse_usize(s, "COUNT"))
                        .collect::<Result<_>>()?,
                )
            }
            "WIDTH" => width = Some(one("WIDTH")?),
            "HEIGHT" => height = Some(one("HEIGHT")?),
            "POINTS" => points = Some(one("POINTS")?),
            "DATA" => {
                break match rest.first().map(|s| s.to_ascii_lowercase()).as_deref() {
                    Some("ascii") => Data::Ascii,
                    Some("binary") => Data::Binary,
                    Some("binary_compressed") => Data::BinaryCompressed,
                    other => bail!("unknown PCD DATA kind {other:?}"),
                };
            }
            other => bail!("unknown PCD header key {other:?} (is this a PCD file?)"),
        }
    };
    let names = names.context("PCD header has no FIELDS")?;
    let sizes = sizes.context("PCD header has no SIZE")?;
    let types = types.context("PCD header has no TYPE")?;
    let counts = counts.unwrap_or_else(|| vec![1; names.len()]);
    if sizes.len() != names.len() || types.len() != names.len() || counts.len() != names.len() {
        bail!(
            "PCD header: {} FIELDS but {} SIZE, {} TYPE, {} COUNT entries",
            names.len(),
            sizes.len(),
            types.len(),
            counts.len()
        );
    }
    let fields = names
        .into_iter()
        .zip(sizes)
        .zip(types)
        .zip(counts)
        .map(|(((name, size), ty), count)| {
            if count == 0 {
                bail!("PCD field {name} has COUNT 0");
            }
            if count > MAX_FIELD_COUNT {
                bail!("PCD field {name} has COUNT {count}, more than {MAX_FIELD_COUNT}");
            }
            Ok(Field {
                name,
                ty: scalar_of(&ty, size)?,
                count,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let wh = match (width, height) {
        (Some(w), Some(h)) => Some(w.checked_mul(h).context("PCD WIDTH * HEIGHT overflows")?),
        (Some(w), None) => Some(w),
        _ => None,
    };
    let points = match (points, wh) {
        (Some(p), Some(wh)) if p != wh => {
            bail!("PCD POINTS {p} differs from WIDTH * HEIGHT {wh}")
        }
        (Some(p), _) => p,
        (None, Some(wh)) => wh,
        (None, None) => bail!("PCD header has neither POINTS nor WIDTH"),
    };
    Ok(Header {
        fields,
        points,
        data,
        body_start: pos,
    })
}

struct Layout {
    xyz: [usize; 3],
    label: Option<usize>,
    intensity: Option<usize>,
}

fn layout(fields: &[Field]) -> Result<Layout> {
    let find = |name: &str| fields.iter().position(|f| f.name == name);
    let axis = |name: &str| -> Result<usize> {
        let i = find(name).with_context(|| format!("PCD file has no field {name}"))?;
        if fields[i].count != 1 {
            bail!("PCD field {name} has COUNT {}, expected 1", fields[i].count);
        }
        Ok(i)
    };
    Ok(Layout {
        xyz: [axis("x")?, axis("y")?, axis("z")?],
        label: LABEL_NAMES.iter().find_map(|n| find(n)),
        intensity: INTENSITY_NAMES.iter().find_map(|n| find(n)),
    })
}

/// Reads a PCD point cloud (see the module docs for what is accepted).
///
/// # Errors
/// I/O errors and everything [`parse_pcd`] rejects.
pub fn read_pcd(path: &Path) -> Result<Scan> {
    super::scan::read_with(path, parse_pcd)
}

/// Parses PCD bytes; `source` of the result is empty.
///
/// # Errors
/// A bad or inconsistent header, missing `x`/`y`/`z`, unparsable, truncated or badly
/// compressed data.
pub fn parse_pcd(bytes: &[u8]) -> Result<Scan> {
    let h = parse_header(bytes)?;
    let lay = layout(&h.fields)?;
    let body = &bytes[h.body_start..];
    let n = h.points;
    let mut points = Vec::new();
    let mut labels: Option<Vec<u32>> = lay.label.map(|_| Vec::new());
    let mut intensity: Option<Vec<f32>> = lay.intensity.map(|_| Vec::new());
    match h.data {
        Data::Ascii => {
            let Ok(text) = std::str::from_utf8(body) else {
                bail!("PCD ascii data is not text");
            };
            let per_point = h
                .fields
                .iter()
                .try_fold(0usize, |acc, f| acc.checked_add(f.count))
                .context("PCD COUNT values overflow")?;
            // Every value takes a byte and a separator: a row of more values than the data
            // can hold is an error, never an allocation sized by the header (a fuzzed COUNT
            // of 10^15 asked for petabytes here).
            if n > 0 && per_point > body.len() / 2 + 1 {
                bail!(
                    "PCD ascii data of {} bytes cannot hold one point of {per_point} values (COUNT)",
                    body.len()
                );
            }
            // The first token of each field is the one we read.
            let starts: Vec<usize> = h
                .fields
                .iter()
                .scan(0usize, |acc, f| {
                    let s = *acc;
                    *acc += f.count;
                    Some(s)
                })
                .collect();
            let mut toks = text.split_ascii_whitespace();
            let cap = n.min(body.len() / (2 * per_point.max(1)) + 1);
            points.reserve(cap);
            let mut row = vec![""; if n == 0 { 0 } else { per_point }];
            for i in 0..n {
                for slot in row.iter_mut() {
                    *slot = toks
                        .next()
                        .with_context(|| format!("PCD ascii data ends at point {i} of {n}"))?;
                }
                // The first token of field `fi` (fields have COUNT >= 1, checked in the
                // header, so it exists; `get` keeps a bad header an error, not a panic).
                let tok = |fi: usize| -> Result<(&Field, &str)> {
                    let field = h.fields.get(fi).context("PCD field index")?;
                    let t = starts
                        .get(fi)
                        .and_then(|&s| row.get(s))
                        .context("PCD field token")?;
                    Ok((field, t))
                };
                let f = |fi: usize| -> Result<f64> {
                    let (field, t) = tok(fi)?;
                    field.ty.parse_f64(t).with_context(|| format!("point {i}"))
                };
                let [ix, iy, iz] = lay.xyz;
                points.push(Point::new(f(ix)? as f32, f(iy)? as f32, f(iz)? as f32));
                if let (Some(fi), Some(v)) = (lay.label, labels.as_mut()) {
                    let (field, t) = tok(fi)?;
                    let raw = field
                        .ty
                        .parse_int(t)
                        .with_context(|| format!("point {i}"))?;
                    v.push(semantic_of(raw));
                }
                if let (Some(fi), Some(v)) = (lay.intensity, intensity.as_mut()) {
                    v.push(f(fi)? as f32);
                }
            }
        }
        Data::Binary | Data::BinaryCompressed => {
            let row: usize = h.fields.iter().map(Field::bytes).sum();
            let need = n.checked_mul(row).context("PCD size overflows")?;
            let owned;
            // (data, offset of field f for point i = base[f] + i * stride[f])
            let (data, base, stride): (&[u8], Vec<usize>, Vec<usize>) = if h.data == Data::Binary {
                let Some(d) = body.get(..need) else {
                    bail!(
                        "PCD binary data truncated: {n} points of {row} bytes need {need} bytes, {} present",
                        body.len()
                    );
                };
                let base = h
                    .fields
                    .iter()
                    .scan(0usize, |acc, f| {
                        let s = *acc;
                        *acc += f.bytes();
                        Some(s)
                    })
                    .collect();
                (d, base, vec![row; h.fields.len()])
            } else {
                owned = decompress_body(body, need)?;
                let base = h
                    .fields
                    .iter()
                    .scan(0usize, |acc, f| {
                        let s = *acc;
                        *acc += f.bytes() * n;
                        Some(s)
                    })
                    .collect();
                (&owned, base, h.fields.iter().map(Field::bytes).collect())
            };
            points.reserve(n);
            let at = |fi: usize, i: usize| -> &[u8] {
                let o = base[fi] + i * stride[fi];
                &data[o..o + h.fields[fi].ty.size()]
            };
            for i in 0..n {
                let f = |fi: usize| h.fields[fi].ty.decode_f64(at(fi, i), true);
                let [ix, iy, iz] = lay.xyz;
                points.push(Point::new(f(ix)? as f32, f(iy)? as f32, f(iz)? as f32));
                if let (Some(fi), Some(v)) = (lay.label, labels.as_mut()) {
                    v.push(semantic_of(h.fields[fi].ty.decode_i128(at(fi, i), true)?));
                }
                if let (Some(fi), Some(v)) = (lay.intensity, intensity.as_mut()) {
                    v.push(f(fi)? as f32);
                }
            }
        }
    }
    Ok(Scan {
        points,
        intensity,
        labels,
        source: Default::default(),
    })
}

fn decompress_body(body: &[u8], need: usize) -> Result<Vec<u8>> {
    let word = |o: usize| -> Result<usize> {
        let b = body
            .get(o..o + 4)
            .context("PCD binary_compressed data truncated (sizes)")?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    };
    let (comp, uncomp) = (word(0)?, word(4)?);
    if uncomp != need {
        bail!("PCD binary_compressed holds {uncomp} bytes uncompressed, header needs {need}");
    }
    let Some(input) = body.get(8..8 + comp) else {
        bail!(
            "PCD binary_compressed data truncated: {comp} compressed bytes announced, {} present",
            body.len().saturating_sub(8)
        );
    };
    lzf_decompress(input, uncomp)
}

/// Decompresses LZF (liblzf's format, as PCL uses it) into exactly `out_len` bytes.
///
/// # Errors
/// Corrupt input: a run past the end of the input or output, a back-reference before the
/// start, or an output of another length.
pub fn lzf_decompress(input: &[u8], out_len: usize) -> Result<Vec<u8>> {
    // A 3-byte back-reference yields at most 264 bytes: anything above is corrupt.
    if out_len > input.len().saturating_mul(88).saturating_add(32) {
        bail!(
            "LZF: {out_len} bytes cannot come from {} compressed bytes",
            input.len()
        );
    }
    let mut out: Vec<u8> = Vec::with_capacity(out_len);
    let mut i = 0usize;
    let corrupt = || "LZF data corrupt".to_string();
    while i < input.len() {
        let ctrl = usize::from(input[i]);
        i += 1;
        if ctrl < 32 {
            let len = ctrl + 1;
            let lit = input.get(i..i + len).with_context(corrupt)?;
            if out.len() + len > out_len {
                bail!(corrupt());
            }
            out.extend_from_slice(lit);
            i += len;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += usize::from(*input.get(i).with_context(corrupt)?);
                i += 1;
            }
            let off = ((ctrl & 0x1f) << 8) + usize::from(*input.get(i).with_context(corrupt)?) + 1;
            i += 1;
            len += 2;
            if off > out.len() || out.len() + len > out_len {
                bail!(corrupt());
            }
            let start = out.len() - off;
            for k in 0..len {
                let b = out[start + k];
                out.push(b);
            }
        }
    }
    if out.len() != out_len {
        bail!("LZF data gives {} bytes, expected {out_len}", out.len());
    }
    Ok(out)
}

/// Serialises `x y z` (`F 4`) and, when given, `label` (`U 4`) as a PCD file, `DATA ascii` or
/// `DATA binary`. NaN coordinates are written as `nan`.
///
/// # Errors
/// `labels` of another length than `points`.
pub fn pcd_bytes(points: &[Point], labels: Option<&[u32]>, binary: bool) -> Result<Vec<u8>> {
    let n = points.len();
    if let Some(l) = labels
        && l.len() != n
    {
        bail!("{} labels for {n} points", l.len());
    }
    let (fields, size, ty, count) = if labels.is_some() {
        ("x y z label", "4 4 4 4", "F F F U", "1 1 1 1")
    } else {
        ("x y z", "4 4 4", "F F F", "1 1 1")
    };
    let kind = if binary { "binary" } else { "ascii" };
    let mut out = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\n\
         TYPE {ty}\nCOUNT {count}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n\
         DATA {kind}\n"
    )
    .into_bytes();
    for (i, p) in points.iter().enumerate() {
        let l = labels.and_then(|l| l.get(i));
        if binary {
            for v in [p.x, p.y, p.z] {
                out.extend_from_slice(&v.to_le_bytes());
            }
            if let Some(l) = l {
                out.extend_from_slice(&l.to_le_bytes());
            }
        } else {
            let mut line = format!("{} {} {}", fmt_f32(p.x), fmt_f32(p.y), fmt_f32(p.z));
            if let Some(l) = l {
                line.push_str(&format!(" {l}"));
            }
            line.push('\n');
            out.extend_from_slice(line.as_bytes());
        }
    }
    Ok(out)
}

fn fmt_f32(v: f32) -> String {
    if v.is_nan() {
        "nan".to_string()
    } else {
        format!("{v}")
    }
}

/// Writes a PCD file (see [`pcd_bytes`]).
///
/// # Errors
/// Everything [`pcd_bytes`] rejects, and I/O errors.
pub fn write_pcd(
    path: &Path,
    points: &[Point],
    labels: Option<&[u32]>,
    binary: bool,
) -> Result<()> {
    let bytes = pcd_bytes(points, labels, binary)?;
    let mut f =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    f.write_all(&bytes)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lzf_literals_and_overlapping_backrefs() {
        // "abc" literal, then a back-reference of length 7 at offset 3: "abcabcabca".
        let input = [2u8, b'a', b'b', b'c', 5 << 5, 2];
        assert_eq!(lzf_decompress(&input, 10).unwrap(), b"abcabcabca");
        // long form: len field 7 + extra byte 1 -> 10 bytes, offset 1 (repeat last byte)
        let input = [0u8, b'z', 7 << 5, 1, 0];
        assert_eq!(lzf_decompress(&input, 11).unwrap(), vec![b'z'; 11]);
        assert!(lzf_decompress(&[(1 << 5), 9], 3).is_err()); // reference before the start
        assert!(lzf_decompress(&[5, b'a'], 6).is_err()); // literal past the input
        assert!(lzf_decompress(&input, 12).is_err()); // wrong length
    }

    #[test]
    fn huge_counts_are_errors_not_allocations() {
        let head = |count: &str, data: &str| {
            format!(
                "VERSION 0.7\nFIELDS x y z n\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 {count}\n\
                 WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA {data}\n1 2 3 4\n"
            )
        };
        // The scan_parsers campaign's input: COUNT 999999999133331 in an ascii file.
        for data in ["ascii", "binary"] {
            let e = parse_pcd(head("999999999133331", data).as_bytes()).unwrap_err();
            assert!(e.to_string().contains("COUNT"), "{e}");
        }
        // Within the bound but more values than the data holds.
        let e = parse_pcd(head("60000", "ascii").as_bytes()).unwrap_err();
        assert!(e.to_string().contains("cannot hold one point"), "{e}");
        assert!(parse_pcd(head("1", "ascii").as_bytes()).is_ok());
    }

    #[test]
    fn writer_roundtrip_both_kinds() {
        let pts = [
            Point::new(1.5, -2.0, 0.25),
            Point::new(f32::NAN, f32::NAN, f32::NAN),
        ];
        for binary in [false, true] {
            let b = pcd_bytes(&pts, Some(&[40, 70]), binary).unwrap();
            let s = parse_pcd(&b).unwrap();
            assert_eq!(s.points[0], pts[0]);
            assert!(s.points[1].x.is_nan() && s.points[1].z.is_nan());
            assert_eq!(s.labels, Some(vec![40, 70]));
        }
    }
}
