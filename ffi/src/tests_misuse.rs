//! Every misuse of the C ABI gets a named status and writes nothing: NULL, misaligned or
//! short workspaces, a workspace moved to a misaligned address or reused by a second init, point layouts that do
//! not fit their step or overflow `size_t`, outputs overlapping the input, the workspace or
//! each other.
//!
//! SAFETY of every `unsafe` call here: the pointers come from live `Vec`s or references,
//! with the lengths passed (or are deliberately NULL, misaligned or overlapping, which the
//! functions check before touching them); no call reads or writes past what it is given.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
#![allow(unsafe_code, clippy::undocumented_unsafe_blocks)]

extern crate std;

use std::vec;
use std::vec::Vec;

use crate::tests_robot::view;
use crate::*;

const SENTINEL: u8 = 0x5C;

/// A small synthetic scan: a 12 x 12 floor patch and a wall, KITTI layout.
fn scan_bytes() -> Vec<u8> {
    let mut b = Vec::new();
    let mut push = |x: f32, y: f32, z: f32| {
        for v in [x, y, z, 0.5] {
            b.extend_from_slice(&v.to_le_bytes());
        }
    };
    for i in 0..144 {
        push(
            -0.5 + (i % 12) as f32 * 0.035,
            0.2 + (i / 12) as f32 * 0.035,
            -1.7,
        );
    }
    for k in 0..36 {
        push(
            1.0,
            0.2 + (k % 6) as f32 * 0.035,
            -1.5 + (k / 6) as f32 * 0.035,
        );
    }
    b
}

fn caps() -> trav_capacities {
    trav_capacities {
        max_points: 200,
        max_cells: 200,
        max_voxels: 200,
        flags: 0,
    }
}

/// Aligned memory filled with [`SENTINEL`].
struct Mem(Vec<u128>);

impl Mem {
    fn new(len: usize) -> Self {
        let mut m = Self(vec![0u128; len.div_ceil(16) + 2]);
        m.bytes().fill(SENTINEL);
        m
    }
    fn bytes(&mut self) -> &mut [u8] {
        bytemuck::cast_slice_mut(&mut self.0)
    }
    fn untouched(&self) -> bool {
        bytemuck::cast_slice::<u128, u8>(&self.0)
            .iter()
            .all(|&b| b == SENTINEL)
    }
}

fn init(mem: *mut u8, len: usize) -> (trav_status, *mut trav_engine) {
    let mut e = core::ptr::null_mut();
    let st =
        unsafe { trav_engine_init(mem.cast(), len, &caps(), &trav_settings_default(), &mut e) };
    (st, e)
}

/// `trav_engine_run` into sentinel outputs; asserts nothing was written on error.
fn run(e: *mut trav_engine, pts: &trav_points) -> trav_status {
    let n = pts.count.min(1 << 16);
    let (mut p, mut l) = (vec![SENTINEL; n], vec![SENTINEL; n]);
    let mut stats = trav_run_stats {
        points_in: 4242,
        ..trav_run_stats::default()
    };
    let st = unsafe { trav_engine_run(e, pts, p.as_mut_ptr(), n, l.as_mut_ptr(), n, &mut stats) };
    if st != trav_status::Ok {
        assert!(p.iter().chain(&l).all(|&b| b == SENTINEL), "{st:?} wrote");
        assert_eq!(stats.points_in, 4242, "{st:?} wrote stats");
    }
    st
}

#[test]
fn bad_workspaces_are_named_and_left_untouched() {
    let need = unsafe { trav_workspace_size(&caps()) };
    assert!(need > 0);
    // NULL memory, NULL handle out, NULL capacities / settings.
    let mut e = core::ptr::null_mut();
    let s = trav_settings_default();
    assert_eq!(
        unsafe { trav_engine_init(core::ptr::null_mut(), need, &caps(), &s, &mut e) },
        trav_status::ErrNull
    );
    let mut m = Mem::new(need + 16);
    let base = m.bytes().as_mut_ptr();
    assert_eq!(
        unsafe { trav_engine_init(base.cast(), need, &caps(), &s, core::ptr::null_mut()) },
        trav_status::ErrNull
    );
    assert_eq!(
        unsafe { trav_engine_init(base.cast(), need, core::ptr::null(), &s, &mut e) },
        trav_status::ErrNull
    );
    assert_eq!(
        unsafe { trav_engine_init(base.cast(), need, &caps(), core::ptr::null(), &mut e) },
        trav_status::ErrNull
    );
    // Misaligned by every offset 1..16, short by one byte.
    for off in 1..16 {
        let (st, _) = init(unsafe { base.add(off) }, need);
        assert_eq!(st, trav_status::ErrWorkspaceMisaligned, "offset {off}");
    }
    assert_eq!(init(base, need - 1).0, trav_status::ErrWorkspaceTooSmall);
    assert_eq!(init(base, 0).0, trav_status::ErrWorkspaceTooSmall);
    assert!(m.untouched(), "a failed init wrote the workspace");
    // Bad per-level capacities.
    let bad = trav_level_capacities {
        reserved: [1, 0, 0, 0],
        ..trav_level_capacities::DERIVED
    };
    assert_eq!(
        unsafe { trav_engine_init_levels(base.cast(), need, &caps(), &bad, &s, &mut e) },
        trav_status::ErrInvalidArgument
    );
    assert!(m.untouched());
    assert!(e.is_null(), "a failed init wrote the handle");
}

#[test]
fn a_moved_or_reinitialised_workspace_is_not_an_engine() {
    let bytes = scan_bytes();
    let pts = view(&bytes);
    let need = unsafe { trav_workspace_size(&caps()) };
    let mut m = Mem::new(need + 64);
    let base = m.bytes().as_mut_ptr();
    let (st, e) = init(base, need);
    assert_eq!(st, trav_status::Ok);
    assert_eq!(run(e, &pts), trav_status::Ok);
    // Moved: a byte copy of the initialised workspace at another address is the same
    // engine (documented: the engine holds no pointer into its workspace); moved to a
    // misaligned address it is not an engine.
    let mut copy = Mem::new(need + 16);
    let src = m.bytes()[..need].to_vec();
    copy.bytes()[..need].copy_from_slice(&src);
    let moved = copy.bytes().as_mut_ptr().cast::<trav_engine>();
    assert_eq!(run(moved, &pts), trav_status::Ok);
    copy.bytes()[1..=need].copy_from_slice(&src);
    let odd = unsafe { copy.bytes().as_mut_ptr().add(1) }.cast::<trav_engine>();
    assert_eq!(run(odd, &pts), trav_status::ErrInvalidArgument);
    let mut o = trav_overflow::default();
    assert_eq!(
        unsafe { trav_engine_last_overflow(odd, &mut o) },
        trav_status::ErrInvalidArgument
    );
    // Reused: a second engine 16 bytes further on ends the first.
    let (st, e2) = init(unsafe { base.add(16) }, need);
    assert_eq!(st, trav_status::Ok);
    assert_eq!(run(e, &pts), trav_status::ErrInvalidArgument);
    assert_eq!(run(e2, &pts), trav_status::Ok);
    // A garbage handle and NULL.
    let mut junk = Mem::new(need);
    assert_eq!(
        run(junk.bytes().as_mut_ptr().cast(), &pts),
        trav_status::ErrInvalidArgument
    );
    assert_eq!(run(core::ptr::null_mut(), &pts), trav_status::ErrNull);
    assert_eq!(
        run(unsafe { e2.cast::<u8>().add(1).cast() }, &pts),
        trav_status::ErrInvalidArgument
    );
}

#[test]
fn bad_point_layouts_are_named() {
    let bytes = scan_bytes();
    let need = unsafe { trav_workspace_size(&caps()) };
    let mut m = Mem::new(need);
    let (st, e) = init(m.bytes().as_mut_ptr(), need);
    assert_eq!(st, trav_status::Ok);
    let good = view(&bytes);
    let bad = [
        // point_step smaller than the fields.
        (
            trav_points {
                point_step: 8,
                count: 4,
                ..good
            },
            trav_status::ErrInvalidArgument,
        ),
        (
            trav_points {
                point_step: 11,
                count: 4,
                ..good
            },
            trav_status::ErrInvalidArgument,
        ),
        (
            trav_points {
                point_step: 0,
                ..good
            },
            trav_status::ErrInvalidArgument,
        ),
        // An offset past the step, or one whose +4 overflows.
        (
            trav_points {
                z_offset: 13,
                ..good
            },
            trav_status::ErrInvalidArgument,
        ),
        (
            trav_points {
                x_offset: usize::MAX - 2,
                ..good
            },
            trav_status::ErrInvalidArgument,
        ),
        // count * point_step overflows size_t, or exceeds PTRDIFF_MAX.
        (
            trav_points {
                count: usize::MAX / 8,
                ..good
            },
            trav_status::ErrInvalidArgument,
        ),
        (
            trav_points {
                count: (isize::MAX as usize) / 16 + 1,
                ..good
            },
            trav_status::ErrInvalidArgument,
        ),
        // NULL data, no points.
        (
            trav_points {
                data: core::ptr::null(),
                ..good
            },
            trav_status::ErrNull,
        ),
        (trav_points { count: 0, ..good }, trav_status::ErrEmptyScan),
        // More points than the capacity.
        (
            trav_points {
                count: 201,
                point_step: 4,
                x_offset: 0,
                y_offset: 0,
                z_offset: 0,
                ..good
            },
            trav_status::ErrCapacity,
        ),
    ];
    for (pts, want) in bad {
        assert_eq!(run(e, &pts), want, "{pts:?}");
    }
    assert_eq!(run(e, &good), trav_status::Ok);
}

#[test]
fn outputs_overlapping_the_input_the_workspace_or_each_other_are_refused() {
    let need = unsafe { trav_workspace_size(&caps()) };
    let mut m = Mem::new(need);
    let base = m.bytes().as_mut_ptr();
    let (st, e) = init(base, need);
    assert_eq!(st, trav_status::Ok);
    let mut bytes = scan_bytes();
    let n = bytes.len() / 16;
    let before = bytes.clone();
    let data = bytes.as_mut_ptr();
    let pts = trav_points {
        data: data.cast_const().cast(),
        ..view(&bytes)
    };
    let mut out = vec![SENTINEL; 2 * n];
    let o = out.as_mut_ptr();
    let mut stats = trav_run_stats::default();
    let header_before = m.bytes()[..64].to_vec();
    let cases: [(*mut u8, *mut u8, *mut trav_run_stats); 5] = [
        // probabilities written over the scan itself
        (data, unsafe { o.add(n) }, core::ptr::null_mut()),
        // labels inside the workspace
        (o, unsafe { base.add(256) }, core::ptr::null_mut()),
        // the two outputs overlapping by one byte
        (o, unsafe { o.add(n - 1) }, core::ptr::null_mut()),
        // the stats over the probabilities
        (o, unsafe { o.add(n) }, o.cast()),
        // the stats over the scan
        (o, unsafe { o.add(n) }, data.cast()),
    ];
    for (i, (p, l, s)) in cases.into_iter().enumerate() {
        let st = unsafe { trav_engine_run(e, &pts, p, n, l, n, s) };
        assert_eq!(st, trav_status::ErrInvalidArgument, "case {i}");
        assert!(bytes == before, "case {i}: the scan changed");
        assert!(
            out.iter().all(|&b| b == SENTINEL),
            "case {i}: an output changed"
        );
    }
    // Features over the scan or the workspace.
    for f in [data.cast::<f32>(), unsafe { base.add(1024) }.cast::<f32>()] {
        let st = unsafe { trav_engine_features(e, &pts, f, 2 * n, &mut stats) };
        assert_eq!(st, trav_status::ErrInvalidArgument);
    }
    assert!(bytes == before);
    assert_eq!(m.bytes()[..64], header_before[..]);
    // Disjoint outputs run.
    let st = unsafe { trav_engine_run(e, &pts, o, n, o.add(n), n, &mut stats) };
    assert_eq!(st, trav_status::Ok);
}
