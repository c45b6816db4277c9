//! Every bad input of the preprocessing gets a clear error or a counted, reported skip.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use trav_core::preprocess::status::{TRACE_NO_RETURN, TRACE_NON_FINITE, TRACE_OUTSIDE_CROP};
use trav_core::preprocess::{
    NonFinitePolicy, NormalSearch, PointStatus, PreprocessCapacity, PreprocessConfig,
    PreprocessStats, preprocess,
};
use trav_core::{Error, Point};
use trav_host::pipeline::HostPreprocess;
use trav_tests::data;

/// A 20 x 20 patch of ground on a 3.5 cm grid (one point per 3 cm cell), tilted slightly.
fn ground() -> Vec<Point> {
    (0..400)
        .map(|i| {
            let x = 2.0 + (i % 20) as f32 * 0.035;
            let y = -1.0 + (i / 20) as f32 * 0.035;
            Point::new(x, y, -1.7 + 0.01 * x)
        })
        .collect()
}

/// Stats, per-point features and per-point trace of one run.
type RunOutput = (PreprocessStats, Vec<[f32; 2]>, Vec<u32>);

fn run(pts: &[Point], config: &PreprocessConfig) -> Result<RunOutput, Error> {
    let mut host = HostPreprocess::for_points(pts.len());
    let mut out = vec![[0.0f32; 2]; pts.len()];
    let s = preprocess(pts, config, &mut host.buffers(), &mut out)?;
    Ok((s, out, host.trace()[..pts.len()].to_vec()))
}

#[test]
fn nan_coordinates_are_skipped_and_counted() {
    let mut pts = ground();
    pts[3].x = f32::NAN;
    pts[17].z = f32::NAN;
    let (s, out, trace) = run(&pts, &PreprocessConfig::new()).unwrap();
    assert_eq!(s.dropped_non_finite, 2);
    assert_eq!(s.kept, 398);
    assert_eq!(s.dropped(), 2);
    assert_eq!(trace[3], TRACE_NON_FINITE);
    assert_eq!(PointStatus::from_trace(trace[17]), PointStatus::NonFinite);
    assert!(out[3][0].is_nan() && out[3][1].is_nan());
    assert!(out[4][0].is_finite());
}

#[test]
fn infinite_coordinates_are_skipped_and_counted() {
    let mut pts = ground();
    pts[0].y = f32::INFINITY;
    pts[1].z = f32::NEG_INFINITY;
    let (s, out, _) = run(&pts, &PreprocessConfig::new()).unwrap();
    assert_eq!(s.dropped_non_finite, 2);
    assert!(out[0][0].is_nan() && out[1][1].is_nan());
    // Z is normalised over the finite points only.
    let zmax = out
        .iter()
        .filter(|f| f[1].is_finite())
        .map(|f| f[1])
        .fold(0.0f32, f32::max);
    assert_eq!(zmax, 1.0);
}

#[test]
fn non_finite_coordinates_are_rejected_under_the_reject_policy() {
    let mut pts = ground();
    pts[42].x = f32::INFINITY;
    pts[50].y = f32::NAN;
    let config = PreprocessConfig {
        non_finite: NonFinitePolicy::Reject,
        ..PreprocessConfig::new()
    };
    let mut host = HostPreprocess::for_points(pts.len());
    let mut out = vec![[7.0f32; 2]; pts.len()];
    let e = preprocess(&pts[..], &config, &mut host.buffers(), &mut out).unwrap_err();
    assert_eq!(e, Error::NonFiniteCoordinate { index: 42 });
    assert!(e.to_string().contains("42"));
}

#[test]
fn empty_scan() {
    assert_eq!(
        run(&[], &PreprocessConfig::new()).unwrap_err(),
        Error::EmptyScan
    );
}

#[test]
fn nothing_inside_the_crop() {
    let pts = vec![
        Point::new(0.0, 0.0, 0.0),
        Point::new(45.0, 0.0, 0.0),
        Point::new(0.0, 60.0, 1.0),
    ];
    assert_eq!(
        run(&pts, &PreprocessConfig::new()).unwrap_err(),
        Error::NothingInCrop
    );
    // Exactly at the radius is outside; a smaller radius crops the ground away.
    let config = PreprocessConfig {
        crop_radius: 1.0,
        ..PreprocessConfig::new()
    };
    assert_eq!(run(&ground(), &config).unwrap_err(), Error::NothingInCrop);
}

#[test]
fn no_return_and_outside_points_are_counted() {
    let mut pts = ground();
    pts.push(Point::new(0.0, 0.0, 0.0));
    pts.push(Point::new(-0.0, 0.0, 0.0));
    pts.push(Point::new(30.0, 40.0, 0.0)); // norm exactly 50
    let config = PreprocessConfig {
        crop_radius: 50.0,
        ..PreprocessConfig::new()
    };
    let (s, out, trace) = run(&pts, &config).unwrap();
    assert_eq!(
        (s.dropped_no_return, s.dropped_outside_crop, s.kept),
        (2, 1, 400)
    );
    assert_eq!(
        &trace[400..],
        &[TRACE_NO_RETURN, TRACE_NO_RETURN, TRACE_OUTSIDE_CROP]
    );
    assert!(out[402][0].is_nan());
}

#[test]
fn ouster_scan_drops_no_return_slots() {
    let scan = trav_host::io::read_scan(&data("ouster/os1-64_frame0.bin")).unwrap();
    let (s, out, _) = run(&scan.points, &PreprocessConfig::new()).unwrap();
    assert_eq!(s.dropped_no_return as usize, scan.no_return_count());
    assert!(s.dropped_no_return > 0);
    let nan_rows = out.iter().filter(|f| f[0].is_nan()).count();
    assert_eq!(nan_rows as u32, s.dropped());
}

#[test]
fn all_z_equal_is_a_flat_scan() {
    let pts: Vec<Point> = ground()
        .into_iter()
        .map(|p| Point::new(p.x, p.y, -1.7))
        .collect();
    assert_eq!(
        run(&pts, &PreprocessConfig::new()).unwrap_err(),
        Error::FlatScan
    );
}

#[test]
fn neighbourhoods_of_fewer_than_three_are_counted() {
    let mut pts = ground();
    // Two isolated cells and one isolated pair, far from the patch and from each other.
    pts.push(Point::new(-5.0, 3.0, 0.5));
    pts.push(Point::new(-8.0, -3.0, 1.5));
    pts.push(Point::new(6.0, 6.0, 0.0));
    pts.push(Point::new(6.05, 6.0, 0.1));
    let (s, out, _) = run(&pts, &PreprocessConfig::new()).unwrap();
    assert_eq!(s.degenerate_cells, 4);
    for f in &out[400..] {
        assert_eq!(f[0], 1.0); // Open3D's (0, 0, 1)
    }
    // The same under the k-nearest variant with k = 2 (always fewer than 3).
    let config = PreprocessConfig {
        normals: NormalSearch::Knn { k: 2 },
        ..PreprocessConfig::new()
    };
    let (s, _, _) = run(&pts, &config).unwrap();
    assert_eq!(s.degenerate_cells, s.cells);
}

#[test]
fn more_points_than_capacity() {
    let pts = ground();
    let mut host = HostPreprocess::new(PreprocessCapacity::new(399, 1000));
    let mut out = vec![[0.0f32; 2]; pts.len()];
    let e = preprocess(
        &pts[..],
        &PreprocessConfig::new(),
        &mut host.buffers(),
        &mut out,
    );
    assert_eq!(e.unwrap_err(), Error::TooManyPoints { max: 399 });
}

#[test]
fn more_cells_than_capacity() {
    let pts = ground();
    let mut host = HostPreprocess::new(PreprocessCapacity::new(400, 399));
    let mut out = vec![[0.0f32; 2]; pts.len()];
    let e = preprocess(
        &pts[..],
        &PreprocessConfig::new(),
        &mut host.buffers(),
        &mut out,
    );
    assert_eq!(e.unwrap_err(), Error::TooManyCells { max: 399 });
    let mut host = HostPreprocess::new(PreprocessCapacity::new(400, 400));
    assert!(
        preprocess(
            &pts[..],
            &PreprocessConfig::new(),
            &mut host.buffers(),
            &mut out
        )
        .is_ok()
    );
}

#[test]
fn invalid_config() {
    let ok = PreprocessConfig::new();
    for bad in [
        PreprocessConfig {
            crop_radius: -1.0,
            ..ok
        },
        PreprocessConfig {
            cell_size: 0.0,
            ..ok
        },
        PreprocessConfig {
            cell_size: f64::NAN,
            ..ok
        },
        PreprocessConfig {
            normals: NormalSearch::Hybrid {
                radius: f64::INFINITY,
                max_nn: 40,
            },
            ..ok
        },
        PreprocessConfig {
            normals: NormalSearch::Hybrid {
                radius: 0.15,
                max_nn: 0,
            },
            ..ok
        },
        PreprocessConfig {
            normals: NormalSearch::Knn { k: 100_000 },
            ..ok
        },
    ] {
        let e = run(&ground(), &bad).unwrap_err();
        assert!(matches!(e, Error::InvalidConfig { .. }), "{bad:?}: {e:?}");
    }
}

#[test]
fn short_buffers_are_reported() {
    let pts = ground();
    let mut host = HostPreprocess::for_points(pts.len());
    let mut out = vec![[0.0f32; 2]; 10];
    let e = preprocess(
        &pts[..],
        &PreprocessConfig::new(),
        &mut host.buffers(),
        &mut out,
    );
    assert_eq!(
        e.unwrap_err(),
        Error::BufferTooSmall {
            what: "features",
            needed: 400
        }
    );
    let mut out = vec![[0.0f32; 2]; pts.len()];
    let mut b = host.buffers();
    b.table_keys = &mut [];
    let e = preprocess(&pts[..], &PreprocessConfig::new(), &mut b, &mut out);
    assert_eq!(
        e.unwrap_err(),
        Error::BufferTooSmall {
            what: "table_keys",
            needed: 800
        }
    );
}

#[test]
fn coordinates_beyond_the_packable_range() {
    // With no crop, a 1 mm cell over 10 km exceeds 2^21 cells along x.
    let mut pts = ground();
    pts.push(Point::new(10_000.0, 0.0, 0.0));
    let config = PreprocessConfig {
        crop_radius: f64::INFINITY,
        cell_size: 0.001,
        ..PreprocessConfig::new()
    };
    assert_eq!(run(&pts, &config).unwrap_err(), Error::CoordinateOutOfRange);
}

#[test]
fn same_input_twice_gives_identical_bits() {
    let scan =
        trav_host::io::read_scan(&data("semantickitti/sequences/00/velodyne/000000.bin")).unwrap();
    for config in [PreprocessConfig::new(), PreprocessConfig::paper_knn()] {
        let (s1, o1, t1) = run(&scan.points, &config).unwrap();
        let (s2, o2, t2) = run(&scan.points, &config).unwrap();
        assert_eq!(s1, s2);
        assert_eq!(t1, t2);
        assert!(
            o1.iter()
                .zip(&o2)
                .all(|(a, b)| a[0].to_bits() == b[0].to_bits() && a[1].to_bits() == b[1].to_bits())
        );
        // Re-using the same buffers gives the same bits too.
        let mut host = HostPreprocess::for_points(scan.points.len());
        let mut o3 = vec![[0.0f32; 2]; scan.points.len()];
        for _ in 0..2 {
            preprocess(&scan.points[..], &config, &mut host.buffers(), &mut o3).unwrap();
            assert!(
                o1.iter()
                    .zip(&o3)
                    .all(|(a, b)| a[0].to_bits() == b[0].to_bits()
                        && a[1].to_bits() == b[1].to_bits())
            );
        }
    }
}
