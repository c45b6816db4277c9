//! Owned sparse geometry of one scan for the float reference: the five stride levels and
//! every kernel map a MinkUNet needs, built with `trav_core::sparse` (the same code the
//! integer core runs) into heap buffers.
//!
//! It only builds tables; it computes no features.

use anyhow::{Context, Result, anyhow};
use trav_core::sparse::{self, LEVELS, Level, NONE};
use trav_core::voxel::{Slot, VoxelCoord, map::slots_for};

/// One kernel map as an owned neighbour table plus, per kernel offset, its (output, input)
/// pairs for gather-GEMM.
#[derive(Clone, Debug)]
pub struct Table {
    /// Kernel volume.
    pub k: u32,
    /// Output voxels.
    pub n_out: u32,
    /// `[n_out][k]` input indices or [`NONE`] (the `trav_core::sparse::KernelMap` layout).
    pub nbr: Vec<u32>,
    /// Per kernel offset `j`: output indices, in ascending order.
    pub out_idx: Vec<Vec<u32>>,
    /// Per kernel offset `j`: input indices matching `out_idx`.
    pub in_idx: Vec<Vec<u32>>,
}

impl Table {
    fn from_nbr(k: u32, n_out: u32, nbr: Vec<u32>) -> Self {
        let ku = k as usize;
        let mut out_idx = vec![Vec::new(); ku];
        let mut in_idx = vec![Vec::new(); ku];
        for (o, row) in nbr.chunks_exact(ku.max(1)).enumerate() {
            for (j, &i) in row.iter().enumerate() {
                if i != NONE {
                    out_idx[j].push(o as u32);
                    in_idx[j].push(i);
                }
            }
        }
        Self {
            k,
            n_out,
            nbr,
            out_idx,
            in_idx,
        }
    }

    /// Kernel-map pairs (entries that are not [`NONE`]).
    pub fn pairs(&self) -> u64 {
        self.out_idx.iter().map(|v| v.len() as u64).sum()
    }

    /// Borrowed view in the core's representation.
    pub fn as_kernel_map(&self) -> sparse::KernelMap<'_> {
        sparse::KernelMap {
            k: self.k,
            n_out: self.n_out,
            nbr: &self.nbr,
        }
    }
}

/// Stride levels 0..5 (strides 1..16) of one scan and their kernel maps.
#[derive(Clone, Debug)]
pub struct Geometry {
    /// Coordinates per level, in stride-1 units.
    pub coords: Vec<Vec<VoxelCoord>>,
    /// Sub-manifold k5 at level 0 (the stem).
    pub k5: Table,
    /// Sub-manifold k3 per level (shared by every k3 conv of that level).
    pub k3: Vec<Table>,
    /// k2 s2 down-sampling from level `l` to `l + 1`, `l` in 0..4.
    pub down: Vec<Table>,
    /// Transposed k2 s2 from level `l + 1` onto level `l`, `l` in 0..4.
    pub up: Vec<Table>,
}

impl Geometry {
    /// Builds every level and kernel map from the level-0 (stride 1) coordinates, which must
    /// be unique (as `trav_core::voxel::voxelize` writes them).
    ///
    /// # Errors
    /// Any `trav_core::Error` of the geometry builders (duplicate or unpackable coordinates).
    pub fn build(level0: &[VoxelCoord]) -> Result<Self> {
        let n0 = u32::try_from(level0.len()).context("too many voxels")?;
        let n = level0.len();
        let mut slots: Vec<Vec<Slot>> = (0..LEVELS)
            .map(|_| vec![Slot::EMPTY; slots_for(n0)])
            .collect();
        let mut outs: Vec<Vec<VoxelCoord>> = (1..LEVELS)
            .map(|_| vec![VoxelCoord::default(); n])
            .collect();
        let (s0, s_rest) = slots
            .split_first_mut()
            .ok_or_else(|| anyhow!("no levels"))?;
        let e = |e: trav_core::Error| anyhow!("sparse geometry: {e}");
        let mut fine = Level::new(level0, 1, s0).map_err(e)?;
        let mut nbr5 = vec![0u32; sparse::nbr_len(n0, 125)];
        sparse::submanifold(&fine, 5, &mut nbr5).map_err(e)?;
        let k5 = Table::from_nbr(125, n0, nbr5);
        let mut k3 = Vec::new();
        let mut down = Vec::new();
        let mut up = Vec::new();
        let mut coords = vec![level0.to_vec()];
        for (l, (s, o)) in s_rest.iter_mut().zip(outs.iter_mut()).enumerate() {
            let mut nbr3 = vec![0u32; sparse::nbr_len(fine.len(), 27)];
            sparse::submanifold(&fine, 3, &mut nbr3).map_err(e)?;
            k3.push(Table::from_nbr(27, fine.len(), nbr3));
            let coarse = fine.coarsen(s, o, (l + 1) as u8).map_err(e)?;
            let mut dn = vec![0u32; sparse::nbr_len(coarse.len(), 8)];
            sparse::down(&fine, &coarse, &mut dn).map_err(e)?;
            down.push(Table::from_nbr(8, coarse.len(), dn));
            let mut un = vec![0u32; sparse::nbr_len(fine.len(), 8)];
            sparse::up(&coarse, &fine, &mut un).map_err(e)?;
            up.push(Table::from_nbr(8, fine.len(), un));
            coords.push(coarse.coords().to_vec());
            fine = coarse;
        }
        let mut nbr3 = vec![0u32; sparse::nbr_len(fine.len(), 27)];
        sparse::submanifold(&fine, 3, &mut nbr3).map_err(e)?;
        k3.push(Table::from_nbr(27, fine.len(), nbr3));
        Ok(Self {
            coords,
            k5,
            k3,
            down,
            up,
        })
    }

    /// Voxels at `level`.
    pub fn len(&self, level: usize) -> usize {
        self.coords.get(level).map_or(0, Vec::len)
    }

    /// True when level 0 holds no voxel.
    pub fn is_empty(&self) -> bool {
        self.len(0) == 0
    }
}

/// Level (0..5) of a tensor stride (1, 2, 4, 8, 16).
pub fn level_of_stride(stride: u8) -> usize {
    stride.max(1).trailing_zeros() as usize
}
