//! The integer traversability engine: scan in, per-point u8 probability and label out.
//!
//! ```text
//! points -> preprocess (f64/f32, Open3D-exact) -> voxelize (f32 averages)
//!        -> int8 input features (the one float -> int step) -> levels + kernel maps
//!        -> MinkUNet on int8 (crate::model::minkunet) -> i32 logits -> i8 -> sigmoid LUT
//!        -> u8 probability per voxel -> sliced to points -> label = prob >= threshold_u8
//! ```
//!
//! [`Engine::geometry`] stops after the levels and kernel maps (the dry run: every capacity
//! check and count of a run, a small share of its time).
//!
//! [`Engine`] borrows a [`QuantizedModel`] (plain data, usually the generated
//! [`crate::weights::MODEL`]); every buffer comes from the caller ([`Workspace`],
//! `PreprocessBuffers`, the output slices). Nothing is allocated, nothing panics, and the
//! same input gives the same output bits. This module wires stages; the arithmetic is in
//! the kernels.

use crate::Error;
use crate::Point;
use crate::exec::{Executor, Serial};
use crate::kernels::{Isa, Kernels};
use crate::model::minkunet::{Parts, forward, geometry};
use crate::model::quantized::QuantizedModel;
use crate::preprocess::{
    Neighbour, PreprocessBuffers, PreprocessCapacity, PreprocessConfig, PreprocessStats,
};
use crate::sparse::{LEVELS, SparseGeometry};
use crate::voxel::map::slots_for;
use crate::voxel::{self, NO_VOXEL, VoxelBuffers, VoxelCoord, VoxelStats};
use crate::workspace::Workspace;

/// Label of a point that preprocessing or voxelisation dropped (no prediction).
pub const LABEL_DROPPED: u8 = 255;

/// What a run did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunStats {
    /// Preprocessing counts.
    pub preprocess: PreprocessStats,
    /// Voxelisation counts.
    pub voxels: VoxelStats,
    /// Voxels of each level the network ran on (`levels[0] == voxels.voxels`).
    pub levels: [u32; LEVELS],
    /// Points labelled traversable.
    pub traversable: u32,
    /// The instruction set the convolutions ran on.
    pub isa: Isa,
}

/// What [`Engine::geometry`] found: the run's counts up to the network, and the voxels of
/// every level (the coarse levels' needs, which [`VoxelStats`] does not hold).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeometryStats {
    /// Preprocessing counts.
    pub preprocess: PreprocessStats,
    /// Voxelisation counts (level 0).
    pub voxels: VoxelStats,
    /// Voxels of each level (`levels[0] == voxels.voxels`).
    pub levels: [u32; LEVELS],
}

/// The front of a run: its counts and the network's buffers, level-0 voxels in place.
struct Voxelised<'w> {
    preprocess: PreprocessStats,
    voxels: VoxelStats,
    point_to_voxel: &'w [u32],
    parts: Parts<'w>,
}

/// The integer engine over one quantised model, running its layers through an
/// [`Executor`] ([`Serial`] unless [`Engine::with_executor`] says otherwise).
#[derive(Clone, Copy)]
pub struct Engine<'m> {
    model: &'m QuantizedModel<'m>,
    exec: &'m dyn Executor,
    kern: Kernels,
}

impl core::fmt::Debug for Engine<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Engine")
            .field("model", &self.model)
            .field("workers", &self.exec.workers())
            .field("isa", &self.kern.isa())
            .finish()
    }
}

fn split<'x, T>(
    buf: &'x mut [T],
    n: usize,
    what: &'static str,
) -> Result<(&'x mut [T], &'x mut [T]), Error> {
    buf.split_at_mut_checked(n).ok_or(Error::BufferTooSmall {
        what,
        needed: u32::try_from(n).unwrap_or(u32::MAX),
    })
}

/// Where a run's preprocessing memory comes from.
enum Pre<'p, 'b> {
    /// The caller's own buffers.
    Own(&'p mut PreprocessBuffers<'b>),
    /// Carved from the workspace's kernel-map region, with the caller's neighbour scratch.
    Shared {
        max_cells: usize,
        neighbours: &'p mut [Neighbour],
    },
}

impl<'m> Engine<'m> {
    /// An engine after [`QuantizedModel::validate`], on the fastest instruction set this CPU
    /// has ([`Kernels::detect`]).
    ///
    /// # Errors
    /// The model's validation error.
    pub fn new(model: &'m QuantizedModel<'m>) -> Result<Self, Error> {
        model.validate()?;
        Ok(Self {
            model,
            exec: &Serial,
            kern: Kernels::PORTABLE,
        }
        .with_kernels(Kernels::detect()))
    }

    /// The same engine on the instruction set of `kern` (a [`Kernels`] exists only for
    /// paths this CPU supports). A path that needs weights in `[-127, 127]` is replaced by
    /// the portable one for a model with a -128 weight (trav's quantiser never writes one);
    /// [`Engine::kernels`] says what was chosen. The output bits are the same on every path.
    pub fn with_kernels(self, kern: Kernels) -> Self {
        let symmetric = !kern.isa().needs_symmetric_weights() || self.model.weights_symmetric();
        Self {
            kern: kern.for_weights(symmetric),
            ..self
        }
    }

    /// The instruction set the convolutions run on.
    pub fn kernels(&self) -> Kernels {
        self.kern
    }

    /// The same engine running each convolution's output rows in chunks on `exec` (the
    /// results are bit-identical for every executor and worker count).
    pub fn with_executor(self, exec: &'m dyn Executor) -> Self {
        Self { exec, ..self }
    }

    /// The model.
    pub fn model(&self) -> &'m QuantizedModel<'m> {
        self.model
    }

    /// Runs the network on given level-0 voxels (unique coordinates, averaged features);
    /// returns the u8 probability of every voxel (borrowed from the workspace).
    ///
    /// # Errors
    /// [`Error::TooManyVoxels`] over capacity, [`Error::ShapeMismatch`] when the lengths
    /// differ, duplicate coordinates, and any kernel error.
    pub fn forward_voxels<'w>(
        &self,
        coords: &[VoxelCoord],
        features: &[[f32; 2]],
        ws: &'w mut Workspace<'_>,
    ) -> Result<&'w [u8], Error> {
        if coords.len() != features.len() {
            return Err(Error::ShapeMismatch);
        }
        let n0 = coords.len();
        let cap = ws.cap;
        let v0 = cap.max_voxels[0] as usize;
        if n0 > v0 {
            return Err(Error::TooManyVoxels {
                level: 0,
                max: cap.max_voxels[0],
            });
        }
        let p = cap.max_points as usize;
        ws.coords
            .get_mut(..n0)
            .ok_or(Error::ShapeMismatch)?
            .copy_from_slice(coords);
        let (_, vf) = split(ws.feats, p, "workspace feats")?;
        vf.get_mut(..n0)
            .ok_or(Error::ShapeMismatch)?
            .copy_from_slice(features);
        let (_, maps) = split(ws.index, v0 + p, "workspace index")?;
        forward(
            self.model,
            Parts {
                cap,
                slots: ws.slots,
                coords: ws.coords,
                maps,
                act: ws.act,
                wide: ws.wide,
                feats: vf.get(..n0).ok_or(Error::ShapeMismatch)?,
                probs: ws.probs,
            },
            n0,
            self.exec,
            self.kern,
        )
        .map(|(probs, _)| probs)
    }

    /// The whole chain on one scan: `probs[i]` is point `i`'s u8 probability (0 for a
    /// dropped point) and `labels[i]` 1 (traversable), 0, or [`LABEL_DROPPED`].
    ///
    /// # Errors
    /// Preprocessing, voxelisation and forward errors; [`Error::TooManyPoints`] over the
    /// workspace's point capacity; [`Error::BufferTooSmall`] for short outputs.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        points: &[Point],
        pre_config: &PreprocessConfig,
        pre: &mut PreprocessBuffers<'_>,
        voxel_size: f64,
        ws: &mut Workspace<'_>,
        probs: &mut [u8],
        labels: &mut [u8],
    ) -> Result<RunStats, Error> {
        self.run_in(
            points,
            pre_config,
            Pre::Own(pre),
            voxel_size,
            ws,
            probs,
            labels,
        )
    }

    /// [`Engine::run`] with the preprocessing's buffers (all but the neighbour scratch)
    /// carved from the workspace's kernel-map region, which the network writes only after
    /// the features exist: the same bits in less memory. `ws` must be sized by
    /// [`crate::workspace::lengths_sharing`] for `max_cells` cells (what the C ABI's
    /// workspace does).
    ///
    /// # Errors
    /// As [`Engine::run`]; [`Error::BufferTooSmall`] when the index region cannot hold the
    /// preprocessing for `max_cells` cells.
    #[allow(clippy::too_many_arguments)]
    pub fn run_sharing(
        &self,
        points: &[Point],
        pre_config: &PreprocessConfig,
        max_cells: usize,
        neighbours: &mut [Neighbour],
        voxel_size: f64,
        ws: &mut Workspace<'_>,
        probs: &mut [u8],
        labels: &mut [u8],
    ) -> Result<RunStats, Error> {
        self.run_in(
            points,
            pre_config,
            Pre::Shared {
                max_cells,
                neighbours,
            },
            voxel_size,
            ws,
            probs,
            labels,
        )
    }

    /// Everything [`Engine::run`] does before the first convolution: preprocessing,
    /// voxelisation, the five levels and every kernel map, with the same checks and the
    /// same errors in the same order (a scan that passes here fails [`Engine::run`] only for
    /// its output slices). Returns the counts and a view of the geometry, which stays in
    /// the workspace: what a scan needs of each capacity, and what its network pass will
    /// cost ([`SparseGeometry::pairs`]), at a small share of the run's time.
    ///
    /// # Errors
    /// As [`Engine::run`], less the output slices' and the convolutions' errors.
    pub fn geometry<'w>(
        &self,
        points: &[Point],
        pre_config: &PreprocessConfig,
        pre: &mut PreprocessBuffers<'_>,
        voxel_size: f64,
        ws: &'w mut Workspace<'_>,
    ) -> Result<(GeometryStats, SparseGeometry<'w>), Error> {
        self.geometry_in(points, pre_config, Pre::Own(pre), voxel_size, ws)
    }

    /// [`Engine::geometry`] with the preprocessing carved from the workspace, as
    /// [`Engine::run_sharing`] does.
    ///
    /// # Errors
    /// As [`Engine::run_sharing`], less the output slices' and the convolutions' errors.
    pub fn geometry_sharing<'w>(
        &self,
        points: &[Point],
        pre_config: &PreprocessConfig,
        max_cells: usize,
        neighbours: &mut [Neighbour],
        voxel_size: f64,
        ws: &'w mut Workspace<'_>,
    ) -> Result<(GeometryStats, SparseGeometry<'w>), Error> {
        let pre = Pre::Shared {
            max_cells,
            neighbours,
        };
        self.geometry_in(points, pre_config, pre, voxel_size, ws)
    }

    fn geometry_in<'w>(
        &self,
        points: &[Point],
        pre_config: &PreprocessConfig,
        pre: Pre<'_, '_>,
        voxel_size: f64,
        ws: &'w mut Workspace<'_>,
    ) -> Result<(GeometryStats, SparseGeometry<'w>), Error> {
        let v = self.voxelised(points, pre_config, pre, voxel_size, ws)?;
        let n0 = v.voxels.voxels as usize;
        let g = geometry(self.model, v.parts, n0, self.exec)?;
        let stats = GeometryStats {
            preprocess: v.preprocess,
            voxels: v.voxels,
            levels: g.counts(),
        };
        Ok((stats, g))
    }

    /// The front of every run: the point-capacity check, preprocessing into the workspace
    /// (or the caller's buffers) and voxelisation; returns the network's buffers.
    fn voxelised<'w>(
        &self,
        points: &[Point],
        pre_config: &PreprocessConfig,
        pre: Pre<'_, '_>,
        voxel_size: f64,
        ws: &'w mut Workspace<'_>,
    ) -> Result<Voxelised<'w>, Error> {
        let cap = ws.cap;
        let np = points.len();
        if np > cap.max_points as usize {
            return Err(Error::TooManyPoints {
                max: cap.max_points,
            });
        }
        let Workspace {
            slots,
            coords,
            index,
            act,
            wide,
            feats,
            probs,
            ..
        } = ws;
        let p = cap.max_points as usize;
        let v0 = cap.max_voxels[0] as usize;
        let (pf, vf) = split(feats, p, "workspace feats")?;
        let pf = pf.get_mut(..np).ok_or(Error::ShapeMismatch)?;
        let (vidx, maps) = split(index, v0 + p, "workspace index")?;
        let preprocess = match pre {
            Pre::Own(b) => b.run_with(points, pre_config, pf, self.exec)?,
            Pre::Shared {
                max_cells,
                neighbours,
            } => {
                // The kernel maps are written after the features: until then their words
                // hold the preprocessing (the borrow ends with this block).
                let pc = PreprocessCapacity {
                    max_points: p,
                    max_cells,
                    max_neighbours: neighbours.len(),
                };
                PreprocessBuffers::carve(&mut *maps, &pc, neighbours)?
                    .run_with(points, pre_config, pf, self.exec)?
            }
        };
        let (counts, p2v) = split(vidx, v0, "workspace index")?;
        let p2v = p2v.get_mut(..np).ok_or(Error::ShapeMismatch)?;
        let (s0, _) = split(slots, slots_for(cap.max_voxels[0]), "workspace slots")?;
        let (c0, _) = split(coords, v0, "workspace coords")?;
        let vf = vf.get_mut(..v0).ok_or(Error::ShapeMismatch)?;
        let voxels = voxel::voxelize(
            points,
            pf,
            voxel_size,
            VoxelBuffers {
                slots: s0,
                coords: c0,
                features: vf,
                counts,
                point_to_voxel: p2v,
            },
        )?;
        let n0 = voxels.voxels as usize;
        let vf: &'w [[f32; 2]] = vf;
        Ok(Voxelised {
            preprocess,
            voxels,
            point_to_voxel: p2v,
            parts: Parts {
                cap,
                slots,
                coords,
                maps,
                act,
                wide,
                feats: vf.get(..n0).ok_or(Error::ShapeMismatch)?,
                probs,
            },
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn run_in(
        &self,
        points: &[Point],
        pre_config: &PreprocessConfig,
        pre: Pre<'_, '_>,
        voxel_size: f64,
        ws: &mut Workspace<'_>,
        probs: &mut [u8],
        labels: &mut [u8],
    ) -> Result<RunStats, Error> {
        let np = points.len();
        if np > ws.cap.max_points as usize {
            return Err(Error::TooManyPoints {
                max: ws.cap.max_points,
            });
        }
        let needed = u32::try_from(np).unwrap_or(u32::MAX);
        if probs.len() < np {
            return Err(Error::BufferTooSmall {
                what: "probs",
                needed,
            });
        }
        if labels.len() < np {
            return Err(Error::BufferTooSmall {
                what: "labels",
                needed,
            });
        }
        let v = self.voxelised(points, pre_config, pre, voxel_size, ws)?;
        let n0 = v.voxels.voxels as usize;
        let (voxel_probs, levels) = forward(self.model, v.parts, n0, self.exec, self.kern)?;
        let thr = self.model.threshold_u8;
        let mut traversable = 0u32;
        for ((pr, lb), &v) in probs
            .iter_mut()
            .zip(labels.iter_mut())
            .zip(v.point_to_voxel)
        {
            match voxel_probs.get(v as usize) {
                Some(&q) if v != NO_VOXEL => {
                    *pr = q;
                    *lb = u8::from(q >= thr);
                    traversable = traversable.saturating_add(u32::from(q >= thr));
                }
                _ => {
                    *pr = 0;
                    *lb = LABEL_DROPPED;
                }
            }
        }
        Ok(RunStats {
            preprocess: v.preprocess,
            voxels: v.voxels,
            levels,
            traversable,
            isa: self.kern.isa(),
        })
    }
}
