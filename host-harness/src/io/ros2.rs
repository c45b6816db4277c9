//! ROS 2 messages as rosbag2 stores them: `sensor_msgs/msg/PointCloud2` decoded from and
//! encoded to CDR (XCDR1, the `cdr` message encoding of rosbag2's MCAP storage), and
//! `nav_msgs/msg/OccupancyGrid` encoded to CDR.
//!
//! A [`PointCloud2`] keeps its bytes as recorded; [`PointCloud2::points`] finds x, y and z by
//! name, whatever the layout (any `point_step` and `row_step`, padding, extra fields,
//! big- or little-endian data, `FLOAT32` / `FLOAT64` / integer coordinates), and returns
//! every record in row-major order (NaN points included: the core drops and counts them).
//! Malformed messages are errors, never panics.

use anyhow::{Context, Result, bail, ensure};
use trav_core::Point;

/// `sensor_msgs/msg/PointField` datatype `INT8`.
pub const INT8: u8 = 1;
/// `UINT8`.
pub const UINT8: u8 = 2;
/// `INT16`.
pub const INT16: u8 = 3;
/// `UINT16`.
pub const UINT16: u8 = 4;
/// `INT32`.
pub const INT32: u8 = 5;
/// `UINT32`.
pub const UINT32: u8 = 6;
/// `FLOAT32`.
pub const FLOAT32: u8 = 7;
/// `FLOAT64`.
pub const FLOAT64: u8 = 8;

/// Schema name of a point cloud in a bag.
pub const POINTCLOUD2: &str = "sensor_msgs/msg/PointCloud2";
/// Schema name of an occupancy grid in a bag.
pub const OCCUPANCY_GRID: &str = "nav_msgs/msg/OccupancyGrid";

const SEP: &str =
    "================================================================================\n";
const HEADER_MSG: &str = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
const TIME_MSG: &str = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

/// The `ros2msg` schema text of [`POINTCLOUD2`] (with its dependencies), as rosbag2 writes it.
pub fn pointcloud2_schema() -> String {
    format!(
        "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n\
         bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n\
         {SEP}{HEADER_MSG}{SEP}{TIME_MSG}{SEP}MSG: sensor_msgs/PointField\n\
         uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\n\
         uint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n\
         string name\nuint32 offset\nuint8 datatype\nuint32 count\n"
    )
}

/// The `ros2msg` schema text of [`OCCUPANCY_GRID`] (with its dependencies).
pub fn occupancy_grid_schema() -> String {
    format!(
        "std_msgs/Header header\nMapMetaData info\nint8[] data\n\
         {SEP}{HEADER_MSG}{SEP}{TIME_MSG}{SEP}MSG: nav_msgs/MapMetaData\n\
         builtin_interfaces/Time map_load_time\nfloat32 resolution\nuint32 width\n\
         uint32 height\ngeometry_msgs/Pose origin\n\
         {SEP}MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n\
         {SEP}MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n\
         {SEP}MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    )
}

/// Bytes of one value of a `PointField` datatype.
pub fn datatype_size(datatype: u8) -> Option<usize> {
    match datatype {
        INT8 | UINT8 => Some(1),
        INT16 | UINT16 => Some(2),
        INT32 | UINT32 | FLOAT32 => Some(4),
        FLOAT64 => Some(8),
        _ => None,
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Header {
    /// `stamp.sec`.
    pub sec: i32,
    /// `stamp.nanosec`.
    pub nanosec: u32,
    /// `frame_id`.
    pub frame_id: String,
}

/// `sensor_msgs/msg/PointField`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PointField {
    /// Field name (`x`, `y`, `z`, `intensity`, `ring`, ...).
    pub name: String,
    /// Byte offset inside a record.
    pub offset: u32,
    /// One of [`INT8`] ... [`FLOAT64`].
    pub datatype: u8,
    /// Values in the field (1 for a scalar).
    pub count: u32,
}

/// `sensor_msgs/msg/PointCloud2`, its data as recorded.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct PointCloud2 {
    /// Stamp and frame.
    pub header: Header,
    /// Rows (1 for an unordered cloud).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The record layout.
    pub fields: Vec<PointField>,
    /// Byte order of `data`.
    pub is_bigendian: bool,
    /// Bytes per record.
    pub point_step: u32,
    /// Bytes per row (at least `width * point_step`).
    pub row_step: u32,
    /// `height` rows of `row_step` bytes.
    pub data: Vec<u8>,
    /// False when some points may be NaN.
    pub is_dense: bool,
}

/// Per-point values of a field added with [`PointCloud2::add_field`].
#[derive(Clone, Copy, Debug)]
pub enum Values<'a> {
    /// `FLOAT32`.
    F32(&'a [f32]),
    /// `FLOAT64`.
    F64(&'a [f64]),
    /// `UINT8`.
    U8(&'a [u8]),
    /// `UINT16`.
    U16(&'a [u16]),
    /// `UINT32`.
    U32(&'a [u32]),
}

impl Values<'_> {
    fn len(&self) -> usize {
        match self {
            Self::F32(v) => v.len(),
            Self::F64(v) => v.len(),
            Self::U8(v) => v.len(),
            Self::U16(v) => v.len(),
            Self::U32(v) => v.len(),
        }
    }

    fn datatype(&self) -> u8 {
        match self {
            Self::F32(_) => FLOAT32,
            Self::F64(_) => FLOAT64,
            Self::U8(_) => UINT8,
            Self::U16(_) => UINT16,
            Self::U32(_) => UINT32,
        }
    }

    /// Bytes of value `i` in the given byte order.
    fn bytes(&self, i: usize, big: bool) -> Vec<u8> {
        macro_rules! order {
            ($v:expr) => {
                if big {
                    $v.to_be_bytes().to_vec()
                } else {
                    $v.to_le_bytes().to_vec()
                }
            };
        }
        match self {
            Self::F32(v) => order!(v[i]),
            Self::F64(v) => order!(v[i]),
            Self::U8(v) => vec![v[i]],
            Self::U16(v) => order!(v[i]),
            Self::U32(v) => order!(v[i]),
        }
    }
}

impl PointCloud2 {
    /// An unordered cloud of `n` records of zero bytes and no fields; add them with
    /// [`Self::add_field`].
    ///
    /// # Errors
    /// More than `u32::MAX` points.
    pub fn unordered(header: Header, n: usize, is_bigendian: bool) -> Result<Self> {
        Ok(Self {
            header,
            height: 1,
            width: u32::try_from(n).context("too many points for a PointCloud2")?,
            fields: Vec::new(),
            is_bigendian,
            point_step: 0,
            row_step: 0,
            data: Vec::new(),
            is_dense: true,
        })
    }

    /// Records in the cloud (`height * width`).
    pub fn len(&self) -> usize {
        self.height as usize * self.width as usize
    }

    /// True for a cloud without records.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks that the data holds every record the header describes.
    fn check_size(&self) -> Result<()> {
        // u64 products of u32s cannot overflow; their sum is checked.
        let rows = u64::from(self.height);
        let row_bytes = u64::from(self.width) * u64::from(self.point_step);
        ensure!(
            u64::from(self.row_step) >= row_bytes,
            "row_step {} is below width {} x point_step {}",
            self.row_step,
            self.width,
            self.point_step
        );
        let need = if rows == 0 {
            0
        } else {
            ((rows - 1) * u64::from(self.row_step))
                .checked_add(row_bytes)
                .context("PointCloud2 size overflows")?
        };
        ensure!(
            self.data.len() as u64 >= need,
            "data holds {} bytes, {} rows of {} bytes need {need}",
            self.data.len(),
            rows,
            self.row_step
        );
        Ok(())
    }

    /// Record `i` (row-major).
    fn record(&self, i: usize) -> &[u8] {
        let (w, step) = (self.width as usize, self.point_step as usize);
        let start = (i / w) * self.row_step as usize + (i % w) * step;
        &self.data[start..start + step]
    }

    /// The field called `name`, checked to be a scalar (or the first value of an array)
    /// that fits inside a record.
    fn scalar_field(&self, name: &str) -> Result<&PointField> {
        let f = self
            .fields
            .iter()
            .find(|f| f.name == name)
            .with_context(|| {
                let names: Vec<&str> = self.fields.iter().map(|f| f.name.as_str()).collect();
                format!(
                    "the cloud has no field `{name}` (fields: {})",
                    names.join(", ")
                )
            })?;
        let size = datatype_size(f.datatype)
            .with_context(|| format!("field `{name}` has unknown datatype {}", f.datatype))?;
        ensure!(f.count >= 1, "field `{name}` has count 0");
        ensure!(
            f.offset as usize + size <= self.point_step as usize,
            "field `{name}` (offset {}, {size} bytes) does not fit in point_step {}",
            f.offset,
            self.point_step
        );
        Ok(f)
    }

    /// Every record's x, y, z (found by name) as `f32`, row-major, NaN points included.
    ///
    /// # Errors
    /// A missing or ill-placed x, y or z field, or data shorter than the header says.
    pub fn points(&self) -> Result<Vec<Point>> {
        self.check_size()?;
        let fx = self.scalar_field("x")?;
        let fy = self.scalar_field("y")?;
        let fz = self.scalar_field("z")?;
        let big = self.is_bigendian;
        let read = |rec: &[u8], f: &PointField| -> f32 {
            let o = f.offset as usize;
            let b = |n: usize| -> [u8; 8] {
                let mut a = [0u8; 8];
                a[..n].copy_from_slice(&rec[o..o + n]);
                if big {
                    a[..n].reverse();
                }
                a
            };
            // Little-endian bytes of the value in a[..n].
            match f.datatype {
                INT8 => f32::from(rec[o] as i8),
                UINT8 => f32::from(rec[o]),
                INT16 => {
                    let a = b(2);
                    f32::from(i16::from_le_bytes([a[0], a[1]]))
                }
                UINT16 => {
                    let a = b(2);
                    f32::from(u16::from_le_bytes([a[0], a[1]]))
                }
                INT32 => {
                    let a = b(4);
                    i32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f32
                }
                UINT32 => {
                    let a = b(4);
                    u32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f32
                }
                FLOAT32 => {
                    let a = b(4);
                    f32::from_le_bytes([a[0], a[1], a[2], a[3]])
                }
                _ => f64::from_le_bytes(b(8)) as f32,
            }
        };
        if !big && [fx, fy, fz].iter().all(|f| f.datatype == FLOAT32) {
            // The common layout (little-endian float32 x, y, z): the same values, read
            // without the per-value dispatch.
            let (ox, oy, oz) = (fx.offset as usize, fy.offset as usize, fz.offset as usize);
            let f = |r: &[u8], o: usize| f32::from_le_bytes([r[o], r[o + 1], r[o + 2], r[o + 3]]);
            return Ok((0..self.len())
                .map(|i| {
                    let r = self.record(i);
                    Point::new(f(r, ox), f(r, oy), f(r, oz))
                })
                .collect());
        }
        Ok((0..self.len())
            .map(|i| {
                let r = self.record(i);
                Point::new(read(r, fx), read(r, fy), read(r, fz))
            })
            .collect())
    }

    /// Appends a field after the current record (`gap` padding bytes before it, plus what
    /// its alignment needs), growing `point_step`; rows become dense
    /// (`row_step = width * point_step`).
    ///
    /// # Errors
    /// A value count other than the cloud's record count, a duplicate name, or data shorter
    /// than the header says.
    pub fn add_field(&mut self, name: &str, values: Values<'_>, gap: u32) -> Result<()> {
        ensure!(
            values.len() == self.len(),
            "field `{name}`: {} values for {} points",
            values.len(),
            self.len()
        );
        ensure!(
            self.fields.iter().all(|f| f.name != name),
            "the cloud already has a field `{name}`"
        );
        self.check_size()?;
        let datatype = values.datatype();
        let size = datatype_size(datatype).unwrap_or(1) as u32;
        let too_big = || anyhow::anyhow!("field `{name}`: records would exceed u32 bytes");
        let offset = self
            .point_step
            .checked_add(gap)
            .and_then(|o| o.checked_next_multiple_of(size))
            .ok_or_else(too_big)?;
        let step = offset.checked_add(size).ok_or_else(too_big)?;
        let row_step = self.width.checked_mul(step).ok_or_else(too_big)?;
        let mut data = Vec::with_capacity(self.len() * step as usize);
        for i in 0..self.len() {
            data.extend_from_slice(self.record(i));
            data.resize(data.len() + (offset - self.point_step) as usize, 0);
            data.extend_from_slice(&values.bytes(i, self.is_bigendian));
        }
        self.fields.push(PointField {
            name: name.to_owned(),
            offset,
            datatype,
            count: 1,
        });
        self.point_step = step;
        self.row_step = row_step;
        self.data = data;
        Ok(())
    }

    /// Grows every record to `point_step` bytes (trailing padding, as drivers align records)
    /// and every row by `row_padding` bytes.
    ///
    /// # Errors
    /// A `point_step` below the current one, or data shorter than the header says.
    pub fn pad(&mut self, point_step: u32, row_padding: u32) -> Result<()> {
        ensure!(point_step >= self.point_step, "cannot shrink records");
        self.check_size()?;
        let w = self.width as usize;
        let row_step = self
            .width
            .checked_mul(point_step)
            .and_then(|r| r.checked_add(row_padding))
            .context("rows would exceed u32 bytes")?;
        let mut data = Vec::with_capacity(self.height as usize * row_step as usize);
        for i in 0..self.len() {
            data.extend_from_slice(self.record(i));
            data.resize(data.len() + (point_step - self.point_step) as usize, 0);
            if (i + 1) % w == 0 {
                data.resize(data.len() + row_padding as usize, 0xAB);
            }
        }
        self.point_step = point_step;
        self.row_step = row_step;
        self.data = data;
        Ok(())
    }

    /// Decodes a CDR-encoded message (either byte order, as the encapsulation header says).
    ///
    /// # Errors
    /// A truncated or malformed message.
    pub fn from_cdr(bytes: &[u8]) -> Result<Self> {
        let mut r = CdrReader::new(bytes)?;
        let header = r.header()?;
        let height = r.u32()?;
        let width = r.u32()?;
        let n = r.u32()? as usize;
        let mut fields = Vec::with_capacity(n.min(64));
        for _ in 0..n {
            fields.push(PointField {
                name: r.string()?,
                offset: r.u32()?,
                datatype: r.u8()?,
                count: r.u32()?,
            });
        }
        let is_bigendian = r.u8()? != 0;
        let point_step = r.u32()?;
        let row_step = r.u32()?;
        let len = r.u32()? as usize;
        let data = r.take(len)?.to_vec();
        let is_dense = r.u8()? != 0;
        let cloud = Self {
            header,
            height,
            width,
            fields,
            is_bigendian,
            point_step,
            row_step,
            data,
            is_dense,
        };
        cloud.check_size().context("PointCloud2")?;
        Ok(cloud)
    }

    /// Encodes the message as CDR (`big_endian` picks the encapsulation's byte order).
    pub fn to_cdr(&self, big_endian: bool) -> Vec<u8> {
        let mut w = CdrWriter::new(big_endian);
        w.header(&self.header);
        w.u32(self.height);
        w.u32(self.width);
        w.u32(self.fields.len() as u32);
        for f in &self.fields {
            w.string(&f.name);
            w.u32(f.offset);
            w.u8(f.datatype);
            w.u32(f.count);
        }
        w.u8(u8::from(self.is_bigendian));
        w.u32(self.point_step);
        w.u32(self.row_step);
        w.u32(self.data.len() as u32);
        w.buf.extend_from_slice(&self.data);
        w.u8(u8::from(self.is_dense));
        w.buf
    }
}

/// `nav_msgs/msg/OccupancyGrid` of a `trav_core::grid` grid (row-major, row 0 at the lowest
/// y, values 0..=100 or -1), encoded as little-endian CDR. `map_load_time` is the stamp.
pub fn occupancy_grid_cdr(
    header: &Header,
    grid: &[i8],
    c: &trav_core::grid::GridConfig,
) -> Vec<u8> {
    let mut w = CdrWriter::new(false);
    w.header(header);
    w.i32(header.sec);
    w.u32(header.nanosec);
    w.f32(c.resolution);
    w.u32(c.width);
    w.u32(c.height);
    for v in [
        f64::from(c.origin_x),
        f64::from(c.origin_y),
        0.0,
        0.0,
        0.0,
        0.0,
        1.0,
    ] {
        w.f64(v);
    }
    w.u32(grid.len() as u32);
    w.buf.extend(grid.iter().map(|&v| v as u8));
    w.buf
}

/// A CDR (XCDR1) reader: primitives aligned to their size from the end of the 4-byte
/// encapsulation header.
struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
    big: bool,
}

impl<'a> CdrReader<'a> {
    fn new(bytes: &'a [u8]) -> Result<Self> {
        ensure!(bytes.len() >= 4, "CDR message of {} bytes", bytes.len());
        let big = match bytes[1] {
            0x00 => true,
            0x01 => false,
            k => bail!("unsupported CDR encapsulation kind {k:#04x} (expected CDR_BE or CDR_LE)"),
        };
        Ok(Self {
            body: &bytes[4..],
            pos: 0,
            big,
        })
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.body.len());
        let end = end.with_context(|| {
            format!(
                "CDR message truncated: {n} bytes wanted at {}, {} there",
                self.pos,
                self.body.len()
            )
        })?;
        let s = &self.body[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn align(&mut self, n: usize) -> Result<()> {
        let pad = self.pos.next_multiple_of(n) - self.pos;
        self.take(pad).map(|_| ())
    }

    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    fn u32(&mut self) -> Result<u32> {
        self.align(4)?;
        let b = self.take(4)?;
        let a = [b[0], b[1], b[2], b[3]];
        Ok(if self.big {
            u32::from_be_bytes(a)
        } else {
            u32::from_le_bytes(a)
        })
    }

    fn string(&mut self) -> Result<String> {
        let n = self.u32()? as usize;
        let b = self.take(n)?;
        // The length counts the terminating NUL.
        let b = b.strip_suffix(&[0]).unwrap_or(b);
        String::from_utf8(b.to_vec()).context("CDR string is not UTF-8")
    }

    fn header(&mut self) -> Result<Header> {
        let sec = self.u32()? as i32;
        let nanosec = self.u32()?;
        let frame_id = self.string()?;
        Ok(Header {
            sec,
            nanosec,
            frame_id,
        })
    }
}

/// A CDR (XCDR1) writer, the counterpart of [`CdrReader`].
struct CdrWriter {
    buf: Vec<u8>,
    big: bool,
}

impl CdrWriter {
    fn new(big: bool) -> Self {
        Self {
            buf: vec![0x00, if big { 0x00 } else { 0x01 }, 0x00, 0x00],
            big,
        }
    }

    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - 4;
        self.buf.resize(4 + pos.next_multiple_of(n), 0);
    }

    fn put<const N: usize>(&mut self, le: [u8; N], be: [u8; N]) {
        self.align(N);
        self.buf.extend_from_slice(if self.big { &be } else { &le });
    }

    fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    fn u32(&mut self, v: u32) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }

    fn i32(&mut self, v: i32) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }

    fn f32(&mut self, v: f32) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }

    fn f64(&mut self, v: f64) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }

    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    fn header(&mut self, h: &Header) {
        self.i32(h.sec);
        self.u32(h.nanosec);
        self.string(&h.frame_id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(big: bool) -> PointCloud2 {
        let h = Header {
            sec: 12,
            nanosec: 345,
            frame_id: "velodyne".into(),
        };
        let mut c = PointCloud2::unordered(h, 3, big).unwrap();
        // z first, a gap, then x, then y as float64, then a ring.
        c.add_field("z", Values::F32(&[3.0, 6.0, f32::NAN]), 0)
            .unwrap();
        c.add_field("x", Values::F32(&[1.0, 4.0, 7.0]), 4).unwrap();
        c.add_field("y", Values::F64(&[2.0, 5.0, 8.0]), 0).unwrap();
        c.add_field("ring", Values::U16(&[0, 1, 2]), 0).unwrap();
        c.pad(40, 0).unwrap();
        c.is_dense = false;
        c
    }

    #[test]
    fn points_found_by_name_in_either_byte_order() {
        for big in [false, true] {
            let c = cloud(big);
            assert_eq!(c.point_step, 40);
            assert_eq!(c.fields[1].offset, 8);
            assert_eq!(c.fields[2].offset, 16);
            let p = c.points().unwrap();
            assert_eq!(p[0], Point::new(1.0, 2.0, 3.0));
            assert_eq!(p[1], Point::new(4.0, 5.0, 6.0));
            assert!(p[2].z.is_nan() && p[2].x == 7.0);
        }
    }

    #[test]
    fn cdr_roundtrip_both_encapsulations() {
        for cdr_big in [false, true] {
            for data_big in [false, true] {
                let c = cloud(data_big);
                let b = c.to_cdr(cdr_big);
                assert_eq!(b[1], u8::from(!cdr_big));
                let d = PointCloud2::from_cdr(&b).unwrap();
                assert_eq!(d, c);
            }
        }
    }

    #[test]
    fn row_padding_is_skipped() {
        let flat = cloud(false);
        let mut rows = flat.clone();
        // 3 rows of 1 point, 12 bytes of padding after each row.
        (rows.height, rows.width, rows.row_step) = (3, 1, flat.point_step);
        rows.pad(44, 12).unwrap();
        assert_eq!(rows.row_step, 56);
        assert_eq!(rows.data.len(), 3 * 56);
        let (a, b) = (flat.points().unwrap(), rows.points().unwrap());
        assert_eq!(a[..2], b[..2]);
        assert!(b[2].z.is_nan() && b[2].x == 7.0);
    }

    #[test]
    fn malformed_messages_are_errors() {
        let b = cloud(false).to_cdr(false);
        for cut in [0, 3, 10, 40, b.len() - 1] {
            assert!(PointCloud2::from_cdr(&b[..cut]).is_err(), "cut at {cut}");
        }
        let mut c = cloud(false);
        c.fields.retain(|f| f.name != "y");
        let e = c.points().unwrap_err().to_string();
        assert!(e.contains("no field `y`") && e.contains("ring"), "{e}");
        let mut c = cloud(false);
        c.fields[1].offset = 38;
        assert!(c.points().is_err());
        let mut c = cloud(false);
        c.row_step = 10;
        assert!(c.points().is_err());
        let mut c = cloud(false);
        (c.height, c.width, c.point_step, c.row_step) = (u32::MAX, u32::MAX, u32::MAX, u32::MAX);
        assert!(c.points().is_err());
        assert!(PointCloud2::from_cdr(&c.to_cdr(false)).is_err());
    }

    #[test]
    fn occupancy_grid_layout() {
        let c = trav_core::grid::GridConfig {
            resolution: 0.5,
            width: 2,
            height: 1,
            origin_x: -0.5,
            origin_y: -0.25,
            max_z: f32::INFINITY,
        };
        let h = Header {
            sec: 1,
            nanosec: 2,
            frame_id: "map".into(),
        };
        let b = occupancy_grid_cdr(&h, &[100, -1], &c);
        // header (4) + stamp (8) + "map\0" (4 + 4) + load time (8) + res, w, h (12), pad 4,
        // 7 f64 (56), len (4), data (2)
        assert_eq!(b.len(), 4 + 8 + 8 + 8 + 12 + 4 + 56 + 4 + 2);
        assert_eq!(&b[b.len() - 2..], &[100, 255]);
        let ox = f64::from_le_bytes(b[44..52].try_into().unwrap());
        assert_eq!(ox, -0.5);
    }
}
