//! Dataset label ids -> traversable / not traversable / ignored, as data files.
//!
//! One TOML file per dataset under `data/labels/` (`semantic-kitti.toml`, `rellis3d.toml`,
//! `semanticusl.toml`), following REFERENCE section 5; the files say why each class is where
//! it is. They are embedded in the binary ([`LabelMap::for_dataset`]), so nothing depends on
//! the repository at run time; [`LabelMap::from_file`] loads a user's own map.
//!
//! File format:
//! ```toml
//! dataset = "mydata"
//! [labels]
//! 0 = { name = "unlabeled", class = "ignored" }
//! 40 = { name = "road", class = "traversable" }
//! 50 = { name = "building", class = "not_traversable" }
//! ```
//! Raw ids are the semantic part of a label (low 16 bits); ids absent from the map classify
//! as [`Class::Ignored`] and are counted in [`LabelStats::unknown`].

use anyhow::{Context, Result, bail};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// Traversability class of a raw semantic id.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Class {
    /// Ground a robot may drive on (target 1).
    Traversable,
    /// Obstacles (target 0).
    NotTraversable,
    /// Left out of targets and metrics (unlabelled, outliers, unknown ids).
    Ignored,
}

impl Class {
    /// The training / evaluation target: `Some(true)` traversable, `Some(false)` not,
    /// `None` ignored.
    pub fn target(self) -> Option<bool> {
        match self {
            Self::Traversable => Some(true),
            Self::NotTraversable => Some(false),
            Self::Ignored => None,
        }
    }
}

/// Bundled map files: (canonical dataset name, file text).
const BUNDLED: [(&str, &str); 3] = [
    (
        "semantickitti",
        include_str!("../../../data/labels/semantic-kitti.toml"),
    ),
    (
        "rellis3d",
        include_str!("../../../data/labels/rellis3d.toml"),
    ),
    (
        "semanticusl",
        include_str!("../../../data/labels/semanticusl.toml"),
    ),
];

/// The dataset names [`LabelMap::for_dataset`] knows (canonical spellings).
pub const DATASETS: [&str; 3] = ["semantickitti", "rellis3d", "semanticusl"];

/// The bundled dataset whose label ids a scan path most likely uses, from its layout: a
/// RELLIS-3D folder (`os1_cloud_node_kitti_bin`) gives `rellis3d`, a SemanticKITTI one
/// (`velodyne`) gives `semantickitti` (SemanticUSL shares its ids and classes); otherwise
/// `None`.
pub fn dataset_for_path(scan: &Path) -> Option<&'static str> {
    let dir = scan.parent()?.file_name()?.to_str()?;
    match dir {
        super::scan::RELLIS_SCAN_DIR => Some("rellis3d"),
        super::scan::KITTI_SCAN_DIR => Some("semantickitti"),
        _ => None,
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileEntry {
    name: String,
    class: Class,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MapFile {
    dataset: String,
    #[serde(default)]
    yaml: Option<String>,
    labels: BTreeMap<String, FileEntry>,
}

/// A raw id -> [`Class`] map loaded from a file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LabelMap {
    dataset: String,
    yaml: Option<String>,
    entries: BTreeMap<u32, (String, Class)>,
    /// Dense lookup by id; ids past the end are unknown.
    table: Vec<Option<Class>>,
}

/// Counts of a label vector by class.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LabelStats {
    /// Points whose id maps to [`Class::Traversable`].
    pub traversable: usize,
    /// Points whose id maps to [`Class::NotTraversable`].
    pub not_traversable: usize,
    /// Points whose id maps to [`Class::Ignored`], unknown ids included.
    pub ignored: usize,
    /// Points whose id is not in the map (a subset of `ignored`).
    pub unknown: usize,
    /// The distinct unknown ids, sorted.
    pub unknown_ids: Vec<u32>,
}

impl LabelStats {
    /// All points counted.
    pub fn total(&self) -> usize {
        self.traversable + self.not_traversable + self.ignored
    }

    /// Traversable share of all points (0 for none).
    pub fn traversable_share(&self) -> f64 {
        ratio(self.traversable, self.total())
    }

    /// Traversable share of the points that are not ignored (0 for none).
    pub fn traversable_share_of_labelled(&self) -> f64 {
        ratio(self.traversable, self.traversable + self.not_traversable)
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

impl LabelMap {
    /// The bundled map of a dataset: `semantickitti` (also `semantic-kitti`, `kitti`),
    /// `rellis3d` (also `rellis`, `rellis-3d`) or `semanticusl` (also `semantic-usl`, `usl`);
    /// case-insensitive.
    ///
    /// # Errors
    /// An unknown name.
    pub fn for_dataset(name: &str) -> Result<Self> {
        let canonical = match name.to_ascii_lowercase().replace('_', "-").as_str() {
            "semantickitti" | "semantic-kitti" | "kitti" => "semantickitti",
            "rellis3d" | "rellis-3d" | "rellis" => "rellis3d",
            "semanticusl" | "semantic-usl" | "usl" => "semanticusl",
            _ => bail!("unknown dataset {name:?} (known: {})", DATASETS.join(", ")),
        };
        let text = BUNDLED
            .iter()
            .find(|(n, _)| *n == canonical)
            .map(|(_, t)| *t)
            .context("bundled label map missing")?;
        Self::from_toml_str(text).with_context(|| format!("bundled label map of {canonical}"))
    }

    /// Loads a map file (format in the module docs).
    ///
    /// # Errors
    /// I/O errors and everything [`LabelMap::from_toml_str`] rejects.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        Self::from_toml_str(&text).with_context(|| format!("parsing {}", path.display()))
    }

    /// Parses map text.
    ///
    /// # Errors
    /// Bad TOML, unknown keys or classes, or an id that is not an integer in 0..=65535.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let file: MapFile = toml::from_str(text).context("bad label map")?;
        let mut entries = BTreeMap::new();
        for (key, e) in file.labels {
            let id: u32 = key
                .trim()
                .parse()
                .with_context(|| format!("label id {key:?} is not an integer"))?;
            if id > 0xFFFF {
                bail!("label id {id} does not fit the 16-bit semantic field");
            }
            if entries.insert(id, (e.name, e.class)).is_some() {
                bail!("label id {id} appears twice");
            }
        }
        let len = entries.keys().next_back().map_or(0, |&m| m as usize + 1);
        let mut table = vec![None; len];
        for (&id, &(_, class)) in &entries {
            table[id as usize] = Some(class);
        }
        Ok(Self {
            dataset: file.dataset,
            yaml: file.yaml,
            entries,
            table,
        })
    }

    /// The dataset name the file declares.
    pub fn dataset(&self) -> &str {
        &self.dataset
    }

    /// The dataset label configuration the file was derived from (its `yaml` key), if given.
    pub fn source_yaml(&self) -> Option<&str> {
        self.yaml.as_deref()
    }

    /// The ids in the map, ascending.
    pub fn ids(&self) -> impl Iterator<Item = u32> + '_ {
        self.entries.keys().copied()
    }

    /// The class name of an id, when mapped.
    pub fn name(&self, raw: u32) -> Option<&str> {
        self.entries.get(&(raw & 0xFFFF)).map(|(n, _)| n.as_str())
    }

    /// The class of an id, `None` when the id is not in the map.
    pub fn lookup(&self, raw: u32) -> Option<Class> {
        self.table.get((raw & 0xFFFF) as usize).copied().flatten()
    }

    /// The class of a raw label (its low 16 bits; instance bits are dropped); unknown ids
    /// are [`Class::Ignored`].
    pub fn classify(&self, raw: u32) -> Class {
        self.lookup(raw).unwrap_or(Class::Ignored)
    }

    /// Per-point targets: `Some(true)` traversable, `Some(false)` not, `None` ignored.
    pub fn to_targets(&self, labels: &[u32]) -> Vec<Option<bool>> {
        labels.iter().map(|&l| self.classify(l).target()).collect()
    }

    /// Counts of `labels` by class, with the unknown ids.
    pub fn stats(&self, labels: &[u32]) -> LabelStats {
        let mut s = LabelStats::default();
        let mut unknown = std::collections::BTreeSet::new();
        for &l in labels {
            match self.lookup(l) {
                Some(Class::Traversable) => s.traversable += 1,
                Some(Class::NotTraversable) => s.not_traversable += 1,
                Some(Class::Ignored) => s.ignored += 1,
                None => {
                    s.ignored += 1;
                    s.unknown += 1;
                    unknown.insert(l & 0xFFFF);
                }
            }
        }
        s.unknown_ids = unknown.into_iter().collect();
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundled_maps_load_and_classify() {
        let k = LabelMap::for_dataset("SemanticKITTI").unwrap();
        assert_eq!(k.classify(40), Class::Traversable);
        assert_eq!(k.classify(0x0007_0028), Class::Traversable); // instance bits dropped
        assert_eq!(k.classify(252), Class::NotTraversable);
        assert_eq!(k.classify(1), Class::Ignored);
        assert_eq!(k.lookup(12345), None);
        assert_eq!(k.classify(12345), Class::Ignored);
        let r = LabelMap::for_dataset("rellis").unwrap();
        assert_eq!(r.classify(33), Class::Traversable);
        assert_eq!(r.classify(19), Class::NotTraversable);
        assert!(LabelMap::for_dataset("nuscenes").is_err());
    }

    #[test]
    fn dataset_is_guessed_from_the_layout() {
        let r = Path::new("/r/00000/os1_cloud_node_kitti_bin/000104.bin");
        assert_eq!(dataset_for_path(r), Some("rellis3d"));
        let k = Path::new("/k/sequences/00/velodyne/000000.bin");
        assert_eq!(dataset_for_path(k), Some("semantickitti"));
        assert_eq!(dataset_for_path(Path::new("/x/cloud.ply")), None);
    }

    #[test]
    fn stats_count_unknown_ids() {
        let k = LabelMap::for_dataset("kitti").unwrap();
        let s = k.stats(&[40, 40, 50, 0, 7, 7, 300]);
        assert_eq!(
            (s.traversable, s.not_traversable, s.ignored, s.unknown),
            (2, 1, 4, 3)
        );
        assert_eq!(s.unknown_ids, vec![7, 300]);
        assert_eq!(
            k.to_targets(&[72, 71, 1]),
            vec![Some(true), Some(false), None]
        );
    }

    #[test]
    fn rejects_bad_files() {
        assert!(
            LabelMap::from_toml_str(
                "dataset = \"x\"\n[labels]\nroad = { name = \"r\", class = \"traversable\" }"
            )
            .is_err()
        );
        assert!(
            LabelMap::from_toml_str(
                "dataset = \"x\"\n[labels]\n1 = { name = \"r\", class = \"drivable\" }"
            )
            .is_err()
        );
        assert!(
            LabelMap::from_toml_str(
                "dataset = \"x\"\n[labels]\n70000 = { name = \"r\", class = \"ignored\" }"
            )
            .is_err()
        );
        assert!(LabelMap::from_toml_str("[labels]").is_err());
    }
}
