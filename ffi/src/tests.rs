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
        flags: 0,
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
    assert_eq!(trav_abi_version() >> 16, 2);
}

#[test]
fn status_strings() {
    for s in ALL {
        // SAFETY: `trav_status_str` returns a static NUL-terminated string.
        let c = unsafe { CStr::from_ptr(trav_status_str(s as i32)) };
        assert_eq!(c, s.as_cstr());
    }
    for v in [1, -15, 100, i32::MIN, i32::MAX] {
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
    assert!(n > 0 && n.is_multiple_of(TRAV_WORKSPACE_ALIGN));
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
                reserved: [1, 0, 0],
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
        (
            stats.points_traversable,
            stats.threshold,
            stats.isa,
            stats.reserved
        ),
        (0, 0.0, 0, [0; 3])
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

    // A features-only engine has no network to run; an unknown flag bit is refused.
    let fo = trav_capacities {
        flags: TRAV_CAPACITY_FEATURES_ONLY,
        ..caps(300)
    };
    let (_m_fo, e_fo) = engine(&fo, &trav_settings_default());
    expect(
        net_run(e_fo, &view(&bytes, n), Some(n), Some(n)).0,
        trav_status::ErrNoNetwork,
        "run on a features-only engine",
    );
    let unknown = trav_capacities {
        flags: 2,
        ..caps(300)
    };
    assert_eq!(size(&unknown), 0);
    let mut m_u = Mem::new(size(&caps(300)));
    expect(
        init_at(
            &mut m_u,
            0,
            size(&caps(300)),
            &unknown,
            &trav_settings_default(),
        )
        .0,
        trav_status::ErrInvalidArgument,
        "unknown capacity flag",
    );
    // Instruction sets: an unknown code is an invalid argument; a path this CPU lacks is
    // ERR_UNSUPPORTED_ISA at init (on a CPU with every path that code cannot be reached:
    // counted as seen, and said so).
    let bad_isa = trav_settings {
        isa: TRAV_ISA_AVX512_VNNI + 1,
        ..trav_settings_default()
    };
    expect(
        init_at(
            &mut Mem::new(size(&caps(300))),
            0,
            size(&caps(300)),
            &caps(300),
            &bad_isa,
        )
        .0,
        trav_status::ErrInvalidArgument,
        "unknown isa",
    );
    let mut lacking = false;
    for (isa, k) in trav_core::kernels::Kernels::each() {
        let s = trav_settings {
            isa: crate::types::isa_code(isa),
            ..trav_settings_default()
        };
        let st = init_at(
            &mut Mem::new(size(&caps(300))),
            0,
            size(&caps(300)),
            &caps(300),
            &s,
        )
        .0;
        if k.is_some() {
            assert_eq!(st, trav_status::Ok, "{isa}");
        } else {
            lacking = true;
            expect(st, trav_status::ErrUnsupportedIsa, "unsupported isa");
        }
    }
    if !lacking {
        std::eprintln!("ERR_UNSUPPORTED_ISA not reachable here: this CPU has every path");
        seen.insert(trav_status::ErrUnsupportedIsa as i32);
    }
    seen
}

#[test]
fn a_features_only_engine_is_smaller_and_gives_the_same_features() {
    let pts = scene();
    let bytes = kitti(&pts);
    let n = pts.len();
    let full = caps(300);
    let fo = trav_capacities {
        flags: TRAV_CAPACITY_FEATURES_ONLY,
        ..full
    };
    let (full_bytes, fo_bytes) = (size(&full), size(&fo));
    let net = trav_core::workspace::workspace_bytes(
        &trav_core::weights::CONFIG,
        &trav_core::workspace::Capacity::new(300, 300),
    );
    assert!(fo_bytes > 0 && fo_bytes % TRAV_WORKSPACE_ALIGN == 0);
    assert!(
        fo_bytes + net <= full_bytes,
        "features-only {fo_bytes} + network {net} > full {full_bytes}"
    );
    let (_m1, e1) = engine(&full, &trav_settings_default());
    let (_m2, e2) = engine(&fo, &trav_settings_default());
    let (s1, f1, st1) = run(e1, &view(&bytes, n), 2 * n);
    let (s2, f2, st2) = run(e2, &view(&bytes, n), 2 * n);
    assert_eq!((s1, s2), (trav_status::Ok, trav_status::Ok));
    assert!(same_bits(&f1, &f2));
    assert_eq!(st1, st2);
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

// ---- trav_engine_run and trav_model_info_get ----

const BYTE_SENTINEL: u8 = 0xAB;

/// A small real crop of SemanticKITTI 00/000000: the points with x in [4, 6) and |y| < 1.5.
fn kitti_crop() -> Vec<Point> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/semantickitti/sequences/00/velodyne/000000.bin"
    );
    let bytes = std::fs::read(path).unwrap();
    bytes
        .chunks_exact(16)
        .map(|r| {
            let f = |k: usize| f32::from_le_bytes([r[k], r[k + 1], r[k + 2], r[k + 3]]);
            Point::new(f(0), f(4), f(8))
        })
        .filter(|p| (4.0..6.0).contains(&p.x) && p.y.abs() < 1.5)
        .collect()
}

/// What [`net_run`] returns: the status, both outputs and the statistics.
type NetRun = (trav_status, Vec<u8>, Vec<u8>, trav_run_stats);

/// `trav_engine_run` with sentinel-filled outputs (`None`: pass NULL); asserts they are
/// untouched on error.
fn net_run(
    e: *mut trav_engine,
    pts: *const trav_points,
    prob_len: Option<usize>,
    label_len: Option<usize>,
) -> NetRun {
    let mut probs = vec![BYTE_SENTINEL; prob_len.unwrap_or(0)];
    let mut labels = vec![BYTE_SENTINEL; label_len.unwrap_or(0)];
    let pp = if prob_len.is_some() {
        probs.as_mut_ptr()
    } else {
        ptr::null_mut()
    };
    let lp = if label_len.is_some() {
        labels.as_mut_ptr()
    } else {
        ptr::null_mut()
    };
    let mut stats = trav_run_stats {
        points_in: 777,
        ..trav_run_stats::default()
    };
    // SAFETY: `e` is NULL or came from `trav_engine_init` over live memory, `pts` is NULL or
    // describes a live buffer, the outputs are NULL or hold the lengths passed.
    let st = unsafe { trav_engine_run(e, pts, pp, probs.len(), lp, labels.len(), &mut stats) };
    if st != trav_status::Ok {
        assert!(
            probs.iter().all(|&v| v == BYTE_SENTINEL),
            "{st:?} wrote probs"
        );
        assert!(
            labels.iter().all(|&v| v == BYTE_SENTINEL),
            "{st:?} wrote labels"
        );
        assert_eq!(stats.points_in, 777, "{st:?} wrote stats");
    }
    (st, probs, labels, stats)
}

/// The core engine's own result for `pts` (buffers sized exactly for them).
fn core_run(pts: &[Point], threshold_u8: u8) -> (Vec<u8>, Vec<u8>, trav_core::engine::RunStats) {
    use trav_core::voxel::{Slot, VoxelCoord};
    use trav_core::workspace::{Capacity as NetCap, Workspace, lengths};
    let cfg = trav_core::weights::CONFIG;
    let np = pts.len() as u32;
    let cap = NetCap::new(np, np);
    let l = lengths(&cfg, &cap);
    let mut slots = vec![Slot::EMPTY; l.slots];
    let mut coords = vec![VoxelCoord::new(0, 0, 0); l.coords];
    let mut index = vec![0u32; l.index];
    let mut act = vec![0i8; l.act];
    let mut wide = vec![0i32; l.wide];
    let mut feats = vec![[0.0f32; 2]; l.feats];
    let mut vprobs = vec![0u8; l.probs];
    let mut ws = Workspace::new(
        &cfg,
        cap,
        &mut slots,
        &mut coords,
        &mut index,
        &mut act,
        &mut wide,
        &mut feats,
        &mut vprobs,
    )
    .unwrap();
    let pc = Capacity::for_points(pts.len());
    let mut trace = vec![0u32; pc.trace_len()];
    let mut cell_pos = vec![[0.0f64; 3]; pc.cell_len()];
    let mut cell_count = vec![0u32; pc.cell_len()];
    let mut cell_nz = vec![0.0f32; pc.cell_len()];
    let mut keys = vec![0u64; pc.table_len()];
    let mut vals = vec![0u32; pc.table_len()];
    let mut boc = vec![0u32; pc.cell_len()];
    let mut bs = vec![0u32; pc.cell_len()];
    let mut sc = vec![0u32; pc.cell_len()];
    let mut sp = vec![[0.0f64; 3]; pc.cell_len()];
    let mut nb = vec![Neighbour::ZERO; pc.neighbours_len()];
    let mut pre = PreprocessBuffers {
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
    let model = trav_core::model::QuantizedModel {
        threshold_u8,
        ..trav_core::weights::MODEL
    };
    let eng = trav_core::engine::Engine::new(&model).unwrap();
    let mut probs = vec![0u8; pts.len()];
    let mut labels = vec![0u8; pts.len()];
    let st = eng
        .run(
            pts,
            &trav_settings::DEFAULT.to_config().unwrap(),
            &mut pre,
            trav_core::weights::VOXEL_SIZE,
            &mut ws,
            &mut probs,
            &mut labels,
        )
        .unwrap();
    (probs, labels, st)
}

#[test]
fn engine_run_on_a_real_crop_matches_the_core() {
    let pts = kitti_crop();
    let n = pts.len();
    assert!((300..20_000).contains(&n), "crop of {n} points");
    let bytes = kitti(&pts);
    let (_mem, e) = engine(&caps(n as u32), &trav_settings_default());
    let (st, probs, labels, stats) = net_run(e, &view(&bytes, n), Some(n), Some(n));
    assert_eq!(st, trav_status::Ok);
    let thr = trav_core::weights::MODEL.threshold_u8;
    let (want_p, want_l, want_st) = core_run(&pts, thr);
    assert_eq!(probs, want_p);
    assert_eq!(labels, want_l);
    assert_eq!(stats.points_traversable, want_st.traversable);
    assert_eq!(stats.voxels[0], want_st.voxels.voxels);
    assert_eq!(stats.points_used, want_st.preprocess.kept);
    assert_eq!(stats.points_in as usize, n);
    assert!(
        stats.voxels.windows(2).all(|w| w[0] >= w[1]) && stats.voxels[4] > 0,
        "{stats:?}"
    );
    assert_eq!(stats.threshold, f32::from(thr) / 255.0);
    let trav = labels.iter().filter(|&&l| l == 1).count();
    assert_eq!(trav as u32, stats.points_traversable);
    for (&p, &l) in probs.iter().zip(&labels) {
        match l {
            trav_core::engine::LABEL_DROPPED => assert_eq!(p, 0),
            1 => assert!(p >= thr),
            0 => assert!(p < thr),
            _ => panic!("label {l}"),
        }
    }

    // Either output alone gives the same bytes.
    let (st, p_only, _, _) = net_run(e, &view(&bytes, n), Some(n), None);
    assert_eq!(st, trav_status::Ok);
    assert_eq!(p_only, probs);
    let (st, _, l_only, s2) = net_run(e, &view(&bytes, n), None, Some(n + 5));
    assert_eq!(st, trav_status::Ok);
    assert_eq!(&l_only[..n], &labels[..]);
    assert!(l_only[n..].iter().all(|&v| v == BYTE_SENTINEL));
    assert_eq!(s2, stats);

    // The threshold override applies, converted with prob_threshold_u8.
    let s = trav_settings {
        threshold_override: 0.2,
        ..trav_settings::DEFAULT
    };
    let (_m2, e2) = engine(&caps(n as u32), &s);
    let (st, p2, l2, st2) = net_run(e2, &view(&bytes, n), Some(n), Some(n));
    assert_eq!(st, trav_status::Ok);
    assert_eq!(p2, probs);
    let t2 = trav_core::kernels::prob_threshold_u8(f64::from(0.2f32));
    assert_eq!(st2.threshold, f32::from(t2) / 255.0);
    let (_, want_l2, _) = core_run(&pts, t2);
    assert_eq!(l2, want_l2);
}

/// `trav_settings.isa`: every path this CPU has gives the same bits, and the statistics
/// name the path that ran.
#[test]
fn engine_run_gives_the_same_bits_on_every_isa() {
    let pts = kitti_crop();
    let n = pts.len();
    let bytes = kitti(&pts);
    let (_m0, e0) = engine(&caps(n as u32), &trav_settings_default());
    let (st, want_p, want_l, auto) = net_run(e0, &view(&bytes, n), Some(n), Some(n));
    assert_eq!(st, trav_status::Ok);
    let best = trav_core::kernels::Kernels::detect().isa();
    assert_eq!(auto.isa, crate::types::isa_code(best));
    for (isa, k) in trav_core::kernels::Kernels::each() {
        if k.is_none() {
            std::eprintln!("SKIPPED: the {isa} kernels (this CPU does not support them)");
            continue;
        }
        let s = trav_settings {
            isa: crate::types::isa_code(isa),
            ..trav_settings_default()
        };
        let (_m, e) = engine(&caps(n as u32), &s);
        let (st, p, l, stats) = net_run(e, &view(&bytes, n), Some(n), Some(n));
        assert_eq!(st, trav_status::Ok, "{isa}");
        assert_eq!(stats.isa, crate::types::isa_code(isa));
        assert!(p == want_p && l == want_l, "{isa} differs from auto");
    }
}

#[test]
fn engine_run_errors_leave_outputs_untouched() {
    let pts = scene();
    let bytes = kitti(&pts);
    let n = pts.len();
    let v = view(&bytes, n);
    let (_mem, e) = engine(&caps(300), &trav_settings_default());
    let null_e: *mut trav_engine = ptr::null_mut();
    let null_p: *const trav_points = ptr::null();
    let cases: [(&str, trav_status, NetRun); 9] = [
        (
            "NULL engine",
            trav_status::ErrNull,
            net_run(null_e, &v, Some(n), Some(n)),
        ),
        (
            "NULL points",
            trav_status::ErrNull,
            net_run(e, null_p, Some(n), Some(n)),
        ),
        (
            "both outputs NULL",
            trav_status::ErrNull,
            net_run(e, &v, None, None),
        ),
        (
            "short probs",
            trav_status::ErrBufferTooSmall,
            net_run(e, &v, Some(n - 1), Some(n)),
        ),
        (
            "short labels",
            trav_status::ErrBufferTooSmall,
            net_run(e, &v, Some(n), Some(n - 1)),
        ),
        (
            "short labels, no probs",
            trav_status::ErrBufferTooSmall,
            net_run(e, &v, None, Some(0)),
        ),
        (
            "empty scan",
            trav_status::ErrEmptyScan,
            net_run(e, &view(&bytes, 0), Some(n), Some(n)),
        ),
        (
            "NULL data",
            trav_status::ErrNull,
            net_run(
                e,
                &trav_points {
                    data: ptr::null(),
                    ..v
                },
                Some(n),
                Some(n),
            ),
        ),
        (
            "bad layout",
            trav_status::ErrInvalidArgument,
            net_run(e, &trav_points { z_offset: 13, ..v }, Some(n), Some(n)),
        ),
    ];
    for (what, want, got) in cases {
        assert_eq!(got.0, want, "{what}");
    }

    // A workspace too small for the scan: more points than max_points, too few voxels for a
    // level (the network's levels come from the same arena).
    let (_m1, small) = engine(&caps(100), &trav_settings_default());
    assert_eq!(
        net_run(small, &v, Some(n), Some(n)).0,
        trav_status::ErrCapacity
    );
    let few_voxels = trav_capacities {
        max_points: 300,
        max_cells: 300,
        max_voxels: 3,
        flags: 0,
    };
    let (_m2, tiny) = engine(&few_voxels, &trav_settings_default());
    assert_eq!(
        net_run(tiny, &v, Some(n), Some(n)).0,
        trav_status::ErrCapacity
    );
    // A workspace shorter than trav_workspace_size is refused at init (nothing to run).
    let c = caps(300);
    let sz = size(&c);
    let mut mem = Mem::new(sz);
    assert_eq!(
        init_at(&mut mem, 0, sz - 16, &c, &trav_settings::DEFAULT).0,
        trav_status::ErrWorkspaceTooSmall
    );
    // A voxel size other than the model's.
    let s = trav_settings {
        voxel_size: 0.1,
        ..trav_settings::DEFAULT
    };
    let (_m3, e3) = engine(&c, &s);
    assert_eq!(
        net_run(e3, &v, Some(n), Some(n)).0,
        trav_status::ErrInvalidArgument
    );
    // A handle that is not an engine.
    let mut junk = Mem::new(sz);
    let je = junk.bytes().as_mut_ptr().cast::<trav_engine>();
    assert_eq!(
        net_run(je, &v, Some(n), Some(n)).0,
        trav_status::ErrInvalidArgument
    );
    // Nothing in the crop.
    let far = kitti(&[Point::new(80.0, 0.0, 0.0), Point::new(90.0, 1.0, 2.0)]);
    assert_eq!(
        net_run(e, &view(&far, 2), Some(2), Some(2)).0,
        trav_status::ErrNothingInCrop
    );
}

#[test]
fn model_info_describes_the_compiled_in_model() {
    // SAFETY: NULL is allowed.
    let st = unsafe { trav_model_info_get(ptr::null_mut()) };
    assert_eq!(st, trav_status::ErrNull);
    let mut info = core::mem::MaybeUninit::<trav_model_info>::uninit();
    // SAFETY: `info` is writable.
    let st = unsafe { trav_model_info_get(info.as_mut_ptr()) };
    assert_eq!(st, trav_status::Ok);
    // SAFETY: written on success.
    let info = unsafe { info.assume_init() };
    // SAFETY: static NUL-terminated strings.
    let (name, arch) = unsafe { (CStr::from_ptr(info.name), CStr::from_ptr(info.architecture)) };
    let path = std::path::Path::new(trav_core::weights::MODEL_PATH);
    assert_eq!(
        name.to_str().unwrap(),
        path.file_stem().unwrap().to_str().unwrap()
    );
    let cfg = trav_core::weights::CONFIG;
    let want = if cfg == trav_core::model::MinkUNetConfig::MINKUNET34C {
        "MinkUNet34C"
    } else {
        cfg.family_name().unwrap_or("MinkUNet (custom)")
    };
    assert_eq!(arch.to_str().unwrap(), want);
    assert_eq!(info.voxel_size, trav_core::weights::VOXEL_SIZE);
    assert_eq!(info.threshold, trav_core::weights::THRESHOLD);
    assert_eq!(
        info.threshold_u8,
        u32::from(trav_core::weights::MODEL.threshold_u8)
    );
    assert_eq!(info.weight_bytes as usize, trav_core::weights::WEIGHT_BYTES);
    let all: Vec<u8> = trav_core::weights::MODEL
        .convs
        .iter()
        .flat_map(|c| c.packed.iter().copied())
        .collect();
    assert_eq!(all.len(), trav_core::weights::WEIGHT_BYTES);
    let fnv = all.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    });
    assert_eq!(info.weights_fnv1a64, fnv);
    assert_eq!(info.reserved, [0; 3]);
    let best = trav_core::kernels::Kernels::detect().isa();
    assert_eq!(info.isa, crate::types::isa_code(best));
}

/// `trav_occupancy_grid` with a sentinel-filled grid; asserts it is untouched on error.
fn grid_call(
    pts: *const trav_points,
    probs: &[u8],
    labels: &[u8],
    s: *const trav_grid_settings,
    len: usize,
) -> (trav_status, Vec<i8>, trav_grid_stats) {
    let mut grid = vec![77i8; len];
    let mut st = trav_grid_stats {
        used: 777,
        ..trav_grid_stats::default()
    };
    let gp = if len == 0 {
        ptr::null_mut()
    } else {
        grid.as_mut_ptr()
    };
    // SAFETY: `pts` and `s` are NULL or valid; `probs` / `labels` hold `count` bytes (the
    // callers pass the run's outputs); `grid` holds `len` bytes; `st` is writable.
    let r =
        unsafe { trav_occupancy_grid(pts, probs.as_ptr(), labels.as_ptr(), s, gp, len, &mut st) };
    if r != trav_status::Ok {
        assert!(grid.iter().all(|&v| v == 77), "{r:?} wrote the grid");
        assert_eq!(st.used, 777, "{r:?} wrote stats");
    }
    (r, grid, st)
}

#[test]
fn occupancy_grid_from_a_run_matches_the_core() {
    let pts = kitti_crop();
    let bytes = kitti(&pts);
    let n = pts.len();
    let v = view(&bytes, n);
    let (_mem, e) = engine(&caps(n as u32), &trav_settings_default());
    let (st, probs, labels, _) = net_run(e, &v, Some(n), Some(n));
    assert_eq!(st, trav_status::Ok);
    let s = trav_grid_settings {
        resolution: 0.5,
        width: 64,
        height: 48,
        origin_x: -16.0,
        origin_y: -12.0,
        ..trav_grid_settings_default()
    };
    let cells = 64 * 48;
    let (r, grid, gs) = grid_call(&v, &probs, &labels, &s, cells + 5);
    assert_eq!(r, trav_status::Ok);
    let c = trav_core::grid::GridConfig {
        resolution: 0.5,
        width: 64,
        height: 48,
        origin_x: -16.0,
        origin_y: -12.0,
        max_z: f32::INFINITY,
    };
    let mut want = vec![0i8; cells];
    let ws = trav_core::grid::occupancy(&pts[..], &probs, &labels, &c, &mut want).unwrap();
    assert_eq!(&grid[..cells], &want[..]);
    assert!(
        grid[cells..].iter().all(|&g| g == 77),
        "wrote past width * height"
    );
    assert_eq!(
        (gs.used, gs.dropped, gs.outside, gs.known_cells),
        (ws.used, ws.dropped, ws.outside, ws.known_cells)
    );
    assert_eq!((gs.used + gs.dropped + gs.above + gs.outside) as usize, n);
    // The crop is a 2 m x 3 m patch of road ahead: a handful of known, mostly free cells.
    assert!(gs.known_cells >= 6, "{gs:?}");
    assert!(
        grid[..cells].iter().any(|&g| (0..=20).contains(&g)),
        "no free cell"
    );

    // Errors: NULLs, short grid, bad settings; the grid and stats stay untouched.
    let null_p: *const trav_points = ptr::null();
    assert_eq!(
        grid_call(null_p, &probs, &labels, &s, cells).0,
        trav_status::ErrNull
    );
    assert_eq!(
        grid_call(&v, &probs, &labels, ptr::null(), cells).0,
        trav_status::ErrNull
    );
    assert_eq!(
        grid_call(&v, &probs, &labels, &s, 0).0,
        trav_status::ErrNull
    );
    assert_eq!(
        grid_call(&v, &probs, &labels, &s, cells - 1).0,
        trav_status::ErrBufferTooSmall
    );
    for bad in [
        trav_grid_settings {
            resolution: 0.0,
            ..s
        },
        trav_grid_settings { width: 5000, ..s },
        trav_grid_settings {
            origin_y: f32::NAN,
            ..s
        },
        trav_grid_settings {
            reserved: [1, 0, 0, 0],
            ..s
        },
    ] {
        assert_eq!(
            grid_call(&v, &probs, &labels, &bad, cells).0,
            trav_status::ErrInvalidArgument
        );
    }
    assert_eq!(
        grid_call(&view(&bytes, 0), &probs, &labels, &s, cells).0,
        trav_status::ErrEmptyScan
    );
}
