//! ABI semantics, tested by calling the `extern "C"` functions from Rust: every status code,
//! NULL pointers, short outputs, misaligned or small workspaces, empty and NaN scans, and
//! outputs untouched on error (filled with a sentinel, checked after).
#![allow(unsafe_code)]

extern crate std;

use core::ffi::CStr;
use core::ptr;
use std::collections::BTreeSet;
use std::vec;
use std::vec::Vec;

use trav_core::Point;
use trav_core::preprocess::{Capacity, Neighbour, PreprocessBuffers, preprocess};

use crate::status::{ALL, RESERVED};
use crate::*;

const SENTINEL: f32 = -12345.5;

/// A 12 x 12 floor at z = -1.7 (3.5 cm spacing), a 6 x 6 wall at x = 1, two no-returns, one
/// point beyond 45 m: 183 points.
fn scene() -> Vec<Point> {
    let mut pts = Vec::new();
    for i in 0..144 {
        pts.push(Point::new(
            -0.5 + (i % 12) as f32 * 0.035,
            0.2 + (i / 12) as f32 * 0.035,
            -1.7,
        ));
    }
    for k in 0..36 {
        pts.push(Point::new(
            1.0,
            0.2 + (k % 6) as f32 * 0.035,
            -1.5 + (k / 6) as f32 * 0.035,
        ));
    }
    pts.push(Point::new(0.0, 0.0, 0.0));
    pts.push(Point::new(-0.0, 0.0, 0.0));
    pts.push(Point::new(60.0, 0.0, 0.0));
    pts
}

/// KITTI records: x, y, z, intensity as little-endian f32.
fn kitti(pts: &[Point]) -> Vec<u8> {
    let mut b = Vec::with_capacity(pts.len() * 16);
    for p in pts {
        for v in [p.x, p.y, p.z, 0.5] {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    b
}

fn view(bytes: &[u8], count: usize) -> trav_points {
    trav_points {
        data: bytes.as_ptr().cast(),
        count,
        point_step: 16,
        x_offset: 0,
        y_offset: 4,
        z_offset: 8,
    }
}

fn caps(p: u32) -> trav_capacities {
    trav_capacities {
        max_points: p,
        max_cells: p,
        max_voxels: p,
    }
}

/// 16-byte aligned memory of at least `len` bytes.
struct Mem(Vec<u128>);

impl Mem {
    fn new(len: usize) -> Self {
        Self(vec![0u128; len.div_ceil(16) + 1])
    }
    fn bytes(&mut self) -> &mut [u8] {
        bytemuck::cast_slice_mut(&mut self.0)
    }
}

fn size(c: &trav_capacities) -> usize {
    // SAFETY: `c` is a valid reference.
    unsafe { trav_workspace_size(c) }
}

/// `trav_engine_init` over `mem[offset..offset + len]`.
fn init_at(
    mem: &mut Mem,
    offset: usize,
    len: usize,
    c: &trav_capacities,
    s: &trav_settings,
) -> (trav_status, *mut trav_engine) {
    let bytes = mem.bytes();
    assert!(offset + len <= bytes.len());
    let mut out: *mut trav_engine = ptr::dangling_mut();
    // SAFETY: `bytes[offset..offset + len]` is valid writable memory; the structs are valid.
    let st =
        unsafe { trav_engine_init(bytes.as_mut_ptr().add(offset).cast(), len, c, s, &mut out) };
    (st, out)
}

fn engine(c: &trav_capacities, s: &trav_settings) -> (Mem, *mut trav_engine) {
    let n = size(c);
    let mut mem = Mem::new(n);
    let (st, e) = init_at(&mut mem, 0, n, c, s);
    assert_eq!(st, trav_status::Ok);
    (mem, e)
}

/// `trav_engine_features` with sentinel-filled outputs; returns the status, the outputs and
/// whether they are untouched.
fn run(
    e: *mut trav_engine,
    pts: &trav_points,
    len: usize,
) -> (trav_status, Vec<f32>, trav_run_stats) {
    let mut out = vec![SENTINEL; len];
    let mut stats = trav_run_stats {
        points_in: 777,
        ..trav_run_stats::default()
    };
    // SAFETY: `e` came from `trav_engine_init` over live memory, `pts` describes a live
    // buffer, `out` holds `len` floats, `stats` is writable.
    let st = unsafe { trav_engine_features(e, pts, out.as_mut_ptr(), len, &mut stats) };
    if st != trav_status::Ok {
        assert!(out.iter().all(|&v| v == SENTINEL), "{st:?} wrote features");
        assert_eq!(stats.points_in, 777, "{st:?} wrote stats");
    }
    (st, out, stats)
}

/// The core's own result for `pts`, for comparison.
fn core_features(pts: &[Point], config: &trav_core::preprocess::PreprocessConfig) -> Vec<[f32; 2]> {
    let cap = Capacity::for_points(pts.len());
    let mut trace = vec![0u32; cap.trace_len()];
    let mut cell_pos = vec![[0.0f64; 3]; cap.cell_len()];
    let mut cell_count = vec![0u32; cap.cell_len()];
    let mut cell_nz = vec![0.0f32; cap.cell_len()];
    let mut keys = vec![0u64; cap.table_len()];
    let mut vals = vec![0u32; cap.table_len()];
    let mut boc = vec![0u32; cap.cell_len()];
    let mut bs = vec![0u32; cap.cell_len()];
    let mut sc = vec![0u32; cap.cell_len()];
    let mut sp = vec![[0.0f64; 3]; cap.cell_len()];
    let mut nb = vec![Neighbour::ZERO; cap.neighbours_len()];
    let mut bufs = PreprocessBuffers {
        trace: &mut trace,
        cell_pos: &mut cell_pos,
        cell_count: &mut cell_count,
        cell_nz: &mut cell_nz,
        table_keys: &mut keys,
        table_vals: &mut vals,
        bucket_of_cell: &mut boc,
        bucket_start: &mut bs,
        sorted_cell: &mut sc,
        sorted_pos: &mut sp,
        neighbours: &mut nb,
    };
    let mut out = vec![[0.0f32; 2]; pts.len()];
    preprocess(pts, config, &mut bufs, &mut out).unwrap();
    out
}

fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

#[test]
fn abi_version_matches_the_header_define() {
    let toml = include_str!("../cbindgen.toml");
    let define = std::format!("#define TRAV_ABI_VERSION 0x{:08x}u", trav_abi_version());
    assert!(toml.contains(&define), "cbindgen.toml lacks `{define}`");
    assert_eq!(trav_abi_version() >> 16, 1);
}

#[test]
fn status_strings() {
    for s in ALL {
        // SAFETY: `trav_status_str` returns a static NUL-terminated string.
        let c = unsafe { CStr::from_ptr(trav_status_str(s as i32)) };
        assert_eq!(c, s.as_cstr());
    }
    for v in [1, -13, 100, i32::MIN, i32::MAX] {
        // SAFETY: as above.
        let c = unsafe { CStr::from_ptr(trav_status_str(v)) };
        assert_eq!(c.to_str().unwrap(), "unknown trav_status code");
    }
}

#[test]
fn workspace_size_rejects_null_and_bad_capacities() {
    // SAFETY: NULL is allowed.
    assert_eq!(unsafe { trav_workspace_size(ptr::null()) }, 0);
    assert_eq!(size(&caps(0)), 0);
    assert_eq!(
        size(&trav_capacities {
            max_voxels: TRAV_MAX_CAPACITY + 1,
            ..caps(1)
        }),
        0
    );
    let n = size(&caps(1000));
    assert!(n > 0 && n % TRAV_WORKSPACE_ALIGN == 0);
    assert!(size(&caps(1001)) > n);
}

#[test]
fn init_checks_and_writes_nothing_on_error() {
    let c = caps(200);
    let s = trav_settings_default();
    let n = size(&c);
    let mut mem = Mem::new(n + 64);
    mem.bytes().fill(0xAB);
    let untouched = |m: &mut Mem| m.bytes().iter().all(|&b| b == 0xAB);

    let base = mem.bytes().as_mut_ptr();
    let mut out: *mut trav_engine = ptr::dangling_mut();
    // SAFETY: (all calls below) the pointers are NULL or valid for the given lengths.
    unsafe {
        assert_eq!(
            trav_engine_init(ptr::null_mut(), n, &c, &s, &mut out),
            trav_status::ErrNull
        );
        assert_eq!(
            trav_engine_init(base.cast(), n, ptr::null(), &s, &mut out),
            trav_status::ErrNull
        );
        assert_eq!(
            trav_engine_init(base.cast(), n, &c, ptr::null(), &mut out),
            trav_status::ErrNull
        );
        assert_eq!(
            trav_engine_init(base.cast(), n, &c, &s, ptr::null_mut()),
            trav_status::ErrNull
        );
    }
    assert_eq!(out, ptr::dangling_mut());
    for (off, len, cc, ss, want) in [
        (1, n, c, s, trav_status::ErrWorkspaceMisaligned),
        (8, n, c, s, trav_status::ErrWorkspaceMisaligned),
        (0, n - 1, c, s, trav_status::ErrWorkspaceTooSmall),
        (0, 0, c, s, trav_status::ErrWorkspaceTooSmall),
        (0, n, caps(0), s, trav_status::ErrInvalidArgument),
        (
            0,
            n,
            c,
            trav_settings {
                crop_radius: -1.0,
                ..s
            },
            trav_status::ErrInvalidArgument,
        ),
        (
            0,
            n,
            c,
            trav_settings {
                reserved: [1, 0, 0, 0],
                ..s
            },
            trav_status::ErrInvalidArgument,
        ),
    ] {
        let (st, e) = init_at(&mut mem, off, len, &cc, &ss);
        assert_eq!(st, want, "offset {off} len {len}");
        assert_eq!(e, ptr::dangling_mut(), "{want:?} wrote the handle");
        assert!(untouched(&mut mem), "{want:?} wrote the workspace");
    }
    let (st, e) = init_at(&mut mem, 16, n, &c, &s);
    assert_eq!(st, trav_status::Ok);
    assert_eq!(e.cast::<u8>(), mem.bytes()[16..].as_mut_ptr());
    // Exactly `n` bytes are used: the rest is untouched.
    assert!(mem.bytes()[16 + n..].iter().all(|&b| b == 0xAB));
}

#[test]
fn features_match_the_core_and_count_drops() {
    let pts = scene();
    let bytes = kitti(&pts);
    let (_mem, e) = engine(&caps(300), &trav_settings_default());
    let (st, out, stats) = run(e, &view(&bytes, pts.len()), 2 * pts.len() + 3);
    assert_eq!(st, trav_status::Ok);
    let want = core_features(&pts, &trav_settings::DEFAULT.to_config().unwrap());
    assert!(same_bits(&out[..2 * pts.len()], want.as_flattened()));
    assert!(
        out[2 * pts.len()..].iter().all(|&v| v == SENTINEL),
        "wrote past 2 * count"
    );
    assert_eq!(stats.points_in, 183);
    assert_eq!(stats.points_used, 180);
    assert_eq!(stats.dropped_no_return, 2);
    assert_eq!(stats.dropped_outside_crop, 1);
    assert_eq!(stats.dropped_non_finite, 0);
    assert_eq!(stats.cells, 180);
    assert!(stats.voxels[0] > 0 && stats.voxels[0] <= 180);
    assert_eq!(stats.voxels[1..], [0; 4]);
    assert_eq!(
        (stats.points_traversable, stats.threshold, stats.reserved),
        (0, 0.0, [0; 4])
    );
    // Floor points face up, the wall sideways.
    assert!(out[0] > 0.99 && out[2 * 150] < 0.01);

    // The same engine again gives the same bits; so does a NULL stats pointer.
    let mut again = vec![0.0f32; 2 * pts.len()];
    // SAFETY: as in `run`; NULL stats is allowed.
    let st = unsafe {
        trav_engine_features(
            e,
            &view(&bytes, pts.len()),
            again.as_mut_ptr(),
            again.len(),
            ptr::null_mut(),
        )
    };
    assert_eq!(st, trav_status::Ok);
    assert!(same_bits(&again, &out[..2 * pts.len()]));
}

#[test]
fn strided_layouts_are_read_in_place() {
    // 20-byte records, z first, then a pad, x, y and one more field.
    let pts = scene();
    let mut bytes = Vec::new();
    for p in &pts {
        for v in [p.z, 9.0, p.x, p.y, 1.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    let layout = trav_points {
        data: bytes[..].as_ptr().cast(),
        count: pts.len(),
        point_step: 20,
        x_offset: 8,
        y_offset: 12,
        z_offset: 0,
    };
    let (_mem, e) = engine(&caps(300), &trav_settings_default());
    let (st, out, _) = run(e, &layout, 2 * pts.len());
    assert_eq!(st, trav_status::Ok);
    let k = kitti(&pts);
    let (st, out_kitti, _) = run(e, &view(&k, pts.len()), 2 * pts.len());
    assert_eq!(st, trav_status::Ok);
    assert!(same_bits(&out, &out_kitti));
    // Unaligned data: start the KITTI records at an odd address.
    let mut odd = vec![0u8; 1];
    odd.extend_from_slice(&k);
    let (st, out_odd, _) = run(e, &view(&odd[1..], pts.len()), 2 * pts.len());
    assert_eq!(st, trav_status::Ok);
    assert!(same_bits(&out_odd, &out_kitti));
}

#[test]
fn nan_points_are_skipped_and_counted_or_rejected() {
    let mut pts = scene();
    pts[5] = Point::new(f32::NAN, 0.0, 0.0);
    pts[9] = Point::new(0.0, f32::INFINITY, 0.0);
    let bytes = kitti(&pts);
    let (_mem, e) = engine(&caps(300), &trav_settings_default());
    let (st, out, stats) = run(e, &view(&bytes, pts.len()), 2 * pts.len());
    assert_eq!(st, trav_status::Ok);
    assert_eq!(stats.dropped_non_finite, 2);
    assert_eq!(stats.points_used, 178);
    assert!(out[10].is_nan() && out[11].is_nan() && out[18].is_nan());

    let reject = trav_settings {
        non_finite_policy: TRAV_NON_FINITE_REJECT,
        ..trav_settings::DEFAULT
    };
    let (_mem, e) = engine(&caps(300), &reject);
    let (st, _, _) = run(e, &view(&bytes, pts.len()), 2 * pts.len());
    assert_eq!(st, trav_status::ErrNonFinite);
}

/// Runs every failing scenario, checks outputs are untouched, and returns the codes seen.
fn error_scenarios() -> BTreeSet<i32> {
    let mut seen = BTreeSet::new();
    let pts = scene();
    let bytes = kitti(&pts);
    let n = pts.len();
    let (_mem, e) = engine(&caps(300), &trav_settings_default());
    let mut expect = |st: trav_status, want: trav_status, what: &str| {
        assert_eq!(st, want, "{what}");
        seen.insert(st as i32);
    };

    // NULL pointers.
    let mut out = vec![SENTINEL; 2 * n];
    let mut stats = trav_run_stats {
        points_in: 777,
        ..trav_run_stats::default()
    };
    let v = view(&bytes, n);
    // SAFETY: (these three calls) NULLs are allowed; the rest is valid.
    unsafe {
        expect(
            trav_engine_features(ptr::null_mut(), &v, out.as_mut_ptr(), out.len(), &mut stats),
            trav_status::ErrNull,
            "NULL engine",
        );
        expect(
            trav_engine_features(e, ptr::null(), out.as_mut_ptr(), out.len(), &mut stats),
            trav_status::ErrNull,
            "NULL points",
        );
        expect(
            trav_engine_features(e, &v, ptr::null_mut(), out.len(), &mut stats),
            trav_status::ErrNull,
            "NULL features_out",
        );
    }
    assert!(out.iter().all(|&x| x == SENTINEL) && stats.points_in == 777);
    expect(
        run(
            e,
            &trav_points {
                data: ptr::null(),
                ..v
            },
            2 * n,
        )
        .0,
        trav_status::ErrNull,
        "NULL data",
    );

    // The handle.
    let mut zeros = Mem::new(4096);
    let fake = zeros.bytes().as_mut_ptr().cast::<trav_engine>();
    expect(
        run(fake, &v, 2 * n).0,
        trav_status::ErrInvalidArgument,
        "not an engine",
    );

    // The points and the output.
    expect(
        run(e, &trav_points { count: 0, ..v }, 2 * n).0,
        trav_status::ErrEmptyScan,
        "empty",
    );
    expect(
        run(e, &trav_points { z_offset: 13, ..v }, 2 * n).0,
        trav_status::ErrInvalidArgument,
        "layout",
    );
    expect(
        run(e, &trav_points { point_step: 0, ..v }, 2 * n).0,
        trav_status::ErrInvalidArgument,
        "step 0",
    );
    expect(
        run(e, &v, 2 * n - 1).0,
        trav_status::ErrBufferTooSmall,
        "short output",
    );
    expect(run(e, &v, 0).0, trav_status::ErrBufferTooSmall, "no output");
    let mut misaligned = vec![SENTINEL; 2 * n + 1];
    // SAFETY: one byte into a float buffer of 2n + 1 floats: 2n floats' worth of bytes remain.
    let st = unsafe {
        trav_engine_features(
            e,
            &v,
            misaligned.as_mut_ptr().cast::<u8>().add(1).cast(),
            2 * n,
            ptr::null_mut(),
        )
    };
    expect(st, trav_status::ErrInvalidArgument, "misaligned output");
    assert!(misaligned.iter().all(|&x| x == SENTINEL));

    // Capacities.
    let (_m, small) = engine(&caps(100), &trav_settings_default());
    expect(run(small, &v, 2 * n).0, trav_status::ErrCapacity, "points");
    let (_m, few_cells) = engine(
        &trav_capacities {
            max_cells: 50,
            ..caps(300)
        },
        &trav_settings_default(),
    );
    expect(
        run(few_cells, &v, 2 * n).0,
        trav_status::ErrCapacity,
        "cells",
    );
    let (_m, few_vox) = engine(
        &trav_capacities {
            max_voxels: 3,
            ..caps(300)
        },
        &trav_settings_default(),
    );
    expect(
        run(few_vox, &v, 2 * n).0,
        trav_status::ErrCapacity,
        "voxels",
    );

    // What the scan yields.
    let far = kitti(&[Point::new(50.0, 0.0, 1.0), Point::new(0.0, 0.0, 0.0)]);
    expect(
        run(e, &view(&far, 2), 4).0,
        trav_status::ErrNothingInCrop,
        "nothing in crop",
    );
    let flat = kitti(&[Point::new(1.0, 0.0, 2.0), Point::new(0.0, 1.0, 2.0)]);
    expect(
        run(e, &view(&flat, 2), 4).0,
        trav_status::ErrFlatScan,
        "flat",
    );
    let mut nan = pts.clone();
    nan[3].z = f32::NAN;
    let nan = kitti(&nan);
    let reject = trav_settings {
        non_finite_policy: TRAV_NON_FINITE_REJECT,
        ..trav_settings::DEFAULT
    };
    let (_m, strict) = engine(&caps(300), &reject);
    expect(
        run(strict, &view(&nan, n), 2 * n).0,
        trav_status::ErrNonFinite,
        "NaN, reject",
    );
    let huge = kitti(&[Point::new(1.0e6, 0.0, 1.0), Point::new(0.0, 1.0, 0.0)]);
    let no_crop = trav_settings {
        crop_radius: f64::INFINITY,
        ..trav_settings::DEFAULT
    };
    let (_m, open) = engine(&caps(300), &no_crop);
    expect(
        run(open, &view(&huge, 2), 4).0,
        trav_status::ErrInvalidArgument,
        "coordinate range",
    );

    // Init-time codes.
    let c = caps(10);
    let sz = size(&c);
    let mut mem = Mem::new(sz + 16);
    expect(
        init_at(&mut mem, 4, sz, &c, &trav_settings::DEFAULT).0,
        trav_status::ErrWorkspaceMisaligned,
        "misaligned",
    );
    expect(
        init_at(&mut mem, 0, sz - 16, &c, &trav_settings::DEFAULT).0,
        trav_status::ErrWorkspaceTooSmall,
        "small",
    );

    // The internal error is unreachable through the ABI; the carving reports it.
    let mut short = Mem::new(64);
    let st =
        crate::workspace::carve(&mut short.bytes()[..64], &crate::workspace::Lens::new(&c)).err();
    expect(
        st.unwrap_or(trav_status::Ok),
        trav_status::ErrInternal,
        "internal",
    );
    seen
}

#[test]
fn every_status_code_is_reached() {
    let mut seen = error_scenarios();
    seen.insert(trav_status::Ok as i32);
    let want: BTreeSet<i32> = ALL
        .iter()
        .filter(|s| !RESERVED.contains(s))
        .map(|&s| s as i32)
        .collect();
    assert_eq!(seen, want);
}

#[test]
fn the_workspace_can_be_moved() {
    let pts = scene();
    let bytes = kitti(&pts);
    let c = caps(300);
    let (mut mem, e) = engine(&c, &trav_settings_default());
    let (_, first, _) = run(e, &view(&bytes, pts.len()), 2 * pts.len());
    let mut copy = Mem::new(size(&c));
    let n = size(&c);
    copy.bytes()[..n].copy_from_slice(&mem.bytes()[..n]);
    let moved = copy.bytes().as_mut_ptr().cast::<trav_engine>();
    let (st, second, _) = run(moved, &view(&bytes, pts.len()), 2 * pts.len());
    assert_eq!(st, trav_status::Ok);
    assert!(same_bits(&first, &second));
}

#[test]
fn a_real_kitti_scan_matches_the_core() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/semantickitti/sequences/00/velodyne/000000.bin"
    );
    let bytes = std::fs::read(path).unwrap();
    let n = bytes.len() / 16;
    assert!(n > 100_000);
    let pts: Vec<Point> = bytes
        .chunks_exact(16)
        .map(|r| {
            let f = |k: usize| f32::from_le_bytes([r[k], r[k + 1], r[k + 2], r[k + 3]]);
            Point::new(f(0), f(4), f(8))
        })
        .collect();
    let c = caps(n as u32);
    let (_mem, e) = engine(&c, &trav_settings_default());
    let (st, out, stats) = run(e, &view(&bytes, n), 2 * n);
    assert_eq!(st, trav_status::Ok);
    let want = core_features(&pts, &trav_settings::DEFAULT.to_config().unwrap());
    assert!(same_bits(&out, want.as_flattened()));
    assert_eq!(stats.points_in as usize, n);
    assert_eq!(
        stats.points_used
            + stats.dropped_non_finite
            + stats.dropped_no_return
            + stats.dropped_outside_crop,
        stats.points_in
    );
    assert!(
        stats.cells > 50_000 && stats.voxels[0] > 10_000,
        "{stats:?}"
    );
}
