//! Writes a `trav_core::grid` occupancy grid as the ROS `map_server` pair: a binary PGM
//! (free white 254, occupied black 0, unknown 205, top row = largest y) and its YAML
//! (`image`, `resolution`, `origin`, `negate`, `occupied_thresh`, `free_thresh`, `mode`), the
//! format `nav2_map_server` / `map_server` load directly.

use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use trav_core::grid::{GridConfig, UNKNOWN};

/// Grey level of a cell: `round(254 * (100 - occ) / 100)`, 205 for unknown.
fn grey(occ: i8) -> u8 {
    if occ == UNKNOWN {
        205
    } else {
        let o = i32::from(occ.clamp(0, 100));
        ((254 * (100 - o) + 50) / 100) as u8
    }
}

/// Writes `<prefix>.pgm` and `<prefix>.yaml`; returns their paths.
///
/// # Errors
/// A short grid, or an I/O error.
pub fn write_map(prefix: &Path, grid: &[i8], c: &GridConfig) -> Result<(PathBuf, PathBuf)> {
    let (w, h) = (c.width as usize, c.height as usize);
    anyhow::ensure!(
        grid.len() >= w * h,
        "grid has {} cells, {w} x {h} needed",
        grid.len()
    );
    let pgm = prefix.with_extension("pgm");
    let yaml = prefix.with_extension("yaml");
    let mut bytes = format!(
        "P5\n# trav occupancy grid, {} m per cell\n{w} {h}\n255\n",
        c.resolution
    )
    .into_bytes();
    for j in (0..h).rev() {
        bytes.extend(grid[j * w..(j + 1) * w].iter().map(|&v| grey(v)));
    }
    std::fs::write(&pgm, bytes).with_context(|| format!("writing {}", pgm.display()))?;
    let mut y = String::new();
    let image = pgm
        .file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .unwrap_or_default();
    writeln!(y, "image: {image}")?;
    writeln!(y, "mode: trinary")?;
    writeln!(y, "resolution: {}", c.resolution)?;
    writeln!(y, "origin: [{}, {}, 0.0]", c.origin_x, c.origin_y)?;
    writeln!(y, "negate: 0")?;
    writeln!(y, "occupied_thresh: 0.65")?;
    writeln!(y, "free_thresh: 0.25")?;
    std::fs::write(&yaml, y).with_context(|| format!("writing {}", yaml.display()))?;
    Ok((pgm, yaml))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grey_levels_follow_map_server() {
        assert_eq!(grey(0), 254);
        assert_eq!(grey(100), 0);
        assert_eq!(grey(UNKNOWN), 205);
        assert_eq!(grey(50), 127);
    }

    #[test]
    fn pgm_rows_run_top_down() {
        let dir = std::env::temp_dir().join(format!("trav-occ-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let c = GridConfig {
            resolution: 0.5,
            width: 2,
            height: 2,
            origin_x: -0.5,
            origin_y: -0.5,
            max_z: f32::INFINITY,
        };
        // row 0 (lowest y): occupied, unknown; row 1: free, free
        let (pgm, yaml) = write_map(&dir.join("m"), &[100, UNKNOWN, 0, 0], &c).unwrap();
        let b = std::fs::read(pgm).unwrap();
        assert_eq!(&b[b.len() - 4..], &[254, 254, 0, 205]);
        let y = std::fs::read_to_string(yaml).unwrap();
        assert!(y.contains("origin: [-0.5, -0.5, 0.0]") && y.contains("image: m.pgm"));
    }
}
