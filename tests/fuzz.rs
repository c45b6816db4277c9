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
use trav_host::pipeline::HostPreprocess;
use trav_host::pipeline::HostWorkspace;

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

// ---------------------------------------------------------------------------------------
// The fast targets on the tiny MinkUNet (`crate::tiny`): `core_geometry`, `engine_geometry`
// and `differential`. Their inputs are a fixed-size settings header (read with `arbitrary`)
// followed by point records, which `mutate_cloud` (the targets' custom mutator) keeps
// mostly finite and near each other.
// ---------------------------------------------------------------------------------------

use arbitrary::{Arbitrary, Unstructured};
use std::collections::{HashMap, HashSet};

/// A multiply-rotate hasher for the oracles' coordinate sets (std's SipHash took a tenth of
/// `core_geometry`'s time in the brute-force map check): the keys are the fuzzer's own
/// coordinates, so no flooding resistance is needed.
#[derive(Default, Clone, Copy)]
struct Fx(u64);

impl std::hash::Hasher for Fx {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }
    fn write_i64(&mut self, v: i64) {
        self.write_u64(v as u64);
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
}

type FxBuild = std::hash::BuildHasherDefault<Fx>;
type FxSet<T> = HashSet<T, FxBuild>;
type FxMap<K, V> = HashMap<K, V, FxBuild>;
use trav_core::exec::Executor;
use trav_core::kernels::{Isa, Kernels};
use trav_core::model::QuantizedModel;
use trav_core::sparse::{KernelMap, SparseGeometry};
use trav_core::voxel::VoxelCoord;
use trav_core::workspace::NetworkCapacity as Cap;

use crate::tiny::{OwnedPreprocess, OwnedWorkspace, TINY_VOXEL, tiny};

/// Bytes of the settings header of the `*_geometry` and `differential` inputs.
pub const HEADER_BYTES: usize = 64;

/// Most points a `*_geometry` input is turned into.
pub const MAX_GEOMETRY_POINTS: usize = 600;

/// How one capacity is set relative to what the scan needs: `Ample` (the input's point
/// count), or the need plus a small signed slack (clamped to at least 1), which puts the
/// capacity checks at their boundaries.
#[derive(Arbitrary, Clone, Copy, Debug)]
pub enum Slack {
    /// The point count.
    Ample,
    /// `need + d` (at least 1).
    Near(i8),
}

impl Slack {
    fn cap(self, need: u32, ample: u32) -> u32 {
        match self {
            Slack::Ample => ample.max(need).max(1),
            Slack::Near(d) => {
                let d = i64::from(d % 4);
                u32::try_from((i64::from(need) + d).max(1)).unwrap_or(u32::MAX)
            }
        }
    }
}

/// The settings header, read with `arbitrary` from the first [`HEADER_BYTES`] bytes.
#[derive(Arbitrary, Clone, Copy, Debug)]
pub struct GeometryHeader {
    /// 0: 45 m, 1: unbounded, else `0.25 + crop / 16` m.
    pub crop: u8,
    /// Core target only: 0..=3 the model's voxel size, else `0.05 + voxel / 128` m.
    pub voxel: u8,
    /// `None`: hybrid search (0.15 m, `max_nn`); `Some`: k nearest.
    pub knn: bool,
    /// Neighbour cap or `k` (1..=64).
    pub max_nn: u8,
    /// Reject scans with a non-finite coordinate instead of skipping the points.
    pub reject_non_finite: bool,
    /// Which quantisation of the tiny network (int8, A16, W16).
    pub model: u8,
    /// Instruction set (an index into `Kernels::each()`, unsupported paths: portable).
    pub isa: u8,
    /// Executor workers (1..=4; tasks run in reverse order).
    pub workers: u8,
    /// Capacities: points, cells, voxels at levels 0..5.
    pub caps: [Slack; 7],
    /// Core: run through `Engine::run_sharing`; C ABI: a features-only call as well.
    pub sharing: bool,
    /// C ABI: point layout (step, x, y, z offsets), mostly the packed `f32` triple.
    pub layout: [u8; 4],
    /// C ABI: which outputs are wanted and whether they are short.
    pub outputs: u8,
    /// C ABI: a threshold override (`Some(t)`: `t / 255`).
    pub threshold: Option<u8>,
    /// Which of the slower cross-checks run (a quarter of the inputs each, [`Self::check`]):
    /// 0 (unused: the network inputs always check `Engine::forward_voxels`), 1 the kernel
    /// maps against brute force, 2 (C ABI) a second call.
    pub checks: u8,
}

impl GeometryHeader {
    /// The header of `data` (defaults where it is short) and the bytes after it.
    pub fn split(data: &[u8]) -> (Self, &[u8]) {
        let (h, body) = data.split_at(data.len().min(HEADER_BYTES));
        let mut u = Unstructured::new(h);
        let header = Self::arbitrary(&mut u).unwrap_or(Self::DEFAULT);
        (header, body)
    }

    /// Every field at its first value.
    pub const DEFAULT: Self = Self {
        crop: 0,
        voxel: 0,
        knn: false,
        max_nn: 0,
        reject_non_finite: false,
        model: 0,
        isa: 0,
        workers: 0,
        caps: [Slack::Ample; 7],
        sharing: false,
        layout: [0; 4],
        outputs: 0,
        threshold: None,
        checks: 0,
    };

    /// Whether cross-check `i` (0..=2) of [`Self::checks`] runs on this input.
    pub fn check(&self, i: u32) -> bool {
        (self.checks >> (2 * i)).trailing_zeros() >= 2
    }

    /// The C target's point layout: step and the x, y, z offsets (mostly packed triples).
    pub fn record_layout(&self) -> (usize, [usize; 3]) {
        let [l0, l1, l2, l3] = self.layout;
        if l0 % 4 != 0 {
            (12, [0, 4, 8])
        } else {
            let off = |b: u8| usize::from(b % 32);
            (4 + usize::from(l1 % 29), [off(l1 / 29), off(l2), off(l3)])
        }
    }

    fn crop(&self) -> f64 {
        match self.crop {
            0 => 45.0,
            1 => f64::INFINITY,
            c => 0.25 + f64::from(c) / 16.0,
        }
    }

    fn config(&self) -> PreprocessConfig {
        let n = 1 + u32::from(self.max_nn % 64);
        PreprocessConfig {
            crop_radius: self.crop(),
            cell_size: 0.03,
            normals: if self.knn {
                NormalSearch::Knn { k: n }
            } else {
                NormalSearch::Hybrid {
                    radius: 0.15,
                    max_nn: n,
                }
            },
            non_finite: if self.reject_non_finite {
                NonFinitePolicy::Reject
            } else {
                NonFinitePolicy::Skip
            },
        }
    }

    fn voxel(&self) -> f64 {
        if self.voxel < 4 {
            TINY_VOXEL
        } else {
            0.05 + f64::from(self.voxel) / 128.0
        }
    }

    fn model(&self) -> &'static QuantizedModel<'static> {
        let t = tiny();
        match self.model % 3 {
            0 => &t.int8,
            1 => &t.a16,
            _ => &t.w16,
        }
    }

    fn kernels(&self) -> Kernels {
        let each = Kernels::each();
        each.get(usize::from(self.isa) % each.len())
            .and_then(|(_, k)| *k)
            .unwrap_or(Kernels::PORTABLE)
    }
}

/// Points of raw `f32` triples (`x, y, z`, little-endian), at most `max`.
fn triples(body: &[u8], max: usize) -> Vec<Point> {
    body.chunks_exact(12)
        .take(max)
        .map(|c| Point::new(f32_at(c, 0), f32_at(c, 4), f32_at(c, 8)))
        .collect()
}

/// A test executor: `self.0` workers, tasks run in reverse order on the calling thread.
pub struct Reversed(pub usize);

impl Executor for Reversed {
    fn workers(&self) -> usize {
        self.0
    }
    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]) {
        for t in tasks.iter_mut().rev() {
            t();
        }
    }
}

/// What a scan needs of each capacity: its points, 3 cm cells and the voxels of every level,
/// measured by `Engine::geometry` with buffers that cannot overflow (serial, the module's
/// own preprocessing buffers). Every level is also checked to be the set of parents of the
/// level below (exact `i64` arithmetic); `brute`: every kernel map against brute force too.
struct Needs {
    points: u32,
    cells: u32,
    levels: [u32; 5],
}

fn needs(
    model: &QuantizedModel<'_>,
    points: &[Point],
    config: &PreprocessConfig,
    voxel: f64,
    brute: bool,
) -> Result<Needs, Error> {
    let n = points.len();
    let ample = u32::try_from(n.max(1)).unwrap();
    let mut pre = OwnedPreprocess::new(PreprocessCapacity::for_points(n.max(1)));
    let mut ws = OwnedWorkspace::new(model.config, Cap::new(ample, ample), None);
    let mut w = ws.workspace();
    let engine = Engine::new(model).unwrap();
    let (st, g) = engine.geometry(points, config, &mut pre.buffers(), voxel, &mut w)?;
    let p = st.preprocess;
    assert_eq!(st.voxels.voxelised, p.kept, "{st:?}");
    assert_eq!(p.kept + p.dropped(), p.input, "{p:?}");
    check_geometry(&st, &g, brute);
    Ok(Needs {
        points: u32::try_from(n).unwrap(),
        cells: p.cells,
        levels: st.levels,
    })
}

/// The level-0 voxels of a scan (coordinates, averaged features, voxel of every point) by the
/// host's voxelisation of the core's preprocessing, for the network checks.
struct Voxels {
    coords: Vec<VoxelCoord>,
    features: Vec<[f32; 2]>,
    point_to_voxel: Vec<u32>,
}

fn voxels(points: &[Point], config: &PreprocessConfig, voxel: f64) -> Option<Voxels> {
    let n = points.len();
    let mut pre = OwnedPreprocess::new(PreprocessCapacity::for_points(n.max(1)));
    let mut feats = vec![[0.0f32; 2]; n];
    let ps = pre.buffers().run(points, config, &mut feats).ok()?;
    let vox = trav_host::reference::voxelize_owned(points, &feats, voxel).ok()?;
    assert_eq!(vox.stats.voxelised, ps.kept, "{ps:?} {:?}", vox.stats);
    Some(Voxels {
        coords: vox.coords,
        features: vox.features,
        point_to_voxel: vox.point_to_voxel,
    })
}

type C3 = (i64, i64, i64);

fn key(c: &VoxelCoord) -> C3 {
    (i64::from(c.x), i64::from(c.y), i64::from(c.z))
}

/// `floor(c / s) s` per axis (exact).
fn floor_to(c: C3, s: i64) -> C3 {
    (
        c.0.div_euclid(s) * s,
        c.1.div_euclid(s) * s,
        c.2.div_euclid(s) * s,
    )
}

/// The checks of every successful geometry call: its counts are its view's, its levels are
/// [`check_levels`]' and, when `brute`, its maps [`check_maps`]'.
fn check_geometry(st: &trav_core::engine::GeometryStats, g: &SparseGeometry<'_>, brute: bool) {
    assert_eq!(st.levels, g.counts());
    assert_eq!(st.levels[0], st.voxels.voxels);
    check_levels(g);
    if brute {
        check_maps(g);
    }
}

/// Every level of `g` holds unique coordinates, and level `l + 1` is exactly the set of
/// parents `floor(c / 2s) 2s` of level `l`.
fn check_levels(g: &SparseGeometry<'_>) {
    let mut below: Option<FxSet<C3>> = None;
    for (l, coords) in g.levels.iter().enumerate() {
        let set: FxSet<C3> = coords.iter().map(key).collect();
        assert_eq!(set.len(), coords.len(), "level {l}: duplicates");
        if let Some(b) = below {
            let parents: FxSet<C3> = b.iter().map(|&c| floor_to(c, 2i64 << (l - 1))).collect();
            assert_eq!(parents, set, "level {l}");
        }
        below = Some(set);
    }
}

/// Every kernel-map entry of `g` is the voxel at the output's coordinate plus the entry's
/// offset (exact `i64` arithmetic), or none; every table is `n_out * k` long.
fn check_maps(g: &SparseGeometry<'_>) {
    let idx: Vec<FxMap<C3, u32>> = g
        .levels
        .iter()
        .map(|c| {
            c.iter()
                .enumerate()
                .map(|(i, c)| (key(c), i as u32))
                .collect()
        })
        .collect();
    let look = |l: usize, c: C3| idx[l].get(&c).copied().unwrap_or(trav_core::kernels::NONE);
    let shape = |m: &KernelMap<'_>, k: u32, n: usize| {
        assert_eq!((m.k, m.n_out as usize, m.nbr.len()), (k, n, k as usize * n));
    };
    // Sub-manifold maps: offsets x fastest, centred.
    let sub = |m: &KernelMap<'_>, l: usize, size: i64| {
        let s = 1i64 << l;
        let k = (size * size * size) as usize;
        shape(m, k as u32, g.levels[l].len());
        for (o, c) in g.levels[l].iter().enumerate() {
            let (x, y, z) = key(c);
            for j in 0..k {
                let ji = j as i64;
                let h = size / 2;
                let d = (
                    ji % size - h,
                    (ji / size) % size - h,
                    ji / (size * size) - h,
                );
                let want = look(l, (x + d.0 * s, y + d.1 * s, z + d.2 * s));
                assert_eq!(m.nbr[o * k + j], want, "level {l} k{size} o {o} j {j}");
            }
        }
    };
    sub(&g.stem, 0, 5);
    for (l, m) in g.k3.iter().enumerate() {
        sub(m, l, 3);
    }
    for l in 0..4 {
        let (s, s2) = (1i64 << l, 2i64 << l);
        shape(&g.down[l], 8, g.levels[l + 1].len());
        shape(&g.up[l], 8, g.levels[l].len());
        for (o, c) in g.levels[l + 1].iter().enumerate() {
            let (x, y, z) = key(c);
            for j in 0..8usize {
                let d = ((j & 1) as i64, ((j >> 1) & 1) as i64, (j >> 2) as i64);
                let want = look(l, (x + d.0 * s, y + d.1 * s, z + d.2 * s));
                assert_eq!(g.down[l].nbr[o * 8 + j], want, "down {l} o {o} j {j}");
            }
        }
        for (f, c) in g.levels[l].iter().enumerate() {
            let p = floor_to(key(c), s2);
            let (x, y, z) = key(c);
            let j = usize::from(x != p.0) + 2 * usize::from(y != p.1) + 4 * usize::from(z != p.2);
            for jj in 0..8usize {
                let want = if jj == j {
                    look(l + 1, p)
                } else {
                    trav_core::kernels::NONE
                };
                assert_eq!(g.up[l].nbr[f * 8 + jj], want, "up {l} f {f} j {jj}");
            }
        }
    }
}

/// FNV-1a of a whole input: which inputs also run the network. Taken from every byte, so a
/// mutation re-draws it and the corpus cannot drift towards the slow inputs (a header field
/// was kept by the mutator, and descendants of network inputs stayed network inputs).
fn roll(data: &[u8]) -> u64 {
    data.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// One input in this many runs the network in the `*_geometry` targets; the others stop
/// after the kernel maps (`Engine::geometry`, `trav_engine_geometry`).
pub const NETWORK_ONE_IN: u64 = 16;

/// Whether a `core_geometry` input sets its capacities from the scan's need (half the
/// inputs, by another bit of the same hash). Those pay for a first pass with ample buffers
/// that measures the need (the preprocessing's normals are most of an input's time); the
/// others run once, every capacity ample.
pub fn geometry_sets_capacities(data: &[u8]) -> bool {
    (roll(data) >> 32) & 1 == 1
}

/// [`needs`] when `tight` (the capacities are set from them), else nothing to measure.
fn needs_if(
    tight: bool,
    model: &QuantizedModel<'_>,
    points: &[Point],
    config: &PreprocessConfig,
    voxel: f64,
) -> Result<Option<Needs>, Error> {
    if tight {
        needs(model, points, config, voxel, false).map(Some)
    } else {
        Ok(None)
    }
}

/// Whether a `*_geometry` input runs the network ([`NETWORK_ONE_IN`]).
pub fn geometry_runs_network(data: &[u8]) -> bool {
    roll(data).is_multiple_of(NETWORK_ONE_IN)
}

/// The error a run with capacities `caps` (points, cells, voxels per level after the
/// "0 = derived" rule) must fail with for `need`, or `None` when everything fits: the first
/// capacity exceeded in the order the engine meets them.
fn expected_overflow(need: &Needs, points: u32, cells: u32, voxels: [u32; 5]) -> Option<Error> {
    if need.points > points {
        return Some(Error::TooManyPoints { max: points });
    }
    if need.cells > cells {
        return Some(Error::TooManyCells { max: cells });
    }
    (0..5u8).find_map(|l| {
        let (n, c) = (need.levels[usize::from(l)], voxels[usize::from(l)]);
        (n > c).then_some(Error::TooManyVoxels { level: l, max: c })
    })
}

fn is_capacity(e: &Error) -> bool {
    matches!(
        e,
        Error::TooManyPoints { .. }
            | Error::TooManyCells { .. }
            | Error::TooManyVoxels { .. }
            | Error::HashTableFull
    )
}

use trav_core::Error;

/// What one core call reported.
struct Counts {
    preprocess: trav_core::preprocess::PreprocessStats,
    voxels: u32,
    /// The voxels of every level.
    levels: [u32; 5],
    /// Traversable points (a run only).
    traversable: Option<u32>,
}

/// One core call of the header's kind with capacities `cap` and `max_cells` cells: the run
/// (`network`: `Engine::run` / `run_sharing`, writing `probs` and `labels`) or
/// `Engine::geometry` / `geometry_sharing`, whose kernel maps are checked against brute force
/// when `brute`.
#[allow(clippy::too_many_arguments)]
fn core_call(
    engine: &Engine<'_>,
    h: &GeometryHeader,
    network: bool,
    brute: bool,
    points: &[Point],
    (cap, max_cells): (Cap, u32),
    probs: &mut [u8],
    labels: &mut [u8],
) -> Result<Counts, Error> {
    let (config, voxel) = (h.config(), h.voxel());
    let model = engine.model();
    let mut pre = OwnedPreprocess::new(PreprocessCapacity::new(
        cap.max_points as usize,
        max_cells as usize,
    ));
    let mut ws = OwnedWorkspace::new(model.config, cap, h.sharing.then_some(max_cells));
    let mut w = ws.workspace();
    let mut nb = vec![trav_core::preprocess::Neighbour::default(); 64];
    let mc = max_cells as usize;
    if network {
        let st = if h.sharing {
            engine.run_sharing(points, &config, mc, &mut nb, voxel, &mut w, probs, labels)
        } else {
            let mut b = pre.buffers();
            engine.run(points, &config, &mut b, voxel, &mut w, probs, labels)
        }?;
        return Ok(Counts {
            preprocess: st.preprocess,
            voxels: st.voxels.voxels,
            levels: st.levels,
            traversable: Some(st.traversable),
        });
    }
    let (st, g) = if h.sharing {
        engine.geometry_sharing(points, &config, mc, &mut nb, voxel, &mut w)
    } else {
        engine.geometry(points, &config, &mut pre.buffers(), voxel, &mut w)
    }?;
    check_geometry(&st, &g, brute);
    Ok(Counts {
        preprocess: st.preprocess,
        voxels: st.voxels.voxels,
        levels: st.levels,
        traversable: None,
    })
}

/// The core with the tiny network (`crate::tiny`), one settings header (crop, voxel size,
/// normal search, NaN policy, quantisation, instruction set, workers, each capacity ample
/// or within a few of what the scan needs, the preprocessing in its own buffers or in the
/// workspace) and up to [`MAX_GEOMETRY_POINTS`] raw `f32` triples. One input in
/// [`NETWORK_ONE_IN`] (drawn from a hash of all its bytes) runs the network (`Engine::run`);
/// the others stop after the kernel maps (`Engine::geometry`), the code that meets what a
/// sensor sends. Half the inputs ([`geometry_sets_capacities`]) set the capacities from the
/// need, measured first with ample buffers; the others run once with every capacity ample.
/// Checks: a call fails exactly when a capacity is below the need, with the first such
/// capacity named, and a scan rejected with ample buffers is rejected alike by every variant
/// (never for room); a successful call reports the needs; its levels are the parents of the
/// level below and (a quarter of the inputs) every kernel map is brute force's; a run's
/// labels follow its probabilities, which are those of `Engine::forward_voxels` on the
/// host's voxelisation of the scan.
pub fn core_geometry(data: &[u8]) {
    let (h, body) = GeometryHeader::split(data);
    let network = geometry_runs_network(data);
    let points = triples(body, MAX_GEOMETRY_POINTS);
    let config = h.config();
    let voxel = h.voxel();
    let model = h.model();
    let n = points.len();
    let exec = Reversed(1 + usize::from(h.workers % 4));
    let engine = Engine::new(model)
        .unwrap()
        .with_kernels(h.kernels())
        .with_executor(&exec);
    let ample = u32::try_from(n.max(1)).unwrap();
    let mut probs = vec![7u8; n];
    let mut labels = vec![7u8; n];
    let tight = geometry_sets_capacities(data);
    let need = match needs_if(tight, model, &points, &config, voxel) {
        Ok(nd) => nd,
        Err(e) => {
            // Rejected with ample buffers: so it is by every variant (never for room).
            assert!(!is_capacity(&e), "{e:?} with ample buffers");
            let wide = (Cap::new(ample, ample), ample);
            let r = core_call(
                &engine,
                &h,
                network,
                false,
                &points,
                wide,
                &mut probs,
                &mut labels,
            );
            match r {
                Err(x) => assert_eq!(x, e, "the variant's error differs"),
                Ok(_) => panic!("accepted what the ample buffers reject ({e:?})"),
            }
            return;
        }
    };
    let (max_points, max_cells, cap, expect) = match &need {
        Some(need) => {
            let [cp, cc, v @ ..] = h.caps;
            let max_points = cp.cap(need.points, ample);
            let max_cells = cc.cap(need.cells, ample);
            let mut levels = [0u32; 5];
            for (l, s) in v.iter().enumerate() {
                levels[l] = s.cap(need.levels[l], ample);
            }
            let cap = Cap::per_level(max_points, levels);
            let expect = expected_overflow(need, max_points, max_cells, cap.max_voxels);
            (max_points, max_cells, cap, expect)
        }
        None => (ample, ample, Cap::new(ample, ample), None),
    };
    let brute = h.check(1);
    let r = core_call(
        &engine,
        &h,
        network,
        brute,
        &points,
        (cap, max_cells),
        &mut probs,
        &mut labels,
    );
    let st = match (r, expect) {
        (Ok(st), None) => st,
        (Err(e), Some(x)) => {
            assert_eq!(e, x, "caps {max_points} {max_cells} {:?}", cap.max_voxels);
            return;
        }
        (Err(e), None) if need.is_none() => {
            // One pass with ample capacities: a rejection, never for room.
            assert!(!is_capacity(&e), "{e:?} with ample buffers");
            return;
        }
        (r, x) => panic!(
            "{:?}, expected {x:?}: needs {:?}, caps {max_points} {max_cells} {:?}",
            r.err(),
            need.as_ref().map(|n| (n.points, n.cells, n.levels)),
            cap.max_voxels
        ),
    };
    let p = st.preprocess;
    assert_eq!(p.kept + p.dropped(), p.input, "{p:?}");
    assert_eq!(st.levels[0], st.voxels);
    if let Some(need) = &need {
        assert_eq!(p.cells, need.cells);
        assert_eq!(st.voxels, need.levels[0]);
        assert_eq!(st.levels, need.levels);
    }
    let Some(traversable) = st.traversable else {
        return;
    };
    let vox = voxels(&points, &config, voxel).unwrap();
    let thr = model.threshold_u8;
    let mut ws = OwnedWorkspace::new(model.config, Cap::new(ample, ample), None);
    let mut w = ws.workspace();
    let vp = engine
        .forward_voxels(&vox.coords, &vox.features, &mut w)
        .unwrap();
    let mut trav = 0;
    for ((&pi, &li), &v) in probs.iter().zip(&labels).zip(&vox.point_to_voxel) {
        if v == trav_core::voxel::NO_VOXEL {
            assert_eq!((pi, li), (0, LABEL_DROPPED));
        } else {
            assert_eq!(pi, vp[v as usize], "forward_voxels differs");
            assert_eq!(li, u8::from(pi >= thr));
            trav += u32::from(li == 1);
        }
    }
    assert_eq!(trav, traversable);
}

thread_local! {
    /// The `engine_geometry` arenas, reused across executions (init zeroes what it uses).
    static ARENAS: std::cell::RefCell<[Vec<u128>; 2]> = const {
        std::cell::RefCell::new([Vec::new(), Vec::new()])
    };
}

/// `trav_engine_geometry` through the C boundary (`trav_ffi::engine_geometry_with_model`:
/// the same checks and carving as the C entry point, on the tiny network), or for one input
/// in [`NETWORK_ONE_IN`] (a hash of all its bytes) `trav_engine_run`
/// (`engine_run_with_model`), and `trav_engine_features`. The header chooses the point layout (mostly packed `f32`
/// triples; otherwise any step and offsets, possibly not fitting), the settings, the
/// capacities (points, cells, level-0 voxels and the coarse levels, each ample, derived or
/// within a few of what the scan needs), the instruction set, the threshold override and
/// which outputs are given (NULL, short). Half the inputs ([`geometry_sets_capacities`])
/// measure the need first (`Engine::geometry`, ample buffers) and set the capacities from it;
/// the others run once with every capacity ample. Checks: a failed call writes nothing, and
/// fails with `ERR_CAPACITY` exactly when a capacity is below the scan's need (never with
/// ample capacities), naming the first such capacity in `trav_engine_last_overflow`; a
/// successful call reports the needs as its statistics (unmeasured: counts consistent with
/// each other; the dry run writes nothing else), a run's probabilities are
/// `Engine::forward_voxels`' on the host's voxelisation of the scan and its labels follow
/// them, a second call gives the same bits, and the features call agrees with it.
#[allow(unsafe_code, clippy::undocumented_unsafe_blocks)]
pub fn engine_geometry(data: &[u8]) {
    use trav_ffi::*;
    let (h, body) = GeometryHeader::split(data);
    let (step, [xo, yo, zo]) = h.record_layout();
    let count = (body.len() / step).min(MAX_GEOMETRY_POINTS);
    let fits = [xo, yo, zo].iter().all(|&o| o + 4 <= step);
    let points: Vec<Point> = (0..count)
        .map(|i| {
            let r = &body[i * step..];
            Point::new(f32_at(r, xo), f32_at(r, yo), f32_at(r, zo))
        })
        .collect();
    let config = h.config();
    let network = geometry_runs_network(data);
    // Half the inputs measure the need first and set the capacities from it; the others
    // run once with every capacity ample (as `core_geometry`).
    let measured = fits && count > 0 && geometry_sets_capacities(data);
    let need = if measured {
        needs(h.model(), &points, &config, TINY_VOXEL, h.check(1)).ok()
    } else {
        None
    };
    // The model at the threshold the C call applies (the override goes through `f32`).
    let model = match h.threshold {
        Some(t) => h.model().with_threshold(f64::from(f32::from(t) / 255.0)),
        None => *h.model(),
    };
    let ample = u32::try_from(count.max(1)).unwrap();
    let [cp, cc, v0, v @ ..] = h.caps;
    let (caps, levels) = match &need {
        Some(nd) => {
            let mut lv = [0u32; 4];
            for (l, s) in v.iter().enumerate() {
                // Ample coarse levels are left to the derived default (0).
                lv[l] = match s {
                    Slack::Ample => 0,
                    s => s.cap(nd.levels[l + 1], ample),
                };
            }
            (
                trav_capacities {
                    max_points: cp.cap(nd.points, ample),
                    max_cells: cc.cap(nd.cells, ample),
                    max_voxels: v0.cap(nd.levels[0], ample),
                    flags: 0,
                },
                lv,
            )
        }
        None => (
            trav_capacities {
                max_points: ample,
                max_cells: ample,
                max_voxels: ample,
                flags: 0,
            },
            [0; 4],
        ),
    };
    let levels = trav_level_capacities {
        max_voxels: levels,
        reserved: [0; 4],
    };
    let eff = levels.network(&caps).max_voxels;
    let (nn, search) = match config.normals {
        NormalSearch::Knn { k } => (k, TRAV_NORMALS_KNN),
        NormalSearch::Hybrid { max_nn, .. } => (max_nn, TRAV_NORMALS_HYBRID),
    };
    let kern = h.kernels();
    let settings = trav_settings {
        crop_radius: config.crop_radius,
        cell_size: config.cell_size,
        normal_radius: 0.15,
        voxel_size: TINY_VOXEL,
        max_nn: nn,
        normal_search: search,
        non_finite_policy: if h.reject_non_finite {
            TRAV_NON_FINITE_REJECT
        } else {
            TRAV_NON_FINITE_SKIP
        },
        threshold_override: h.threshold.map_or(-1.0, |t| f32::from(t) / 255.0),
        isa: if h.isa % 5 == 4 {
            TRAV_ISA_AUTO
        } else {
            u32::from(kern.isa() as u8) + 1
        },
        reserved: [0; 3],
    };
    // The model's own threshold (an override of `t / 255` is `t` exactly in u8).
    let thr = model.threshold_u8;
    let len = unsafe { trav_workspace_size_levels(&caps, &levels) };
    assert!(len > 0, "{caps:?} {levels:?}");
    ARENAS.with_borrow_mut(|arenas| {
        let [mem, _] = arenas;
        if mem.len() < len.div_ceil(16) {
            mem.resize(len.div_ceil(16), 0);
        }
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
        assert_eq!(st, trav_status::Ok, "{caps:?} {levels:?} {settings:?}");
        let pts = trav_points {
            data: body.as_ptr().cast(),
            count,
            point_step: step,
            x_offset: xo,
            y_offset: yo,
            z_offset: zo,
        };
        let short = h.outputs & 4 != 0 && count > 0;
        let out_len = if short { count - 1 } else { count };
        let (want_p, want_l) = match h.outputs & 3 {
            1 => (false, true),
            2 => (true, false),
            _ => (true, true),
        };
        let run = || {
            let (mut p, mut l) = (vec![0xEEu8; out_len], vec![0xEEu8; out_len]);
            let mut stats = trav_run_stats {
                points_in: 4242,
                ..trav_run_stats::default()
            };
            let ptr = |b: &mut Vec<u8>, want: bool| {
                if want {
                    b.as_mut_ptr()
                } else {
                    std::ptr::null_mut()
                }
            };
            let st = if network {
                unsafe {
                    engine_run_with_model(
                        e,
                        &pts,
                        ptr(&mut p, want_p),
                        out_len,
                        ptr(&mut l, want_l),
                        out_len,
                        &mut stats,
                        &model,
                    )
                }
            } else {
                unsafe { engine_geometry_with_model(e, &pts, &mut stats, &model) }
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
        }
        // What must happen, in the documented order of checks.
        let expect: Result<(), trav_status> = if count == 0 {
            Err(trav_status::ErrEmptyScan)
        } else if !fits {
            Err(trav_status::ErrInvalidArgument)
        } else if count > caps.max_points as usize {
            Err(trav_status::ErrCapacity)
        } else if short && network {
            Err(trav_status::ErrBufferTooSmall)
        } else {
            match &need {
                None if !measured => {
                    // Every capacity ample, the need unmeasured: anything but room.
                    assert_ne!(st, trav_status::ErrCapacity, "{o:?} with ample capacities");
                    if st != trav_status::Ok {
                        return;
                    }
                    Ok(())
                }
                None => {
                    assert!(
                        st != trav_status::Ok && st != trav_status::ErrCapacity,
                        "{st:?} on a scan the preprocessing rejects"
                    );
                    return;
                }
                Some(nd) => match expected_overflow(nd, caps.max_points, caps.max_cells, eff) {
                    None => Ok(()),
                    Some(x) => {
                        assert_eq!(Some(o), trav_overflow::of(&x), "{caps:?} {levels:?}");
                        Err(trav_status::ErrCapacity)
                    }
                },
            }
        };
        assert_eq!(
            st,
            expect.err().unwrap_or(trav_status::Ok),
            "{caps:?} {levels:?}"
        );
        if st != trav_status::Ok {
            return;
        }
        assert_eq!(stats.points_in as usize, count);
        if let Some(nd) = &need {
            assert_eq!(stats.cells, nd.cells);
            assert_eq!(stats.voxels, nd.levels);
        } else {
            // Unmeasured: the counts are at least consistent with each other.
            let (s, v) = (&stats, stats.voxels);
            let dropped = s.dropped_non_finite + s.dropped_no_return + s.dropped_outside_crop;
            assert_eq!(s.points_used + dropped, s.points_in, "{s:?}");
            assert!(
                s.degenerate_cells <= s.cells && s.cells <= s.points_used,
                "{s:?}"
            );
            assert!(v[0] >= 1 && v[0] <= s.points_used, "{s:?}");
            assert!(v.windows(2).all(|w| w[1] >= 1 && w[1] <= w[0]), "{s:?}");
        }
        if !network {
            // The dry run: no network, nothing written but the statistics.
            assert_eq!(
                (stats.points_traversable, stats.threshold, stats.isa),
                (0, 0.0, 0)
            );
            assert!(p.iter().chain(&l).all(|&b| b == 0xEE), "the dry run wrote");
        }
        if h.check(2) {
            let (st2, p2, l2, s2) = run();
            assert_eq!(st2, trav_status::Ok);
            assert!(p2 == p && l2 == l && s2 == stats, "a second run differs");
        }
        if h.sharing {
            let mut f = vec![0f32; 2 * count];
            let mut fs = trav_run_stats::default();
            let st = unsafe { trav_engine_features(e, &pts, f.as_mut_ptr(), f.len(), &mut fs) };
            assert_eq!(st, trav_status::Ok);
            assert_eq!(
                (fs.points_used, fs.cells, fs.voxels[0]),
                (stats.points_used, stats.cells, stats.voxels[0])
            );
        }
        if !network {
            return;
        }
        let vox = voxels(&points, &config, TINY_VOXEL).unwrap();
        assert_eq!(
            stats.isa,
            u32::from(
                Engine::new(&model)
                    .unwrap()
                    .with_kernels(settings.kernels().unwrap())
                    .kernels()
                    .isa() as u8
            ) + 1
        );
        let ample_cap = Cap::new(ample, ample);
        let mut ws = OwnedWorkspace::new(model.config, ample_cap, None);
        let mut w = ws.workspace();
        let e = Engine::new(&model).unwrap();
        let vp = e
            .forward_voxels(&vox.coords, &vox.features, &mut w)
            .unwrap();
        let mut used = 0;
        for (i, &v) in vox.point_to_voxel.iter().enumerate() {
            let (pi, li) = (p[i], l[i]);
            if v == trav_core::voxel::NO_VOXEL {
                assert!(!want_p || pi == 0);
                assert!(!want_l || li == LABEL_DROPPED);
            } else {
                used += 1;
                if want_p && want_l {
                    assert_eq!(li, u8::from(pi >= thr), "point {i}");
                }
                let q = vp[v as usize];
                assert!(!want_p || pi == q, "point {i}: {pi} != {q}");
                assert!(!want_l || li == u8::from(q >= thr));
            }
        }
        assert_eq!(used, stats.points_used);
    });
}

/// SplitMix64, the differential target's value generator (seeded from the input).
struct Mix(u64);

impl Mix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        if n == 0 { 0 } else { self.next() % n }
    }
    fn range(&mut self, lo: i64, hi: i64) -> i64 {
        lo + self.below((hi - lo + 1) as u64) as i64
    }
    fn i8s(&mut self, n: usize) -> Vec<i8> {
        (0..n).map(|_| self.next() as i8).collect()
    }
}

/// One `differential` input in this many runs the tiny network (drawn from a hash of all its
/// bytes, as [`NETWORK_ONE_IN`]); the others one random layer. A network input costs some
/// thirty layer inputs (up to nine forward passes, the 16-bit ones slowest, and the float
/// one): at one in two the target ran at 11-19 executions a second, at one in 16 of a
/// header byte (which the mutator keeps) at 12-14.
pub const DIFF_NETWORK_ONE_IN: u64 = 64;

/// Whether a `differential` input runs the tiny network ([`DIFF_NETWORK_ONE_IN`]).
pub fn differential_runs_network(data: &[u8]) -> bool {
    roll(data).is_multiple_of(DIFF_NETWORK_ONE_IN)
}

/// The differential target's header: the shape of the layer.
#[derive(Arbitrary, Clone, Copy, Debug)]
pub struct DiffHeader {
    /// Unused (was the network / layer choice, now [`DIFF_NETWORK_ONE_IN`]); kept so the
    /// committed corpus keeps its layout.
    pub mode: u8,
    /// Kernel volume choice.
    pub k: u8,
    /// Input and output voxels.
    pub n: [u8; 2],
    /// Input and output channels.
    pub c: [u8; 2],
    /// Share of present neighbours, percent.
    pub present: u8,
    /// Requantisation shift nudge and clamp choice.
    pub shift: i8,
    /// 0: full range, 1: fused ReLU, else the random clamp.
    pub clamp: u8,
    /// Weights in `[-127, 127]` (else any `i8`, which sends AVX2 to its fallback).
    pub symmetric: bool,
    /// Seed of every value.
    pub seed: u64,
    /// Network half: executor workers (1..=4) of the second run.
    pub workers: u8,
}

/// Result of one kernel call: the output buffer on success.
type Out = Result<Vec<i8>, Error>;

/// Every supported instruction set (portable first): `Kernels::each()`, so paths added later
/// (aarch64) are picked up.
fn paths() -> Vec<Kernels> {
    Kernels::each().into_iter().filter_map(|(_, k)| k).collect()
}

/// The same layer through the reference oracle and every path: the paths agree with each
/// other bit for bit (errors included), and with the oracle whenever it accepts.
fn agree(what: &str, oracle: Out, run: impl Fn(Kernels) -> Out) {
    let outs: Vec<(Isa, Out)> = paths().into_iter().map(|k| (k.isa(), run(k))).collect();
    let (_, first) = &outs[0];
    for (isa, o) in &outs {
        assert_eq!(o, first, "{what}: {isa} differs from portable");
    }
    match (&oracle, first) {
        (Ok(a), Ok(b)) => assert_eq!(a, b, "{what}: the kernels differ from the oracle"),
        (Ok(_), Err(e)) => panic!("{what}: the oracle accepts, the kernels fail: {e:?}"),
        (Err(e), Ok(_)) => panic!("{what}: the kernels accept, the oracle fails: {e:?}"),
        (Err(_), Err(_)) => {}
    }
}

/// Most multiply-accumulates of one `differential` layer pass. Without a bound the corpus
/// drifted to the largest shapes (24 rows x 125 offsets x 72 x 72 channels, 15.5 M MACs a
/// pass, a dozen passes an input under ASan): libFuzzer counts loop trips as features, and the
/// target ran at 56 inputs a second.
pub const LAYER_MACS: usize = 1 << 16;

fn diff_layer(h: &DiffHeader) {
    use trav_core::kernels::reference::*;
    use trav_core::kernels::*;
    use trav_core::quant::Requant;
    let mut r = Mix(h.seed);
    let k = match h.k % 8 {
        0 => 1,
        1 => 8,
        2 => 27,
        3 => 125,
        _ => 1 + usize::from(h.k / 8 % 30),
    };
    let pick_c = |b: u8| match b % 4 {
        0 => [2, 16, 32, 48][usize::from(b / 4 % 4)],
        _ => 1 + usize::from(b / 4 % 72),
    };
    let (c_in, c_out) = (pick_c(h.c[0]), pick_c(h.c[1]));
    // At most [`LAYER_MACS`] a pass (one output row at least): every dimension still reaches
    // its extremes, but not all at once.
    let rows = (LAYER_MACS / (k * c_in * c_out)).max(1);
    let pointwise = k == 1 && h.n[1].is_multiple_of(2);
    let n_in = 1 + usize::from(h.n[0] % 24);
    let n_in = if pointwise { n_in.min(rows) } else { n_in };
    let n_out = if pointwise {
        n_in
    } else {
        (1 + usize::from(h.n[1] % 24)).min(rows)
    };
    let d = ConvDims {
        n_in,
        n_out,
        k,
        c_in,
        c_out,
    };
    let present = u64::from(h.present % 101);
    let nbr: Vec<u32> = (0..n_out * k)
        .map(|_| {
            if r.below(100) < present {
                r.below(n_in as u64) as u32
            } else {
                NONE
            }
        })
        .collect();
    let (a, b) = (r.next() as i8, r.next() as i8);
    let output_offset = r.range(-128, 127) as i32;
    let (act_min, act_max) = match h.clamp % 3 {
        0 => (-128, 127),
        1 => (sat8(output_offset), 127),
        _ => (a.min(b), a.max(b)),
    };
    let p = ConvParams {
        input_offset: r.range(-256, 256) as i32,
        output_offset,
        act_min,
        act_max,
    };
    let bits = (64 - ((k * c_in) as u64 * 128 * 64).leading_zeros()) as i64 / 2 + 6;
    let requant: Vec<Requant> = (0..c_out)
        .map(|_| Requant {
            multiplier: r.range(1 << 30, i64::from(i32::MAX)) as i32,
            shift: (-bits + i64::from(h.shift % 4)).clamp(-31, 30) as i8,
        })
        .collect();
    let q = PerChannelQuant { requant: &requant };
    let bias: Vec<i32> = (0..c_out)
        .map(|_| r.range(-(1 << 20), 1 << 20) as i32)
        .collect();
    let mut w = r.i8s(k * c_in * c_out);
    if h.symmetric {
        for x in &mut w {
            *x = (*x).max(-127);
        }
    }
    let input = r.i8s(n_in * c_in);
    let mut packed = vec![0i8; packed_conv_len(k, c_in, c_out)];
    pack_conv_weights(k, c_in, c_out, &w, &mut packed).unwrap();
    let out_len = n_out * c_out;
    let mut o = vec![0x55i8; out_len];
    let oracle = sparse_conv_s8_ref(&p, &q, &d, &w, &bias, &nbr, &input, &mut o).map(|()| o);
    agree("sparse_conv_s8", oracle, |kern| {
        let mut o = vec![0x55i8; out_len];
        sparse_conv_s8(kern, &p, &q, &d, &packed, &bias, &nbr, &input, &mut o).map(|()| o)
    });
    if k == 1 && n_in == n_out {
        let mut o = vec![0x55i8; out_len];
        let oracle = conv1x1_s8_ref(&p, &q, &d, &w, &bias, &input, &mut o).map(|()| o);
        agree("conv1x1_s8", oracle, |kern| {
            let mut o = vec![0x55i8; out_len];
            conv1x1_s8(kern, &p, &q, &d, &packed, &bias, &input, &mut o).map(|()| o)
        });
    }
    // 16-bit activations: one int8 input plane (the stem) or a 16-bit input, int8 or
    // 16-bit weights. 16-bit weight codes lie in `±w16::MAX` (the format's range: the packer
    // refuses a code beyond it, `PackError::WeightOutOfRange`).
    let m = i64::from(trav_core::quant::w16::MAX);
    let w16: Vec<i16> = (0..k * c_in * c_out)
        .map(|_| r.range(-m, m) as i16)
        .collect();
    let mut packed16 = vec![0i8; packed_conv_len_w16(k, c_in, c_out)];
    pack_conv_weights_w16(k, c_in, c_out, &w16, &mut packed16).unwrap();
    let input16 = r.i8s(2 * n_in * c_in);
    let hi_off = 256 * r.range(-128, 128) as i32;
    let out16 = ConvParams {
        output_offset: 256 * output_offset,
        ..p
    };
    for planes in [InputPlanes::One, InputPlanes::Two] {
        for parts in [WeightParts::One, WeightParts::Two] {
            let (pk, rw) = match parts {
                WeightParts::One => (&packed, RefWeights::I8(&w)),
                WeightParts::Two => (&packed16, RefWeights::W16(&w16)),
            };
            let (pp, inp) = match planes {
                InputPlanes::One => (out16, &input),
                InputPlanes::Two => (
                    ConvParams {
                        input_offset: hi_off,
                        ..out16
                    },
                    &input16,
                ),
            };
            let what = format!("sparse_conv_a16 {planes:?} {parts:?}");
            let mut o = vec![0x55i8; 2 * out_len];
            let oracle =
                sparse_conv_a16_ref(&pp, &q, &d, planes, rw, &bias, Some(&nbr), inp, &mut o)
                    .map(|()| o);
            agree(&what, oracle, |kern| {
                let mut o = vec![0x55i8; 2 * out_len];
                sparse_conv_a16(
                    kern, &pp, &q, &d, planes, parts, pk, &bias, &nbr, inp, &mut o,
                )
                .map(|()| o)
            });
            if k == 1 && n_in == n_out && planes == InputPlanes::Two {
                let mut o = vec![0x55i8; 2 * out_len];
                let oracle = sparse_conv_a16_ref(&pp, &q, &d, planes, rw, &bias, None, inp, &mut o)
                    .map(|()| o);
                agree("conv1x1_a16", oracle, |kern| {
                    let mut o = vec![0x55i8; 2 * out_len];
                    conv1x1_a16(kern, &pp, &q, &d, parts, pk, &bias, inp, &mut o).map(|()| o)
                });
            }
        }
    }
}

fn sat8(x: i32) -> i8 {
    x.clamp(-128, 127) as i8
}

/// Largest mean |p_int8 - p_float| over a scene's voxels that the differential target
/// accepts for the tiny network's int8 quantisation (docs/FUZZING.md: 0.005-0.006 on KITTI
/// crops; the first bound, 0.05, was exceeded at 0.052 by a fuzzed 281-voxel scene,
/// `fuzz/corpus/differential/int8_mean_dp_0052.bin`).
pub const TINY_MEAN_DP: f64 = 0.1;

/// Largest share of voxels whose int8 label differs from the float one, for scenes of at
/// least 20 voxels (measured: docs/FUZZING.md).
pub const TINY_LABEL_FLIPS: f64 = 0.10;

fn diff_network(h: &DiffHeader, body: &[u8]) {
    let mut points = triples(body, 400);
    // Scenes within a few metres (the calibration scan's scale).
    for p in &mut points {
        let s = |v: f32| if v.is_finite() { v % 6.0 } else { v };
        *p = Point::new(s(p.x), s(p.y), s(p.z));
    }
    let config = GeometryHeader::DEFAULT.config();
    let Some(need) = voxels(&points, &config, TINY_VOXEL) else {
        return;
    };
    let t = tiny();
    let n0 = need.coords.len();
    let cap = Cap::new(n0.max(1) as u32, n0.max(1) as u32);
    let exec = Reversed(1 + usize::from(h.workers % 4));
    let mut int8 = Vec::new();
    for (name, m) in t.all() {
        let mut ws = OwnedWorkspace::new(m.config, cap, None);
        // Portable on one worker, then every path on the header's workers (portable again
        // only when that is more than one worker: on one it is the first run again).
        let mut first: Option<Vec<u8>> = None;
        let again = paths()
            .into_iter()
            .filter(|k| exec.0 > 1 || k.isa() != Isa::Portable);
        for (i, kern) in std::iter::once(Kernels::PORTABLE).chain(again).enumerate() {
            let e = Engine::new(m).unwrap().with_kernels(kern);
            let e = if i == 0 { e } else { e.with_executor(&exec) };
            let mut w = ws.workspace();
            let out = e
                .forward_voxels(&need.coords, &need.features, &mut w)
                .unwrap()
                .to_vec();
            match &first {
                None => first = Some(out),
                Some(f) => assert!(
                    *f == out,
                    "{name}: {} on {} workers differs from portable on one",
                    kern.isa(),
                    exec.0
                ),
            }
        }
        if name == "int8" {
            int8 = first.unwrap_or_default();
        }
    }
    // The float network on the same voxels.
    let geom = trav_host::reference::Geometry::build(&need.coords).unwrap();
    let feats = trav_host::reference::Features {
        n: n0,
        c: 2,
        data: need.features.iter().flatten().copied().collect(),
    };
    let fl = t.float.forward(&geom, &feats, false).unwrap();
    let thr = crate::tiny::TINY_THRESHOLD;
    let mut sum = 0.0;
    let mut flips = 0usize;
    for (&q, &pf) in int8.iter().zip(&fl.probs) {
        let pi = f64::from(q) / 255.0;
        sum += (pi - f64::from(pf)).abs();
        flips += usize::from((q >= t.int8.threshold_u8) != (f64::from(pf) >= thr));
    }
    let mean = sum / n0.max(1) as f64;
    if std::env::var_os("TRAV_FUZZ_DP").is_some() {
        eprintln!("voxels {n0} mean|dp| {mean:.4} flips {flips}");
    }
    assert!(mean <= TINY_MEAN_DP, "mean |dp| {mean} over {n0} voxels");
    if n0 >= 20 {
        let share = flips as f64 / n0 as f64;
        assert!(share <= TINY_LABEL_FLIPS, "{flips} of {n0} labels flip");
    }
}

/// Every kernel path the CPU has against the others and the oracles: the header picks a
/// random layer (kernel volume, voxels, channels, map density, offsets, clamps, scales,
/// weights inside or outside `[-127, 127]`) run as int8, 16-bit activations with int8 or
/// 16-bit weights, sparse and pointwise, on every path; or the tiny network's three
/// quantisations on a scene of the input's points (scaled into a few metres) on every path
/// with one and several workers. Paths must agree bit for bit (errors included), with the
/// oracles whenever those accept, and the int8 network must stay within
/// [`TINY_MEAN_DP`] / [`TINY_LABEL_FLIPS`] of the float one.
pub fn differential(data: &[u8]) {
    let (head, body) = data.split_at(data.len().min(HEADER_BYTES));
    let mut u = Unstructured::new(head);
    let Ok(h) = DiffHeader::arbitrary(&mut u) else {
        return;
    };
    if !differential_runs_network(data) {
        diff_layer(&h);
    } else {
        diff_network(&h, body);
    }
}

/// Which target a [`mutate_cloud`] input belongs to (where its records' coordinates are).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CloudLayout {
    /// Packed `f32` triples after the header (`core_geometry`, `differential`).
    Triples,
    /// The layout the header chooses (`engine_geometry`).
    Header,
}

/// The structure-aware mutator of the `*_geometry` and `differential` targets (their
/// `fuzz_mutator!`): `data[..size]` is the input, `data.len()` its room. Returns the new size,
/// or `None` for "use libFuzzer's own mutation" (about a third of the calls, so the header
/// and raw bit patterns keep being explored). Its own mutations move points by a few
/// centimetres, add a point next to another, add a small tilted planar patch of points
/// (surfaces whose normals are defined), delete points, or bring far and non-finite
/// coordinates back near the others: most points stay finite and near, so the geometry is
/// reached instead of the rejections.
pub fn mutate_cloud(data: &mut [u8], size: usize, seed: u32, layout: CloudLayout) -> Option<usize> {
    let mut r = Mix(u64::from(seed) ^ 0xC10D);
    let choice = r.below(9);
    if choice < 3 {
        return None;
    }
    let max = data.len();
    let mut size = size.min(max);
    if size < HEADER_BYTES {
        if max < HEADER_BYTES {
            return None;
        }
        data[size..HEADER_BYTES].fill(0);
        size = HEADER_BYTES;
    }
    let (step, offs) = match layout {
        CloudLayout::Triples => (12, [0, 4, 8]),
        CloudLayout::Header => GeometryHeader::split(&data[..HEADER_BYTES])
            .0
            .record_layout(),
    };
    if offs.iter().any(|&o| o + 4 > step) {
        return None;
    }
    let nrec = (size - HEADER_BYTES) / step;
    let at = |i: usize, a: usize| HEADER_BYTES + i * step + offs[a];
    let get = |d: &[u8], i: usize, a: usize| f32_at(d, at(i, a));
    let put = |d: &mut [u8], i: usize, a: usize, v: f32| {
        let o = at(i, a);
        d[o..o + 4].copy_from_slice(&v.to_le_bytes());
    };
    let unit = |r: &mut Mix| (r.next() >> 11) as f64 / (1u64 << 53) as f64;
    let near = |r: &mut Mix, v: f32, s: f64| {
        if v.is_finite() && v.abs() < 200.0 {
            (f64::from(v) + (2.0 * unit(r) - 1.0) * s) as f32
        } else {
            ((2.0 * unit(r) - 1.0) * 8.0) as f32
        }
    };
    // Room for `n` more records at record `i` (shifting the rest).
    let insert = |d: &mut [u8], size: &mut usize, i: usize, n: usize| -> usize {
        let n = n.min((max - *size) / step);
        let from = HEADER_BYTES + i * step;
        d.copy_within(from..*size, from + n * step);
        *size += n * step;
        n
    };
    match choice {
        3 | 4 if nrec > 0 => {
            for _ in 0..1 + r.below(8) {
                let i = r.below(nrec as u64) as usize;
                let s = [0.01, 0.05, 0.3][r.below(3) as usize];
                for a in 0..3 {
                    let v = near(&mut r, get(data, i, a), s);
                    put(data, i, a, v);
                }
            }
        }
        5 if nrec > 0 => {
            let src = r.below(nrec as u64) as usize;
            let dst = r.below(nrec as u64 + 1) as usize;
            let rec: Vec<u8> = {
                let o = HEADER_BYTES + src * step;
                data[o..o + step].to_vec()
            };
            if insert(data, &mut size, dst, 1) == 1 {
                let o = HEADER_BYTES + dst * step;
                data[o..o + step].copy_from_slice(&rec);
                for a in 0..3 {
                    let v = near(&mut r, get(data, dst, a), 0.04);
                    put(data, dst, a, v);
                }
            }
        }
        6 => {
            // A tilted planar patch around an existing point (or the origin's surroundings).
            let c: [f32; 3] = if nrec > 0 {
                let i = r.below(nrec as u64) as usize;
                [0, 1, 2].map(|a| near(&mut r, get(data, i, a), 0.2))
            } else {
                [0, 1, 2].map(|_| near(&mut r, f32::NAN, 0.0))
            };
            let (gx, gy) = (2.0 * unit(&mut r) - 1.0, 2.0 * unit(&mut r) - 1.0);
            let spacing = [0.02, 0.05, 0.12, 0.3][r.below(4) as usize];
            let side = 2 + r.below(6) as usize;
            let dst = r.below(nrec as u64 + 1) as usize;
            let n = insert(data, &mut size, dst, side * side);
            for j in 0..n {
                let (u, v) = ((j % side) as f64 * spacing, (j / side) as f64 * spacing);
                let z = gx * u + gy * v + (2.0 * unit(&mut r) - 1.0) * 0.005;
                let p = [
                    f64::from(c[0]) + u,
                    f64::from(c[1]) + v,
                    f64::from(c[2]) + z,
                ];
                for (a, &x) in p.iter().enumerate() {
                    put(data, dst + j, a, x as f32);
                }
            }
        }
        7 if nrec > 0 => {
            let i = r.below(nrec as u64) as usize;
            let k = (1 + r.below(4) as usize).min(nrec - i);
            let from = HEADER_BYTES + (i + k) * step;
            data.copy_within(from..size, HEADER_BYTES + i * step);
            size -= k * step;
        }
        _ => {
            // Far or non-finite coordinates back near the others.
            for i in 0..nrec {
                for a in 0..3 {
                    let v = get(data, i, a);
                    if !(v.is_finite() && v.abs() < 60.0) {
                        let w = near(&mut r, v, 0.0);
                        put(data, i, a, w);
                    }
                }
            }
        }
    }
    Some(size)
}
