//! The register-blocked int8 convolution driver, the same for every instruction set: the
//! microkernel is [`trav_kernels_simd::mac_tile`] on the engine's [`Kernels`].
//!
//! For a tile of [`TILE_ROWS`] consecutive output voxels and a block of up to [`NB_MAX`]
//! weight panels (64 output channels) it walks the offsets `j`, lists the outputs of the
//! tile whose neighbour through `j` exists, and accumulates them [`MR`] at a time with
//! [`trav_kernels_simd::mac_tile`] into an `i32` tile buffer that stays in L1; finished rows
//! go to the epilogue. Only present neighbours are multiplied; the last microtile of an
//! offset is padded with rows aimed at a scratch row.
//!
//! The zero-point correction, `(input_offset - b) * Σ_ci w[j][ci][co]` with `b` the path's
//! [`trav_kernels_simd::Isa::input_bias`] (128 for the `u8` forms of `vpdpbusd`), is added
//! once per present pair (`mac_tile`'s `corr`), from the weight sums stored in the
//! packed blocks. Inputs whose channel count is not a multiple of 4 (the stem: 2 features)
//! are copied, zero-padded to the next multiple of 4, into a small stack buffer per
//! microtile; the packed weights of the padding channels are zero.
//!
//! [`run_planes`] runs the same loop over inputs of several int8 planes (the 16-bit
//! activations of `trav_spec::quant::a16`): one gather per offset, one `mac_tile` per plane
//! into the plane's own accumulators. [`run_parts`] also takes weights of several int8 parts
//! (the 16-bit weights of `trav_spec::quant::w16`: each panel's parts are adjacent packed
//! panels, run in the same panel block) and hands the epilogue every part of a panel at once.
//!
//! Must not: allocate, panic, or run on shapes it does not cover: [`run`] returns `false`
//! (and does nothing) for `C_in > MAX_CIN`, an unaligned `C_in` above [`MAX_PADDED_CIN`] or
//! `C_out == 1`, and the caller falls back to the output-stationary loop of `conv`. Stack: about 18 KB (the
//! tile buffer and `mac_tile`'s row buffer).

use trav_kernels_simd::requant::{Requant16, requant_clamp16};
use trav_kernels_simd::{Kernels, MAX_CIN, MR, NB_MAX, NR, Tile, mac_tile};

use super::{ConvDims, ConvParams, PerChannelQuant};
use trav_spec::layout::{block_sums, packed_block_len};

/// Output voxels per tile.
pub const TILE_ROWS: usize = 64;

/// Largest channel count that is not a multiple of 4 the driver pads (per microtile copy).
pub const MAX_PADDED_CIN: usize = 64;

/// Runs the convolution `d` over `input` with the packed weights, `index(o, j)` giving the
/// input row of output `o` through offset `j` (`None`: absent), `epi(o, cb, acc)` storing
/// one panel of finished accumulators. Returns `false`, having done nothing, when the shape
/// is not covered or `packed` is too short (checked before any work; the later `false`
/// returns guard bounds those checks already imply). Out of line (its tile buffers are
/// about 18 KB), so that the stem's driver, which its caller tries first, never has them on
/// the stack below its own 16 KB.
#[inline(never)]
pub fn run<I, E>(
    kern: Kernels,
    d: &ConvDims,
    packed: &[i8],
    off: i32,
    input: &[i8],
    index: I,
    mut epi: E,
) -> bool
where
    I: Fn(usize, usize) -> Option<usize>,
    E: FnMut(usize, usize, &[i32; NR]),
{
    run_planes::<1, _, _>(kern, d, packed, [off], input, index, |o, cb, acc| {
        epi(o, cb, &acc[0]);
    })
}

/// [`run`] over inputs of `P` int8 planes: input row `i` holds `P * c_in` bytes, plane `p`
/// at `p * c_in`, and its values are offset by `offs[p]`. Every plane is multiplied by the
/// same weights into its own `i32` accumulators (the gather of present neighbours is done
/// once for all planes), and `epi(o, cb, acc)` receives one panel per plane: the 16-bit
/// activations of `trav_spec::quant::a16` are `P = 2` (high and low bytes). Tiles hold
/// `TILE_ROWS / P` outputs, so the stack stays the same.
pub fn run_planes<const P: usize, I, E>(
    kern: Kernels,
    d: &ConvDims,
    packed: &[i8],
    offs: [i32; P],
    input: &[i8],
    index: I,
    mut epi: E,
) -> bool
where
    I: Fn(usize, usize) -> Option<usize>,
    E: FnMut(usize, usize, &[[i32; NR]; P]),
{
    run_parts::<P, 1, _, _>(kern, d, packed, offs, input, index, |o, cb, a| {
        epi(o, cb, &a[0]);
    })
}

/// [`run_planes`] with weights of `W` int8 parts: `packed` holds `W` consecutive packed
/// panels per panel of `NR` output channels (`trav_spec::layout::pack_conv_weights_w16` for
/// `W = 2`), and `epi(o, cb, acc)` receives, for output panel `cb`, `acc[w][p]`: part `w`'s
/// sums over input plane `p`. The parts of a panel always run in the same panel block, so
/// the tile and the stack stay the same; `C_out = 1` is covered when `W >= 2`.
#[inline(never)]
pub fn run_parts<const P: usize, const W: usize, I, E>(
    kern: Kernels,
    d: &ConvDims,
    packed: &[i8],
    offs: [i32; P],
    input: &[i8],
    index: I,
    mut epi: E,
) -> bool
where
    I: Fn(usize, usize) -> Option<usize>,
    E: FnMut(usize, usize, &[[[i32; NR]; P]; W]),
{
    let (k, c_in) = (d.k, d.c_in);
    let c_pad = c_in.next_multiple_of(4);
    let padded = c_pad != c_in;
    if P == 0
        || W == 0
        || W > NB_MAX
        || c_in == 0
        || c_pad > MAX_CIN
        || (padded && c_in > MAX_PADDED_CIN)
        || k == 0
        || d.c_out.saturating_mul(W) < 2
    {
        return false;
    }
    let Some(row_len) = c_in.checked_mul(P) else {
        return false;
    };
    let blen = packed_block_len(c_in);
    let Some(per_cb) = k.checked_mul(blen) else {
        return false;
    };
    // Packed panels: W per output panel.
    let n_cb = d.c_out.div_ceil(NR).saturating_mul(W);
    if n_cb.checked_mul(per_cb).is_none_or(|n| n > packed.len()) {
        return false;
    }
    let tile_rows = TILE_ROWS / P;
    let scale = offs.map(|off| off.wrapping_sub(kern.isa().input_bias()));
    let zero_row = [0i8; MAX_CIN];
    let mut acc = [0i32; (TILE_ROWS + 2) * NB_MAX * NR];
    let mut corr = [[0i32; NB_MAX * NR]; P];
    let mut pad = [[0i8; MAX_PADDED_CIN]; MR];
    let row_of = |i: usize, p: usize| {
        let s = i.saturating_mul(row_len).saturating_add(p * c_in);
        input.get(s..s.saturating_add(c_in))
    };
    // One `mac_tile` of plane `p` over the first `m` found rows (unaligned inputs copied
    // into `pad`), into the plane's part of `acc` (`base`); the other rows are the zero row
    // (their targets are the scratch row).
    let mut flush = |acc: &mut [i32],
                     p: usize,
                     base: usize,
                     found: &[usize; MR],
                     at: &[usize; MR],
                     m: usize,
                     weights: &[i8],
                     nb: usize,
                     corr: &[i32]| {
        let mut rows: [&[i8]; MR] = [&zero_row; MR];
        if padded {
            for ((dr, pr), &i) in rows.iter_mut().zip(pad.iter_mut()).zip(found).take(m) {
                // Element-wise (not copy_from_slice, whose length-mismatch panic the C ABI's
                // link check finds reachable): both sides are c_in long.
                if let (Some(src), Some(dst)) = (row_of(i, p), pr.get_mut(..c_in)) {
                    for (d, &v) in dst.iter_mut().zip(src) {
                        *d = v;
                    }
                }
                *dr = pr;
            }
        } else {
            for (dr, &i) in rows.iter_mut().zip(found).take(m) {
                *dr = row_of(i, p).unwrap_or(&zero_row);
            }
        }
        let t = Tile {
            rows,
            c_in: c_pad,
            weights,
            panel_stride: per_cb,
            nb,
            corr: corr.get(..nb * NR).unwrap_or(&[]),
        };
        let at = at.map(|a| a + base);
        mac_tile(kern, acc, &at, &t)
    };
    let mut o0 = 0;
    while o0 < d.n_out {
        let o1 = d.n_out.min(o0 + tile_rows);
        let rows_here = o1 - o0;
        // Panel blocks of equal size where possible (96 channels: 3 + 3 panels rather than
        // 4 + 2, whose second block keeps only 12 accumulators busy).
        // (checked: no reachable divide-by-zero panic for the C ABI's link check)
        // Counted in output panels (W packed panels each), so a panel's parts stay together.
        let (n_g, g_max) = (n_cb / W, (NB_MAX / W).max(1));
        let blocks = n_g.div_ceil(g_max).max(1);
        let per_block = n_g
            .checked_add(blocks - 1)
            .and_then(|x| x.checked_div(blocks))
            .unwrap_or(g_max)
            .clamp(1, g_max)
            * W;
        let mut pb = 0;
        while pb < n_cb {
            let nb = (n_cb - pb).min(per_block);
            let width = nb * NR;
            // Plane p's accumulators: rows_here rows and a scratch row from p * region.
            let region = (rows_here + 1) * width;
            let Some(wblock) = packed.get(pb * per_cb..) else {
                return false;
            };
            if let Some(used) = acc.get_mut(..P * region) {
                used.fill(0);
            }
            let scratch = rows_here * width;
            for j in 0..k {
                // The weight sums of this offset, read once for every plane.
                for p in 0..nb {
                    let sums = wblock
                        .get(p * per_cb + j * blen..p * per_cb + (j + 1) * blen)
                        .map_or([0; NR], block_sums);
                    for (cp, &sc) in corr.iter_mut().zip(&scale) {
                        if let Some(dst) = cp.get_mut(p * NR..(p + 1) * NR) {
                            for (c, s) in dst.iter_mut().zip(sums) {
                                *c = sc.wrapping_mul(s);
                            }
                        }
                    }
                }
                let Some(weights) = wblock.get(j * blen..) else {
                    return false;
                };
                // Branch-free gather: every output writes its candidate into slot m and m
                // advances only when the neighbour exists (presence is data-dependent, so
                // a branch per entry mispredicts about half the time).
                let mut found = [0usize; MR];
                let mut at = [scratch; MR];
                let mut m = 0;
                for o in o0..o1 {
                    let hit = index(o, j);
                    if let (Some(f), Some(a)) = (found.get_mut(m), at.get_mut(m)) {
                        *f = hit.unwrap_or(0);
                        *a = (o - o0) * width;
                    }
                    m += usize::from(hit.is_some());
                    if m == MR {
                        for (p, cp) in corr.iter().enumerate() {
                            if !flush(&mut acc, p, p * region, &found, &at, m, weights, nb, cp) {
                                return false;
                            }
                        }
                        m = 0;
                    }
                }
                if m > 0 {
                    for a in at.iter_mut().skip(m) {
                        *a = scratch;
                    }
                    for (p, cp) in corr.iter().enumerate() {
                        if !flush(&mut acc, p, p * region, &found, &at, m, weights, nb, cp) {
                            return false;
                        }
                    }
                }
            }
            for (r, o) in (o0..o1).enumerate() {
                for g in 0..nb / W {
                    let mut a = [[[0i32; NR]; P]; W];
                    for (w, part) in a.iter_mut().enumerate() {
                        for (plane, dst) in part.iter_mut().enumerate() {
                            let s = plane * region + r * width + (g * W + w) * NR;
                            if let Some(src) = acc.get(s..s + NR) {
                                for (d, &v) in dst.iter_mut().zip(src) {
                                    *d = v;
                                }
                            }
                        }
                    }
                    epi(o, pb / W + g, &a);
                }
            }
            pb += nb;
        }
        o0 = o1;
    }
    true
}

/// Most output channels the vector epilogue holds per-panel parameters for.
pub const MAX_EPILOGUE_COUT: usize = 512;

const EPI_PANELS: usize = MAX_EPILOGUE_COUT / NR;

/// The requantising `i8` epilogue with its per-channel parameters regrouped per panel
/// (`Requant16` and a zero-padded bias per 16 channels), for
/// [`trav_kernels_simd::requant::requant_clamp16`].
pub struct S8Epilogue {
    kern: Kernels,
    quant: [Requant16; EPI_PANELS],
    bias: [[i32; NR]; EPI_PANELS],
    c_out: usize,
    offset: i32,
    lo: i8,
    hi: i8,
}

impl S8Epilogue {
    /// The parameters of a validated convolution, or `None` above
    /// [`MAX_EPILOGUE_COUT`] channels or for short `bias` / `q` (then the scalar epilogue
    /// runs).
    pub fn new(
        kern: Kernels,
        p: &ConvParams,
        q: &PerChannelQuant<'_>,
        bias: &[i32],
        c_out: usize,
    ) -> Option<Self> {
        if c_out > MAX_EPILOGUE_COUT || bias.len() < c_out || q.requant.len() < c_out {
            return None;
        }
        let mut e = Self {
            kern,
            quant: [Requant16::default(); EPI_PANELS],
            bias: [[0; NR]; EPI_PANELS],
            c_out,
            offset: p.output_offset,
            lo: p.act_min,
            hi: p.act_max,
        };
        for (co, (&b, r)) in bias.iter().zip(q.requant).take(c_out).enumerate() {
            let (pi, lane) = (co / NR, co % NR);
            if let (Some(qp), Some(bp)) = (e.quant.get_mut(pi), e.bias.get_mut(pi))
                && let (Some(m), Some(s), Some(bl)) = (
                    qp.multiplier.get_mut(lane),
                    qp.shift.get_mut(lane),
                    bp.get_mut(lane),
                )
            {
                *m = r.multiplier;
                *s = r.shift;
                *bl = b;
            }
        }
        Some(e)
    }

    /// Stores panel `cb` of output row `o` (the channels that exist).
    #[inline(always)]
    pub fn store(&self, output: &mut [i8], o: usize, cb: usize, acc: &[i32; NR]) {
        let (Some(q), Some(b)) = (self.quant.get(cb), self.bias.get(cb)) else {
            return;
        };
        let v = requant_clamp16(self.kern, acc, b, q, self.offset, self.lo, self.hi);
        let co0 = cb * NR;
        let co1 = self.c_out.min(co0 + NR);
        let base = o * self.c_out;
        if let (Some(dst), Some(src)) = (
            output.get_mut(base + co0..base + co1),
            v.get(..co1.saturating_sub(co0)),
        ) {
            for (d, &x) in dst.iter_mut().zip(src) {
                *d = x;
            }
        }
    }
}
