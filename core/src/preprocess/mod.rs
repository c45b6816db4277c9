//! The paper's preprocessing: crop, 3 cm down-sample, normals, features.
//!
//! ```text
//! points ──crop──> kept points, bounds ──downsample──> cells (means), point -> cell trace
//!        ──normals──> n_z per cell (hybrid 0.15 m / 40 or k nearest, +z) ──features──> (n_z, Z)
//! ```
//!
//! [`preprocess`] runs the whole chain; the steps are also methods of [`PreprocessBuffers`]
//! (each re-runnable on the state the previous one left), which is how the benchmarks time
//! them one by one. The behaviour is Open3D's, as the authors call it (see each module):
//! [`crop`], [`downsample`], [`grid_hash`] (neighbour search), [`normals`], [`features`].
//!
//! ## Why `f64`
//!
//! The features the authors trained on come from Open3D, which stores points as `double` and
//! does every step in `double`: the cell index `floor((p - min) / 0.03)`, the cell means, the
//! squared distances of the neighbour search, the cumulant covariance (which subtracts
//! squares of coordinates up to 45 m: in `f32` that cancellation would leave no significant
//! digit of a 3 cm neighbourhood's spread) and the eigen-solver. Matching its output point for
//! point needs the same precision; only the final features are rounded to `f32`.
//!
//! ## Memory
//!
//! Nothing is allocated. [`PreprocessBuffers`] is a set of caller slices: one `u32` per input
//! point (the trace) and, per 3 cm cell, its mean, member count, `n_z`, two hash-table slots
//! (reused by the down-sample and then by the neighbour grid), its bucket, a bucket start, and
//! a bucket-sorted copy of its index and position; plus a neighbour scratch of `max_nn` (or
//! `k`) entries. [`PreprocessCapacity`] gives the lengths; [`StaticPreprocess`] owns arrays of them for
//! firmware, which places it in a `static` (it is several megabytes for a 64-beam scan, too
//! big for a stack; its all-zero initial value lets the linker put it in `.bss`). Hosts lend
//! `Vec`s. More points or cells than the capacity is an error, never a truncation.
//!
//! ## What is checked at entry, and why nothing panics afterwards
//!
//! [`preprocess`] checks, before touching any output: the configuration
//! ([`PreprocessConfig::validate`]); that every buffer is at least as long as the capacity it
//! implies (per-cell slices as long as `cell_pos`, two table slots per cell, a neighbour
//! scratch of `max_nn`/`k`); that the scan fits the trace and the feature output. After that:
//! every slice access is `get`/`get_mut`/iterator based (`clippy::indexing_slicing` is denied
//! in this crate) and an impossible miss returns an error instead; the number of cells is
//! checked against the capacity before a cell is created; cell and bucket coordinates are
//! range-checked before they are packed into 63-bit keys (`f64 as i64` saturates, it cannot
//! fault); counters are bounded by the point capacity, which is below `u32::MAX - 4`; hash
//! tables hold at least two slots per key, and a probe sequence is bounded by the table
//! length; float arithmetic never traps (a division by a zero count cannot happen: every cell
//! has a member, and a zero z range is refused as [`Error::FlatScan`] before it is divided by).

pub mod config;
pub mod crop;
pub mod downsample;
pub mod features;
pub mod grid_hash;
pub mod normals;
pub mod status;
pub mod table;

pub use config::{NonFinitePolicy, NormalSearch, PreprocessConfig};
pub use crop::CropSummary;
pub use grid_hash::Neighbour;
pub use normals::NormalStats;
pub use status::PointStatus;

use crate::Error;
use crate::exec::{Executor, MAX_TASKS, Serial, task_count};
use crate::point::PointSource;
use config::MAX_NEIGHBOURS;
use grid_hash::{BucketGrid, GridBuffers};
use normals::NormalKind;
use status::MAX_CELLS_LIMIT;
use table::KeyTable;

/// Bucket edge of the k-nearest search, in cells (48 cm at the default 3 cm). The k nearest
/// of a cell far from the sensor lie tens of centimetres away (scan rings thin out with
/// range); with this edge almost every query is answered by its 27 surrounding buckets.
/// Measured on KITTI 00/000000 with k = 6: 3 cells 500 ms, 5 cells 160 ms, 10 cells 77 ms,
/// 16 cells 71 ms, 24 cells 88 ms.
pub const KNN_BUCKET_CELLS: f64 = 16.0;

/// Enlargement of the hybrid search's bucket edge over its radius (see [`grid_hash`]).
const BUCKET_SLACK: f64 = 1.0 + 1e-6;

/// Counts of one preprocessing run.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct PreprocessStats {
    /// Points in the scan.
    pub input: u32,
    /// Points kept (they have features).
    pub kept: u32,
    /// Points dropped for a NaN or infinite coordinate.
    pub dropped_non_finite: u32,
    /// Ouster "no return" slots dropped.
    pub dropped_no_return: u32,
    /// Points dropped at or beyond the crop radius.
    pub dropped_outside_crop: u32,
    /// 3 cm cells.
    pub cells: u32,
    /// Cells with fewer than 3 neighbours (normal `(0, 0, 1)`).
    pub degenerate_cells: u32,
    /// Cells whose eigen-solver output was not finite (normal `(0, 0, 1)`).
    pub non_finite_normals: u32,
    /// Lowest kept z (metres).
    pub z_min: f64,
    /// Highest kept z (metres).
    pub z_max: f64,
    /// Per-axis minimum of the kept points: the anchor of the 3 cm grid.
    pub min_bound: [f64; 3],
    /// Per-axis maximum of the kept points.
    pub max_bound: [f64; 3],
}

impl PreprocessStats {
    /// All dropped points.
    pub const fn dropped(&self) -> u32 {
        self.dropped_non_finite + self.dropped_no_return + self.dropped_outside_crop
    }
}

/// Capacities of a set of preprocessing buffers: points, 3 cm cells, neighbour scratch
/// (the network's are [`crate::workspace::NetworkCapacity`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct PreprocessCapacity {
    /// Most input points.
    pub max_points: usize,
    /// Most 3 cm cells (at most `max_points` are ever needed).
    pub max_cells: usize,
    /// Neighbour scratch entries (at least the configured `max_nn` / `k`).
    pub max_neighbours: usize,
}

impl PreprocessCapacity {
    /// Capacity for `max_points` points and `max_cells` cells, with a neighbour scratch of
    /// [`MAX_NEIGHBOURS`] (enough for any valid configuration).
    pub const fn new(max_points: usize, max_cells: usize) -> Self {
        Self {
            max_points,
            max_cells,
            max_neighbours: MAX_NEIGHBOURS as usize,
        }
    }

    /// Capacity that can never overflow on cells: one cell per point.
    pub const fn for_points(max_points: usize) -> Self {
        Self::new(max_points, max_points)
    }

    /// Length of `trace`.
    pub const fn trace_len(&self) -> usize {
        self.max_points
    }

    /// Length of each per-cell slice (`cell_pos`, `cell_count`, `cell_nz`, `bucket_of_cell`,
    /// `bucket_start`, `sorted_cell`, `sorted_pos`).
    pub const fn cell_len(&self) -> usize {
        self.max_cells
    }

    /// Length of `table_keys` and `table_vals`: two slots per cell.
    pub const fn table_len(&self) -> usize {
        self.max_cells.saturating_mul(2)
    }

    /// Length of `neighbours`.
    pub const fn neighbours_len(&self) -> usize {
        self.max_neighbours
    }

    /// `u32` words [`PreprocessBuffers::carve`] needs for every buffer but the neighbour
    /// scratch: the same bytes as [`Self::bytes`] without it, each `u32` buffer rounded up
    /// to 8 bytes, plus one word to reach 8-byte alignment.
    pub const fn words(&self) -> usize {
        let cells = self.max_cells;
        let table = self.table_len();
        // u64 units: two [f64; 3] per cell, the u64 keys, then the u32 / f32 buffers.
        let units = cells
            .saturating_mul(6)
            .saturating_add(table)
            .saturating_add(self.max_points.div_ceil(2))
            .saturating_add(table.div_ceil(2))
            .saturating_add(cells.div_ceil(2).saturating_mul(5));
        units.saturating_mul(2).saturating_add(1)
    }

    /// Total bytes of the buffers (what a C caller reserves).
    pub const fn bytes(&self) -> usize {
        let per_point = 4;
        let per_cell = 24 + 4 + 4 + 4 + 4 + 4 + 24;
        let per_slot = 8 + 4;
        self.max_points
            .saturating_mul(per_point)
            .saturating_add(self.max_cells.saturating_mul(per_cell))
            .saturating_add(self.table_len().saturating_mul(per_slot))
            .saturating_add(
                self.max_neighbours
                    .saturating_mul(core::mem::size_of::<Neighbour>()),
            )
    }
}

/// The memory of one preprocessing run, lent by the caller (see the module doc). Lengths are
/// given by [`PreprocessCapacity`]; [`PreprocessBuffers::capacity`] reads them back.
pub struct PreprocessBuffers<'a> {
    /// Per point: cell index or drop reason ([`PointStatus::from_trace`]). An output.
    pub trace: &'a mut [u32],
    /// Per cell: sum, then mean, of its members' positions. An output.
    pub cell_pos: &'a mut [[f64; 3]],
    /// Per cell: member count. An output.
    pub cell_count: &'a mut [u32],
    /// Per cell: z component of its normal. An output.
    pub cell_nz: &'a mut [f32],
    /// Hash table keys, two per cell.
    pub table_keys: &'a mut [u64],
    /// Hash table values, two per cell.
    pub table_vals: &'a mut [u32],
    /// Per cell: its neighbour-grid bucket.
    pub bucket_of_cell: &'a mut [u32],
    /// Per cell (bucket count <= cell count): bucket starts.
    pub bucket_start: &'a mut [u32],
    /// Per cell: cell indices sorted by bucket.
    pub sorted_cell: &'a mut [u32],
    /// Per cell: cell positions sorted by bucket.
    pub sorted_pos: &'a mut [[f64; 3]],
    /// Neighbour scratch of one query (at least `max_nn` / `k` entries).
    pub neighbours: &'a mut [Neighbour],
}

/// Fewest cells a normals task is given (below that the split costs more than it saves).
const MIN_CELLS_PER_TASK: usize = 4096;

/// The hybrid normals of the first `n` cells on `exec` in `parts` tasks: `nz[slot]` gets the `n_z` of the
/// cell at bucket-sorted `slot` (see [`PreprocessBuffers::normals_with`]). Out of line, so
/// that a serial run never has its `MAX_TASKS`-long arrays on the stack.
#[inline(never)]
fn normals_parallel(
    grid: &BucketGrid<'_>,
    r2: f64,
    max_nn: u32,
    nz: &mut [f32],
    n: usize,
    parts: usize,
    exec: &dyn Executor,
) -> Result<NormalStats, Error> {
    let mut bounds = [0usize; MAX_TASKS + 1];
    let parts = grid.split_buckets(parts, &mut bounds);
    const NOT_RUN: Result<NormalStats, Error> = Err(Error::Internal {
        what: "executor: a task was not run",
    });
    let mut results = [NOT_RUN; MAX_TASKS];
    {
        // Each part's slots, split off in order.
        let mut rest = nz.get_mut(..n).ok_or(Error::ShapeMismatch)?;
        let mut chunks: [Option<(usize, &mut [f32])>; MAX_TASKS] = [const { None }; MAX_TASKS];
        for (k, c) in chunks.iter_mut().enumerate().take(parts) {
            let (b0, b1) = match (bounds.get(k), bounds.get(k + 1)) {
                (Some(&a), Some(&b)) => (a, b),
                _ => return Err(Error::ShapeMismatch),
            };
            let (s0, s1) = (grid.first_slot(b0), grid.first_slot(b1));
            let (head, tail) = core::mem::take(&mut rest)
                .split_at_mut_checked(s1.saturating_sub(s0))
                .ok_or(Error::ShapeMismatch)?;
            *c = Some((s0, head));
            rest = tail;
        }
        let mut res = results.iter_mut();
        let mut chunk_iter = chunks.iter_mut();
        let mut tasks: [_; MAX_TASKS] = core::array::from_fn(|k| {
            let mut chunk = chunk_iter.next().and_then(Option::take);
            let mut r = res.next();
            let range = match (bounds.get(k), bounds.get(k + 1)) {
                (Some(&a), Some(&b)) if k < parts => a..b,
                _ => 0..0,
            };
            move || {
                let (Some((s0, out)), Some(r)) = (chunk.take(), r.take()) else {
                    return;
                };
                let mut scratch = [Neighbour::default(); MAX_NEIGHBOURS as usize];
                let mut st = NormalStats::default();
                let run = grid.for_each_hybrid_in(
                    range.clone(),
                    r2,
                    max_nn as usize,
                    &mut scratch,
                    |slot, _cell, nb, pos| {
                        let (normal, kind) = normals::cell_normal(nb, pos);
                        match kind {
                            NormalKind::Solved => {}
                            NormalKind::Degenerate => st.degenerate += 1,
                            NormalKind::NonFinite => st.non_finite += 1,
                        }
                        let at = slot.checked_sub(s0).ok_or(Error::ShapeMismatch)?;
                        *out.get_mut(at).ok_or(Error::ShapeMismatch)? = normal[2] as f32;
                        Ok(())
                    },
                );
                *r = run.map(|()| st);
            }
        });
        let mut refs = tasks.each_mut().map(|t| t as &mut (dyn FnMut() + Send));
        exec.run(refs.get_mut(..parts).ok_or(Error::ShapeMismatch)?);
    }
    let mut stats = NormalStats::default();
    for r in results.into_iter().take(parts) {
        let st = r?;
        stats.degenerate += st.degenerate;
        stats.non_finite += st.non_finite;
    }
    Ok(stats)
}

fn too_small(what: &'static str, needed: usize) -> Error {
    Error::BufferTooSmall {
        what,
        needed: u32::try_from(needed).unwrap_or(u32::MAX),
    }
}

/// The next `n` elements of `T` from `rest` (`u64` units, so every piece stays 8-byte
/// aligned), or an internal error when `rest` is short (the caller sized it by
/// [`PreprocessCapacity::words`]).
fn carve_piece<'a, T: bytemuck::Pod>(
    rest: &mut &'a mut [u64],
    n: usize,
) -> Result<&'a mut [T], Error> {
    const WHAT: &str = "preprocess carve: region shorter than PreprocessCapacity::words";
    let size = core::mem::size_of::<T>();
    let units = n
        .checked_mul(size)
        .ok_or(Error::Internal { what: WHAT })?
        .div_ceil(8);
    let (head, tail) = core::mem::take(rest)
        .split_at_mut_checked(units)
        .ok_or(Error::Internal { what: WHAT })?;
    *rest = tail;
    let bytes: &'a mut [u8] = bytemuck::cast_slice_mut(head);
    let usable = bytes.len() - bytes.len() % size;
    let typed: &'a mut [T] = bytes
        .get_mut(..usable)
        .and_then(|b| bytemuck::try_cast_slice_mut(b).ok())
        .ok_or(Error::Internal { what: WHAT })?;
    typed.get_mut(..n).ok_or(Error::Internal { what: WHAT })
}

impl<'a> PreprocessBuffers<'a> {
    /// Buffers for `cap` carved from one region of `u32` words (at least
    /// [`PreprocessCapacity::words`] long; its start need not be 8-byte aligned), with the
    /// neighbour scratch given apart. This is how an engine lends the preprocessing memory
    /// that its network does not use yet (the kernel-map region, written only after the
    /// features exist): the bytes serve both, one after the other.
    ///
    /// # Errors
    /// [`Error::BufferTooSmall`] when `words` is shorter than `cap.words()`.
    pub fn carve(
        words: &'a mut [u32],
        cap: &PreprocessCapacity,
        neighbours: &'a mut [Neighbour],
    ) -> Result<Self, Error> {
        let need = cap.words();
        if words.len() < need {
            return Err(too_small("preprocess region", need));
        }
        let (_, mut rest, _) = bytemuck::pod_align_to_mut::<u32, u64>(words);
        let (p, c, t) = (cap.max_points, cap.max_cells, cap.table_len());
        Ok(Self {
            cell_pos: carve_piece(&mut rest, c)?,
            sorted_pos: carve_piece(&mut rest, c)?,
            table_keys: carve_piece(&mut rest, t)?,
            trace: carve_piece(&mut rest, p)?,
            table_vals: carve_piece(&mut rest, t)?,
            cell_count: carve_piece(&mut rest, c)?,
            cell_nz: carve_piece(&mut rest, c)?,
            bucket_of_cell: carve_piece(&mut rest, c)?,
            bucket_start: carve_piece(&mut rest, c)?,
            sorted_cell: carve_piece(&mut rest, c)?,
            neighbours,
        })
    }

    /// The capacity these buffers provide: points from `trace`, cells from the shortest
    /// per-cell slice (and half the table), neighbours from `neighbours`. Clamped to what the
    /// trace encoding can index.
    pub fn capacity(&self) -> PreprocessCapacity {
        let cells = self
            .cell_pos
            .len()
            .min(self.cell_count.len())
            .min(self.cell_nz.len())
            .min(self.table_keys.len() / 2)
            .min(self.table_vals.len() / 2)
            .min(self.bucket_of_cell.len())
            .min(self.bucket_start.len())
            .min(self.sorted_cell.len())
            .min(self.sorted_pos.len())
            .min(MAX_CELLS_LIMIT as usize);
        PreprocessCapacity {
            max_points: self.trace.len().min(MAX_CELLS_LIMIT as usize),
            max_cells: cells,
            max_neighbours: self.neighbours.len(),
        }
    }

    /// Checks every buffer against the capacity the longest-lived one (`cell_pos`) implies.
    fn check(&self, config: &PreprocessConfig) -> Result<PreprocessCapacity, Error> {
        config.validate()?;
        let cells = self.cell_pos.len().min(MAX_CELLS_LIMIT as usize);
        for (what, len) in [
            ("cell_count", self.cell_count.len()),
            ("cell_nz", self.cell_nz.len()),
            ("bucket_of_cell", self.bucket_of_cell.len()),
            ("bucket_start", self.bucket_start.len()),
            ("sorted_cell", self.sorted_cell.len()),
            ("sorted_pos", self.sorted_pos.len()),
        ] {
            if len < cells {
                return Err(too_small(what, cells));
            }
        }
        let slots = cells.saturating_mul(2);
        if self.table_keys.len() < slots {
            return Err(too_small("table_keys", slots));
        }
        if self.table_vals.len() < slots {
            return Err(too_small("table_vals", slots));
        }
        let k = config.normals.neighbours() as usize;
        if self.neighbours.len() < k {
            return Err(too_small("neighbours", k));
        }
        Ok(self.capacity())
    }

    fn check_points(&self, n: usize, cap: &PreprocessCapacity) -> Result<(), Error> {
        if n > cap.max_points {
            return Err(Error::TooManyPoints {
                max: cap.max_points as u32,
            });
        }
        Ok(())
    }

    /// Step 1: validates and crops, writing every point's status into `trace`.
    ///
    /// # Errors
    /// Configuration and buffer errors, [`Error::TooManyPoints`], [`Error::EmptyScan`],
    /// [`Error::NonFiniteCoordinate`] (reject policy), [`Error::NothingInCrop`],
    /// [`Error::FlatScan`].
    pub fn crop<S: PointSource + ?Sized>(
        &mut self,
        points: &S,
        config: &PreprocessConfig,
    ) -> Result<CropSummary, Error> {
        let cap = self.check(config)?;
        self.check_points(points.len(), &cap)?;
        crop::crop(points, config.crop_radius, config.non_finite, self.trace)
    }

    /// Step 2: the 3 cm down-sample of the points `crop` kept. Returns the number of cells.
    ///
    /// # Errors
    /// Configuration and buffer errors, [`Error::TooManyCells`],
    /// [`Error::CoordinateOutOfRange`].
    pub fn downsample<S: PointSource + ?Sized>(
        &mut self,
        points: &S,
        config: &PreprocessConfig,
        crop: &CropSummary,
    ) -> Result<u32, Error> {
        let cap = self.check(config)?;
        self.check_points(points.len(), &cap)?;
        let slots = 2 * (crop.kept as usize).min(cap.max_cells);
        let mut table = KeyTable::new(self.table_keys, self.table_vals, slots);
        downsample::downsample(
            points,
            crop,
            config.cell_size,
            cap.max_cells,
            self.trace,
            &mut table,
            self.cell_pos,
            self.cell_count,
        )
    }

    /// Step 3: the normal of each of the `cells` cells, its `n_z` into `cell_nz`.
    ///
    /// # Errors
    /// Configuration and buffer errors, [`Error::CoordinateOutOfRange`] (a search radius so
    /// small that the cells span `2^21` buckets).
    pub fn normals(
        &mut self,
        config: &PreprocessConfig,
        crop: &CropSummary,
        cells: u32,
    ) -> Result<NormalStats, Error> {
        self.normals_with(config, crop, cells, &Serial)
    }

    /// [`Self::normals`] with the hybrid search split over `exec`'s workers: runs of whole
    /// buckets with about equal cell counts, each task with its own neighbour scratch (on
    /// its stack) writing its cells' `n_z` in bucket order into its own part of `cell_nz`,
    /// then one serial pass puts them in cell order (through `bucket_of_cell`, free once the
    /// grid is built). Every cell's neighbourhood and normal are computed as in the serial
    /// run, so the bits do not depend on the split. The k-nearest search runs serially.
    ///
    /// # Errors
    /// As [`Self::normals`]; [`Error::InvalidConfig`] when the executor skipped a task.
    pub fn normals_with(
        &mut self,
        config: &PreprocessConfig,
        crop: &CropSummary,
        cells: u32,
        exec: &dyn Executor,
    ) -> Result<NormalStats, Error> {
        let cap = self.check(config)?;
        let n = (cells as usize).min(cap.max_cells);
        let positions = self.cell_pos.get(..n).ok_or(Error::ShapeMismatch)?;
        let (edge, search) = match config.normals {
            NormalSearch::Hybrid { radius, max_nn } => {
                (radius * BUCKET_SLACK, Some((radius * radius, max_nn)))
            }
            NormalSearch::Knn { .. } => (config.cell_size * KNN_BUCKET_CELLS, None),
        };
        let grid = BucketGrid::build(
            positions,
            crop.min,
            edge,
            GridBuffers {
                keys: self.table_keys,
                vals: self.table_vals,
                bucket_of_cell: self.bucket_of_cell,
                bucket_start: self.bucket_start,
                sorted_cell: self.sorted_cell,
                sorted_pos: self.sorted_pos,
            },
        )?;
        // More than one part only with several workers and at least two parts' worth of cells.
        let parts = task_count(exec, n, MIN_CELLS_PER_TASK);
        if let (Some((r2, max_nn)), true) = (search, parts > 1) {
            let stats = normals_parallel(&grid, r2, max_nn, &mut *self.cell_nz, n, parts, exec)?;
            // Bucket order -> cell order (the grid's borrows end here).
            let (Some(nz), Some(order), Some(tmp)) = (
                self.cell_nz.get_mut(..n),
                self.sorted_cell.get(..n),
                self.bucket_of_cell.get_mut(..n),
            ) else {
                return Err(Error::ShapeMismatch);
            };
            for (t, &z) in tmp.iter_mut().zip(nz.iter()) {
                *t = z.to_bits();
            }
            for (&c, &t) in order.iter().zip(tmp.iter()) {
                *nz.get_mut(c as usize).ok_or(Error::ShapeMismatch)? = f32::from_bits(t);
            }
            return Ok(stats);
        }
        let mut stats = NormalStats::default();
        let cell_nz = &mut *self.cell_nz;
        let mut sink = |cell: u32, nb: &[Neighbour], pos: &[[f64; 3]]| -> Result<(), Error> {
            let (normal, kind) = normals::cell_normal(nb, pos);
            match kind {
                NormalKind::Solved => {}
                NormalKind::Degenerate => stats.degenerate += 1,
                NormalKind::NonFinite => stats.non_finite += 1,
            }
            *cell_nz.get_mut(cell as usize).ok_or(Error::ShapeMismatch)? = normal[2] as f32;
            Ok(())
        };
        match search {
            Some((r2, max_nn)) => {
                grid.for_each_hybrid(r2, max_nn as usize, self.neighbours, &mut sink)?
            }
            None => grid.for_each_knn(
                config.normals.neighbours() as usize,
                self.neighbours,
                &mut sink,
            )?,
        }
        Ok(stats)
    }

    /// Step 4: the features of every point into `out` (NaN rows for dropped points).
    ///
    /// # Errors
    /// [`Error::BufferTooSmall`] when `out` is shorter than the scan.
    pub fn features<S: PointSource + ?Sized>(
        &self,
        points: &S,
        crop: &CropSummary,
        out: &mut [[f32; 2]],
    ) -> Result<(), Error> {
        features::write(
            points,
            self.trace,
            self.cell_nz,
            crop.min[2],
            crop.max[2],
            out,
        )
    }

    /// The whole chain: see [`preprocess`].
    ///
    /// # Errors
    /// See [`preprocess`].
    pub fn run<S: PointSource + ?Sized>(
        &mut self,
        points: &S,
        config: &PreprocessConfig,
        out: &mut [[f32; 2]],
    ) -> Result<PreprocessStats, Error> {
        self.run_with(points, config, out, &Serial)
    }

    /// [`Self::run`] with the normals on `exec`'s workers ([`Self::normals_with`]): the same
    /// bits for every executor.
    ///
    /// # Errors
    /// See [`preprocess`].
    pub fn run_with<S: PointSource + ?Sized>(
        &mut self,
        points: &S,
        config: &PreprocessConfig,
        out: &mut [[f32; 2]],
        exec: &dyn Executor,
    ) -> Result<PreprocessStats, Error> {
        let cap = self.check(config)?;
        self.check_points(points.len(), &cap)?;
        if out.len() < points.len() {
            return Err(too_small("features", points.len()));
        }
        let c = self.crop(points, config)?;
        let cells = self.downsample(points, config, &c)?;
        let ns = self.normals_with(config, &c, cells, exec)?;
        self.features(points, &c, out)?;
        Ok(PreprocessStats {
            input: c.input,
            kept: c.kept,
            dropped_non_finite: c.non_finite,
            dropped_no_return: c.no_return,
            dropped_outside_crop: c.outside_crop,
            cells,
            degenerate_cells: ns.degenerate,
            non_finite_normals: ns.non_finite,
            z_min: c.min[2],
            z_max: c.max[2],
            min_bound: c.min,
            max_bound: c.max,
        })
    }

    /// Per-point trace of the last run (first `input` entries).
    pub fn trace(&self) -> &[u32] {
        self.trace
    }

    /// Per-cell `n_z` of the last run (first `cells` entries).
    pub fn cell_nz(&self) -> &[f32] {
        self.cell_nz
    }

    /// Per-cell mean positions of the last run (first `cells` entries).
    pub fn cell_pos(&self) -> &[[f64; 3]] {
        self.cell_pos
    }
}

/// Runs the preprocessing on one scan: per-point features `(n_z, Z)` into `out` (first
/// `points.len()` rows; NaN rows for dropped points), the point -> cell trace into
/// `buffers.trace`, and the run's counts as the result.
///
/// Errors found at entry (configuration, buffer lengths, capacity) leave `out` untouched.
///
/// # Errors
/// [`Error::InvalidConfig`], [`Error::BufferTooSmall`], [`Error::TooManyPoints`],
/// [`Error::EmptyScan`], [`Error::NonFiniteCoordinate`] (reject policy),
/// [`Error::NothingInCrop`], [`Error::FlatScan`], [`Error::TooManyCells`],
/// [`Error::CoordinateOutOfRange`].
pub fn preprocess<S: PointSource + ?Sized>(
    points: &S,
    config: &PreprocessConfig,
    buffers: &mut PreprocessBuffers<'_>,
    out: &mut [[f32; 2]],
) -> Result<PreprocessStats, Error> {
    buffers.run(points, config, out)
}

/// Owning buffers for `MAX_POINTS` points and `MAX_CELLS` cells, for firmware: declare it in
/// a `static` (e.g. through `static_cell::StaticCell`) and lend it with
/// [`StaticPreprocess::buffers`]. About `PreprocessCapacity::new(P, C).bytes()` bytes; never build a big
/// one on a stack (hosts lend `Vec`s to [`PreprocessBuffers`] instead).
pub struct StaticPreprocess<const MAX_POINTS: usize, const MAX_CELLS: usize> {
    trace: [u32; MAX_POINTS],
    cell_pos: [[f64; 3]; MAX_CELLS],
    cell_count: [u32; MAX_CELLS],
    cell_nz: [f32; MAX_CELLS],
    table_keys: [[u64; 2]; MAX_CELLS],
    table_vals: [[u32; 2]; MAX_CELLS],
    bucket_of_cell: [u32; MAX_CELLS],
    bucket_start: [u32; MAX_CELLS],
    sorted_cell: [u32; MAX_CELLS],
    sorted_pos: [[f64; 3]; MAX_CELLS],
    neighbours: [Neighbour; MAX_NEIGHBOURS as usize],
}

impl<const P: usize, const C: usize> Default for StaticPreprocess<P, C> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const P: usize, const C: usize> StaticPreprocess<P, C> {
    /// All-zero buffers (usable as a `static` initialiser).
    pub const fn new() -> Self {
        Self {
            trace: [0; P],
            cell_pos: [[0.0; 3]; C],
            cell_count: [0; C],
            cell_nz: [0.0; C],
            table_keys: [[0; 2]; C],
            table_vals: [[0; 2]; C],
            bucket_of_cell: [0; C],
            bucket_start: [0; C],
            sorted_cell: [0; C],
            sorted_pos: [[0.0; 3]; C],
            neighbours: [Neighbour::ZERO; MAX_NEIGHBOURS as usize],
        }
    }

    /// The capacity of these buffers.
    pub const fn capacity() -> PreprocessCapacity {
        PreprocessCapacity::new(P, C)
    }

    /// Lends the arrays as [`PreprocessBuffers`].
    pub fn buffers(&mut self) -> PreprocessBuffers<'_> {
        PreprocessBuffers {
            trace: &mut self.trace,
            cell_pos: &mut self.cell_pos,
            cell_count: &mut self.cell_count,
            cell_nz: &mut self.cell_nz,
            table_keys: self.table_keys.as_flattened_mut(),
            table_vals: self.table_vals.as_flattened_mut(),
            bucket_of_cell: &mut self.bucket_of_cell,
            bucket_start: &mut self.bucket_start,
            sorted_cell: &mut self.sorted_cell,
            sorted_pos: &mut self.sorted_pos,
            neighbours: &mut self.neighbours,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Point;

    /// A 12 x 12 floor at z = -1.7 on a 3.5 cm grid (one point per 3 cm cell), a 6 x 6 wall
    /// at x = 1 and two no-returns.
    fn scene() -> [Point; 182] {
        let mut pts = [Point::default(); 182];
        for (i, p) in pts.iter_mut().enumerate().take(144) {
            *p = Point::new(
                -0.5 + (i % 12) as f32 * 0.035,
                0.2 + (i / 12) as f32 * 0.035,
                -1.7,
            );
        }
        for (k, p) in pts.iter_mut().skip(144).take(36).enumerate() {
            *p = Point::new(
                1.0,
                0.2 + (k % 6) as f32 * 0.035,
                -1.5 + (k / 6) as f32 * 0.035,
            );
        }
        pts
    }

    #[test]
    fn static_buffers_run_the_chain() {
        let pts = scene();
        let mut st: StaticPreprocess<256, 256> = StaticPreprocess::new();
        let mut out = [[0.0f32; 2]; 182];
        let s = preprocess(
            &pts[..],
            &PreprocessConfig::new(),
            &mut st.buffers(),
            &mut out,
        )
        .unwrap();
        assert_eq!(
            (s.input, s.kept, s.dropped_no_return, s.cells),
            (182, 180, 2, 180)
        );
        assert_eq!(s.degenerate_cells, 0);
        for f in &out[..144] {
            assert!((f[0] - 1.0).abs() < 1e-6 && f[1] == 0.0, "{f:?}");
        }
        for f in &out[144..180] {
            assert!(f[0].abs() < 1e-6 && f[1] > 0.0, "{f:?}");
        }
        assert!(out[180][0].is_nan() && out[181][1].is_nan());
        assert_eq!(
            PointStatus::from_trace(st.buffers().trace()[181]),
            PointStatus::NoReturn
        );
        // The paper's 6-nearest variant agrees on this scene.
        let mut out2 = [[0.0f32; 2]; 182];
        let s2 = preprocess(
            &pts[..],
            &PreprocessConfig::paper_knn(),
            &mut st.buffers(),
            &mut out2,
        )
        .unwrap();
        assert_eq!(s2.cells, 180);
        for (a, b) in out.iter().zip(&out2).take(180) {
            assert!((a[0] - b[0]).abs() < 1e-5 && a[1] == b[1]);
        }
    }

    #[test]
    fn buffers_carved_from_one_word_region_give_the_same_features() {
        let pts = scene();
        let mut st: StaticPreprocess<182, 182> = StaticPreprocess::new();
        let mut want = [[0.0f32; 2]; 182];
        let s1 = preprocess(
            &pts[..],
            &PreprocessConfig::new(),
            &mut st.buffers(),
            &mut want,
        )
        .unwrap();
        let cap = PreprocessCapacity::new(182, 182);
        // Both word parities of the start (the carve aligns to 8 bytes itself).
        let mut words = [0u32; 8192];
        assert!(cap.words() < words.len());
        for skip in [0, 1] {
            let region = &mut words[skip..skip + cap.words()];
            let mut nb = [Neighbour::ZERO; MAX_NEIGHBOURS as usize];
            let mut b = PreprocessBuffers::carve(region, &cap, &mut nb).unwrap();
            assert_eq!(b.capacity(), cap);
            let mut got = [[0.0f32; 2]; 182];
            let s2 = preprocess(&pts[..], &PreprocessConfig::new(), &mut b, &mut got).unwrap();
            assert_eq!(s1, s2);
            for (a, g) in want.iter().zip(&got) {
                assert_eq!(a.map(f32::to_bits), g.map(f32::to_bits));
            }
            // One word short is an error, not a truncation.
            let short = &mut words[skip..skip + cap.words() - 1];
            assert!(matches!(
                PreprocessBuffers::carve(short, &cap, &mut nb),
                Err(Error::BufferTooSmall { .. })
            ));
        }
        // The words are what the byte count says, within the rounding of each u32 buffer.
        let own = cap.bytes() - MAX_NEIGHBOURS as usize * core::mem::size_of::<Neighbour>();
        assert!(4 * cap.words() >= own && 4 * cap.words() <= own + 8 * 8);
    }

    #[test]
    fn capacity_errors_and_buffer_checks() {
        let pts = scene();
        let mut out = [[0.0f32; 2]; 182];
        let mut small: StaticPreprocess<100, 256> = StaticPreprocess::new();
        assert_eq!(
            preprocess(
                &pts[..],
                &PreprocessConfig::new(),
                &mut small.buffers(),
                &mut out
            ),
            Err(Error::TooManyPoints { max: 100 })
        );
        let mut few_cells: StaticPreprocess<256, 100> = StaticPreprocess::new();
        assert_eq!(
            preprocess(
                &pts[..],
                &PreprocessConfig::new(),
                &mut few_cells.buffers(),
                &mut out
            ),
            Err(Error::TooManyCells { max: 100 })
        );
        let mut st: StaticPreprocess<256, 256> = StaticPreprocess::new();
        let mut b = st.buffers();
        b.neighbours = &mut [];
        assert_eq!(
            preprocess(&pts[..], &PreprocessConfig::new(), &mut b, &mut out),
            Err(Error::BufferTooSmall {
                what: "neighbours",
                needed: 40
            })
        );
        let mut st: StaticPreprocess<256, 256> = StaticPreprocess::new();
        let mut short = [[0.0f32; 2]; 10];
        assert!(matches!(
            preprocess(
                &pts[..],
                &PreprocessConfig::new(),
                &mut st.buffers(),
                &mut short
            ),
            Err(Error::BufferTooSmall {
                what: "features",
                ..
            })
        ));
        assert_eq!(
            StaticPreprocess::<256, 256>::capacity(),
            st.buffers().capacity()
        );
        assert!(PreprocessCapacity::for_points(1000).bytes() > 1000 * 70);
    }
}
