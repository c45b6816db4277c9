//! Spatial hash over the down-sampled cells, for the normals' neighbour search.
//!
//! The cells' mean positions are bucketed on a coarse grid (bucket edge = the search radius,
//! enlarged by one part in 10^6 so that floating-point rounding can never push a neighbour
//! closer than the radius two buckets away), the buckets found through a [`KeyTable`], and the
//! cells stored bucket by bucket (a counting sort, so within a bucket cells stay in index
//! order) with their positions copied next to each other for cache-friendly scans.
//!
//! - Hybrid search (Open3D `SearchHybrid`): the 27 buckets around the query's bucket hold
//!   every cell closer than the radius. Buckets whose box is farther than the radius are
//!   skipped. Candidates with squared distance `< radius^2` (nanoflann's strict test, with the
//!   distance summed `dx*dx + dy*dy + dz*dz` in that order like nanoflann's `L2_Adaptor`) are
//!   appended to the neighbour scratch; past `max_nn` of them the scratch becomes a max-heap
//!   that keeps the `max_nn` nearest.
//! - k nearest (Open3D `SearchKNN`): the 27 buckets around the query's bucket first (farther
//!   ones skipped once `k` nearer cells are held), then rings of buckets (Chebyshev shells)
//!   outwards until the nearest unscanned cell is provably farther than the k-th.
//!
//! Which neighbours are kept is decided by `(squared distance, slot)` (the slot: a cell's
//! position in the bucket-sorted arrays, a deterministic function of the input), so equal
//! distances at the `max_nn` boundary are broken the same way on every run (nanoflann breaks
//! them by tree traversal order; exact ties there are vanishingly rare on real scans).
//!
//! Neighbourhoods are handed out in the order they were found, not sorted by distance:
//! Open3D's covariance sums its neighbours in nanoflann's ascending-distance order, so the
//! `f64` sums here can differ from Open3D's in the last bits. Sorting every neighbourhood
//! cost about a fifth of the whole preprocessing, and made no difference after the
//! features' rounding to `f32`: on both bundled real scans every feature is bit-identical to
//! Open3D's either way (`tests/tests/suite/preprocess_open3d.rs` checks it).
//!
//! No scan is all-pairs: a query touches at most 27 buckets (hybrid) or the shells it needs
//! (k nearest).

use super::downsample::floor_i64;
use super::table::{AXIS_LIMIT, KeyTable, pack};
use crate::Error;

/// One neighbour of a query cell.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct Neighbour {
    /// Squared distance to the query, `f64`.
    pub d2: f64,
    /// Cell index (filled in when the neighbourhood is handed out).
    pub cell: u32,
    /// Position of the cell in the grid's bucket-sorted arrays: the tie-breaker of equal
    /// distances.
    pub slot: u32,
}

impl Neighbour {
    /// The all-zero neighbour (scratch initialiser).
    pub const ZERO: Self = Self {
        d2: 0.0,
        cell: 0,
        slot: 0,
    };

    #[inline]
    fn before(&self, other: &Self) -> bool {
        self.d2 < other.d2 || (self.d2 == other.d2 && self.slot < other.slot)
    }
}

/// Keeps the `cap` smallest neighbours offered.
///
/// Neighbours are appended until `cap` are held; the buffer is then turned into a binary
/// max-heap (worst on top) and later offers replace the top when they are nearer. Most
/// hybrid neighbourhoods hold fewer than `max_nn` cells, so most queries never pay for the
/// heap. Written with checked accesses only: no path of this type can panic.
pub struct Selector<'s> {
    heap: &'s mut [Neighbour],
    len: usize,
}

impl<'s> Selector<'s> {
    /// A selector keeping at most `cap` neighbours (fewer if `scratch` is shorter).
    pub fn new(scratch: &'s mut [Neighbour], cap: usize) -> Self {
        let n = cap.min(scratch.len());
        let heap = match scratch.get_mut(..n) {
            Some(h) => h,
            None => &mut [],
        };
        Self { heap, len: 0 }
    }

    /// Forgets every neighbour.
    #[inline]
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Number of neighbours held.
    #[inline]
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when none is held.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// True when `cap` neighbours are held (the buffer is then a max-heap).
    #[inline]
    pub fn is_full(&self) -> bool {
        self.len >= self.heap.len()
    }

    /// The farthest neighbour held, once full (`None` before).
    #[inline]
    pub fn worst(&self) -> Option<&Neighbour> {
        if self.len == 0 || !self.is_full() {
            None
        } else {
            self.heap.first()
        }
    }

    /// Offers the cell at `slot` (position `p`) as a neighbour of `q` when it is accepted
    /// ([`Self::accepts`], then [`Self::offer`]).
    fn consider(&mut self, q: &[f64; 3], slot: u32, p: &[f64; 3]) {
        let n = Neighbour {
            d2: dist2(q, p),
            cell: 0,
            slot,
        };
        if self.accepts(&n) {
            self.offer(n);
        }
    }

    /// True when `n` would be kept.
    #[inline]
    pub fn accepts(&self, n: &Neighbour) -> bool {
        if !self.is_full() {
            return true;
        }
        self.heap.first().is_some_and(|w| n.before(w))
    }

    /// Offers a neighbour.
    #[inline(always)]
    pub fn offer(&mut self, n: Neighbour) {
        // `get_mut(len)` is `Some` exactly while fewer than `cap` are held.
        if let Some(slot) = self.heap.get_mut(self.len) {
            *slot = n;
            self.len += 1;
            if self.len == self.heap.len() {
                self.heapify();
            }
        } else {
            self.replace_worst(n);
        }
    }

    /// Bottom-up heap construction, once `cap` neighbours are held.
    #[cold]
    #[inline(never)]
    fn heapify(&mut self) {
        let mut i = self.len / 2;
        while i > 0 {
            i -= 1;
            self.sift_down(i);
        }
    }

    /// Heap mode: `n` replaces the farthest held neighbour if it is nearer.
    #[inline]
    fn replace_worst(&mut self, n: Neighbour) {
        if let Some(root) = self.heap.first_mut()
            && n.before(root)
        {
            *root = n;
            self.sift_down(0);
        }
    }

    fn sift_down(&mut self, mut i: usize) {
        loop {
            let l = 2 * i + 1;
            if l >= self.len {
                return;
            }
            let r = l + 1;
            let (Some(&li), Some(&cur)) = (self.heap.get(l), self.heap.get(i)) else {
                return;
            };
            let mut big = l;
            let mut big_v = li;
            if r < self.len
                && let Some(&rv) = self.heap.get(r)
                && big_v.before(&rv)
            {
                big = r;
                big_v = rv;
            }
            if !cur.before(&big_v) {
                return;
            }
            // Both indices were just read; `get_mut` keeps the accesses panic-free.
            if let Some(x) = self.heap.get_mut(i) {
                *x = big_v;
            }
            if let Some(x) = self.heap.get_mut(big) {
                *x = cur;
            }
            i = big;
        }
    }

    /// The neighbours held, in the order they were found (append mode) or in heap order
    /// (once `cap` were exceeded); forgets them. Both orders are deterministic.
    pub fn take(&mut self) -> &mut [Neighbour] {
        let len = self.len.min(self.heap.len());
        self.len = 0;
        match self.heap.get_mut(..len) {
            Some(h) => h,
            None => &mut [],
        }
    }
}

/// Squared distance as nanoflann's `L2_Adaptor` sums it for three dimensions.
#[inline]
pub fn dist2(q: &[f64; 3], p: &[f64; 3]) -> f64 {
    let d0 = q[0] - p[0];
    let d1 = q[1] - p[1];
    let d2 = q[2] - p[2];
    d0 * d0 + d1 * d1 + d2 * d2
}

/// The cells bucketed for neighbour queries (see the module doc).
pub struct BucketGrid<'a> {
    table: KeyTable<'a>,
    /// First slot of each bucket; bucket `b` ends where bucket `b + 1` starts (or at `n_cells`).
    start: &'a [u32],
    /// Cell index per slot.
    sorted_cell: &'a [u32],
    /// Cell position per slot.
    sorted_pos: &'a [[f64; 3]],
    origin: [f64; 3],
    edge: f64,
    n_cells: usize,
}

/// Buffers of a [`BucketGrid`]: two table slots and one entry of each other slice per cell.
pub struct GridBuffers<'a> {
    /// Table keys.
    pub keys: &'a mut [u64],
    /// Table values.
    pub vals: &'a mut [u32],
    /// Bucket of each cell.
    pub bucket_of_cell: &'a mut [u32],
    /// Bucket starts.
    pub bucket_start: &'a mut [u32],
    /// Cell index per slot.
    pub sorted_cell: &'a mut [u32],
    /// Cell position per slot.
    pub sorted_pos: &'a mut [[f64; 3]],
}

/// Bucket coordinates are offset by one so that a position rounding just below the origin
/// (a mean can exceed its members' bounds by an ulp) still packs.
#[inline]
fn bucket_coords(p: &[f64; 3], origin: &[f64; 3], edge: f64) -> [i64; 3] {
    [
        floor_i64((p[0] - origin[0]) / edge).saturating_add(1),
        floor_i64((p[1] - origin[1]) / edge).saturating_add(1),
        floor_i64((p[2] - origin[2]) / edge).saturating_add(1),
    ]
}

impl<'a> BucketGrid<'a> {
    /// Buckets `positions` (one per cell) on a grid of edge `edge` anchored at `origin`.
    ///
    /// # Errors
    /// [`Error::BufferTooSmall`] when a buffer holds fewer than one entry per cell (two table
    /// slots); [`Error::CoordinateOutOfRange`] when the cells span `2^21 - 2` buckets or more.
    pub fn build(
        positions: &[[f64; 3]],
        origin: [f64; 3],
        edge: f64,
        buf: GridBuffers<'a>,
    ) -> Result<Self, Error> {
        let n = positions.len();
        let needed = |what, len: usize, need: usize| {
            if len < need {
                Err(Error::BufferTooSmall {
                    what,
                    needed: u32::try_from(need).unwrap_or(u32::MAX),
                })
            } else {
                Ok(())
            }
        };
        needed("table_keys", buf.keys.len(), 2 * n)?;
        needed("table_vals", buf.vals.len(), 2 * n)?;
        needed("bucket_of_cell", buf.bucket_of_cell.len(), n)?;
        needed("bucket_start", buf.bucket_start.len(), n)?;
        needed("sorted_cell", buf.sorted_cell.len(), n)?;
        needed("sorted_pos", buf.sorted_pos.len(), n)?;
        if u32::try_from(n).is_err() {
            return Err(Error::TooManyCells { max: u32::MAX });
        }

        let mut table = KeyTable::new(buf.keys, buf.vals, 2 * n);
        let mut n_buckets: u32 = 0;
        // Pass 1: bucket of every cell, bucket sizes (counted in `bucket_start`).
        for (p, b_out) in positions.iter().zip(buf.bucket_of_cell.iter_mut()) {
            let key = pack(bucket_coords(p, &origin, edge)).ok_or(Error::CoordinateOutOfRange)?;
            let (b, new) = table.get_or_insert(key, n_buckets)?;
            let count = buf
                .bucket_start
                .get_mut(b as usize)
                .ok_or(Error::ShapeMismatch)?;
            if new {
                *count = 0;
                n_buckets += 1;
            }
            *count += 1;
            *b_out = b;
        }
        // Counts -> exclusive ends.
        let starts = buf
            .bucket_start
            .get_mut(..n_buckets as usize)
            .ok_or(Error::ShapeMismatch)?;
        let mut run = 0u32;
        for s in starts.iter_mut() {
            run += *s; // sums to n <= u32::MAX
            *s = run;
        }
        // Pass 2, backwards: each bucket's end walks down to its start.
        for (c, (p, &b)) in positions
            .iter()
            .zip(buf.bucket_of_cell.iter())
            .enumerate()
            .rev()
        {
            let end = starts.get_mut(b as usize).ok_or(Error::ShapeMismatch)?;
            *end -= 1; // >= 1 member of b is still unplaced, so *end >= 1
            let slot = *end as usize;
            *buf.sorted_cell.get_mut(slot).ok_or(Error::ShapeMismatch)? = c as u32; // c < n32
            *buf.sorted_pos.get_mut(slot).ok_or(Error::ShapeMismatch)? = *p;
        }
        let sorted_cell = buf.sorted_cell.get_mut(..n).ok_or(Error::ShapeMismatch)?;
        let sorted_pos = buf.sorted_pos.get_mut(..n).ok_or(Error::ShapeMismatch)?;
        // Rebuild the bucket table over four slots per bucket (load 1/4; it had two per cell):
        // the neighbour queries, most of which miss, then probe a smaller, mostly
        // cache-resident table with short probe sequences.
        table.reset(4 * n_buckets as usize);
        for (b, &s) in starts.iter().enumerate() {
            let p = sorted_pos.get(s as usize).ok_or(Error::ShapeMismatch)?;
            let key = pack(bucket_coords(p, &origin, edge)).ok_or(Error::CoordinateOutOfRange)?;
            table.get_or_insert(key, b as u32)?; // b < n_buckets <= n <= u32::MAX
        }
        Ok(Self {
            table,
            start: starts,
            sorted_cell,
            sorted_pos,
            origin,
            edge,
            n_cells: n,
        })
    }

    /// Number of buckets.
    pub fn buckets(&self) -> usize {
        self.start.len()
    }

    /// Slot range of bucket index `b`.
    #[inline]
    fn range(&self, b: usize) -> Option<(usize, usize)> {
        let s = *self.start.get(b)? as usize;
        let e = match self.start.get(b + 1) {
            Some(&e) => e as usize,
            None => self.n_cells,
        };
        Some((s, e))
    }

    /// Slot range of the bucket at (offset) coordinates `c`, if it holds cells.
    #[inline]
    fn range_at(&self, c: [i64; 3]) -> Option<(usize, usize)> {
        let key = pack(c)?;
        let b = self.table.get(key)?;
        self.range(b as usize)
    }

    /// Lower corner of the bucket at (offset) coordinates `c`.
    #[inline]
    fn corner(&self, c: [i64; 3]) -> [f64; 3] {
        [
            self.origin[0] + (c[0] - 1) as f64 * self.edge,
            self.origin[1] + (c[1] - 1) as f64 * self.edge,
            self.origin[2] + (c[2] - 1) as f64 * self.edge,
        ]
    }

    /// Calls `f(cell, neighbours)` for every cell, with its hybrid neighbourhood: of the
    /// cells with squared distance `< r2`, the `max_nn` nearest (in a deterministic order).
    /// The bucket edge must be at least `sqrt(r2)`.
    ///
    /// # Errors
    /// Whatever `f` returns.
    pub fn for_each_hybrid<F>(
        &self,
        r2: f64,
        max_nn: usize,
        scratch: &mut [Neighbour],
        mut f: F,
    ) -> Result<(), Error>
    where
        F: FnMut(u32, &[Neighbour], &[[f64; 3]]) -> Result<(), Error>,
    {
        self.for_each_hybrid_in(
            0..self.buckets(),
            r2,
            max_nn,
            scratch,
            |_, cell, nb, pos| f(cell, nb, pos),
        )
    }

    /// Slot `slot`'s bucket boundaries for splitting the cells into `parts` runs of whole
    /// buckets with about equal cell counts: `out[k]..out[k + 1]` are the buckets of part
    /// `k` (`out[parts] = buckets()`); returns `parts` clamped to `1..=out.len() - 1`.
    pub fn split_buckets(&self, parts: usize, out: &mut [usize]) -> usize {
        let parts = parts.clamp(1, out.len().saturating_sub(1).max(1));
        let n = self.n_cells;
        for (k, o) in out.iter_mut().enumerate().take(parts + 1) {
            let want = n.saturating_mul(k).checked_div(parts).unwrap_or(0);
            *o = if k == parts {
                self.buckets()
            } else {
                self.start.partition_point(|&st| (st as usize) < want)
            };
        }
        parts
    }

    /// First slot of bucket `b` (`n_cells` past the last bucket).
    pub fn first_slot(&self, b: usize) -> usize {
        self.start.get(b).map_or(self.n_cells, |&s| s as usize)
    }

    /// Cell index per slot (the bucket-sorted order `for_each_hybrid_in` visits).
    pub fn sorted_cells(&self) -> &[u32] {
        self.sorted_cell
    }

    /// [`Self::for_each_hybrid`] over the buckets `buckets` only, `f(slot, cell, neighbours,
    /// positions)` with `slot` the cell's position in the bucket-sorted order. A cell's
    /// neighbourhood does not depend on the range it is visited in (the search sees the
    /// whole grid), so disjoint ranges on different threads give the same results.
    ///
    /// # Errors
    /// Whatever `f` returns.
    pub fn for_each_hybrid_in<F>(
        &self,
        buckets: core::ops::Range<usize>,
        r2: f64,
        max_nn: usize,
        scratch: &mut [Neighbour],
        mut f: F,
    ) -> Result<(), Error>
    where
        F: FnMut(usize, u32, &[Neighbour], &[[f64; 3]]) -> Result<(), Error>,
    {
        let mut sel = Selector::new(scratch, max_nn);
        // Box margin: a position can sit an ulp outside the box its bucket index implies.
        let margin = self.edge * 1e-9;
        for b in buckets {
            let Some((s, e)) = self.range(b) else {
                continue;
            };
            let Some(first) = self.sorted_pos.get(s) else {
                continue;
            };
            let bc = bucket_coords(first, &self.origin, self.edge);
            let lo = self.corner(bc);
            // The (up to) 27 occupied buckets around b: slot range and offset per axis
            // (0, 1, 2 for -1, 0, +1).
            let mut near = [(0u32, 0u32, [0u8; 3]); 27];
            let mut n_near = 0;
            for (iz, dz) in (-1i64..=1).enumerate() {
                for (iy, dy) in (-1i64..=1).enumerate() {
                    for (ix, dx) in (-1i64..=1).enumerate() {
                        let c = [bc[0] + dx, bc[1] + dy, bc[2] + dz];
                        if let (Some((rs, re)), Some(slot)) =
                            (self.range_at(c), near.get_mut(n_near))
                        {
                            // Slots are < n_cells <= u32::MAX.
                            *slot = (rs as u32, re as u32, [ix as u8, iy as u8, iz as u8]);
                            n_near += 1;
                        }
                    }
                }
            }
            let near = near.get(..n_near).unwrap_or(&[]);
            let cells = self.sorted_cell.get(s..e).unwrap_or(&[]);
            let poss = self.sorted_pos.get(s..e).unwrap_or(&[]);
            for (slot, (&qc, &q)) in (s..).zip(cells.iter().zip(poss)) {
                let q = &q; // a local copy: stays in registers across the selector's writes
                sel.clear();
                // Squared distance from q to the neighbour boxes along each axis: the box
                // below (offset -1), its own (0) and the box above (+1).
                let mut w = [[0.0f64; 3]; 3];
                for ((wa, &qa), &la) in w.iter_mut().zip(q).zip(&lo) {
                    let below = (qa - la - margin).max(0.0);
                    let above = (la + self.edge - margin - qa).max(0.0);
                    *wa = [below * below, 0.0, above * above];
                }
                for &(rs, re, [ix, iy, iz]) in near {
                    let bd2 = w[0].get(ix as usize).copied().unwrap_or(0.0)
                        + w[1].get(iy as usize).copied().unwrap_or(0.0)
                        + w[2].get(iz as usize).copied().unwrap_or(0.0);
                    if bd2 >= r2 {
                        continue;
                    }
                    let Some(pp) = self.sorted_pos.get(rs as usize..re as usize) else {
                        continue;
                    };
                    for (slot, p) in (rs..).zip(pp) {
                        let d2 = dist2(q, p);
                        if d2 < r2 {
                            sel.offer(Neighbour { d2, cell: 0, slot });
                        }
                    }
                }
                f(slot, qc, self.fill_cells(sel.take()), self.sorted_pos)?;
            }
        }
        Ok(())
    }

    /// Calls `f(cell, neighbours)` for every cell with its `k` nearest cells (all of them
    /// when there are fewer), in a deterministic order.
    ///
    /// # Errors
    /// Whatever `f` returns.
    pub fn for_each_knn<F>(
        &self,
        k: usize,
        scratch: &mut [Neighbour],
        mut f: F,
    ) -> Result<(), Error>
    where
        F: FnMut(u32, &[Neighbour], &[[f64; 3]]) -> Result<(), Error>,
    {
        let mut sel = Selector::new(scratch, k);
        let margin = self.edge * 1e-9;
        for b in 0..self.buckets() {
            let Some((s, e)) = self.range(b) else {
                continue;
            };
            let Some(first) = self.sorted_pos.get(s) else {
                continue;
            };
            let bc = bucket_coords(first, &self.origin, self.edge);
            let lo = self.corner(bc);
            // Rings 0 and 1 around b, gathered once for all its cells, its own bucket first
            // (the nearest cells fill the selector early, so farther buckets get culled).
            let mut near = [(0u32, 0u32, [1u8; 3]); 27];
            // Slots are < n_cells <= u32::MAX.
            near[0] = (s as u32, e as u32, [1, 1, 1]);
            let mut n_near = 1;
            let mut near_cells = e - s;
            for (iz, dz) in (-1i64..=1).enumerate() {
                for (iy, dy) in (-1i64..=1).enumerate() {
                    for (ix, dx) in (-1i64..=1).enumerate() {
                        if dx == 0 && dy == 0 && dz == 0 {
                            continue;
                        }
                        let c = [bc[0] + dx, bc[1] + dy, bc[2] + dz];
                        if let (Some((rs, re)), Some(slot)) =
                            (self.range_at(c), near.get_mut(n_near))
                        {
                            *slot = (rs as u32, re as u32, [ix as u8, iy as u8, iz as u8]);
                            n_near += 1;
                            near_cells += re - rs;
                        }
                    }
                }
            }
            let near = near.get(..n_near).unwrap_or(&[]);
            let cells = self.sorted_cell.get(s..e).unwrap_or(&[]);
            let poss = self.sorted_pos.get(s..e).unwrap_or(&[]);
            for (&qc, &q) in cells.iter().zip(poss) {
                let q = &q;
                sel.clear();
                let mut w = [[0.0f64; 3]; 3];
                let mut wall = f64::INFINITY;
                for ((wa, &qa), &la) in w.iter_mut().zip(q).zip(&lo) {
                    let below = (qa - la - margin).max(0.0);
                    let above = (la + self.edge - margin - qa).max(0.0);
                    *wa = [below * below, 0.0, above * above];
                    wall = wall.min(below).min(above);
                }
                for &(rs, re, [ix, iy, iz]) in near {
                    if let Some(worst) = sel.worst() {
                        let bd2 = w[0].get(ix as usize).copied().unwrap_or(0.0)
                            + w[1].get(iy as usize).copied().unwrap_or(0.0)
                            + w[2].get(iz as usize).copied().unwrap_or(0.0);
                        // Every cell of that bucket is at least this far: none can beat the
                        // k-th (a tie could still win on its slot, hence `>`).
                        if bd2 > worst.d2 {
                            continue;
                        }
                    }
                    let Some(pp) = self.sorted_pos.get(rs as usize..re as usize) else {
                        continue;
                    };
                    for (slot, p) in (rs..).zip(pp) {
                        sel.consider(q, slot, p);
                    }
                }
                // Further rings, for the cells whose k-th neighbour may lie beyond ring 1.
                let mut seen = near_cells;
                let mut ring: i64 = 1;
                loop {
                    if seen >= self.n_cells || ring >= AXIS_LIMIT {
                        break;
                    }
                    if sel.is_full() {
                        // Every cell beyond ring `ring` is at least this far from q.
                        let bound = wall + ring as f64 * self.edge - margin;
                        if bound > 0.0 && sel.worst().is_some_and(|w| w.d2 < bound * bound) {
                            break;
                        }
                    }
                    // A shell holds about 24 ring^2 buckets: once the next one has more
                    // buckets than there are cells left, one pass over the cells beyond
                    // `ring` is cheaper. (Without it a sparse scan, whose k-th neighbour
                    // lies many buckets away, cost ~8 ring^3 lookups per query: 221 cells
                    // over 400 m took 10 s, found by the `engine_geometry` fuzz target.)
                    let next = ring.saturating_add(1);
                    let shell = next.saturating_mul(next).saturating_mul(24);
                    let left = self.n_cells.saturating_sub(seen);
                    if usize::try_from(shell).map_or(true, |b| b > left) {
                        let all = self.sorted_pos.get(..self.n_cells).unwrap_or(&[]);
                        for (slot, p) in (0u32..).zip(all) {
                            let c = bucket_coords(p, &self.origin, self.edge);
                            let far = c
                                .iter()
                                .zip(&bc)
                                .any(|(&a, &b)| a.saturating_sub(b).saturating_abs() > ring);
                            if far {
                                sel.consider(q, slot, p);
                            }
                        }
                        break;
                    }
                    ring += 1;
                    self.scan_shell(bc, ring, |rs, re| {
                        seen += re - rs;
                        let Some(pp) = self.sorted_pos.get(rs..re) else {
                            return;
                        };
                        for (slot, p) in (rs as u32..).zip(pp) {
                            sel.consider(q, slot, p);
                        }
                    });
                }
                f(qc, self.fill_cells(sel.take()), self.sorted_pos)?;
            }
        }
        Ok(())
    }

    /// Sets the cell index of each neighbour from its slot.
    #[inline]
    fn fill_cells<'n>(&self, nb: &'n mut [Neighbour]) -> &'n [Neighbour] {
        for n in nb.iter_mut() {
            n.cell = self.sorted_cell.get(n.slot as usize).copied().unwrap_or(0);
        }
        nb
    }

    /// Calls `visit(start, end)` for every occupied bucket at Chebyshev distance `ring` from
    /// `c`.
    fn scan_shell<V: FnMut(usize, usize)>(&self, c: [i64; 3], ring: i64, mut visit: V) {
        if ring == 0 {
            if let Some((s, e)) = self.range_at(c) {
                visit(s, e);
            }
            return;
        }
        for dz in -ring..=ring {
            for dy in -ring..=ring {
                let full_row = dz.abs() == ring || dy.abs() == ring;
                let step = if full_row { 1 } else { 2 * ring };
                let mut dx = -ring;
                while dx <= ring {
                    if let Some((s, e)) = self.range_at([c[0] + dx, c[1] + dy, c[2] + dz]) {
                        visit(s, e);
                    }
                    dx += step;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec;
    use std::vec::Vec;

    struct Owned {
        keys: Vec<u64>,
        vals: Vec<u32>,
        boc: Vec<u32>,
        start: Vec<u32>,
        sc: Vec<u32>,
        sp: Vec<[f64; 3]>,
    }

    fn owned(n: usize) -> Owned {
        Owned {
            keys: vec![0; 2 * n],
            vals: vec![0; 2 * n],
            boc: vec![0; n],
            start: vec![0; n],
            sc: vec![0; n],
            sp: vec![[0.0; 3]; n],
        }
    }

    fn grid<'a>(pos: &[[f64; 3]], edge: f64, o: &'a mut Owned) -> BucketGrid<'a> {
        let origin = [-10.0, -10.0, -10.0];
        BucketGrid::build(
            pos,
            origin,
            edge,
            GridBuffers {
                keys: &mut o.keys,
                vals: &mut o.vals,
                bucket_of_cell: &mut o.boc,
                bucket_start: &mut o.start,
                sorted_cell: &mut o.sc,
                sorted_pos: &mut o.sp,
            },
        )
        .unwrap()
    }

    /// Pseudo-random positions (xorshift), deterministic.
    fn cloud(n: usize, scale: f64) -> Vec<[f64; 3]> {
        let mut s = 0x2545_f491_4f6c_dd1du64;
        let mut r = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| {
                [
                    (r() - 0.5) * scale,
                    (r() - 0.5) * scale,
                    (r() - 0.5) * scale * 0.2,
                ]
            })
            .collect()
    }

    fn brute(pos: &[[f64; 3]], q: usize, r2: f64, cap: usize) -> Vec<(f64, u32)> {
        let mut v: Vec<(f64, u32)> = pos
            .iter()
            .enumerate()
            .map(|(i, p)| (dist2(&pos[q], p), i as u32))
            .filter(|&(d, _)| d < r2)
            .collect();
        v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        v.truncate(cap);
        v
    }

    #[test]
    fn hybrid_matches_brute_force() {
        let pos = cloud(3000, 2.0);
        let r = 0.15;
        let mut o = owned(pos.len());
        let g = grid(&pos, r * (1.0 + 1e-6), &mut o);
        let mut scratch = vec![Neighbour::ZERO; 40];
        let mut seen = vec![false; pos.len()];
        g.for_each_hybrid(r * r, 40, &mut scratch, |c, n, _| {
            let mut got: Vec<(f64, u32)> = n.iter().map(|n| (n.d2, n.cell)).collect();
            got.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            assert_eq!(got, brute(&pos, c as usize, r * r, 40), "cell {c}");
            seen[c as usize] = true;
            Ok(())
        })
        .unwrap();
        assert!(seen.iter().all(|&s| s));
    }

    /// A sparse cloud (60 cells metres apart, 5 cm buckets): the k-th neighbour lies
    /// tens of buckets away, past the switch from shells to one pass over the rest,
    /// which must find the same neighbours as brute force.
    #[test]
    fn knn_on_a_sparse_cloud_matches_brute_force() {
        let mut pos = cloud(60, 1.0);
        for (i, p) in pos.iter_mut().enumerate() {
            let s = if i % 3 == 0 { 19.0 } else { 4.0 };
            *p = [p[0] * s, p[1] * s, p[2] * s * 5.0];
        }
        let mut o = owned(pos.len());
        let g = grid(&pos, 0.05, &mut o);
        let mut scratch = vec![Neighbour::default(); 16];
        g.for_each_knn(16, &mut scratch, |c, nb, _| {
            let mut got: Vec<(f64, u32)> = nb.iter().map(|n| (n.d2, n.cell)).collect();
            got.sort_by(|a, b| a.partial_cmp(b).unwrap());
            let want = brute(&pos, c as usize, f64::INFINITY, 16);
            assert_eq!(got.len(), want.len());
            for (a, b) in got.iter().zip(&want) {
                assert_eq!(a.0, b.0, "cell {c}");
            }
            Ok(())
        })
        .unwrap();
    }

    #[test]
    fn knn_matches_brute_force() {
        let mut pos = cloud(1500, 3.0);
        pos.push([30.0, 30.0, 3.0]); // an isolated cell far from the rest
        let mut o = owned(pos.len());
        let g = grid(&pos, 0.15, &mut o);
        let mut scratch = vec![Neighbour::ZERO; 6];
        g.for_each_knn(6, &mut scratch, |c, n, _| {
            let mut got: Vec<(f64, u32)> = n.iter().map(|n| (n.d2, n.cell)).collect();
            got.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            assert_eq!(got, brute(&pos, c as usize, f64::INFINITY, 6), "cell {c}");
            Ok(())
        })
        .unwrap();
        // Fewer cells than k: every cell gets all of them.
        let few = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
        let mut o = owned(2);
        let g = grid(&few, 0.15, &mut o);
        g.for_each_knn(6, &mut scratch, |_, n, _| {
            assert_eq!(n.len(), 2);
            Ok(())
        })
        .unwrap();
    }

    #[test]
    fn exact_radius_is_excluded_and_ties_break_by_slot() {
        // Binary-exact positions: distances 0.25 (= radius) and 0.125 twice.
        let pos = [
            [0.0, 0.0, 0.0],
            [0.25, 0.0, 0.0],
            [0.0, 0.125, 0.0],
            [0.0, -0.125, 0.0],
        ];
        let mut o = owned(pos.len());
        let g = grid(&pos, 0.25 * (1.0 + 1e-6), &mut o);
        let mut scratch = vec![Neighbour::ZERO; 2];
        g.for_each_hybrid(0.25 * 0.25, 2, &mut scratch, |c, n, _| {
            if c == 0 {
                // Self, then one of the 0.125 tie: the one of lower slot (bucket-sorted
                // position), the same on every run.
                let mut cells: Vec<u32> = n.iter().map(|n| n.cell).collect();
                cells.sort();
                assert_eq!(cells.len(), 2);
                assert_eq!(cells[0], 0);
                assert!(cells[1] == 2 || cells[1] == 3);
                let slot_of = |cell: u32| g.sorted_cell.iter().position(|&x| x == cell).unwrap();
                let other = 5 - cells[1];
                assert!(slot_of(cells[1]) < slot_of(other));
            }
            if c == 1 {
                assert_eq!(n.len(), 1); // only itself: cell 0 is exactly at the radius
            }
            Ok(())
        })
        .unwrap();
    }

    #[test]
    fn selector_keeps_the_smallest() {
        let mut scratch = [Neighbour::ZERO; 3];
        let mut s = Selector::new(&mut scratch, 3);
        for (i, d) in [5.0, 1.0, 4.0, 2.0, 3.0, 0.5].iter().enumerate() {
            s.offer(Neighbour {
                d2: *d,
                cell: i as u32,
                slot: 0,
            });
        }
        let mut d: Vec<f64> = s.take().iter().map(|n| n.d2).collect();
        d.sort_by(f64::total_cmp);
        assert_eq!(d, [0.5, 1.0, 2.0]);
        let mut none: [Neighbour; 0] = [];
        let mut s = Selector::new(&mut none, 3);
        s.offer(Neighbour::ZERO);
        assert!(s.take().is_empty());
    }
}
