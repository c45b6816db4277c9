//! One `sensor_msgs/msg/PointCloud2` (CDR bytes, as a bag or the middleware carries it)
//! through the network, and every output a robot consumes, as CDR bytes: the labelled cloud
//! (x, y, z, `traversability`, `label` per input point; `trav infer BAG` writes the input's
//! whole records with the two fields appended, [`labeled_cdr`]), x, y, z clouds of the
//! traversable and the non-traversable points, and the planner's
//! `nav_msgs/msg/OccupancyGrid`. Shared by `trav infer BAG` and
//! the ROS 2 node (through the Python package).
//!
//! Must not: touch files or the middleware (the front ends publish and write), or change a
//! point: the network sees exactly the decoded points, in row-major order.

use super::network::{Network, Prediction};
use super::preprocess::Dropped;
use super::{LABEL_NOT_TRAVERSABLE, LABEL_TRAVERSABLE};
use crate::io::ros2::{self, Header, PointCloud2, PointField};
use anyhow::{Context, Result, anyhow, ensure};
use std::time::Instant;
use trav_core::Point;
use trav_core::exec::Executor;
use trav_core::grid::GridConfig;
use trav_core::preprocess::PreprocessConfig;

/// A rigid transform from the sensor frame to a base frame: `p_base = R p_sensor + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    /// Rotation, row-major.
    pub r: [[f64; 3]; 3],
    /// Translation, metres.
    pub t: [f64; 3],
}

impl Transform {
    /// The transform of a translation and ROS's fixed-axis roll, pitch, yaw (radians:
    /// `R = Rz(yaw) Ry(pitch) Rx(roll)`, as `tf2::Quaternion::setRPY`).
    ///
    /// # Errors
    /// A value that is not finite.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Result<Self> {
        ensure!(
            xyz.iter().chain(&rpy).all(|v| v.is_finite()),
            "sensor_to_base must be six finite numbers (x, y, z, roll, pitch, yaw), got {xyz:?} {rpy:?}"
        );
        let (sr, cr) = rpy[0].sin_cos();
        let (sp, cp) = rpy[1].sin_cos();
        let (sy, cy) = rpy[2].sin_cos();
        Ok(Self {
            r: [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ],
            t: xyz,
        })
    }

    /// `p` in the base frame (computed in `f64`, rounded once to `f32`).
    pub fn apply(&self, p: &Point) -> Point {
        let v = [f64::from(p.x), f64::from(p.y), f64::from(p.z)];
        let row = |i: usize| {
            (self.r[i][0] * v[0] + self.r[i][1] * v[1] + self.r[i][2] * v[2] + self.t[i]) as f32
        };
        Point::new(row(0), row(1), row(2))
    }
}

/// How clouds are processed (besides the network).
#[derive(Clone, Debug)]
pub struct CloudSettings {
    /// Preprocessing.
    pub pre: PreprocessConfig,
    /// Voxel size, metres.
    pub voxel: f64,
    /// The occupancy grid (centred on the origin of the frame it is made in).
    pub grid: GridConfig,
    /// Clouds with more records than this are refused (the node's capacity).
    pub max_points: usize,
    /// The frame of the traversable / non-traversable clouds and the grid, and the sensor's
    /// transform into it (`None`: the input's frame, points as they are).
    pub base: Option<(String, Transform)>,
}

/// What one cloud gave.
#[derive(Clone, Debug)]
pub struct CloudOutputs {
    /// One record per input point: x, y, z, `traversability` (float32, NaN for dropped
    /// points), `label` (uint8 1 / 0 / 255) ([`labeled_xyz_cdr`]), CDR; stamp and frame of
    /// the input.
    pub labeled: Vec<u8>,
    /// x, y, z (float32) of the traversable points, CDR, in the output frame.
    pub traversable: Vec<u8>,
    /// x, y, z of the non-traversable points.
    pub non_traversable: Vec<u8>,
    /// `nav_msgs/msg/OccupancyGrid`, CDR, in the output frame.
    pub grid: Vec<u8>,
    /// The input's stamp and frame.
    pub header: Header,
    /// Records in the input.
    pub points: usize,
    /// Points with a prediction.
    pub kept: usize,
    /// Points labelled traversable.
    pub traversable_points: usize,
    /// Points dropped by preprocessing, by reason.
    pub dropped: Dropped,
    /// Level-0 voxels.
    pub voxels: usize,
    /// Grid cells with a value other than unknown.
    pub known_cells: u32,
    /// The int8 kernels' instruction set (`None`: float).
    pub isa: Option<&'static str>,
    /// Seconds decoding the message.
    pub decode_s: f64,
    /// Seconds in the network (preprocessing included).
    pub infer_s: f64,
    /// Seconds building and encoding the outputs.
    pub encode_s: f64,
    /// The probabilities and labels.
    pub prediction: Prediction,
}

/// Decodes a cloud and its points, refusing one over `max_points` records.
///
/// # Errors
/// A malformed message (truncated CDR, `data` shorter than `row_step * height`, a missing
/// x / y / z field, ...), or too many records.
pub fn decode(cdr: &[u8], max_points: usize) -> Result<(PointCloud2, Vec<Point>)> {
    let cloud = PointCloud2::from_cdr(cdr)?;
    ensure!(
        cloud.len() <= max_points,
        "the cloud has {} x {} = {} points, over the capacity of {max_points} (parameter max_points)",
        cloud.height,
        cloud.width,
        cloud.len()
    );
    let points = cloud.points()?;
    Ok((cloud, points))
}

/// The labelled cloud of `trav infer BAG`'s `labels.mcap`: the input's records with
/// `traversability` and `label` appended, CDR (little-endian encapsulation). The same bytes
/// as two [`PointCloud2::add_field`] calls and [`PointCloud2::to_cdr`], in one pass (no
/// per-value allocation: a few milliseconds less per HDL-64 scan).
///
/// # Errors
/// A cloud whose records would exceed `u32` bytes, values that do not match its records.
pub fn labeled_cdr(cloud: &mut PointCloud2, p: &Prediction) -> Result<Vec<u8>> {
    let n = cloud.len();
    ensure!(
        p.probs.len() == n && p.labels.len() == n,
        "{} probabilities and {} labels for {n} points",
        p.probs.len(),
        p.labels.len()
    );
    ensure!(
        cloud
            .fields
            .iter()
            .all(|f| f.name != "traversability" && f.name != "label"),
        "the cloud already has a `traversability` or `label` field"
    );
    let too_big = || anyhow!("labelled records would exceed u32 bytes");
    let old = cloud.point_step;
    // As add_field: the float32 at the next multiple of 4, the uint8 right after it.
    let t_off = old.checked_next_multiple_of(4).ok_or_else(too_big)?;
    let step = t_off.checked_add(5).ok_or_else(too_big)?;
    let row_step = cloud.width.checked_mul(step).ok_or_else(too_big)?;
    let (w, old_u, row) = (cloud.width as usize, old as usize, cloud.row_step as usize);
    // `from_cdr` checked that the data holds every record.
    ensure!(
        n == 0 || cloud.data.len() >= (cloud.height as usize - 1) * row + w * old_u,
        "data shorter than the header says"
    );
    let pad = (t_off - old) as usize;
    let mut data = Vec::with_capacity(n * step as usize);
    for r in 0..cloud.height as usize {
        let rec_row = &cloud.data[r * row..r * row + w * old_u];
        for (c, rec) in rec_row.chunks_exact(old_u.max(1)).take(w).enumerate() {
            let i = r * w + c;
            if old_u > 0 {
                data.extend_from_slice(rec);
            }
            data.resize(data.len() + pad, 0);
            let v = p.probs[i];
            data.extend_from_slice(&if cloud.is_bigendian {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            });
            data.push(p.labels[i]);
        }
        if old_u == 0 {
            // Records of zero bytes (no fields): only the appended ones.
            for c in 0..w {
                let i = r * w + c;
                data.resize(data.len() + pad, 0);
                let v = p.probs[i];
                data.extend_from_slice(&if cloud.is_bigendian {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                });
                data.push(p.labels[i]);
            }
        }
    }
    cloud.fields.push(PointField {
        name: "traversability".to_owned(),
        offset: t_off,
        datatype: ros2::FLOAT32,
        count: 1,
    });
    cloud.fields.push(PointField {
        name: "label".to_owned(),
        offset: t_off + 4,
        datatype: ros2::UINT8,
        count: 1,
    });
    cloud.point_step = step;
    cloud.row_step = row_step;
    cloud.data = data;
    Ok(cloud.to_cdr(false))
}

/// Bytes per record of [`labeled_xyz_cdr`]: x, y, z, traversability (float32), label (uint8),
/// padded to a multiple of 4.
pub const LABELED_POINT_STEP: u32 = 20;

/// The node's labelled cloud: one record per input point, in the input's rows and columns,
/// of x, y, z (the float32 values the network saw), `traversability` (float32, NaN for
/// dropped points) and `label` (uint8 1 / 0 / 255), little-endian, [`LABELED_POINT_STEP`]
/// bytes; stamp, frame and `is_dense` of the input. CDR.
///
/// # Errors
/// Values that do not match the cloud's records, a cloud over `u32` bytes.
pub fn labeled_xyz_cdr(cloud: &PointCloud2, points: &[Point], p: &Prediction) -> Result<Vec<u8>> {
    let n = cloud.len();
    ensure!(
        points.len() == n && p.probs.len() == n && p.labels.len() == n,
        "{} points, {} probabilities and {} labels for {n} records",
        points.len(),
        p.probs.len(),
        p.labels.len()
    );
    let row_step = cloud
        .width
        .checked_mul(LABELED_POINT_STEP)
        .context("cloud over u32 bytes")?;
    let mut data = Vec::with_capacity(n * LABELED_POINT_STEP as usize);
    for ((q, &v), &l) in points.iter().zip(&p.probs).zip(&p.labels) {
        let mut rec = [0u8; LABELED_POINT_STEP as usize];
        rec[0..4].copy_from_slice(&q.x.to_le_bytes());
        rec[4..8].copy_from_slice(&q.y.to_le_bytes());
        rec[8..12].copy_from_slice(&q.z.to_le_bytes());
        rec[12..16].copy_from_slice(&v.to_le_bytes());
        rec[16] = l;
        data.extend_from_slice(&rec);
    }
    let field = |name: &str, offset: u32, datatype: u8| PointField {
        name: name.to_owned(),
        offset,
        datatype,
        count: 1,
    };
    let c = PointCloud2 {
        header: cloud.header.clone(),
        height: cloud.height,
        width: cloud.width,
        fields: vec![
            field("x", 0, ros2::FLOAT32),
            field("y", 4, ros2::FLOAT32),
            field("z", 8, ros2::FLOAT32),
            field("traversability", 12, ros2::FLOAT32),
            field("label", 16, ros2::UINT8),
        ],
        is_bigendian: false,
        point_step: LABELED_POINT_STEP,
        row_step,
        data,
        is_dense: cloud.is_dense,
    };
    Ok(c.to_cdr(false))
}

/// An unordered x, y, z float32 (little-endian) cloud of the points labelled `label`.
fn xyz_cdr(header: &Header, points: &[Point], labels: &[u8], label: u8) -> Result<Vec<u8>> {
    let n = labels.iter().filter(|&&l| l == label).count();
    let mut data = Vec::with_capacity(n * 12);
    for (p, _) in points.iter().zip(labels).filter(|&(_, &l)| l == label) {
        let mut rec = [0u8; 12];
        rec[0..4].copy_from_slice(&p.x.to_le_bytes());
        rec[4..8].copy_from_slice(&p.y.to_le_bytes());
        rec[8..12].copy_from_slice(&p.z.to_le_bytes());
        data.extend_from_slice(&rec);
    }
    let field = |name: &str, offset: u32| PointField {
        name: name.to_owned(),
        offset,
        datatype: ros2::FLOAT32,
        count: 1,
    };
    let width = u32::try_from(n).context("too many points for a PointCloud2")?;
    let c = PointCloud2 {
        header: header.clone(),
        height: 1,
        width,
        fields: vec![field("x", 0), field("y", 4), field("z", 8)],
        is_bigendian: false,
        point_step: 12,
        row_step: width.checked_mul(12).context("cloud over u32 bytes")?,
        data,
        is_dense: true,
    };
    Ok(c.to_cdr(false))
}

/// Runs `net` on one CDR cloud and encodes every output. `threshold` replaces the
/// network's own for this cloud (`None`: its own).
///
/// # Errors
/// The message's errors ([`decode`]), the engine's, a bad grid configuration.
pub fn process(
    net: &Network,
    exec: &dyn Executor,
    cdr: &[u8],
    s: &CloudSettings,
    threshold: Option<f32>,
) -> Result<CloudOutputs> {
    let t0 = Instant::now();
    let (cloud, points) = decode(cdr, s.max_points)?;
    let t1 = Instant::now();
    let p = net.predict_at(&points, &s.pre, s.voxel, exec, threshold)?;
    let t2 = Instant::now();
    let header = cloud.header.clone();
    let labeled = labeled_xyz_cdr(&cloud, &points, &p)?;
    let (out_header, out_points) = match &s.base {
        Some((frame, tf)) => (
            Header {
                frame_id: frame.clone(),
                ..header.clone()
            },
            std::borrow::Cow::Owned(points.iter().map(|q| tf.apply(q)).collect::<Vec<_>>()),
        ),
        None => (header.clone(), std::borrow::Cow::Borrowed(&points[..])),
    };
    let traversable = xyz_cdr(&out_header, &out_points, &p.labels, LABEL_TRAVERSABLE)?;
    let non_traversable = xyz_cdr(&out_header, &out_points, &p.labels, LABEL_NOT_TRAVERSABLE)?;
    let mut grid = vec![0i8; s.grid.cells()];
    let gs =
        trav_core::grid::occupancy(&out_points[..], &p.probs_u8, &p.labels, &s.grid, &mut grid)
            .map_err(|e| anyhow!("occupancy grid: {e}"))?;
    let grid = ros2::occupancy_grid_cdr(&out_header, &grid, &s.grid);
    let t3 = Instant::now();
    let kept = p
        .labels
        .iter()
        .filter(|&&l| l != super::LABEL_DROPPED)
        .count();
    let traversable_points = p.labels.iter().filter(|&&l| l == LABEL_TRAVERSABLE).count();
    Ok(CloudOutputs {
        labeled,
        traversable,
        non_traversable,
        grid,
        header,
        points: points.len(),
        kept,
        traversable_points,
        dropped: p.dropped,
        voxels: p.voxels,
        known_cells: gs.known_cells,
        isa: p.isa.map(|i| i.name()),
        decode_s: (t1 - t0).as_secs_f64(),
        infer_s: (t2 - t1).as_secs_f64(),
        encode_s: (t3 - t2).as_secs_f64(),
        prediction: p,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rpy_matches_the_ros_convention() {
        let id = Transform::from_xyz_rpy([0.0; 3], [0.0; 3]).unwrap();
        assert_eq!(
            id.apply(&Point::new(1.0, 2.0, 3.0)),
            Point::new(1.0, 2.0, 3.0)
        );
        // Yaw by 90 degrees turns x into y; a mount 1.5 m up lifts z.
        let yaw = Transform::from_xyz_rpy([0.0, 0.0, 1.5], [0.0, 0.0, std::f64::consts::FRAC_PI_2])
            .unwrap();
        let q = yaw.apply(&Point::new(1.0, 0.0, 0.0));
        assert!(q.x.abs() < 1e-6 && (q.y - 1.0).abs() < 1e-6 && (q.z - 1.5).abs() < 1e-6);
        // Pitch by 90 degrees turns x into -z.
        let pitch =
            Transform::from_xyz_rpy([0.0; 3], [0.0, std::f64::consts::FRAC_PI_2, 0.0]).unwrap();
        let q = pitch.apply(&Point::new(1.0, 0.0, 0.0));
        assert!(q.x.abs() < 1e-6 && (q.z + 1.0).abs() < 1e-6, "{q:?}");
        assert!(Transform::from_xyz_rpy([f64::NAN, 0.0, 0.0], [0.0; 3]).is_err());
    }

    #[test]
    fn xyz_clouds_hold_only_their_label() {
        let pts = [
            Point::new(1.0, 2.0, 3.0),
            Point::new(4.0, 5.0, 6.0),
            Point::new(7.0, 8.0, 9.0),
        ];
        let cdr = xyz_cdr(&Header::default(), &pts, &[1, 0, 1], 1).unwrap();
        let c = PointCloud2::from_cdr(&cdr).unwrap();
        assert_eq!(c.points().unwrap(), vec![pts[0], pts[2]]);
        let cdr = xyz_cdr(&Header::default(), &pts, &[255, 255, 255], 1).unwrap();
        assert!(PointCloud2::from_cdr(&cdr).unwrap().is_empty());
    }

    #[test]
    fn labeled_cdr_equals_add_field_for_every_layout() {
        use crate::io::ros2::Values;
        let pts: Vec<Point> = (0..30)
            .map(|i| Point::new(i as f32, -(i as f32), 0.5 * i as f32))
            .collect();
        let probs: Vec<f32> = (0..30)
            .map(|i| {
                if i % 7 == 0 {
                    f32::NAN
                } else {
                    i as f32 / 30.0
                }
            })
            .collect();
        let labels: Vec<u8> = probs
            .iter()
            .map(|p| if p.is_nan() { 255 } else { u8::from(*p >= 0.5) })
            .collect();
        let pred = Prediction {
            probs: probs.clone(),
            probs_u8: vec![0; 30],
            labels: labels.clone(),
            voxels: 0,
            dropped: Dropped::default(),
            isa: None,
        };
        let xs: Vec<f32> = pts.iter().map(|p| p.x).collect();
        for (big, step, row_pad, height) in [(false, 12, 0, 1), (true, 14, 0, 1), (false, 19, 5, 3)]
        {
            let mut c = PointCloud2::unordered(Header::default(), 30, big).unwrap();
            c.add_field("x", Values::F32(&xs), 0).unwrap();
            c.add_field("y", Values::F32(&xs), 0).unwrap();
            c.add_field("z", Values::F32(&xs), 0).unwrap();
            c.pad(step, 0).unwrap();
            if height > 1 {
                // An organised cloud with padded rows.
                c.height = height;
                c.width = 30 / height;
                c.row_step = c.width * c.point_step;
                c.pad(step, row_pad).unwrap();
            }
            let mut want = c.clone();
            want.add_field("traversability", Values::F32(&probs), 0)
                .unwrap();
            want.add_field("label", Values::U8(&labels), 0).unwrap();
            let got = labeled_cdr(&mut c, &pred).unwrap();
            assert_eq!(
                got,
                want.to_cdr(false),
                "big {big} step {step} rows {height}"
            );
        }
    }

    #[test]
    fn labeled_xyz_keeps_rows_stamp_and_values() {
        let pts: Vec<Point> = (0..6)
            .map(|i| Point::new(i as f32, 1.0, f32::NAN))
            .collect();
        let mut c = PointCloud2::unordered(
            Header {
                sec: 7,
                nanosec: 8,
                frame_id: "os".into(),
            },
            6,
            true,
        )
        .unwrap();
        c.height = 2;
        c.width = 3;
        let pred = Prediction {
            probs: vec![0.5, f32::NAN, 0.25, 1.0, 0.0, 0.75],
            probs_u8: vec![0; 6],
            labels: vec![1, 255, 0, 1, 0, 1],
            voxels: 0,
            dropped: Dropped::default(),
            isa: None,
        };
        let back = PointCloud2::from_cdr(&labeled_xyz_cdr(&c, &pts, &pred).unwrap()).unwrap();
        assert_eq!(
            (back.height, back.width, back.point_step),
            (2, 3, LABELED_POINT_STEP)
        );
        assert_eq!(back.header, c.header);
        assert!(!back.is_bigendian);
        let got = back.points().unwrap();
        assert!(
            got.iter()
                .zip(&pts)
                .all(|(a, b)| a.x == b.x && a.z.is_nan())
        );
        let rec = |i: usize| &back.data[i * 20..(i + 1) * 20];
        assert_eq!(f32::from_le_bytes(rec(2)[12..16].try_into().unwrap()), 0.25);
        assert!(f32::from_le_bytes(rec(1)[12..16].try_into().unwrap()).is_nan());
        assert_eq!(rec(1)[16], 255);
        assert!(labeled_xyz_cdr(&c, &pts[..5], &pred).is_err());
    }
}
