//! Shared inputs of the benchmarks in `benches/`: the bundled real scans.

use trav_core::Point;

/// Radius of the range crop the product applies (REFERENCE section 2), metres.
pub const CROP_RADIUS: f64 = 45.0;

/// The points of the bundled SemanticKITTI 00/000000 scan that survive the 45 m crop
/// (finite, returned, `sqrt(x^2 + y^2 + z^2) < 45` in f64), in input order.
///
/// # Errors
/// The bundled file cannot be read.
pub fn kitti_points_in_crop() -> std::io::Result<Vec<Point>> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/semantickitti/sequences/00/velodyne/000000.bin"
    );
    let bytes = std::fs::read(path)?;
    Ok(bytes
        .chunks_exact(16)
        .filter_map(|c| {
            let f = |k: usize| {
                c.get(k..k + 4)
                    .and_then(|b| b.try_into().ok())
                    .map(f32::from_le_bytes)
                    .unwrap_or(f32::NAN)
            };
            let p = Point::new(f(0), f(4), f(8));
            let (x, y, z) = (f64::from(p.x), f64::from(p.y), f64::from(p.z));
            let keep =
                p.is_finite() && !p.is_no_return() && (x * x + y * y + z * z).sqrt() < CROP_RADIUS;
            keep.then_some(p)
        })
        .collect())
}

/// The kernel paths a bench runs: every one this CPU supports (the others named on stderr),
/// limited to the comma-separated names in `TRAV_BENCH_ISA` when it is set.
pub fn bench_kernels() -> Vec<trav_core::kernels::Kernels> {
    use trav_core::kernels::{Isa, Kernels};
    let only = std::env::var("TRAV_BENCH_ISA").ok();
    let mut out = Vec::new();
    for (isa, k) in Kernels::each() {
        if only
            .as_deref()
            .is_some_and(|o| !o.split(',').any(|n| Isa::from_name(n) == Some(isa)))
        {
            continue;
        }
        match k {
            Some(k) => out.push(k),
            None => eprintln!("skipped: {isa} (not supported by this CPU)"),
        }
    }
    out
}
