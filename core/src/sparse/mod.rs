//! Sparse tensor geometry as MinkowskiEngine defines it: coordinate sets per tensor stride and
//! kernel maps as neighbour tables, in caller-provided buffers.
//!
//! - A [`Level`] is the coordinate set of one tensor stride `s` (1, 2, 4, 8, 16), coordinates
//!   stored in stride-1 units (multiples of `s`, as MinkowskiEngine stores them), with its own
//!   [`VoxelMap`]. The stride-`2s` set is `floor(c / 2s) * 2s` of the stride-`s` set (floor
//!   towards minus infinity), in first-occurrence order ([`Level::coarsen`]).
//! - A [`KernelMap`] is a row-major `[n_out][k]` table: `nbr[o * k + j]` is the index of the
//!   input voxel that output `o` reads at kernel offset `j`, or [`NONE`]. Kernel index
//!   `j = i_x + n (i_y + n i_z)` (x fastest, MinkowskiEngine's `kernel_region` order); the
//!   offset along an axis is `(i - n/2) s` for odd `n` and `i s` for `n = 2`.
//!
//! This module computes no features and does not allocate; capacity overflows are errors.

use crate::Error;
use crate::voxel::{Slot, VoxelCoord, VoxelMap};

/// Marks "no input voxel at this kernel offset" in a [`KernelMap`] (the kernels' marker).
pub use crate::kernels::NONE;

/// Tensor-stride levels of a MinkUNet: strides 1, 2, 4, 8, 16.
pub const LEVELS: usize = 5;

/// Tensor stride of level `level` (`2^level`).
pub const fn stride_of(level: u8) -> i32 {
    1 << (level & 15)
}

/// Length of a neighbour table for `n_out` outputs and kernel volume `k`.
pub const fn nbr_len(n_out: u32, k: u32) -> usize {
    n_out as usize * k as usize
}

/// A kernel map as a neighbour table, see the module docs. The contract with the kernels:
/// `nbr.len() == n_out * k`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KernelMap<'a> {
    /// Kernel volume (125, 27, 8 or 1).
    pub k: u32,
    /// Output voxels (rows).
    pub n_out: u32,
    /// `[n_out][k]` input indices, [`NONE`] where the input voxel does not exist.
    pub nbr: &'a [u32],
}

impl<'a> KernelMap<'a> {
    /// The `k` input indices of output `o`.
    pub fn row(&self, o: u32) -> Option<&'a [u32]> {
        let k = self.k as usize;
        let start = (o as usize).checked_mul(k)?;
        self.nbr.get(start..start.checked_add(k)?)
    }

    /// Number of (output, input) pairs: entries that are not [`NONE`]. A convolution over this
    /// map costs `pairs * C_in * C_out` multiply-accumulates.
    pub fn pairs(&self) -> u64 {
        self.nbr.iter().filter(|&&i| i != NONE).count() as u64
    }
}

/// The whole sparse geometry of one MinkUNet pass, as the engine builds it before the first
/// convolution ([`crate::engine::Engine::geometry`]): the coordinates of the five levels and
/// every kernel map, borrowed from the workspace.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SparseGeometry<'a> {
    /// The coordinates of each level (stride `2^l`), in index order.
    pub levels: [&'a [VoxelCoord]; LEVELS],
    /// The stem's 5x5x5 sub-manifold map on level 0.
    pub stem: KernelMap<'a>,
    /// The 3x3x3 sub-manifold map of every level.
    pub k3: [KernelMap<'a>; LEVELS],
    /// The 2x2x2 stride-2 map from level `l` (inputs) to level `l + 1` (outputs).
    pub down: [KernelMap<'a>; LEVELS - 1],
    /// The 2x2x2 transposed map from level `l + 1` (inputs) to level `l` (outputs).
    pub up: [KernelMap<'a>; LEVELS - 1],
}

impl SparseGeometry<'_> {
    /// Voxels per level.
    pub fn counts(&self) -> [u32; LEVELS] {
        self.levels
            .map(|c| u32::try_from(c.len()).unwrap_or(u32::MAX))
    }

    /// (Output, input) pairs over every map, each counted once (a layer's cost is its map's
    /// pairs times its channels).
    pub fn pairs(&self) -> u64 {
        let maps = core::iter::once(&self.stem)
            .chain(&self.k3)
            .chain(&self.down)
            .chain(&self.up);
        maps.map(KernelMap::pairs).fold(0u64, u64::saturating_add)
    }
}

/// The coordinate set of one tensor stride with its hash map.
#[derive(Debug)]
pub struct Level<'a> {
    stride: i32,
    coords: &'a [VoxelCoord],
    map: VoxelMap<'a>,
}

impl<'a> Level<'a> {
    /// Indexes `coords` (already unique, multiples of `stride`) at tensor stride `stride`.
    /// Level 0 is built this way from [`crate::voxel::voxelize`]'s coordinates.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a stride that is not a power of two in 1..=2^15 or for
    /// bad slots; [`Error::ShapeMismatch`] when a coordinate repeats;
    /// [`Error::HashTableFull`] when `slots` is under twice `coords.len()`;
    /// [`Error::CoordinateOutOfRange`] for an unpackable coordinate.
    pub fn new(
        coords: &'a [VoxelCoord],
        stride: i32,
        slots: &'a mut [Slot],
    ) -> Result<Self, Error> {
        check_stride(stride)?;
        let mut map = VoxelMap::new(slots)?;
        for (i, &c) in coords.iter().enumerate() {
            let i = u32::try_from(i).map_err(|_| Error::HashTableFull)?;
            let (_, inserted) = map.get_or_insert(c, i)?;
            if !inserted {
                return Err(Error::ShapeMismatch);
            }
        }
        Ok(Self {
            stride,
            coords,
            map,
        })
    }

    /// The stride-`2s` level of this stride-`s` level: `floor(c / 2s) * 2s` of every
    /// coordinate, in first-occurrence order, written into `out`. `level` (the new level's
    /// number) only names the level in errors.
    ///
    /// # Errors
    /// [`Error::TooManyVoxels`] when `out` is too short; [`Error::HashTableFull`] when `slots`
    /// is under twice the coarse count; [`Error::CoordinateOutOfRange`] when a coarse
    /// coordinate leaves the packable range; [`Error::InvalidConfig`] for bad slots or when
    /// `2s` overflows the stride range.
    pub fn coarsen<'b>(
        &self,
        slots: &'b mut [Slot],
        out: &'b mut [VoxelCoord],
        level: u8,
    ) -> Result<Level<'b>, Error> {
        let s2 = self.stride.checked_mul(2).ok_or(Error::Internal {
            what: "stride doubling overflowed (strides are checked <= 32768)",
        })?;
        check_stride(s2)?;
        let mut map = VoxelMap::new(slots)?;
        let max = u32::try_from(out.len()).unwrap_or(u32::MAX);
        let mut n: u32 = 0;
        for &c in self.coords {
            let p = parent(c, s2);
            if map.get(p).is_some() {
                continue;
            }
            let dst = out
                .get_mut(n as usize)
                .ok_or(Error::TooManyVoxels { level, max })?;
            *dst = p;
            map.get_or_insert(p, n)?;
            n += 1;
        }
        let out: &'b [VoxelCoord] = out;
        let coords = out.get(..n as usize).ok_or(Error::ShapeMismatch)?;
        Ok(Level {
            stride: s2,
            coords,
            map,
        })
    }

    /// Tensor stride.
    pub fn stride(&self) -> i32 {
        self.stride
    }

    /// Number of voxels.
    pub fn len(&self) -> u32 {
        self.coords.len() as u32
    }

    /// True when the level holds no voxel.
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// Coordinates, in index order.
    pub fn coords(&self) -> &'a [VoxelCoord] {
        self.coords
    }

    /// Index of the voxel at `c`, if any.
    pub fn index_of(&self, c: VoxelCoord) -> Option<u32> {
        self.map.get(c)
    }
}

fn check_stride(s: i32) -> Result<(), Error> {
    if s > 0 && s <= (1 << 15) && (s as u32).is_power_of_two() {
        Ok(())
    } else {
        Err(Error::InvalidConfig {
            what: "tensor stride: power of two in 1..=32768",
        })
    }
}

/// `floor(c / s) * s` per axis (floor towards minus infinity) for a power-of-two stride `s`
/// (every [`Level`] stride is checked to be one): clearing the low bits of a two's-complement
/// integer is exactly that floor, and it cannot overflow or divide, so no panic path exists
/// (a `div_euclid` here kept a divide-by-zero panic reachable from the C ABI).
fn parent(c: VoxelCoord, s: i32) -> VoxelCoord {
    let mask = !s.wrapping_sub(1);
    let f = |a: i32| a & mask;
    VoxelCoord {
        x: f(c.x),
        y: f(c.y),
        z: f(c.z),
    }
}

fn offset(c: VoxelCoord, d: [i32; 3]) -> VoxelCoord {
    VoxelCoord {
        x: c.x.saturating_add(d[0]),
        y: c.y.saturating_add(d[1]),
        z: c.z.saturating_add(d[2]),
    }
}

/// Kernel offset of index `j` for a cube of size `n` at stride `s` (x fastest).
fn kernel_offset(j: u32, n: u32, s: i32) -> [i32; 3] {
    let (ix, iy, iz) = ((j % n) as i32, ((j / n) % n) as i32, (j / (n * n)) as i32);
    let c = if n % 2 == 1 { (n / 2) as i32 } else { 0 };
    [(ix - c) * s, (iy - c) * s, (iz - c) * s]
}

fn take_nbr(nbr: &mut [u32], n_out: u32, k: u32) -> Result<&mut [u32], Error> {
    let need = nbr_len(n_out, k);
    let needed = u32::try_from(need).unwrap_or(u32::MAX);
    nbr.get_mut(..need).ok_or(Error::BufferTooSmall {
        what: "kernel map nbr",
        needed,
    })
}

/// The sub-manifold kernel map of odd cube size `size` (5, 3 or 1) on `level`: outputs are the
/// level's voxels, inputs the same set.
///
/// # Errors
/// [`Error::InvalidConfig`] for an even or zero size or one above 15;
/// [`Error::BufferTooSmall`] when `nbr` is shorter than `len * size^3`.
pub fn submanifold<'b>(
    level: &Level<'_>,
    size: u8,
    nbr: &'b mut [u32],
) -> Result<KernelMap<'b>, Error> {
    if size.is_multiple_of(2) || size > 15 {
        return Err(Error::InvalidConfig {
            what: "sub-manifold kernel size: odd, 1..=15",
        });
    }
    let n = u32::from(size);
    let k = n * n * n;
    let n_out = level.len();
    let dst = take_nbr(nbr, n_out, k)?;
    let s = level.stride;
    // The map is symmetric: if `c + d` is voxel `i`, then `c_i - d` is `c`, and offset `-d`
    // has index `k - 1 - j` (x fastest, centred). So only the first half of the offsets is
    // looked up, each hit filling both entries; the centre is the voxel itself. Offsets are
    // stepped in nested loops (no division per entry).
    dst.fill(NONE);
    let (ku, half) = (k as usize, (k / 2) as usize);
    let centre = (size / 2) as i32;
    for (o, &c) in level.coords.iter().enumerate() {
        let o32 = o as u32;
        if let Some(e) = dst.get_mut(o * ku + half) {
            *e = o32;
        }
        let mut j = 0usize;
        'half: for iz in 0..i32::from(size) {
            for iy in 0..i32::from(size) {
                for ix in 0..i32::from(size) {
                    if j >= half {
                        break 'half;
                    }
                    let d = [(ix - centre) * s, (iy - centre) * s, (iz - centre) * s];
                    if let Some(i) = level.index_of(offset(c, d)) {
                        if let Some(e) = dst.get_mut(o * ku + j) {
                            *e = i;
                        }
                        if let Some(e) = dst.get_mut(i as usize * ku + (ku - 1 - j)) {
                            *e = o32;
                        }
                    }
                    j += 1;
                }
            }
        }
    }
    let dst: &'b [u32] = dst;
    Ok(KernelMap { k, n_out, nbr: dst })
}

/// The kernel-2 stride-2 down-sampling map from `fine` (stride `s`) to `coarse` (stride `2s`):
/// output `o` at coarse coordinate `c` reads fine voxel `c + (i_x, i_y, i_z) s`, `i` in {0, 1},
/// at kernel index `i_x + 2 (i_y + 2 i_z)`.
///
/// # Errors
/// [`Error::ShapeMismatch`] when `coarse.stride() != 2 * fine.stride()`;
/// [`Error::BufferTooSmall`] when `nbr` is shorter than `8 * coarse.len()`.
pub fn down<'b>(
    fine: &Level<'_>,
    coarse: &Level<'_>,
    nbr: &'b mut [u32],
) -> Result<KernelMap<'b>, Error> {
    if fine.stride.checked_mul(2) != Some(coarse.stride) {
        return Err(Error::ShapeMismatch);
    }
    let n_out = coarse.len();
    let dst = take_nbr(nbr, n_out, 8)?;
    for (row, &c) in dst.chunks_exact_mut(8).zip(coarse.coords) {
        for (j, e) in (0..8u32).zip(row.iter_mut()) {
            *e = fine
                .index_of(offset(c, kernel_offset(j, 2, fine.stride)))
                .unwrap_or(NONE);
        }
    }
    let dst: &'b [u32] = dst;
    Ok(KernelMap {
        k: 8,
        n_out,
        nbr: dst,
    })
}

/// The transposed kernel-2 stride-2 map from `coarse` (stride `2s`) onto the cached `fine`
/// level (stride `s`): fine output `f` has one coarse parent `p = floor(f / 2s) * 2s` and
/// reads it at the kernel index of offset `(f - p) / s`; its other seven entries are
/// [`NONE`]. This is MinkowskiEngine's transposed map: the down-sampling map with inputs and
/// outputs swapped, using the same `[8, C_in, C_out]` kernel layout.
///
/// # Errors
/// [`Error::ShapeMismatch`] when `coarse.stride() != 2 * fine.stride()`;
/// [`Error::BufferTooSmall`] when `nbr` is shorter than `8 * fine.len()`.
pub fn up<'b>(
    coarse: &Level<'_>,
    fine: &Level<'_>,
    nbr: &'b mut [u32],
) -> Result<KernelMap<'b>, Error> {
    if fine.stride.checked_mul(2) != Some(coarse.stride) {
        return Err(Error::ShapeMismatch);
    }
    let n_out = fine.len();
    let dst = take_nbr(nbr, n_out, 8)?;
    for (row, &f) in dst.chunks_exact_mut(8).zip(fine.coords) {
        row.fill(NONE);
        let p = parent(f, coarse.stride);
        // f - p is 0 or s per axis by construction (no division: see `parent`).
        let bit = |a: i32, b: i32| usize::from(a != b);
        let j = bit(f.x, p.x) + 2 * (bit(f.y, p.y) + 2 * bit(f.z, p.z));
        if let (Some(e), Some(pi)) = (row.get_mut(j), coarse.index_of(p)) {
            *e = pi;
        }
    }
    let dst: &'b [u32] = dst;
    Ok(KernelMap {
        k: 8,
        n_out,
        nbr: dst,
    })
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::voxel::map::slots_for;
    use std::vec;
    use std::vec::Vec;

    fn c(x: i32, y: i32, z: i32) -> VoxelCoord {
        VoxelCoord::new(x, y, z)
    }

    proptest::proptest! {
        /// The bit-mask parent equals MinkowskiEngine's `floor(c / s) * s` for every
        /// power-of-two stride, including the extremes of `i32`.
        #[test]
        fn parent_is_floor_division_times_stride(
            x in proptest::prelude::any::<i32>(),
            y in -70_000i32..70_000,
            z in proptest::prelude::prop_oneof![
                proptest::prelude::Just(i32::MIN),
                proptest::prelude::Just(i32::MAX),
                -5i32..5,
            ],
            log2 in 0u32..=15,
        ) {
            let s = 1i32 << log2;
            let p = parent(c(x, y, z), s);
            let want = |a: i32| i32::try_from(i64::from(a).div_euclid(i64::from(s)) * i64::from(s));
            proptest::prop_assert_eq!(Ok(p.x), want(x));
            proptest::prop_assert_eq!(Ok(p.y), want(y));
            proptest::prop_assert_eq!(Ok(p.z), want(z));
        }
    }

    #[test]
    fn kernel_offsets_are_x_fastest_and_centred() {
        assert_eq!(kernel_offset(0, 3, 1), [-1, -1, -1]);
        assert_eq!(kernel_offset(1, 3, 1), [0, -1, -1]);
        assert_eq!(kernel_offset(3, 3, 2), [-2, 0, -2]);
        assert_eq!(kernel_offset(13, 3, 4), [0, 0, 0]);
        assert_eq!(kernel_offset(26, 3, 1), [1, 1, 1]);
        assert_eq!(kernel_offset(62, 5, 1), [0, 0, 0]);
        assert_eq!(kernel_offset(0, 5, 2), [-4, -4, -4]);
        assert_eq!(kernel_offset(0, 1, 8), [0, 0, 0]);
        assert_eq!(kernel_offset(5, 2, 4), [4, 0, 4]);
        assert_eq!(kernel_offset(7, 2, 1), [1, 1, 1]);
    }

    #[test]
    fn submanifold_on_three_voxels() {
        let coords = [c(0, 0, 0), c(1, 0, 0), c(0, -1, 1)];
        let mut slots = vec![Slot::EMPTY; 8];
        let l = Level::new(&coords, 1, &mut slots).unwrap();
        let mut nbr = vec![0u32; 3 * 27];
        let m = submanifold(&l, 3, &mut nbr).unwrap();
        assert_eq!((m.k, m.n_out), (27, 3));
        let r0 = m.row(0).unwrap();
        assert_eq!(r0[13], 0); // centre
        assert_eq!(r0[14], 1); // +x
        assert_eq!(r0[1 + 9 * 2], 2); // (0, -1, +1) -> i = (1, 0, 2)
        assert_eq!(r0.iter().filter(|&&i| i != NONE).count(), 3);
        let r1 = m.row(1).unwrap();
        assert_eq!(r1[12], 0); // -x
        assert_eq!(r1.iter().filter(|&&i| i != NONE).count(), 3); // (0,-1,1) is at (-1,-1,+1)
        assert_eq!(r1[9 * 2], 2);
        // 1x1: identity.
        let mut nbr1 = vec![0u32; 3];
        let m1 = submanifold(&l, 1, &mut nbr1).unwrap();
        assert_eq!(m1.nbr, &[0, 1, 2]);
        assert_eq!(m.pairs(), 9);
        assert!(submanifold(&l, 2, &mut nbr).is_err());
        assert!(matches!(
            submanifold(&l, 5, &mut nbr),
            Err(Error::BufferTooSmall { .. })
        ));
    }

    proptest::proptest! {
        /// The half-lookup symmetric fill equals the definition: entry j of output o is the
        /// voxel at c_o + offset(j), for every odd size and several strides.
        #[test]
        fn submanifold_equals_direct_lookup(
            pts in proptest::collection::vec((-6i32..6, -6i32..6, -3i32..3), 1..80),
            size in proptest::prelude::prop_oneof![
                proptest::prelude::Just(1u8),
                proptest::prelude::Just(3u8),
                proptest::prelude::Just(5u8),
            ],
            log2 in 0u32..3,
        ) {
            let s = 1i32 << log2;
            let mut coords: Vec<VoxelCoord> =
                pts.iter().map(|&(x, y, z)| c(x * s, y * s, z * s)).collect();
            coords.sort_by_key(|v| (v.x, v.y, v.z));
            coords.dedup();
            let mut slots = vec![Slot::EMPTY; slots_for(coords.len() as u32)];
            let l = Level::new(&coords, s, &mut slots).unwrap();
            let k = usize::from(size).pow(3);
            let mut nbr = vec![7u32; coords.len() * k];
            let m = submanifold(&l, size, &mut nbr).unwrap();
            for (o, &co) in coords.iter().enumerate() {
                for j in 0..k {
                    let want = l
                        .index_of(offset(co, kernel_offset(j as u32, u32::from(size), s)))
                        .unwrap_or(NONE);
                    proptest::prop_assert_eq!(m.nbr[o * k + j], want, "o {} j {}", o, j);
                }
            }
        }
    }

    #[test]
    fn coarsen_floors_negative_coordinates() {
        let coords = [
            c(-1, 0, 0),
            c(0, 0, 0),
            c(1, 0, 0),
            c(-2, -3, 5),
            c(-3, -4, 4),
        ];
        let mut s0 = vec![Slot::EMPTY; 16];
        let l0 = Level::new(&coords, 1, &mut s0).unwrap();
        let mut s1 = vec![Slot::EMPTY; 16];
        let mut o1 = vec![VoxelCoord::default(); 8];
        let l1 = l0.coarsen(&mut s1, &mut o1, 1).unwrap();
        assert_eq!(l1.stride(), 2);
        assert_eq!(
            l1.coords(),
            &[c(-2, 0, 0), c(0, 0, 0), c(-2, -4, 4), c(-4, -4, 4)]
        );
        let mut s2 = vec![Slot::EMPTY; 16];
        let mut o2 = vec![VoxelCoord::default(); 8];
        let l2 = l1.coarsen(&mut s2, &mut o2, 2).unwrap();
        assert_eq!(l2.stride(), 4);
        assert_eq!(l2.coords(), &[c(-4, 0, 0), c(0, 0, 0), c(-4, -4, 4)]);

        // Down map stride 1 -> 2: output (-2,0,0) reads (-1,0,0) at i = (1,0,0) -> j = 1.
        let mut nbr = vec![0u32; 32];
        let d = down(&l0, &l1, &mut nbr).unwrap();
        assert_eq!(
            d.row(0).unwrap(),
            &[NONE, 0, NONE, NONE, NONE, NONE, NONE, NONE]
        );
        assert_eq!(
            d.row(1).unwrap(),
            &[1, 2, NONE, NONE, NONE, NONE, NONE, NONE]
        );
        // (-2,-4,4) reads (-2,-3,5) at i=(0,1,1) -> j=6 and (-3,-4,4)? no: -3 is not -2 + {0,1}.
        // (-3,-4,4) has parent (-4,-4,4), not (-2,-4,4): floor(-3/2) = -2 -> -4.
        let r2 = d.row(2).unwrap();
        assert_eq!(r2[6], 3);
        assert_eq!(r2.iter().filter(|&&i| i != NONE).count(), 1);
        // Every fine voxel appears in exactly one down row.
        let mut seen = vec![0; 5];
        for &i in d.nbr.iter().filter(|&&i| i != NONE) {
            seen[i as usize] += 1;
        }
        assert_eq!(seen, [1, 1, 1, 1, 1]);
        assert_eq!(d.row(3).unwrap()[1], 4);
    }

    #[test]
    fn coarsen_parent_of_minus_three_at_stride_two() {
        // floor(-3 / 2) * 2 = -4: this voxel is its own coarse voxel.
        let coords = [c(-3, -4, 4), c(-2, -3, 5)];
        let mut s0 = vec![Slot::EMPTY; 8];
        let l0 = Level::new(&coords, 1, &mut s0).unwrap();
        let mut s1 = vec![Slot::EMPTY; 8];
        let mut o1 = vec![VoxelCoord::default(); 2];
        let l1 = l0.coarsen(&mut s1, &mut o1, 1).unwrap();
        assert_eq!(l1.coords(), &[c(-4, -4, 4), c(-2, -4, 4)]);
        let mut nbr = vec![0u32; 16];
        let u = up(&l1, &l0, &mut nbr).unwrap();
        // (-3,-4,4) - (-4,-4,4) = (1,0,0) -> j = 1; (-2,-3,5) - (-2,-4,4) = (0,1,1) -> j = 6.
        assert_eq!(
            u.row(0).unwrap(),
            &[NONE, 0, NONE, NONE, NONE, NONE, NONE, NONE]
        );
        assert_eq!(
            u.row(1).unwrap(),
            &[NONE, NONE, NONE, NONE, NONE, NONE, 1, NONE]
        );
    }

    /// The transposed map is the down map with inputs and outputs swapped, on a pseudo-random
    /// cloud with negative coordinates, at strides 1 -> 2 -> 4 -> 8.
    #[test]
    fn up_is_the_transpose_of_down() {
        let mut st = 7u64;
        let mut coords: Vec<VoxelCoord> = Vec::new();
        while coords.len() < 300 {
            st = st
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let v = c(
                ((st >> 20) % 41) as i32 - 20,
                ((st >> 30) % 41) as i32 - 20,
                ((st >> 40) % 9) as i32 - 4,
            );
            if !coords.contains(&v) {
                coords.push(v);
            }
        }
        let mut s0 = vec![Slot::EMPTY; slots_for(300)];
        let mut fine = Level::new(&coords, 1, &mut s0).unwrap();
        let mut bufs: Vec<(Vec<Slot>, Vec<VoxelCoord>)> = (0..3)
            .map(|_| {
                (
                    vec![Slot::EMPTY; slots_for(300)],
                    vec![VoxelCoord::default(); 300],
                )
            })
            .collect();
        let mut levels = Vec::new();
        for (i, (s, o)) in bufs.iter_mut().enumerate() {
            let coarse = fine.coarsen(s, o, i as u8 + 1).unwrap();
            let mut dn = vec![0u32; 8 * coarse.len() as usize];
            let mut un = vec![0u32; 8 * fine.len() as usize];
            let d = down(&fine, &coarse, &mut dn).unwrap();
            let u = up(&coarse, &fine, &mut un).unwrap();
            let mut a: Vec<(u32, u32, u32)> = Vec::new();
            for o in 0..d.n_out {
                for (j, &i) in d.row(o).unwrap().iter().enumerate() {
                    if i != NONE {
                        a.push((i, o, j as u32));
                    }
                }
            }
            let mut b: Vec<(u32, u32, u32)> = Vec::new();
            for o in 0..u.n_out {
                let r = u.row(o).unwrap();
                assert_eq!(r.iter().filter(|&&i| i != NONE).count(), 1);
                for (j, &i) in r.iter().enumerate() {
                    if i != NONE {
                        b.push((o, i, j as u32));
                    }
                }
            }
            a.sort_unstable();
            b.sort_unstable();
            assert_eq!(a, b);
            assert_eq!(d.pairs(), u64::from(fine.len()));
            // Stride 2s coordinates are multiples of 2s.
            assert!(
                coarse
                    .coords()
                    .iter()
                    .all(|v| v.x % coarse.stride() == 0 && v.z % coarse.stride() == 0)
            );
            levels.push(coarse.len());
            fine = coarse;
        }
        assert!(levels.windows(2).all(|w| w[0] >= w[1]));
    }

    #[test]
    fn errors_on_overflow_and_duplicates() {
        let coords = [c(0, 0, 0), c(2, 0, 0), c(0, 0, 0)];
        let mut s = vec![Slot::EMPTY; 8];
        assert_eq!(
            Level::new(&coords, 1, &mut s).unwrap_err(),
            Error::ShapeMismatch
        );
        let mut s = vec![Slot::EMPTY; 8];
        assert!(Level::new(&coords[..2], 3, &mut s).is_err());
        let mut s = vec![Slot::EMPTY; 8];
        let l = Level::new(&coords[..2], 1, &mut s).unwrap();
        let mut s1 = vec![Slot::EMPTY; 8];
        let mut o1 = vec![VoxelCoord::default(); 1];
        assert_eq!(
            l.coarsen(&mut s1, &mut o1, 1).unwrap_err(),
            Error::TooManyVoxels { level: 1, max: 1 }
        );
        let mut s = vec![Slot::EMPTY; 8];
        let l4 = Level::new(&coords[..1], 4, &mut s).unwrap();
        let mut nbr = vec![0u32; 8];
        assert_eq!(down(&l, &l4, &mut nbr).unwrap_err(), Error::ShapeMismatch);
        assert_eq!(up(&l4, &l, &mut nbr).unwrap_err(), Error::ShapeMismatch);
    }
}
