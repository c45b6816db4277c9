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
use trav_core::preprocess::{Neighbour, PreprocessBuffers, PreprocessCapacity, preprocess};

use crate::status::{ALL, RESERVED};
use crate::*;

mod features;
mod grid;
mod network;
mod status_codes;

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

/// Preprocessing buffers sized for `n` points, owned: what the core's own runs lend.
struct PreBuffers {
    trace: Vec<u32>,
    cell_pos: Vec<[f64; 3]>,
    cell_count: Vec<u32>,
    cell_nz: Vec<f32>,
    keys: Vec<u64>,
    vals: Vec<u32>,
    boc: Vec<u32>,
    bs: Vec<u32>,
    sc: Vec<u32>,
    sp: Vec<[f64; 3]>,
    nb: Vec<Neighbour>,
}

impl PreBuffers {
    fn new(n: usize) -> Self {
        let cap = PreprocessCapacity::for_points(n);
        Self {
            trace: vec![0u32; cap.trace_len()],
            cell_pos: vec![[0.0f64; 3]; cap.cell_len()],
            cell_count: vec![0u32; cap.cell_len()],
            cell_nz: vec![0.0f32; cap.cell_len()],
            keys: vec![0u64; cap.table_len()],
            vals: vec![0u32; cap.table_len()],
            boc: vec![0u32; cap.cell_len()],
            bs: vec![0u32; cap.cell_len()],
            sc: vec![0u32; cap.cell_len()],
            sp: vec![[0.0f64; 3]; cap.cell_len()],
            nb: vec![Neighbour::ZERO; cap.neighbours_len()],
        }
    }

    fn lend(&mut self) -> PreprocessBuffers<'_> {
        PreprocessBuffers {
            trace: &mut self.trace,
            cell_pos: &mut self.cell_pos,
            cell_count: &mut self.cell_count,
            cell_nz: &mut self.cell_nz,
            table_keys: &mut self.keys,
            table_vals: &mut self.vals,
            bucket_of_cell: &mut self.boc,
            bucket_start: &mut self.bs,
            sorted_cell: &mut self.sc,
            sorted_pos: &mut self.sp,
            neighbours: &mut self.nb,
        }
    }
}

/// The core's own result for `pts`, for comparison.
fn core_features(pts: &[Point], config: &trav_core::preprocess::PreprocessConfig) -> Vec<[f32; 2]> {
    let mut pre = PreBuffers::new(pts.len());
    let mut out = vec![[0.0f32; 2]; pts.len()];
    preprocess(pts, config, &mut pre.lend(), &mut out).unwrap();
    out
}

fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

// ---- shared by the trav_engine_run tests ----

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
