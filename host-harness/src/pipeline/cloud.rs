//! One `sensor_msgs/msg/PointCloud2` (CDR bytes, as a bag or the middleware carries it)
//! through the network, and every output a robot consumes, as CDR bytes: the labelled cloud
//! (the input's records with `traversability` and `label` appended, what `trav infer BAG`
//! writes to `labels.mcap`), x, y, z clouds of the traversable and the non-traversable
//! points, and the planner's `nav_msgs/msg/OccupancyGrid`. Shared by `trav infer BAG` and
//! the ROS 2 node (through the Python package).
//!
//! Must not: touch files or the middleware (the front ends publish and write), or change a
//! point: the network sees exactly the decoded points, in row-major order.

use super::network::{Network, Prediction};
use super::preprocess::Dropped;
use super::{LABEL_NOT_TRAVERSABLE, LABEL_TRAVERSABLE};
use crate::io::ros2::{self, Header, PointCloud2, PointField, Values};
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
    /// The input cloud with `traversability` (float32, NaN for dropped points) and `label`
    /// (uint8 1 / 0 / 255) appended, CDR; stamp and frame of the input.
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
/// `traversability` and `label` appended, CDR (little-endian encapsulation).
///
/// # Errors
/// A cloud whose records would exceed `u32` bytes.
pub fn labeled_cdr(cloud: &mut PointCloud2, p: &Prediction) -> Result<Vec<u8>> {
    cloud.add_field("traversability", Values::F32(&p.probs), 0)?;
    cloud.add_field("label", Values::U8(&p.labels), 0)?;
    Ok(cloud.to_cdr(false))
}

/// An unordered x, y, z float32 (little-endian) cloud of the points labelled `label`.
fn xyz_cdr(header: &Header, points: &[Point], labels: &[u8], label: u8) -> Result<Vec<u8>> {
    let mut data = Vec::new();
    let mut n = 0usize;
    for (p, _) in points.iter().zip(labels).filter(|&(_, &l)| l == label) {
        for v in [p.x, p.y, p.z] {
            data.extend_from_slice(&v.to_le_bytes());
        }
        n += 1;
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
    let (mut cloud, points) = decode(cdr, s.max_points)?;
    let t1 = Instant::now();
    let p = net.predict_at(&points, &s.pre, s.voxel, exec, threshold)?;
    let t2 = Instant::now();
    let header = cloud.header.clone();
    let labeled = labeled_cdr(&mut cloud, &p)?;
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
}
