//! One LiDAR scan in memory, and the readers for KITTI `.bin` scans and `.label` files.
//!
//! [`read_scan`] dispatches on the extension (`.bin`, `.ply`, `.pcd`). For a `.bin` in the
//! SemanticKITTI layout (`sequences/NN/velodyne/X.bin` -> `sequences/NN/labels/X.label`), the
//! RELLIS-3D layout (`os1_cloud_node_kitti_bin/X.bin` ->
//! `os1_cloud_node_semantickitti_label_id/X.label`) or with an `X.label` beside it, the labels
//! are found and read automatically.
//!
//! Readers keep every row of the file, in order: Ouster "no return" slots (x = y = z = 0) and
//! NaN points stay in [`Scan::points`] so that per-point outputs line up with the input; the
//! core drops and counts them. [`Scan::no_return_count`] counts the former.

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use trav_core::Point;

/// Bytes per point of a KITTI `.bin` scan: x, y, z, intensity as little-endian `f32`.
pub const KITTI_POINT_BYTES: usize = 16;

/// Folder of the SemanticKITTI layout holding the scans.
pub const KITTI_SCAN_DIR: &str = "velodyne";
/// Folder of the SemanticKITTI layout holding the labels.
pub const KITTI_LABEL_DIR: &str = "labels";
/// Folder of the RELLIS-3D layout holding the scans (KITTI `.bin` format).
pub const RELLIS_SCAN_DIR: &str = "os1_cloud_node_kitti_bin";
/// Folder of the RELLIS-3D layout holding the labels (SemanticKITTI `.label` format).
pub const RELLIS_LABEL_DIR: &str = "os1_cloud_node_semantickitti_label_id";

/// A scan as read from a file: every row, in file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scan {
    /// Points in the sensor frame, metres, in file order (including no-return and NaN rows).
    pub points: Vec<Point>,
    /// Per-point intensity / reflectivity when the file has it.
    pub intensity: Option<Vec<f32>>,
    /// Per-point raw semantic ids (low 16 bits of the stored value) when known.
    pub labels: Option<Vec<u32>>,
    /// The file the scan was read from.
    pub source: PathBuf,
}

impl Scan {
    /// Number of rows (points, including no-return and NaN rows).
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the scan has no rows.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Rows with x = y = z = 0: Ouster "no return" slots.
    pub fn no_return_count(&self) -> usize {
        self.points.iter().filter(|p| p.is_no_return()).count()
    }

    /// Rows with a NaN or infinite coordinate.
    pub fn non_finite_count(&self) -> usize {
        self.points.iter().filter(|p| !p.is_finite()).count()
    }

    /// Rows that are real returns: finite and not a no-return slot.
    pub fn return_count(&self) -> usize {
        self.points
            .iter()
            .filter(|p| p.is_finite() && !p.is_no_return())
            .count()
    }

    /// Per-point targets of the labels under `map` (`Some(true)` traversable, `Some(false)`
    /// not, `None` ignored), or `None` when the scan has no labels.
    pub fn targets(&self, map: &super::labels::LabelMap) -> Option<Vec<Option<bool>>> {
        self.labels.as_deref().map(|l| map.to_targets(l))
    }

    /// Attaches labels read from `path`.
    ///
    /// # Errors
    /// I/O or format errors of the label file, or a label count different from the point count.
    pub fn attach_labels(&mut self, path: &Path) -> Result<()> {
        let labels = read_labels(path)?;
        if labels.len() != self.points.len() {
            bail!(
                "{} holds {} labels but scan {} has {} points",
                path.display(),
                labels.len(),
                self.source.display(),
                self.points.len()
            );
        }
        self.labels = Some(labels);
        Ok(())
    }
}

/// Reads a scan, choosing the format by extension (`.bin`, `.ply`, `.pcd`, case-insensitive).
/// For `.bin` scans the labels are attached when [`labels_path_for`] finds a label file.
///
/// # Errors
/// Unknown extension, I/O errors, malformed files, or a found label file whose count does not
/// match the scan.
pub fn read_scan(path: &Path) -> Result<Scan> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("bin") => {
            let mut scan = read_bin(path)?;
            if let Some(lp) = labels_path_for(path) {
                scan.attach_labels(&lp)?;
            }
            Ok(scan)
        }
        Some("ply") => super::ply::read_ply(path),
        Some("pcd") => super::pcd::read_pcd(path),
        _ => bail!(
            "{}: unknown scan format (expected .bin, .ply or .pcd)",
            path.display()
        ),
    }
}

/// Reads a scan and the labels of an explicit label file (`.label`), ignoring any found
/// automatically or stored in the scan file.
///
/// # Errors
/// As [`read_scan`], plus the label file's errors and count mismatch.
pub fn read_scan_with_labels(path: &Path, labels: &Path) -> Result<Scan> {
    let mut scan = read_scan(path)?;
    scan.attach_labels(labels)?;
    Ok(scan)
}

/// Reads `path` and parses it with `parse` (a format's byte parser), naming the file in
/// errors and recording it as the scan's `source`.
///
/// # Errors
/// I/O errors and whatever `parse` rejects.
pub(crate) fn read_with(path: &Path, parse: fn(&[u8]) -> Result<Scan>) -> Result<Scan> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut scan = parse(&bytes).with_context(|| format!("parsing {}", path.display()))?;
    scan.source = path.to_path_buf();
    Ok(scan)
}

/// Reads a KITTI `.bin` scan (N x 4 little-endian `f32`: x, y, z, intensity) without labels.
///
/// # Errors
/// I/O errors, or a length that is not a multiple of 16 bytes.
pub fn read_bin(path: &Path) -> Result<Scan> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let (points, intensity) =
        parse_bin(&bytes).with_context(|| format!("parsing {}", path.display()))?;
    Ok(Scan {
        points,
        intensity: Some(intensity),
        labels: None,
        source: path.to_path_buf(),
    })
}

/// Parses KITTI `.bin` bytes into points and intensities.
///
/// # Errors
/// A length that is not a multiple of 16 bytes.
pub fn parse_bin(bytes: &[u8]) -> Result<(Vec<Point>, Vec<f32>)> {
    if !bytes.len().is_multiple_of(KITTI_POINT_BYTES) {
        bail!(
            "KITTI .bin length {} is not a multiple of {KITTI_POINT_BYTES} bytes (x, y, z, intensity as f32)",
            bytes.len()
        );
    }
    let n = bytes.len() / KITTI_POINT_BYTES;
    let mut points = Vec::with_capacity(n);
    let mut intensity = Vec::with_capacity(n);
    for row in bytes.chunks_exact(KITTI_POINT_BYTES) {
        let f = |i: usize| f32::from_le_bytes([row[i], row[i + 1], row[i + 2], row[i + 3]]);
        points.push(Point::new(f(0), f(4), f(8)));
        intensity.push(f(12));
    }
    Ok((points, intensity))
}

/// Serialises points and intensities as KITTI `.bin` bytes (missing intensities are 0).
pub fn bin_bytes(points: &[Point], intensity: Option<&[f32]>) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * KITTI_POINT_BYTES);
    for (i, p) in points.iter().enumerate() {
        let w = intensity.and_then(|v| v.get(i)).copied().unwrap_or(0.0);
        for v in [p.x, p.y, p.z, w] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Reads a SemanticKITTI `.label` file: N x `u32` little-endian, semantic id in the low 16
/// bits (returned), instance id in the high 16 bits (dropped).
///
/// # Errors
/// I/O errors, or a length that is not a multiple of 4 bytes.
pub fn read_labels(path: &Path) -> Result<Vec<u32>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    parse_labels(&bytes).with_context(|| format!("parsing {}", path.display()))
}

/// Parses `.label` bytes into semantic ids (low 16 bits).
///
/// # Errors
/// A length that is not a multiple of 4 bytes.
pub fn parse_labels(bytes: &[u8]) -> Result<Vec<u32>> {
    if !bytes.len().is_multiple_of(4) {
        bail!(
            ".label length {} is not a multiple of 4 bytes (u32 per point)",
            bytes.len()
        );
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]) & 0xFFFF)
        .collect())
}

/// The label file of a `.bin` scan, when one exists: `sequences/NN/velodyne/X.bin` ->
/// `sequences/NN/labels/X.label`; `os1_cloud_node_kitti_bin/X.bin` ->
/// `os1_cloud_node_semantickitti_label_id/X.label`; otherwise `X.label` beside the scan.
pub fn labels_path_for(scan: &Path) -> Option<PathBuf> {
    let candidate = expected_labels_path(scan)?;
    candidate.is_file().then_some(candidate)
}

/// Where the label file of `scan` would be in its layout (whether or not it exists).
pub fn expected_labels_path(scan: &Path) -> Option<PathBuf> {
    let stem = scan.file_stem()?;
    let dir = scan.parent()?;
    let dir_name = dir.file_name().and_then(|n| n.to_str());
    let label_dir = match dir_name {
        Some(KITTI_SCAN_DIR) => dir.parent().map(|p| p.join(KITTI_LABEL_DIR)),
        Some(RELLIS_SCAN_DIR) => dir.parent().map(|p| p.join(RELLIS_LABEL_DIR)),
        _ => None,
    };
    let mut file = stem.to_os_string();
    file.push(".label");
    Some(label_dir.unwrap_or_else(|| dir.to_path_buf()).join(file))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bin_roundtrip_and_bad_length() {
        let pts = [Point::new(1.0, -2.0, 3.5), Point::new(0.0, 0.0, 0.0)];
        let b = bin_bytes(&pts, Some(&[0.25, 0.5]));
        let (p, i) = parse_bin(&b).unwrap();
        assert_eq!(p, pts);
        assert_eq!(i, vec![0.25, 0.5]);
        assert!(parse_bin(&b[..b.len() - 3]).is_err());
    }

    #[test]
    fn labels_keep_low_16_bits() {
        let raw: Vec<u8> = [0x0003_0028u32, 72]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        assert_eq!(parse_labels(&raw).unwrap(), vec![40, 72]);
        assert!(parse_labels(&raw[..7]).is_err());
    }

    #[test]
    fn expected_label_paths_follow_layouts() {
        let k = expected_labels_path(Path::new("/d/sequences/08/velodyne/000123.bin")).unwrap();
        assert_eq!(k, Path::new("/d/sequences/08/labels/000123.label"));
        let r = expected_labels_path(Path::new("/r/00003/os1_cloud_node_kitti_bin/000007.bin"))
            .unwrap();
        assert_eq!(
            r,
            Path::new("/r/00003/os1_cloud_node_semantickitti_label_id/000007.label")
        );
        let p = expected_labels_path(Path::new("/x/scan.bin")).unwrap();
        assert_eq!(p, Path::new("/x/scan.label"));
    }
}
