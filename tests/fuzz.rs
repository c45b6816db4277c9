//! The bodies of the fuzz targets (`fuzz/`, cargo-fuzz on nightly) as plain functions, so
//! that stable CI replays the committed corpus and proptest's random bytes through the very
//! same code (`tests/tests/suite/fuzz_replay.rs`). Each body must return normally for every input:
//! a panic is the bug a fuzzer reports. Inputs that the code under test rejects are fine;
//! the bodies check the invariants of what it accepts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // a violated invariant must abort

use trav_core::Point;
use trav_core::engine::{Engine, LABEL_DROPPED};
use trav_core::preprocess::PreprocessCapacity;
use trav_core::preprocess::config::{NonFinitePolicy, NormalSearch, PreprocessConfig};
use trav_core::workspace::NetworkCapacity;
use trav_host::cli::compare::HostWorkspace;
use trav_host::cli::features::HostPreprocess;

/// Most points a pipeline input is turned into (keeps one execution in milliseconds).
pub const MAX_FUZZ_POINTS: usize = 1500;

/// Scan readers on untrusted bytes: PLY, PCD, NumPy `.npy`.
pub fn scan_parsers(data: &[u8]) {
    let _ = trav_host::io::ply::parse_ply(data);
    let _ = trav_host::io::pcd::parse_pcd(data);
    let _ = trav_host::io::npy::parse(data);
}

/// Checkpoint readers on untrusted bytes: PyTorch `.pth` (zip + pickle), safetensors, the
/// pickle machine alone, and the format-sniffing loader.
pub fn checkpoint_parsers(data: &[u8]) {
    let _ = trav_weights_gen::pth::parse(data);
    let _ = trav_weights_gen::safetensors::parse(data);
    let _ = trav_weights_gen::pickle::parse(data);
    let _ = trav_weights_gen::load::load_bytes(data);
}

fn f32_at(b: &[u8], i: usize) -> f32 {
    match b.get(i..i + 4) {
        Some(&[a, b2, c, d]) => f32::from_le_bytes([a, b2, c, d]),
        _ => 0.0,
    }
}

/// The whole core on arbitrary points: the first 8 bytes choose the settings (crop radius,
/// voxel size, normal search, NaN policy, a capacity squeeze), every following 12 bytes are
/// one point's x, y, z as raw `f32` bits (NaN, infinities, subnormals, 1e38 included), and
/// the compiled-in int8 network runs on them. Checks the run statistics add up and every
/// label is 0, 1 or dropped.
pub fn core_pipeline(data: &[u8]) {
    let (head, body) = data.split_at(data.len().min(8));
    let h = |i: usize| head.get(i).copied().unwrap_or(0);
    let crop = match h(0) % 4 {
        0 => 45.0,
        1 => f64::INFINITY,
        2 => 0.5 + f64::from(h(1)),
        _ => f64::from(h(1)) / 16.0 + 1e-3,
    };
    let normals = if h(2) % 2 == 0 {
        NormalSearch::Hybrid {
            radius: 0.15,
            max_nn: 1 + u32::from(h(3) % 64),
        }
    } else {
        NormalSearch::Knn {
            k: 1 + u32::from(h(3) % 64),
        }
    };
    let non_finite = if h(4) % 4 == 0 {
        NonFinitePolicy::Reject
    } else {
        NonFinitePolicy::Skip
    };
    let config = PreprocessConfig {
        crop_radius: crop,
        cell_size: 0.03,
        normals,
        non_finite,
    };
    let mut points: Vec<Point> = body
        .chunks_exact(12)
        .take(MAX_FUZZ_POINTS)
        .map(|c| Point::new(f32_at(c, 0), f32_at(c, 4), f32_at(c, 8)))
        .collect();
    // Scale some inputs into a few metres so that neighbourhoods and voxels are non-trivial.
    if h(5) % 2 == 1 {
        for p in &mut points {
            let s = |v: f32| if v.is_finite() { (v % 8.0) * 0.5 } else { v };
            *p = Point::new(s(p.x), s(p.y), s(p.z));
        }
    }
    let n = points.len();
    // Sometimes too little room: capacity errors, never truncation.
    let squeeze = 1 + usize::from(h(6) % 4);
    let cap_points = if h(7) % 8 == 0 { n / squeeze } else { n };
    let model = &trav_core::weights::MODEL;
    let engine = Engine::new(model).unwrap();
    let voxel = trav_core::weights::VOXEL_SIZE;
    let cap = NetworkCapacity::new(
        u32::try_from(cap_points.max(1)).unwrap(),
        u32::try_from((cap_points / squeeze).max(1)).unwrap(),
    );
    let mut ws_host = HostWorkspace::new(model.config, cap);
    let mut pre = HostPreprocess::new(PreprocessCapacity::new(
        cap_points.max(1),
        cap_points.max(1),
    ));
    let mut probs = vec![7u8; n];
    let mut labels = vec![7u8; n];
    let mut ws = ws_host.workspace().unwrap();
    let r = engine.run(
        &points,
        &config,
        &mut pre.buffers(),
        voxel,
        &mut ws,
        &mut probs,
        &mut labels,
    );
    if let Ok(st) = r {
        let p = st.preprocess;
        let dropped = p.dropped_non_finite + p.dropped_no_return + p.dropped_outside_crop;
        assert_eq!(p.kept + dropped, p.input, "{p:?}");
        assert_eq!(p.input as usize, n);
        assert_eq!(st.voxels.voxelised, p.kept, "{:?}", st.voxels);
        let kept = labels.iter().filter(|&&l| l != LABEL_DROPPED).count();
        assert_eq!(kept, p.kept as usize);
        assert!(labels.iter().all(|&l| l <= 1 || l == LABEL_DROPPED));
        let trav = labels.iter().filter(|&&l| l == 1).count();
        assert_eq!(trav, st.traversable as usize);
    }
}

/// `trav_engine_run` itself, through the C ABI, on untrusted bytes. The first 16 bytes
/// choose the point layout (step, offsets, possibly not fitting), the capacities (points,
/// cells, voxels per level, possibly too small), the instruction set and the output lengths;
/// the rest are the records. Checks: a workspace of `trav_workspace_size_levels` bytes
/// initialises; a failed run writes no output and names an overflow exactly when it is
/// `ERR_CAPACITY`; a successful run's labels agree with its probabilities and its stats; a
/// second run gives the same bits.
#[allow(unsafe_code, clippy::undocumented_unsafe_blocks)]
pub fn engine_run(data: &[u8]) {
    use trav_ffi::*;
    let h = |i: usize| data.get(i).copied().unwrap_or(0);
    let Some(body) = data.get(16..) else {
        return;
    };
    let step = 4 + usize::from(h(0) % 29);
    let off = |b: u8| usize::from(b % 32);
    let (xo, yo, zo) = (off(h(1)), off(h(2)), off(h(3)));
    let count = (body.len() / step).min(MAX_FUZZ_POINTS);
    let pts = trav_points {
        data: body.as_ptr().cast(),
        count,
        point_step: step,
        x_offset: xo,
        y_offset: yo,
        z_offset: zo,
    };
    let cap = |b: u8, n: usize| -> u32 {
        // Mostly enough, sometimes short.
        let n = n.max(1) as u32;
        if b.is_multiple_of(5) {
            (n / (1 + u32::from(b % 7))).max(1)
        } else {
            n
        }
    };
    let caps = trav_capacities {
        max_points: cap(h(4), count),
        max_cells: cap(h(5), count),
        max_voxels: cap(h(6), count),
        flags: 0,
    };
    let levels = trav_level_capacities {
        max_voxels: [h(7), h(8), h(9), h(10)].map(|b| if b % 3 == 0 { 0 } else { u32::from(b) }),
        reserved: [0; 4],
    };
    let len = unsafe { trav_workspace_size_levels(&caps, &levels) };
    assert!(len > 0, "{caps:?} {levels:?}");
    let mut mem = vec![0u128; len.div_ceil(16)];
    let settings = trav_settings {
        isa: if h(11) % 2 == 0 {
            TRAV_ISA_AUTO
        } else {
            TRAV_ISA_PORTABLE
        },
        ..trav_settings_default()
    };
    let mut e = std::ptr::null_mut();
    let st = unsafe {
        trav_engine_init_levels(
            mem.as_mut_ptr().cast(),
            len,
            &caps,
            &levels,
            &settings,
            &mut e,
        )
    };
    assert_eq!(st, trav_status::Ok);
    let out_len = if h(12) % 8 == 0 {
        count.saturating_sub(1)
    } else {
        count
    };
    let run = || {
        let (mut p, mut l) = (vec![0xEEu8; out_len], vec![0xEEu8; out_len]);
        let mut stats = trav_run_stats {
            points_in: 4242,
            ..trav_run_stats::default()
        };
        let st = unsafe {
            trav_engine_run(
                e,
                &pts,
                p.as_mut_ptr(),
                out_len,
                l.as_mut_ptr(),
                out_len,
                &mut stats,
            )
        };
        (st, p, l, stats)
    };
    let (st, p, l, stats) = run();
    let mut o = trav_overflow::default();
    assert_eq!(
        unsafe { trav_engine_last_overflow(e, &mut o) },
        trav_status::Ok
    );
    assert_eq!(
        st == trav_status::ErrCapacity,
        o.what != TRAV_OVERFLOW_NONE,
        "{st:?} {o:?}"
    );
    if st != trav_status::Ok {
        assert!(
            p.iter().chain(&l).all(|&b| b == 0xEE),
            "{st:?} wrote an output"
        );
        assert_eq!(stats.points_in, 4242, "{st:?} wrote the stats");
        return;
    }
    let thr = (stats.threshold * 255.0).round() as u8;
    let mut used = 0;
    for (&pi, &li) in p.iter().zip(&l) {
        if li != LABEL_DROPPED {
            used += 1;
            assert_eq!(li, u8::from(pi >= thr));
        }
    }
    assert_eq!(used, stats.points_used);
    assert_eq!(
        stats.points_traversable as usize,
        l.iter().filter(|&&x| x == 1).count()
    );
    let (st2, p2, l2, _) = run();
    assert_eq!(st2, trav_status::Ok);
    assert!(p2 == p && l2 == l, "a second run differs");
}
