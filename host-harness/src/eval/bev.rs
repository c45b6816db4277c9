//! A bird's-eye PNG of one scan in the confusion colours of Figure 6 (TP green, TN purple,
//! FP red, FN orange; not scored grey), drawn with `plotters`' bitmap backend.
//!
//! The image is [`BEV_SIZE`] pixels square, x forward up, y left to the left, covering
//! `-range..range` metres both ways; a legend strip is drawn at the bottom. Points are drawn
//! grey first and false positives last, so that the dangerous error stays visible.

use super::{codes, color_of};
use anyhow::{Result, anyhow};
use plotters::prelude::*;
use std::path::Path;
use trav_core::Point;

/// Width and height of the map area, pixels.
pub const BEV_SIZE: u32 = 800;
/// Height of the title and legend strips together, pixels.
pub const BEV_STRIPS: u32 = 80;

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// Writes the bird's-eye PNG (`BEV_SIZE` x `BEV_SIZE + BEV_STRIPS` pixels).
///
/// # Errors
/// `codes` of another length than `points`, drawing or writing errors.
pub fn write_bev(
    path: &Path,
    points: &[Point],
    codes_v: &[u8],
    range_m: f64,
    title: &str,
) -> Result<()> {
    if codes_v.len() != points.len() {
        return Err(anyhow!(
            "{} confusion codes for {} points",
            codes_v.len(),
            points.len()
        ));
    }
    super::plots::ensure_font();
    let (w, h) = (BEV_SIZE, BEV_SIZE + BEV_STRIPS);
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    let e = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", path.display());
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let font = ("sans-serif", 16).into_font();
    root.draw(&Text::new(title.to_string(), (8, 8), font.clone()))
        .map_err(|x| e(&x))?;
    let half = f64::from(BEV_SIZE) / 2.0;
    let scale = half / range_m.max(1e-3);
    let top = 32i32;
    let order = [codes::IGNORED, codes::TN, codes::TP, codes::FN, codes::FP];
    for &want in &order {
        let c = rgb(color_of(want));
        for (p, &code) in points.iter().zip(codes_v) {
            if code != want || !p.is_finite() {
                continue;
            }
            // x forward -> up; y left -> left.
            let col = half - f64::from(p.y) * scale;
            let row = half - f64::from(p.x) * scale;
            if !(0.0..f64::from(BEV_SIZE) - 1.0).contains(&col)
                || !(0.0..f64::from(BEV_SIZE) - 1.0).contains(&row)
            {
                continue;
            }
            let (cx, cy) = (col as i32, row as i32 + top);
            root.draw(&Rectangle::new([(cx, cy), (cx + 1, cy + 1)], c.filled()))
                .map_err(|x| e(&x))?;
        }
    }
    // Sensor mark.
    let (sx, sy) = (half as i32, half as i32 + top);
    root.draw(&Circle::new((sx, sy), 4, BLACK.filled()))
        .map_err(|x| e(&x))?;
    let legend = [
        ("TP (traversable, correct)", color_of(codes::TP)),
        ("TN", color_of(codes::TN)),
        ("FP (danger)", color_of(codes::FP)),
        ("FN", color_of(codes::FN)),
        ("not scored", color_of(codes::IGNORED)),
    ];
    let y = (top as u32 + BEV_SIZE + 12) as i32;
    let mut x = 8i32;
    for (name, c) in legend {
        root.draw(&Rectangle::new([(x, y), (x + 14, y + 14)], rgb(c).filled()))
            .map_err(|x| e(&x))?;
        root.draw(&Text::new(name.to_string(), (x + 20, y), font.clone()))
            .map_err(|x| e(&x))?;
        x += 40 + 8 * name.len() as i32;
    }
    root.present().map_err(|x| e(&x))?;
    Ok(())
}
