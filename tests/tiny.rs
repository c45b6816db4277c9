//! A tiny MinkUNet for the fast fuzz targets (`*_geometry`, `differential`): MinkUNet34C's
//! layer graph (the same 63 convolutions, blocks, skips and levels) with a few channels,
//! its own seeded synthetic weights (`trav_weights_gen::synthetic`), calibrated once on a
//! crop of a bundled KITTI scan and quantised three ways (int8, 16-bit activations, 16-bit
//! weights), so one forward pass costs well under a millisecond and the fuzzer spends its
//! time in the geometry, capacity and boundary code. Built once per process; test-only.
//!
//! Also owned buffers for the core's preprocessing and network workspace, sized from the
//! core's own length functions (no host CLI code involved).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::OnceLock;

use trav_core::model::{MinkUNetConfig, QuantizedModel};
use trav_core::preprocess::{Neighbour, PreprocessBuffers, PreprocessCapacity};
use trav_core::voxel::{Slot, VoxelCoord};
use trav_core::workspace::{NetworkCapacity, Workspace, lengths, lengths_sharing};
use trav_host::int8::HostModel;
use trav_host::reference::FloatModel;
use trav_weights_gen::quantize::{ActivationFormat, WeightFormat, plan_with_format};

/// The tiny architecture: MinkUNet34C's blocks per stage, 4 to 8 channels.
pub const TINY: MinkUNetConfig = MinkUNetConfig {
    planes: [2, 2, 3, 4, 3, 2, 2, 2],
    init_dim: 2,
    ..MinkUNetConfig::MINKUNET34C
};

/// Seed of the tiny network's synthetic weights.
pub const TINY_SEED: u64 = 27;

/// Decision threshold of the tiny models.
pub const TINY_THRESHOLD: f64 = 0.5;

/// The voxel size the tiny models run at: the compiled-in model's, which the C ABI requires.
pub const TINY_VOXEL: f64 = trav_core::weights::VOXEL_SIZE;

/// The three quantisations of the tiny network and its float reference.
pub struct TinyModels {
    /// int8 activations and weights.
    pub int8: QuantizedModel<'static>,
    /// 16-bit activations, int8 weights.
    pub a16: QuantizedModel<'static>,
    /// 16-bit activations and weights.
    pub w16: QuantizedModel<'static>,
    /// The float network the three were quantised from.
    pub float: FloatModel,
    /// The owners of the three models' data (kept reachable: no leak for the sanitizer).
    _owners: [&'static HostModel; 3],
}

impl TinyModels {
    /// The quantised models, int8 first.
    pub fn all(&self) -> [(&'static str, &QuantizedModel<'static>); 3] {
        [("int8", &self.int8), ("a16", &self.a16), ("w16", &self.w16)]
    }
}

/// The model over `hm`, which lives as long as the process (returned too, so it stays
/// reachable).
fn leak(hm: HostModel) -> (QuantizedModel<'static>, &'static HostModel) {
    let hm: &'static HostModel = Box::leak(Box::new(hm));
    let convs = Box::leak(hm.convs().into_boxed_slice());
    (hm.model(convs), hm)
}

/// The tiny models (built on first use: seeded weights, a min-max calibration over the
/// first 12 m of `data/semantickitti/sequences/00/velodyne/000000.bin`, three plans).
pub fn tiny() -> &'static TinyModels {
    static MODELS: OnceLock<TinyModels> = OnceLock::new();
    MODELS.get_or_init(|| {
        let ck = trav_weights_gen::synthetic::synthetic_checkpoint(&TINY, TINY_SEED);
        let float = FloatModel::from_checkpoint(TINY, &ck).unwrap();
        let scan = crate::data("semantickitti/sequences/00/velodyne/000000.bin");
        let pre = trav_host::cli::features::PreprocessArgs {
            crop: 12.0,
            cell: trav_core::preprocess::config::DEFAULT_CELL_SIZE,
            normal_radius: trav_core::preprocess::config::DEFAULT_NORMAL_RADIUS,
            max_nn: trav_core::preprocess::config::DEFAULT_MAX_NN,
            knn: None,
            reject_non_finite: false,
        };
        let mut col = trav_weights_gen::calibrate::Collector::default();
        trav_host::cli::calibrate::collect_scan(&float, &scan, TINY_VOXEL, &pre, &mut col).unwrap();
        let ranges = col
            .finish(trav_weights_gen::calibrate::Method::MinMax, TINY_VOXEL)
            .ranges();
        let plan = |a: ActivationFormat, w: WeightFormat| {
            let p = plan_with_format(&ck, &TINY, &ranges, TINY_THRESHOLD, a, w).unwrap();
            leak(HostModel::new(p))
        };
        let wide = ActivationFormat::a16(ActivationFormat::A16_RANGE_SCALE);
        let wide_weights = WeightFormat {
            bits: 16,
            ..WeightFormat::INT8
        };
        let (int8, h0) = plan(ActivationFormat::INT8, WeightFormat::INT8);
        let (a16, h1) = plan(wide, WeightFormat::INT8);
        let (w16, h2) = plan(wide, wide_weights);
        TinyModels {
            int8,
            a16,
            w16,
            float,
            _owners: [h0, h1, h2],
        }
    })
}

/// Buffers of dropped [`OwnedPreprocess`] and [`OwnedWorkspace`] values of this thread,
/// handed to the next ones (cleared and filled as fresh ones are): a fuzz target builds
/// several per input, and fresh MB-sized allocations cost it page faults and the address
/// sanitizer's bookkeeping on every execution (about an eighth of `core_geometry`'s time,
/// perf). The bytes a run sees are the same; only the allocations are reused.
#[derive(Default)]
struct Spare {
    slots: Vec<Vec<Slot>>,
    coords: Vec<Vec<VoxelCoord>>,
    words: Vec<Vec<u32>>,
    act: Vec<Vec<i8>>,
    wide: Vec<Vec<i32>>,
    feats: Vec<Vec<[f32; 2]>>,
    bytes: Vec<Vec<u8>>,
    neighbours: Vec<Vec<Neighbour>>,
}

thread_local! {
    static SPARE: std::cell::RefCell<Spare> = std::cell::RefCell::new(Spare::default());
}

/// At most this many spare buffers of each kind are kept.
const SPARE_KEEP: usize = 4;

/// A buffer of `n` copies of `fill`, reusing a spare one of this thread when there is one.
fn take<T: Clone>(pick: impl FnOnce(&mut Spare) -> &mut Vec<Vec<T>>, n: usize, fill: T) -> Vec<T> {
    let mut v = SPARE
        .try_with(|s| pick(&mut s.borrow_mut()).pop())
        .ok()
        .flatten()
        .unwrap_or_default();
    v.clear();
    v.resize(n, fill);
    v
}

/// Keeps `v` for [`take`] (dropped instead when enough are kept or the thread is ending).
fn give<T>(pick: impl FnOnce(&mut Spare) -> &mut Vec<Vec<T>>, v: Vec<T>) {
    let _ = SPARE.try_with(|s| {
        let mut s = s.borrow_mut();
        let list = pick(&mut s);
        if list.len() < SPARE_KEEP {
            list.push(v);
        }
    });
}

/// Owned preprocessing buffers of a capacity.
pub struct OwnedPreprocess {
    cap: PreprocessCapacity,
    words: Vec<u32>,
    neighbours: Vec<Neighbour>,
}

impl OwnedPreprocess {
    /// Buffers for `cap`.
    pub fn new(cap: PreprocessCapacity) -> Self {
        Self {
            cap,
            words: take(|s| &mut s.words, cap.words(), 0),
            neighbours: take(
                |s| &mut s.neighbours,
                cap.neighbours_len(),
                Neighbour::default(),
            ),
        }
    }

    /// The core's view of them.
    pub fn buffers(&mut self) -> PreprocessBuffers<'_> {
        PreprocessBuffers::carve(&mut self.words, &self.cap, &mut self.neighbours).unwrap()
    }
}

/// An owned network workspace for `config` at `cap` ([`lengths`]).
pub struct OwnedWorkspace {
    config: MinkUNetConfig,
    cap: NetworkCapacity,
    slots: Vec<Slot>,
    coords: Vec<VoxelCoord>,
    index: Vec<u32>,
    act: Vec<i8>,
    wide: Vec<i32>,
    feats: Vec<[f32; 2]>,
    probs: Vec<u8>,
}

impl OwnedWorkspace {
    /// Buffers for `config` at `cap` ([`lengths`]; with `sharing`, [`lengths_sharing`] for
    /// that many cells: what `Engine::run_sharing` needs).
    pub fn new(config: MinkUNetConfig, cap: NetworkCapacity, sharing: Option<u32>) -> Self {
        let l = match sharing {
            Some(cells) => lengths_sharing(&config, &cap, cells),
            None => lengths(&config, &cap),
        };
        Self {
            config,
            cap,
            slots: take(|s| &mut s.slots, l.slots, Slot::EMPTY),
            coords: take(|s| &mut s.coords, l.coords, VoxelCoord::default()),
            index: take(|s| &mut s.words, l.index, 0),
            act: take(|s| &mut s.act, l.act, 0),
            wide: take(|s| &mut s.wide, l.wide, 0),
            feats: take(|s| &mut s.feats, l.feats, [0.0; 2]),
            probs: take(|s| &mut s.bytes, l.probs, 0),
        }
    }

    /// The core's view of them.
    pub fn workspace(&mut self) -> Workspace<'_> {
        Workspace::new(
            &self.config,
            self.cap,
            &mut self.slots,
            &mut self.coords,
            &mut self.index,
            &mut self.act,
            &mut self.wide,
            &mut self.feats,
            &mut self.probs,
        )
        .unwrap()
    }
}

impl Drop for OwnedPreprocess {
    fn drop(&mut self) {
        give(|s| &mut s.words, std::mem::take(&mut self.words));
        give(|s| &mut s.neighbours, std::mem::take(&mut self.neighbours));
    }
}

impl Drop for OwnedWorkspace {
    fn drop(&mut self) {
        give(|s| &mut s.slots, std::mem::take(&mut self.slots));
        give(|s| &mut s.coords, std::mem::take(&mut self.coords));
        give(|s| &mut s.words, std::mem::take(&mut self.index));
        give(|s| &mut s.act, std::mem::take(&mut self.act));
        give(|s| &mut s.wide, std::mem::take(&mut self.wide));
        give(|s| &mut s.feats, std::mem::take(&mut self.feats));
        give(|s| &mut s.bytes, std::mem::take(&mut self.probs));
    }
}
