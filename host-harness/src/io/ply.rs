//! PLY point clouds: a reader for users' own clouds and a writer for coloured outputs.
//!
//! Reader: `ascii`, `binary_little_endian` and `binary_big_endian` bodies; the `vertex`
//! element must have scalar `x`, `y`, `z` (any numeric type, usually `float` or `double`); an
//! optional label (`label`, else `labels`, else `class`; any numeric type, stored as its low
//! 16 bits like a `.label` semantic id) and intensity (`intensity`, `reflectance`,
//! `remission` or `scalar_intensity`). Other vertex properties are skipped by their type's
//! size; other elements (faces, ...) are skipped, list properties included. A list property
//! inside `vertex` is an error (a point cloud has none; supporting it would hide a mesh).
//!
//! Writer: [`write_ply`] writes `binary_little_endian` with `x y z` as `float`, optional
//! `red green blue` as `uchar`, and any extra per-vertex columns ([`PlyColumn`]).

use super::scalar::{Scalar, semantic_of};
use super::scan::Scan;
use anyhow::{Context, Result, bail};
use std::io::Write;
use std::path::Path;
use trav_core::Point;

/// Names accepted for the label property, in order of preference.
pub const LABEL_NAMES: [&str; 3] = ["label", "labels", "class"];
/// Names accepted for the intensity property, in order of preference.
pub const INTENSITY_NAMES: [&str; 4] =
    ["intensity", "reflectance", "remission", "scalar_intensity"];

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Format {
    Ascii,
    BinaryLe,
    BinaryBe,
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Clone, Debug)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

#[derive(Debug)]
struct Header {
    format: Format,
    elements: Vec<Element>,
    body_start: usize,
}

fn scalar_of(name: &str) -> Result<Scalar> {
    Ok(match name {
        "char" | "int8" => Scalar::I8,
        "uchar" | "uint8" => Scalar::U8,
        "short" | "int16" => Scalar::I16,
        "ushort" | "uint16" => Scalar::U16,
        "int" | "int32" => Scalar::I32,
        "uint" | "uint32" => Scalar::U32,
        "int64" => Scalar::I64,
        "uint64" => Scalar::U64,
        "float" | "float32" => Scalar::F32,
        "double" | "float64" => Scalar::F64,
        other => bail!("unknown PLY property type {other:?}"),
    })
}

fn parse_header(bytes: &[u8]) -> Result<Header> {
    let mut pos = 0usize;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut first = true;
    loop {
        let Some(nl) = bytes
            .get(pos..)
            .and_then(|r| r.iter().position(|&b| b == b'\n'))
        else {
            bail!("PLY header has no end_header line");
        };
        let raw = &bytes[pos..pos + nl];
        pos += nl + 1;
        let Ok(line) = std::str::from_utf8(raw) else {
            bail!("PLY header is not text");
        };
        let line = line.trim_end_matches('\r').trim();
        if first {
            if line != "ply" {
                bail!("not a PLY file (first line {line:?}, expected \"ply\")");
            }
            first = false;
            continue;
        }
        let mut words = line.split_ascii_whitespace();
        match words.next() {
            None | Some("comment" | "obj_info") => {}
            Some("format") => {
                let f = match words.next() {
                    Some("ascii") => Format::Ascii,
                    Some("binary_little_endian") => Format::BinaryLe,
                    Some("binary_big_endian") => Format::BinaryBe,
                    other => bail!("unknown PLY format {other:?}"),
                };
                format = Some(f);
            }
            Some("element") => {
                let (Some(name), Some(count)) = (words.next(), words.next()) else {
                    bail!("bad PLY element line {line:?}");
                };
                let Ok(count) = count.parse::<usize>() else {
                    bail!("bad PLY element count in {line:?}");
                };
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            Some("property") => {
                let Some(el) = elements.last_mut() else {
                    bail!("PLY property before any element: {line:?}");
                };
                let parts: Vec<&str> = words.collect();
                let (kind, name) = match parts.as_slice() {
                    ["list", c, i, name] => (
                        Kind::List {
                            count: scalar_of(c)?,
                            item: scalar_of(i)?,
                        },
                        *name,
                    ),
                    [t, name] => (Kind::Scalar(scalar_of(t)?), *name),
                    _ => bail!("bad PLY property line {line:?}"),
                };
                el.props.push(Property {
                    name: name.to_string(),
                    kind,
                });
            }
            Some("end_header") => break,
            Some(other) => bail!("unknown PLY header keyword {other:?}"),
        }
    }
    let Some(format) = format else {
        bail!("PLY header has no format line");
    };
    Ok(Header {
        format,
        elements,
        body_start: pos,
    })
}

/// Column indices of the vertex properties we keep.
struct VertexLayout {
    xyz: [usize; 3],
    label: Option<usize>,
    intensity: Option<usize>,
    types: Vec<Scalar>,
}

fn vertex_layout(el: &Element) -> Result<VertexLayout> {
    let mut types = Vec::with_capacity(el.props.len());
    for p in &el.props {
        match p.kind {
            Kind::Scalar(s) => types.push(s),
            Kind::List { .. } => bail!(
                "PLY vertex property {:?} is a list; point clouds with list properties are not supported",
                p.name
            ),
        }
    }
    let find = |name: &str| el.props.iter().position(|p| p.name == name);
    let axis = |name: &str| find(name).with_context(|| format!("PLY vertex element has no {name}"));
    let xyz = [axis("x")?, axis("y")?, axis("z")?];
    let label = LABEL_NAMES.iter().find_map(|n| find(n));
    let intensity = INTENSITY_NAMES.iter().find_map(|n| find(n));
    Ok(VertexLayout {
        xyz,
        label,
        intensity,
        types,
    })
}

/// Reads a PLY point cloud (see the module docs for what is accepted).
///
/// # Errors
/// I/O errors and everything [`parse_ply`] rejects.
pub fn read_ply(path: &Path) -> Result<Scan> {
    super::scan::read_with(path, parse_ply)
}

/// Parses PLY bytes; `source` of the result is empty.
///
/// # Errors
/// A bad header, no `vertex` element, missing `x`/`y`/`z`, a list property in `vertex`,
/// unparsable or truncated data.
pub fn parse_ply(bytes: &[u8]) -> Result<Scan> {
    let header = parse_header(bytes)?;
    let Some(vi) = header.elements.iter().position(|e| e.name == "vertex") else {
        bail!("PLY file has no vertex element");
    };
    let layout = vertex_layout(&header.elements[vi])?;
    let body = &bytes[header.body_start..];
    match header.format {
        Format::Ascii => read_ascii(body, &header.elements, vi, &layout),
        Format::BinaryLe => read_binary(body, &header.elements, vi, &layout, true),
        Format::BinaryBe => read_binary(body, &header.elements, vi, &layout, false),
    }
}

struct Columns {
    points: Vec<Point>,
    labels: Option<Vec<u32>>,
    intensity: Option<Vec<f32>>,
}

impl Columns {
    fn new(layout: &VertexLayout, cap: usize) -> Self {
        Self {
            points: Vec::with_capacity(cap),
            labels: layout.label.map(|_| Vec::with_capacity(cap)),
            intensity: layout.intensity.map(|_| Vec::with_capacity(cap)),
        }
    }

    fn into_scan(self) -> Scan {
        Scan {
            points: self.points,
            intensity: self.intensity,
            labels: self.labels,
            source: Default::default(),
        }
    }
}

fn read_binary(
    body: &[u8],
    elements: &[Element],
    vi: usize,
    layout: &VertexLayout,
    little: bool,
) -> Result<Scan> {
    let mut pos = 0usize;
    for el in &elements[..vi] {
        pos = skip_binary_element(body, pos, el, little)?;
    }
    let el = &elements[vi];
    let offsets: Vec<usize> = layout
        .types
        .iter()
        .scan(0usize, |acc, t| {
            let o = *acc;
            *acc += t.size();
            Some(o)
        })
        .collect();
    let row: usize = layout.types.iter().map(|t| t.size()).sum();
    let need = el
        .count
        .checked_mul(row)
        .context("PLY vertex count overflows")?;
    let Some(data) = body.get(pos..).and_then(|r| r.get(..need)) else {
        bail!(
            "PLY binary data truncated: {} vertices of {row} bytes need {need} bytes, {} left",
            el.count,
            body.len().saturating_sub(pos)
        );
    };
    let mut cols = Columns::new(layout, el.count);
    let get = |r: &[u8], i: usize| -> Result<f64> {
        let t = layout.types[i];
        t.decode_f64(&r[offsets[i]..offsets[i] + t.size()], little)
    };
    for r in data.chunks_exact(row) {
        let [ix, iy, iz] = layout.xyz;
        cols.points.push(Point::new(
            get(r, ix)? as f32,
            get(r, iy)? as f32,
            get(r, iz)? as f32,
        ));
        if let (Some(i), Some(v)) = (layout.label, cols.labels.as_mut()) {
            let t = layout.types[i];
            v.push(semantic_of(
                t.decode_i128(&r[offsets[i]..offsets[i] + t.size()], little)?,
            ));
        }
        if let (Some(i), Some(v)) = (layout.intensity, cols.intensity.as_mut()) {
            v.push(get(r, i)? as f32);
        }
    }
    Ok(cols.into_scan())
}

fn skip_binary_element(body: &[u8], mut pos: usize, el: &Element, little: bool) -> Result<usize> {
    let truncated = || format!("PLY binary data truncated in element {:?}", el.name);
    if el.props.iter().all(|p| matches!(p.kind, Kind::Scalar(_))) {
        let row: usize = el
            .props
            .iter()
            .map(|p| match p.kind {
                Kind::Scalar(s) => s.size(),
                Kind::List { .. } => 0,
            })
            .sum();
        let len = el.count.checked_mul(row).with_context(truncated)?;
        let end = pos.checked_add(len).with_context(truncated)?;
        if end > body.len() {
            bail!(truncated());
        }
        return Ok(end);
    }
    for _ in 0..el.count {
        for p in &el.props {
            let len = match p.kind {
                Kind::Scalar(s) => s.size(),
                Kind::List { count, item } => {
                    let b = body.get(pos..pos + count.size()).with_context(truncated)?;
                    let n = count.decode_i128(b, little)?;
                    let Ok(n) = usize::try_from(n) else {
                        bail!("negative PLY list length in element {:?}", el.name);
                    };
                    pos += count.size();
                    n.checked_mul(item.size()).with_context(truncated)?
                }
            };
            pos = pos.checked_add(len).with_context(truncated)?;
            if pos > body.len() {
                bail!(truncated());
            }
        }
    }
    Ok(pos)
}

fn read_ascii(body: &[u8], elements: &[Element], vi: usize, layout: &VertexLayout) -> Result<Scan> {
    let Ok(text) = std::str::from_utf8(body) else {
        bail!("PLY ascii body is not text");
    };
    let mut toks = text.split_ascii_whitespace();
    let mut next = |what: &str| -> Result<&str> {
        toks.next()
            .with_context(|| format!("PLY ascii data ends early (reading {what})"))
    };
    for el in &elements[..vi] {
        for _ in 0..el.count {
            for p in &el.props {
                match p.kind {
                    Kind::Scalar(_) => {
                        next(&el.name)?;
                    }
                    Kind::List { count, .. } => {
                        let n = count.parse_int(next(&el.name)?)?;
                        let Ok(n) = usize::try_from(n) else {
                            bail!("negative PLY list length in element {:?}", el.name);
                        };
                        for _ in 0..n {
                            next(&el.name)?;
                        }
                    }
                }
            }
        }
    }
    let el = &elements[vi];
    // Every value takes at least two bytes ("0 "): do not trust a huge count for the capacity.
    let cap = el
        .count
        .min(body.len() / (2 * layout.types.len().max(1)) + 1);
    let mut cols = Columns::new(layout, cap);
    let mut row = vec![""; layout.types.len()];
    for v in 0..el.count {
        for slot in row.iter_mut() {
            *slot = next("vertex")?;
        }
        let f = |i: usize| -> Result<f32> {
            layout.types[i]
                .parse_f64(row[i])
                .map(|x| x as f32)
                .with_context(|| format!("vertex {v}, property {i}"))
        };
        let [ix, iy, iz] = layout.xyz;
        cols.points.push(Point::new(f(ix)?, f(iy)?, f(iz)?));
        if let (Some(i), Some(out)) = (layout.label, cols.labels.as_mut()) {
            let raw = layout.types[i]
                .parse_int(row[i])
                .with_context(|| format!("vertex {v}"))?;
            out.push(semantic_of(raw));
        }
        if let (Some(i), Some(out)) = (layout.intensity, cols.intensity.as_mut()) {
            out.push(f(i)?);
        }
    }
    Ok(cols.into_scan())
}

/// One extra per-vertex column for [`write_ply`].
#[derive(Clone, Copy, Debug)]
pub enum PlyColumn<'a> {
    /// Written as `uchar`.
    U8(&'a [u8]),
    /// Written as `ushort`.
    U16(&'a [u16]),
    /// Written as `int`.
    I32(&'a [i32]),
    /// Written as `uint`.
    U32(&'a [u32]),
    /// Written as `float`.
    F32(&'a [f32]),
}

impl PlyColumn<'_> {
    fn len(&self) -> usize {
        match self {
            Self::U8(v) => v.len(),
            Self::U16(v) => v.len(),
            Self::I32(v) => v.len(),
            Self::U32(v) => v.len(),
            Self::F32(v) => v.len(),
        }
    }

    fn type_name(&self) -> &'static str {
        match self {
            Self::U8(_) => "uchar",
            Self::U16(_) => "ushort",
            Self::I32(_) => "int",
            Self::U32(_) => "uint",
            Self::F32(_) => "float",
        }
    }

    fn put(&self, i: usize, out: &mut Vec<u8>) {
        match self {
            Self::U8(v) => out.push(v[i]),
            Self::U16(v) => out.extend_from_slice(&v[i].to_le_bytes()),
            Self::I32(v) => out.extend_from_slice(&v[i].to_le_bytes()),
            Self::U32(v) => out.extend_from_slice(&v[i].to_le_bytes()),
            Self::F32(v) => out.extend_from_slice(&v[i].to_le_bytes()),
        }
    }
}

/// Serialises a binary little-endian PLY: `x y z` (`float`), `red green blue` (`uchar`) when
/// `colors` is not empty, then the `extra` columns in order.
///
/// # Errors
/// `colors` (when not empty) or a column of another length than `points`; an extra name that
/// is empty, holds whitespace, repeats, or clashes with `x y z red green blue`.
pub fn ply_bytes(
    points: &[Point],
    colors: &[[u8; 3]],
    extra: &[(&str, PlyColumn<'_>)],
) -> Result<Vec<u8>> {
    let n = points.len();
    if !colors.is_empty() && colors.len() != n {
        bail!("{} colours for {n} points", colors.len());
    }
    let mut names: Vec<&str> = vec!["x", "y", "z", "red", "green", "blue"];
    for (name, col) in extra {
        if name.is_empty() || !name.chars().all(|c| c.is_ascii_graphic()) {
            bail!("bad PLY property name {name:?}");
        }
        if names.contains(name) {
            bail!("PLY property {name:?} given twice or clashes with a standard one");
        }
        names.push(name);
        if col.len() != n {
            bail!(
                "PLY column {name:?} has {} values for {n} points",
                col.len()
            );
        }
    }
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by trav\nelement vertex {n}\n\
         property float x\nproperty float y\nproperty float z\n"
    );
    if !colors.is_empty() {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    for (name, col) in extra {
        header.push_str(&format!("property {} {name}\n", col.type_name()));
    }
    header.push_str("end_header\n");
    let row = 12 + if colors.is_empty() { 0 } else { 3 } + extra.len() * 4;
    let mut out = Vec::with_capacity(header.len() + n * row);
    out.extend_from_slice(header.as_bytes());
    for (i, p) in points.iter().enumerate() {
        for v in [p.x, p.y, p.z] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        if let Some(c) = colors.get(i) {
            out.extend_from_slice(c);
        }
        for (_, col) in extra {
            col.put(i, &mut out);
        }
    }
    Ok(out)
}

/// Writes a binary little-endian PLY (see [`ply_bytes`]), e.g.
/// `write_ply(path, &points, &colors, &[("probability", PlyColumn::F32(&p)), ("label", PlyColumn::U8(&l))])`.
///
/// # Errors
/// Everything [`ply_bytes`] rejects, and I/O errors.
pub fn write_ply(
    path: &Path,
    points: &[Point],
    colors: &[[u8; 3]],
    extra: &[(&str, PlyColumn<'_>)],
) -> Result<()> {
    let bytes = ply_bytes(points, colors, extra)?;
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
    fn writer_output_reads_back() {
        let pts = [Point::new(1.0, 2.0, 3.0), Point::new(-4.5, f32::NAN, 0.0)];
        let labels = [40u8, 50];
        let probs = [0.9f32, 0.1];
        let b = ply_bytes(
            &pts,
            &[[1, 2, 3], [4, 5, 6]],
            &[
                ("probability", PlyColumn::F32(&probs)),
                ("label", PlyColumn::U8(&labels)),
            ],
        )
        .unwrap();
        let s = parse_ply(&b).unwrap();
        assert_eq!(s.points[0], pts[0]);
        assert!(s.points[1].y.is_nan());
        assert_eq!(s.labels, Some(vec![40, 50]));
        assert_eq!(s.intensity, None);
    }

    #[test]
    fn writer_rejects_bad_columns() {
        let pts = [Point::new(1.0, 2.0, 3.0)];
        assert!(ply_bytes(&pts, &[[0; 3], [0; 3]], &[]).is_err());
        assert!(ply_bytes(&pts, &[], &[("p", PlyColumn::F32(&[]))]).is_err());
        assert!(ply_bytes(&pts, &[], &[("red", PlyColumn::U8(&[1]))]).is_err());
        assert!(ply_bytes(&pts, &[], &[("a b", PlyColumn::U8(&[1]))]).is_err());
    }
}
