//! PNG plots of an [`Evaluation`] with `plotters` (bitmap backend, a bundled ASCII subset of
//! DejaVu Sans so that text renders without system fonts):
//!
//! - `pr_curve.png`: per engine, the pooled curve (thick) and the mean of the per-scan curves
//!   (thin), with the pooled F1-optimal points marked; both axes start a little below the
//!   lowest F1-optimal precision / recall, so that good curves are not squeezed into a corner;
//! - `rotation.png`: per-scan-mean precision and recall against the rotation angle;
//! - `distance_density.png`: density of point distance to the sensor, all / per class.

use super::Evaluation;
use anyhow::{Result, anyhow};
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Once;

/// Width of every plot, pixels.
pub const PLOT_W: u32 = 900;
/// Height of every plot, pixels.
pub const PLOT_H: u32 = 650;

static FONT: &[u8] = include_bytes!("DejaVuSans-ascii.ttf");
static REGISTER: Once = Once::new();

/// Registers the bundled font as `sans-serif` (once).
pub fn ensure_font() {
    REGISTER.call_once(|| {
        for style in [FontStyle::Normal, FontStyle::Bold] {
            // A font that fails to parse leaves plots without text; nothing to recover.
            let _ = plotters::style::register_font("sans-serif", style, FONT);
        }
    });
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

fn color(i: usize) -> RGBColor {
    PALETTE.get(i % PALETTE.len()).copied().unwrap_or(BLACK)
}

fn err(path: &Path, e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("plotting {}: {e}", path.display())
}

/// Writes the three plots into `dir`, returning their paths.
///
/// # Errors
/// Drawing or writing errors.
pub fn write_all(ev: &Evaluation, dir: &Path) -> Result<Vec<PathBuf>> {
    ensure_font();
    let mut out = Vec::new();
    let p = dir.join("pr_curve.png");
    pr_curve(ev, &p)?;
    out.push(p);
    if ev.summary.iter().any(|s| s.rotation.is_some()) {
        let p = dir.join("rotation.png");
        rotation(ev, &p)?;
        out.push(p);
    }
    let p = dir.join("distance_density.png");
    distance_density(ev, &p)?;
    out.push(p);
    Ok(out)
}

/// The PR curves.
///
/// # Errors
/// Drawing or writing errors.
pub fn pr_curve(ev: &Evaluation, path: &Path) -> Result<()> {
    // Zoom on the region of the F1-optimal points (a good model's curve hugs the corner).
    let lo = ev
        .summary
        .iter()
        .filter_map(|s| s.pr.pooled_best)
        .map(|b| b.precision.min(b.recall))
        .fold(1.0f64, f64::min);
    let lo = ((lo - 0.15).max(0.0) * 20.0).floor() / 20.0;
    let root = BitMapBackend::new(path, (PLOT_W, PLOT_H)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "Precision-recall, {} scans within {} m",
                ev.scans, ev.range_m
            ),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(lo..1.0, lo..1.0)
        .map_err(|e| err(path, e))?;
    chart
        .configure_mesh()
        .x_desc("recall")
        .y_desc("precision")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| err(path, e))?;
    for (i, s) in ev.summary.iter().enumerate() {
        let c = color(i);
        let (_, p, r) = s.pr.pooled_hist.grid_curve();
        let pts: Vec<(f64, f64)> = r
            .iter()
            .zip(&p)
            .filter(|(r, p)| **p >= lo && **r >= lo)
            .map(|(&r, &p)| (r, p))
            .collect();
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(2)))
            .map_err(|e| err(path, e))?
            .label(format!("{} pooled", s.engine))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2)));
        let mean: Vec<(f64, f64)> =
            s.pr.mean_curve_recall
                .iter()
                .zip(&s.pr.mean_curve_precision)
                .filter(|(r, p)| **p >= lo && **r >= lo)
                .map(|(&r, &p)| (r, p))
                .collect();
        let cm = c.mix(0.6);
        chart
            .draw_series(LineSeries::new(mean, cm.stroke_width(1)))
            .map_err(|e| err(path, e))?
            .label(format!("{} mean of per-scan curves", s.engine))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], cm.stroke_width(1)));
        if let Some(b) = s.pr.pooled_best {
            chart
                .draw_series(std::iter::once(Circle::new(
                    (b.recall, b.precision),
                    5,
                    c.filled(),
                )))
                .map_err(|e| err(path, e))?
                .label(format!(
                    "{} pooled best F1 {:.3} at t = {:.3}",
                    s.engine, b.f1, b.threshold
                ))
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| err(path, e))?;
    root.present().map_err(|e| err(path, e))?;
    Ok(())
}

/// Precision and recall against the rotation angle.
///
/// # Errors
/// Drawing or writing errors.
pub fn rotation(ev: &Evaluation, path: &Path) -> Result<()> {
    let root = BitMapBackend::new(path, (PLOT_W, PLOT_H)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(path, e))?;
    let mut lo = 1.0f64;
    for s in &ev.summary {
        if let Some(r) = &s.rotation {
            lo = lo.min(r.precision_spread.min).min(r.recall_spread.min);
        }
    }
    let lo = ((lo - 0.05).max(0.0) * 20.0).floor() / 20.0;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "Rotation about z ({} scans): mean per-scan precision and recall",
                ev.rotation_scans
            ),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0f64..360.0, lo..1.0)
        .map_err(|e| err(path, e))?;
    chart
        .configure_mesh()
        .x_desc("rotation, degrees")
        .y_desc("metric")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| err(path, e))?;
    for (i, s) in ev.summary.iter().enumerate() {
        let Some(r) = &s.rotation else { continue };
        let c = color(i);
        // Closed curve: 360 degrees repeats 0.
        let close = |f: fn(&super::metrics::Metrics) -> f64| -> Vec<(f64, f64)> {
            let mut v: Vec<(f64, f64)> = r
                .angles_deg
                .iter()
                .zip(&r.per_scan_mean)
                .map(|(&a, m)| (a, f(m)))
                .collect();
            if let Some(m) = r.per_scan_mean.first() {
                v.push((360.0, f(m)));
            }
            v
        };
        let prec = close(|m| m.precision);
        let rec = close(|m| m.recall);
        chart
            .draw_series(LineSeries::new(prec.clone(), c.stroke_width(2)))
            .map_err(|e| err(path, e))?
            .label(format!(
                "{} precision (spread {:.4}, std {:.4})",
                s.engine, r.precision_spread.max_minus_min, r.precision_spread.std
            ))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2)));
        chart
            .draw_series(prec.iter().map(|&p| Circle::new(p, 3, c.filled())))
            .map_err(|e| err(path, e))?;
        let cr = c.mix(0.55);
        chart
            .draw_series(LineSeries::new(rec.clone(), cr.stroke_width(2)))
            .map_err(|e| err(path, e))?
            .label(format!(
                "{} recall (spread {:.4}, std {:.4})",
                s.engine, r.recall_spread.max_minus_min, r.recall_spread.std
            ))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], cr.stroke_width(2)));
        chart
            .draw_series(rec.iter().map(|&p| TriangleMarker::new(p, 4, cr.filled())))
            .map_err(|e| err(path, e))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| err(path, e))?;
    root.present().map_err(|e| err(path, e))?;
    Ok(())
}

/// Density of point distance to the sensor.
///
/// # Errors
/// Drawing or writing errors.
pub fn distance_density(ev: &Evaluation, path: &Path) -> Result<()> {
    let d = &ev.distance;
    let x = d.centres();
    let series = [
        ("all returns", d.density(&d.all), RGBColor(40, 40, 40)),
        (
            "traversable",
            d.density(&d.traversable),
            RGBColor(0, 160, 0),
        ),
        (
            "not traversable",
            d.density(&d.not_traversable),
            RGBColor(128, 0, 160),
        ),
    ];
    let ymax = series
        .iter()
        .flat_map(|s| s.1.iter().copied())
        .fold(0.0f64, f64::max)
        .max(1e-6)
        * 1.1;
    let root = BitMapBackend::new(path, (PLOT_W, PLOT_H)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Distance to the sensor, {} scans", ev.scans),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d(0.0f64..ev.range_m, 0.0f64..ymax)
        .map_err(|e| err(path, e))?;
    chart
        .configure_mesh()
        .x_desc("distance, m")
        .y_desc("probability density, 1/m")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| err(path, e))?;
    for (name, dens, c) in series {
        let pts: Vec<(f64, f64)> = x.iter().copied().zip(dens).collect();
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(2)))
            .map_err(|e| err(path, e))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| err(path, e))?;
    root.present().map_err(|e| err(path, e))?;
    Ok(())
}
