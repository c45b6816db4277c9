//! Long-run tests of one engine through the C ABI, as a robot runs it: hundreds of frames
//! (rotations and crops of the bundled scans), per-level capacities measured on them, a
//! frame beyond a capacity in between, two engines on two threads, and guard bytes around
//! the workspace. CI-sized: a few seconds in release.
//!
//! SAFETY of every `unsafe` call here: the pointers come from live `Vec`s or references of
//! the sizes passed, and every engine from `trav_engine_init_levels` over its own live,
//! aligned memory.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
#![allow(unsafe_code, clippy::undocumented_unsafe_blocks)]

extern crate std;

use std::vec;
use std::vec::Vec;

use crate::*;

/// Bytes of the guard bands around a workspace (a multiple of 16).
const GUARD: usize = 4096;
const GUARD_BYTE: u8 = 0xA5;

/// The records of a bundled KITTI-layout scan (x, y, z, intensity as f32).
fn scan(rel: &str) -> Vec<[f32; 4]> {
    let path = std::format!("{}/../data/{rel}", env!("CARGO_MANIFEST_DIR"));
    let bytes = std::fs::read(&path).unwrap();
    bytes
        .chunks_exact(16)
        .map(|r| {
            let f = |k: usize| f32::from_le_bytes([r[k], r[k + 1], r[k + 2], r[k + 3]]);
            [f(0), f(4), f(8), f(12)]
        })
        .collect()
}

/// Frame `k`: scan `k % 2` rotated about z by `k * 0.37` rad, cropped to a 20-degree
/// sector of 2..15 m whose bearing moves with `k`, as KITTI-layout bytes.
fn frame(scans: &[Vec<[f32; 4]>; 2], k: usize) -> Vec<u8> {
    let (s, c) = (k as f32 * 0.37).sin_cos();
    let bearing = (k as f32 * 1.3) % core::f32::consts::TAU - core::f32::consts::PI;
    let half = 20f32.to_radians() / 2.0;
    let mut out = Vec::new();
    for r in &scans[k % 2] {
        let (x, y) = (c * r[0] - s * r[1], s * r[0] + c * r[1]);
        let range = x.hypot(y);
        let mut d = y.atan2(x) - bearing;
        if d > core::f32::consts::PI {
            d -= core::f32::consts::TAU;
        } else if d < -core::f32::consts::PI {
            d += core::f32::consts::TAU;
        }
        if (2.0..15.0).contains(&range) && d.abs() < half {
            for v in [x, y, r[2], r[3]] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    out
}

/// The KITTI layout (x, y, z, intensity as f32) over `bytes`.
pub(crate) fn view(bytes: &[u8]) -> trav_points {
    trav_points {
        data: bytes.as_ptr().cast(),
        count: bytes.len() / 16,
        point_step: 16,
        x_offset: 0,
        y_offset: 4,
        z_offset: 8,
    }
}

/// An engine in the middle of a guarded, 16-byte-aligned allocation.
struct Guarded {
    mem: Vec<u128>,
    len: usize,
    engine: *mut trav_engine,
}

impl Guarded {
    fn new(caps: &trav_capacities, levels: Option<&trav_level_capacities>) -> Self {
        let lp = levels.map_or(core::ptr::null(), |l| l as *const _);
        let len = unsafe { trav_workspace_size_levels(caps, lp) };
        assert!(len > 0);
        let mut mem = vec![0u128; (len + 2 * GUARD).div_ceil(16)];
        bytemuck::cast_slice_mut::<u128, u8>(&mut mem).fill(GUARD_BYTE);
        let mut engine = core::ptr::null_mut();
        let base = unsafe {
            bytemuck::cast_slice_mut::<u128, u8>(&mut mem)
                .as_mut_ptr()
                .add(GUARD)
        };
        let settings = trav_settings_default();
        let st =
            unsafe { trav_engine_init_levels(base.cast(), len, caps, lp, &settings, &mut engine) };
        assert_eq!(st, trav_status::Ok);
        Self { mem, len, engine }
    }

    fn guards_intact(&self) -> bool {
        let b = bytemuck::cast_slice::<u128, u8>(&self.mem);
        b[..GUARD].iter().all(|&x| x == GUARD_BYTE)
            && b[GUARD + self.len..].iter().all(|&x| x == GUARD_BYTE)
    }

    /// Runs `bytes`; on error checks that neither output nor the stats were written.
    fn run(&self, bytes: &[u8]) -> (trav_status, Vec<u8>, Vec<u8>, trav_run_stats) {
        let pts = view(bytes);
        let n = pts.count;
        let (mut p, mut l) = (vec![7u8; n], vec![9u8; n]);
        let mut stats = trav_run_stats {
            points_in: 4242,
            ..trav_run_stats::default()
        };
        let st = unsafe {
            trav_engine_run(
                self.engine,
                &pts,
                p.as_mut_ptr(),
                n,
                l.as_mut_ptr(),
                n,
                &mut stats,
            )
        };
        if st != trav_status::Ok {
            assert!(
                p.iter().all(|&x| x == 7) && l.iter().all(|&x| x == 9),
                "{st:?} wrote"
            );
            assert_eq!(stats.points_in, 4242, "{st:?} wrote stats");
        }
        (st, p, l, stats)
    }

    /// `trav_engine_geometry` on `bytes`; on error checks that the stats were not written.
    fn geometry(&self, bytes: &[u8]) -> (trav_status, trav_run_stats) {
        let pts = view(bytes);
        let mut stats = trav_run_stats {
            points_in: 4242,
            ..trav_run_stats::default()
        };
        let st = unsafe { trav_engine_geometry(self.engine, &pts, &mut stats) };
        if st != trav_status::Ok {
            assert_eq!(stats.points_in, 4242, "{st:?} wrote stats");
        }
        (st, stats)
    }

    fn overflow(&self) -> trav_overflow {
        let mut o = trav_overflow {
            what: 99,
            ..trav_overflow::default()
        };
        assert_eq!(
            unsafe { trav_engine_last_overflow(self.engine, &mut o) },
            trav_status::Ok
        );
        o
    }
}

fn caps_for(points: u32, cells: u32, v0: u32) -> trav_capacities {
    trav_capacities {
        max_points: points,
        max_cells: cells,
        max_voxels: v0,
        flags: 0,
    }
}

const FRAMES: usize = 100;

#[test]
fn one_engine_over_hundreds_of_frames_keeps_its_bits() {
    let scans = [
        scan("semantickitti/sequences/00/velodyne/000000.bin"),
        scan("rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin"),
    ];
    let frames: Vec<Vec<u8>> = (0..FRAMES).map(|k| frame(&scans, k)).collect();
    let most = frames.iter().map(|f| f.len() / 16).max().unwrap() as u32;
    // Reference: the conservative capacities (every level at the point count).
    let wide = Guarded::new(&caps_for(most, most, most), None);
    let mut reference = Vec::new();
    let mut peak = [0u32; TRAV_LEVELS];
    let mut cells = 0u32;
    for f in &frames {
        let (st, p, l, s) = wide.run(f);
        assert_eq!(st, trav_status::Ok);
        for (m, v) in peak.iter_mut().zip(s.voxels) {
            *m = (*m).max(v);
        }
        cells = cells.max(s.cells);
        reference.push((p, l));
    }
    // The tight engine: every level at the most any frame needs.
    let levels = trav_level_capacities {
        max_voxels: [peak[1], peak[2], peak[3], peak[4]],
        reserved: [0; 4],
    };
    let caps = caps_for(most, cells, peak[0]);
    let tight = Guarded::new(&caps, Some(&levels));
    assert!(tight.len < wide.len / 2, "{} vs {}", tight.len, wide.len);
    let a = &frames[0];
    let (st, a_first, la_first, _) = tight.run(a);
    assert_eq!(st, trav_status::Ok);
    assert!(a_first == reference[0].0 && la_first == reference[0].1);
    // A frame beyond a capacity: frame A spread 3x (as many points, more voxels).
    let mut spread = a.clone();
    for r in spread.chunks_exact_mut(16) {
        for k in [0, 4, 8] {
            let v = f32::from_le_bytes([r[k], r[k + 1], r[k + 2], r[k + 3]]) * 3.0;
            r[k..k + 4].copy_from_slice(&v.to_le_bytes());
        }
    }
    for (k, f) in frames.iter().enumerate() {
        let (st, p, l, _) = tight.run(f);
        assert_eq!(st, trav_status::Ok, "frame {k}");
        assert!(
            p == reference[k].0 && l == reference[k].1,
            "frame {k}: bits differ"
        );
        assert_eq!(tight.overflow(), trav_overflow::NONE);
        if k % 40 == 20 {
            let (st, ..) = tight.run(&spread);
            assert_eq!(
                st,
                trav_status::ErrCapacity,
                "frame {k}: the spread frame ran"
            );
            let o = tight.overflow();
            assert!(
                o.what == TRAV_OVERFLOW_VOXELS || o.what == TRAV_OVERFLOW_CELLS,
                "{o:?}"
            );
            let (st, p, l, _) = tight.run(a);
            assert_eq!(st, trav_status::Ok);
            assert!(p == a_first && l == la_first, "frame A after an overflow");
        }
    }
    let (st, a_last, la_last, _) = tight.run(a);
    assert_eq!(st, trav_status::Ok);
    assert!(a_last == a_first && la_last == la_first, "frame A last");
    assert!(
        tight.guards_intact() && wide.guards_intact(),
        "a guard byte changed"
    );
}

#[test]
fn a_coarse_level_beyond_its_capacity_is_named() {
    let scans = [
        scan("semantickitti/sequences/00/velodyne/000000.bin"),
        scan("rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin"),
    ];
    let a = frame(&scans, 3);
    let n = (a.len() / 16) as u32;
    let wide = Guarded::new(&caps_for(n, n, n), None);
    let (st, p_a, l_a, s) = wide.run(&a);
    assert_eq!(st, trav_status::Ok);
    for level in 1..TRAV_LEVELS {
        let mut lv = trav_level_capacities {
            max_voxels: [s.voxels[1], s.voxels[2], s.voxels[3], s.voxels[4]],
            reserved: [0; 4],
        };
        lv.max_voxels[level - 1] -= 1;
        let e = Guarded::new(&caps_for(n, s.cells, s.voxels[0]), Some(&lv));
        let named = trav_overflow {
            what: TRAV_OVERFLOW_VOXELS,
            level: level as u32,
            capacity: s.voxels[level] - 1,
            reserved: 0,
        };
        let (st, ..) = e.run(&a);
        assert_eq!(st, trav_status::ErrCapacity, "level {level}");
        assert_eq!(e.overflow(), named);
        // The dry run fails as the run does.
        assert_eq!(e.geometry(&a).0, trav_status::ErrCapacity, "level {level}");
        assert_eq!(e.overflow(), named);
        lv.max_voxels[level - 1] += 1;
        let exact = Guarded::new(&caps_for(n, s.cells, s.voxels[0]), Some(&lv));
        let (st, g) = exact.geometry(&a);
        assert_eq!(st, trav_status::Ok);
        assert_eq!(exact.overflow().what, TRAV_OVERFLOW_NONE);
        let (st, p, l, rs) = exact.run(&a);
        assert_eq!(st, trav_status::Ok);
        // The run's statistics but for what the network decides.
        let net = trav_run_stats {
            points_traversable: rs.points_traversable,
            threshold: rs.threshold,
            isa: rs.isa,
            ..g
        };
        assert_eq!(
            (net, g.points_traversable, g.isa),
            (rs, 0, 0),
            "level {level}"
        );
        assert!(
            p == p_a && l == l_a,
            "level {level}: exact capacities changed the bits"
        );
        assert!(e.guards_intact() && exact.guards_intact());
    }
    // Points and cells are named as well.
    let few = Guarded::new(&caps_for(n - 1, n, n), None);
    assert_eq!(few.run(&a).0, trav_status::ErrCapacity);
    assert_eq!(few.overflow().what, TRAV_OVERFLOW_POINTS);
    assert_eq!(few.geometry(&a).0, trav_status::ErrCapacity);
    assert_eq!(few.overflow().what, TRAV_OVERFLOW_POINTS);
    let few = Guarded::new(&caps_for(n, s.cells - 1, n), None);
    assert_eq!(few.run(&a).0, trav_status::ErrCapacity);
    let cells = (TRAV_OVERFLOW_CELLS, s.cells - 1);
    assert_eq!((few.overflow().what, few.overflow().capacity), cells);
    assert_eq!(few.geometry(&a).0, trav_status::ErrCapacity);
    assert_eq!((few.overflow().what, few.overflow().capacity), cells);
    assert!(few.guards_intact());
    // NULL engine or points.
    let pts = view(&a);
    let mut st = trav_run_stats::default();
    let null = unsafe { trav_engine_geometry(core::ptr::null_mut(), &pts, &mut st) };
    assert_eq!(null, trav_status::ErrNull);
    let null = unsafe { trav_engine_geometry(wide.engine, core::ptr::null(), &mut st) };
    assert_eq!(null, trav_status::ErrNull);
    // NULL stats: the status alone.
    let ok = unsafe { trav_engine_geometry(wide.engine, &pts, core::ptr::null_mut()) };
    assert_eq!(ok, trav_status::Ok);
}

#[test]
fn two_engines_on_two_threads_give_the_serial_bits() {
    let scans = [
        scan("semantickitti/sequences/00/velodyne/000000.bin"),
        scan("rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin"),
    ];
    let frames: Vec<Vec<u8>> = (0..8).map(|k| frame(&scans, k)).collect();
    let most = frames.iter().map(|f| f.len() / 16).max().unwrap() as u32;
    let caps = caps_for(most, most, most);
    let serial: Vec<Vec<u8>> = {
        let e = Guarded::new(&caps, None);
        frames.iter().map(|f| e.run(f).1).collect()
    };
    struct Owned(Guarded);
    // SAFETY: each engine (and its memory) is moved to, and used by, exactly one thread.
    unsafe impl Send for Owned {}
    let results: Vec<Vec<Vec<u8>>> = std::thread::scope(|sc| {
        let hs: Vec<_> = (0..2)
            .map(|t| {
                let e = Owned(Guarded::new(&caps, None));
                let frames = &frames;
                sc.spawn(move || {
                    let e = e;
                    // Thread 1 walks the frames backwards, so the two differ at every step.
                    let order: Vec<usize> = if t == 0 {
                        (0..frames.len()).collect()
                    } else {
                        (0..frames.len()).rev().collect()
                    };
                    let mut out = vec![Vec::new(); frames.len()];
                    for k in order {
                        out[k] = e.0.run(&frames[k]).1;
                    }
                    assert!(e.0.guards_intact());
                    out
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for r in results {
        assert!(r == serial, "a threaded run differs from the serial one");
    }
}

#[test]
fn workspace_size_agrees_with_the_core_arena_and_levels_default_conservatively() {
    use trav_core::arena::{ArenaLens, arena_bytes};
    use trav_core::workspace::NetworkCapacity;
    for (p, c, v, lv) in [
        (124_668, 108_542, 29_506, [12_637, 4_826, 1_677, 507]),
        (1000, 900, 800, [0, 0, 0, 0]),
        (1000, 900, 800, [400, 0, 100, 0]),
        (5, 5, 5, [1, 1, 1, 1]),
    ] {
        let caps = caps_for(p, c, v);
        let levels = trav_level_capacities {
            max_voxels: lv,
            reserved: [0; 4],
        };
        let got = unsafe { trav_workspace_size_levels(&caps, &levels) };
        let net = NetworkCapacity::per_level(p, [v, lv[0], lv[1], lv[2], lv[3]]);
        let want = arena_bytes(&ArenaLens::new(c, &net, true)).unwrap();
        assert_eq!(got, want, "{caps:?} {levels:?}");
        if lv == [0; 4] {
            assert_eq!(got, unsafe { trav_workspace_size(&caps) });
            assert_eq!(got, unsafe {
                trav_workspace_size_levels(&caps, core::ptr::null())
            });
        }
    }
    let bad = trav_level_capacities {
        reserved: [0, 1, 0, 0],
        ..trav_level_capacities::DERIVED
    };
    assert_eq!(
        unsafe { trav_workspace_size_levels(&caps_for(10, 10, 10), &bad) },
        0
    );
    let over = trav_level_capacities {
        max_voxels: [TRAV_MAX_CAPACITY + 1, 0, 0, 0],
        reserved: [0; 4],
    };
    assert_eq!(
        unsafe { trav_workspace_size_levels(&caps_for(10, 10, 10), &over) },
        0
    );
}

/// Bytes painted below the measuring frame.
const PAINT: usize = 1 << 20;
/// Left unpainted just below the measuring frame (the red zone and this function's calls).
const MARGIN: usize = 16 << 10;
const PAINT_BYTE: u8 = 0x6B;

/// Peak stack of `f`, bytes: paints `PAINT` bytes below the caller's frame, runs `f`, and
/// finds the deepest painted byte it overwrote (the classic RTOS stack-painting method).
/// Run it on a thread with a stack well above `PAINT`.
#[inline(never)]
fn peak_stack(f: impl FnOnce()) -> usize {
    let marker = 0u8;
    let top = core::hint::black_box(&marker) as *const u8 as usize - MARGIN;
    let bottom = top - PAINT;
    // SAFETY (test only): `[bottom, top)` lies inside this thread's own stack mapping (the
    // thread was spawned with a stack several times `PAINT + MARGIN`), below every live
    // frame; volatile accesses keep the compiler from reasoning about it.
    for a in bottom..top {
        unsafe { core::ptr::write_volatile(a as *mut u8, PAINT_BYTE) };
    }
    f();
    let deepest = (bottom..top)
        .find(|&a| unsafe { core::ptr::read_volatile(a as *const u8) } != PAINT_BYTE)
        .unwrap_or(top);
    assert!(
        deepest > bottom + 4096,
        "the run used nearly all the painted stack"
    );
    top + MARGIN - deepest
}

/// The peak stack depth of one `trav_engine_run` (measured by painting, on the portable
/// kernels and on the fastest this CPU has): firmware sizes its RTOS task from this. The
/// figure is printed; docs/MEMORY.md records it. It must stay within 64 KiB.
#[test]
fn a_run_fits_in_64_kib_of_stack() {
    let scans = [
        scan("semantickitti/sequences/00/velodyne/000000.bin"),
        scan("rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin"),
    ];
    let a = frame(&scans, 0);
    let n = (a.len() / 16) as u32;
    for isa in [TRAV_ISA_PORTABLE, TRAV_ISA_AUTO] {
        let caps = caps_for(n, n, n);
        let len = unsafe { trav_workspace_size(&caps) };
        let mut mem = vec![0u128; len.div_ceil(16)];
        let settings = trav_settings {
            isa,
            ..trav_settings_default()
        };
        let mut e = core::ptr::null_mut();
        let st =
            unsafe { trav_engine_init(mem.as_mut_ptr().cast(), len, &caps, &settings, &mut e) };
        assert_eq!(st, trav_status::Ok);
        let e = e as usize;
        let a = a.clone();
        let peak = std::thread::Builder::new()
            .stack_size(8 << 20)
            .spawn(move || {
                let mut st = trav_status::ErrInternal;
                let peak = peak_stack(|| {
                    let pts = view(&a);
                    let n = pts.count;
                    let (mut p, mut l) = (vec![0u8; n], vec![0u8; n]);
                    let mut stats = trav_run_stats::default();
                    st = unsafe {
                        trav_engine_run(
                            e as *mut trav_engine,
                            &pts,
                            p.as_mut_ptr(),
                            n,
                            l.as_mut_ptr(),
                            n,
                            &mut stats,
                        )
                    };
                });
                assert_eq!(st, trav_status::Ok);
                peak
            })
            .unwrap()
            .join()
            .unwrap();
        std::println!("trav_engine_run peak stack (isa {isa}, {n} points): {peak} bytes");
        assert!(peak <= 64 << 10, "peak stack {peak} bytes > 64 KiB");
        drop(mem);
    }
}
