//! The integer MinkUNet forward pass: MinkowskiEngine's `examples/minkunet.py` topology
//! (stem k5, four encoder stages of k2 s2 down-sampling and BasicBlocks, four decoder
//! stages of transposed k2 s2, concatenation decoder-first and BasicBlocks, `final` k1)
//! walked over a [`QuantizedModel`], every layer a `crate::kernels` call.
//!
//! From the int8 input features to the u8 probabilities everything is integer. The
//! activations after the stem are int8, or 16 bits (`config.activation_bytes == 2`: two int8
//! planes per tensor, `trav_spec::quant::a16`, run by `crate::kernels::wide`); the buffers
//! are the same, twice as long. Geometry
//! (levels and kernel maps) and activations live in buffers carved from a
//! [`crate::workspace::Workspace`]; nothing is allocated, nothing panics, every short buffer
//! or over-full level is an [`Error`]. Must not: use float after the input quantisation,
//! read weights other than through the model, or depend on anything but its inputs (same
//! input, same output bits).

use crate::Error;
use crate::exec::{Executor, MAX_TASKS, task_count};
use crate::kernels::conv::{WeightCheck, conv1x1_s8_checked, sparse_conv_s8_checked};
use crate::kernels::wide::{conv1x1_a16_checked, sparse_conv_a16_checked};
use crate::kernels::{
    ADD_TABLE_LEN, ConvDims, InputPlanes, Kernels, PerChannelQuant, WeightParts, add_a16, add_s8,
    add_s8_table, add_table_s8, concat_a16, concat_channels_s8, conv1x1_a16_logits, conv1x1_s8_s32,
    sigmoid_lut_u8,
};
use crate::model::quantized::{QConv, QuantizedModel};
use crate::model::{ConvKind, ConvLayer, LayerId};
use crate::quant::requant_clamp;
use crate::sparse::{self, KernelMap, LEVELS, Level, SparseGeometry};
use crate::voxel::map::slots_for;
use crate::voxel::{Slot, VoxelCoord};
use crate::workspace::{NetworkCapacity, SCRATCH, scratch_len, shared_words, skip_channels};
use trav_spec::sigmoid::Decision;

/// The buffers of one forward pass (split off a workspace by the engine).
pub(crate) struct Parts<'x> {
    pub cap: NetworkCapacity,
    pub slots: &'x mut [Slot],
    /// Level-0 coordinates in the first `n0` entries, then room for levels 1..5.
    pub coords: &'x mut [VoxelCoord],
    /// Kernel-map tables, then the region the stem's map shares with the activation
    /// scratch (`crate::workspace::shared_words`).
    pub maps: &'x mut [u32],
    pub act: &'x mut [i8],
    pub wide: &'x mut [i32],
    /// Level-0 voxel features, `n0` entries.
    pub feats: &'x [[f32; 2]],
    pub probs: &'x mut [u8],
}

fn take<'x, T>(buf: &mut &'x mut [T], n: usize, what: &'static str) -> Result<&'x mut [T], Error> {
    let b = core::mem::take(buf);
    match b.split_at_mut_checked(n) {
        Some((head, tail)) => {
            *buf = tail;
            Ok(head)
        }
        None => Err(Error::BufferTooSmall {
            what,
            needed: u32::try_from(n).unwrap_or(u32::MAX),
        }),
    }
}

fn mul(a: usize, b: usize) -> Result<usize, Error> {
    a.checked_mul(b).ok_or(Error::ShapeMismatch)
}

/// Walks the model's convolutions in lockstep with the configuration's layer list.
struct Cursor<'m, 'a> {
    layers: crate::model::config::ConvLayers,
    convs: core::slice::Iter<'m, QConv<'a>>,
}

impl<'m, 'a> Cursor<'m, 'a> {
    fn next(&mut self, want: LayerId) -> Result<(ConvLayer, &'m QConv<'a>), Error> {
        match (self.layers.next(), self.convs.next()) {
            (Some(l), Some(q)) if l.id == want => Ok((l, q)),
            _ => Err(Error::Internal {
                what: "quantized model: layer order differs from the topology",
            }),
        }
    }
}

/// Output rows below which an add or a concatenation is not split across workers.
const MIN_ROWS_PER_TASK: usize = 256;

/// Residual additions of at least this many elements go through a table of all 65,536
/// results (`kernels::add_table_s8`, as costly as that many direct additions): twice the
/// table's size, where the lookups (several times cheaper than three requantisations per
/// element) repay it at least 1.5x. The bits are the same either way.
const ADD_TABLE_MIN_ELEMENTS: usize = 2 * ADD_TABLE_LEN;

/// Nominal multiply-accumulates (rows x kernel volume x channels in x out) below which a
/// convolution task is not worth handing to another worker: the deep 256-channel layers,
/// with a few hundred rows, carry most of the work at coarse voxel sizes and must split too.
const MIN_MACS_PER_TASK: usize = 4 << 20;

/// Fewest rows of a convolution task.
fn conv_min_rows(q: &QConv<'_>) -> usize {
    let per_row = (q.k as usize)
        .saturating_mul(usize::from(q.c_in))
        .saturating_mul(usize::from(q.c_out))
        .max(1);
    (MIN_MACS_PER_TASK / per_row).clamp(16, MIN_ROWS_PER_TASK)
}

/// The activation format of one convolution: int8 in and out, or 16-bit out with an int8
/// (the stem's features) or 16-bit input, and int8 or 16-bit weights.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Act {
    S8,
    A16(InputPlanes, WeightParts),
}

impl Act {
    /// The format of every layer after the stem of `model`.
    fn of(model: &QuantizedModel<'_>) -> Self {
        if model.config.activation_bytes == 2 {
            Self::A16(
                InputPlanes::Two,
                WeightParts::of_bytes(model.config.weight_bytes),
            )
        } else {
            Self::S8
        }
    }

    /// Bytes per output value.
    fn out_bytes(self) -> usize {
        match self {
            Self::S8 => 1,
            Self::A16(..) => 2,
        }
    }

    /// Bytes per input value.
    fn in_bytes(self) -> usize {
        match self {
            Self::S8 => 1,
            Self::A16(p, _) => p.bytes(),
        }
    }
}

/// Output rows `o0..o0 + n` of a convolution (`n = output.len() / (c_out * bytes)`): the
/// sparse map's rows `o0..` against the whole input, or, for a 1x1 (no map), input rows
/// `o0..` as well.
#[allow(clippy::too_many_arguments)]
fn conv_rows(
    kern: Kernels,
    act: Act,
    q: &QConv<'_>,
    map: Option<&KernelMap<'_>>,
    n_in: usize,
    o0: usize,
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    let packed: &[i8] = bytemuck::cast_slice(q.packed);
    let (k, c_in, c_out) = (q.k as usize, usize::from(q.c_in), usize::from(q.c_out));
    let n = output
        .len()
        .checked_div(mul(c_out, act.out_bytes())?)
        .ok_or(Error::ShapeMismatch)?;
    let pq = PerChannelQuant { requant: q.requant };
    match map {
        Some(m) => {
            let nbr = m
                .nbr
                .get(mul(o0, k)?..mul(o0 + n, k)?)
                .ok_or(Error::ShapeMismatch)?;
            let d = ConvDims {
                n_in,
                n_out: n,
                k,
                c_in,
                c_out,
            };
            // `kern` comes from Engine::with_kernels, chosen for the whole model's weights.
            let w = (packed, WeightCheck::Resolved);
            match act {
                Act::S8 => {
                    sparse_conv_s8_checked(kern, &q.params, &pq, &d, w, q.bias, nbr, input, output)
                }
                Act::A16(planes, parts) => sparse_conv_a16_checked(
                    kern, &q.params, &pq, &d, planes, parts, w, q.bias, nbr, input, output,
                ),
            }
        }
        None => {
            let row = mul(c_in, act.in_bytes())?;
            let rows = input
                .get(mul(o0, row)?..mul(o0 + n, row)?)
                .ok_or(Error::ShapeMismatch)?;
            let d = ConvDims {
                n_in: n,
                n_out: n,
                k,
                c_in,
                c_out,
            };
            let w = (packed, WeightCheck::Resolved);
            match act {
                Act::S8 => conv1x1_s8_checked(kern, &q.params, &pq, &d, w, q.bias, rows, output),
                Act::A16(_, parts) => {
                    conv1x1_a16_checked(kern, &q.params, &pq, &d, parts, w, q.bias, rows, output)
                }
            }
        }
    }
}

/// One convolution over `n_out` output rows, split into chunks of rows for `exec` (each
/// row's bits do not depend on the split).
#[allow(clippy::too_many_arguments)]
fn conv(
    exec: &dyn Executor,
    kern: Kernels,
    act: Act,
    q: &QConv<'_>,
    map: Option<&KernelMap<'_>>,
    n_in: usize,
    n_out: usize,
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    let c_out = mul(usize::from(q.c_out), act.out_bytes())?;
    let output = output
        .get_mut(..mul(n_out, c_out)?)
        .ok_or(Error::BufferTooSmall {
            what: "conv output",
            needed: u32::try_from(n_out.saturating_mul(c_out)).unwrap_or(u32::MAX),
        })?;
    if map.is_none() && n_in != n_out {
        return Err(Error::ShapeMismatch);
    }
    par_rows(exec, output, n_out, c_out, conv_min_rows(q), |o0, out| {
        conv_rows(kern, act, q, map, n_in, o0, input, out)
    })
}

/// Splits the `n` rows of `width` elements in `output` into [`task_count`] chunks
/// of at least `min_rows` rows and runs `f(first_row, chunk)` for each through
/// `exec` (serially when one chunk). Every row is written by `f` from its index alone, so the
/// result does not depend on the split.
fn par_rows<F>(
    exec: &dyn Executor,
    output: &mut [i8],
    n: usize,
    width: usize,
    min_rows: usize,
    f: F,
) -> Result<(), Error>
where
    F: Fn(usize, &mut [i8]) -> Result<(), Error> + Sync,
{
    let output = output
        .get_mut(..mul(n, width)?)
        .ok_or(Error::ShapeMismatch)?;
    let w = task_count(exec, n, min_rows);
    if w == 1 || width == 0 {
        return f(0, output);
    }
    par_rows_split(exec, output, n, width, w, &f)
}

/// The split of [`par_rows`] into `w > 1` chunks. Out of line, so that a serial run (the
/// firmware's) never has the `MAX_TASKS`-long task arrays of this frame on its stack.
#[inline(never)]
fn par_rows_split<F>(
    exec: &dyn Executor,
    output: &mut [i8],
    n: usize,
    width: usize,
    w: usize,
    f: &F,
) -> Result<(), Error>
where
    F: Fn(usize, &mut [i8]) -> Result<(), Error> + Sync,
{
    // `ceil(a / b)` without a reachable divide-by-zero panic (the C ABI's link check).
    let div_ceil = |a: usize, b: usize| a.checked_add(b.wrapping_sub(1))?.checked_div(b);
    let (Some(rows), Some(chunks)) = (div_ceil(n, w), div_ceil(n, w).and_then(|r| div_ceil(n, r)))
    else {
        return Err(Error::ShapeMismatch);
    };
    // Non-zero by construction; tested here so `chunks_mut` has no reachable panic.
    let Some(chunk_len) = rows.checked_mul(width).filter(|&l| l != 0) else {
        return Err(Error::ShapeMismatch);
    };
    const NOT_RUN: Result<(), Error> = Err(Error::Internal {
        what: "executor: a task was not run",
    });
    let mut results = [NOT_RUN; MAX_TASKS];
    {
        let mut outs = output.chunks_mut(chunk_len);
        let mut res = results.iter_mut();
        let mut tasks: [_; MAX_TASKS] = core::array::from_fn(|i| {
            let mut out = outs.next();
            let mut r = res.next();
            // FnMut through `take`: a second call (a misbehaving executor) does nothing.
            move || {
                if let (Some(out), Some(r)) = (out.take(), r.take()) {
                    *r = f(i * rows, out);
                }
            }
        });
        let mut refs = tasks.each_mut().map(|t| t as &mut (dyn FnMut() + Send));
        exec.run(refs.get_mut(..chunks).ok_or(Error::ShapeMismatch)?);
    }
    results.into_iter().take(chunks).try_for_each(|r| r)
}

/// Shared source `a` and destination `d` among the scratch buffers (`a != d`).
fn pair<'b>(
    s: &'b mut [&mut [i8]; 4],
    a: usize,
    d: usize,
) -> Result<(&'b [i8], &'b mut [i8]), Error> {
    let (mut src, mut dst) = (None, None);
    for (i, b) in s.iter_mut().enumerate() {
        if i == a {
            src = Some(&**b);
        } else if i == d {
            dst = Some(&mut **b);
        }
    }
    match (src, dst) {
        (Some(x), Some(y)) => Ok((x, y)),
        _ => Err(Error::ShapeMismatch),
    }
}

/// Two sources, a destination and a fourth buffer (free, for a table) among the scratch
/// buffers (all distinct).
#[allow(clippy::type_complexity)]
fn quad<'b>(
    s: &'b mut [&mut [i8]; 4],
    a: usize,
    b: usize,
    d: usize,
    t: usize,
) -> Result<(&'b [i8], &'b [i8], &'b mut [i8], &'b mut [i8]), Error> {
    let (mut x, mut y, mut z, mut w) = (None, None, None, None);
    for (i, buf) in s.iter_mut().enumerate() {
        if i == a {
            x = Some(&**buf);
        } else if i == b {
            y = Some(&**buf);
        } else if i == d {
            z = Some(&mut **buf);
        } else if i == t {
            w = Some(&mut **buf);
        }
    }
    match (x, y, z, w) {
        (Some(x), Some(y), Some(z), Some(w)) => Ok((x, y, z, w)),
        _ => Err(Error::ShapeMismatch),
    }
}

/// Map `l` of a table of optional maps.
fn get<'t>(t: &[Option<KernelMap<'t>>], l: usize) -> Result<KernelMap<'t>, Error> {
    t.get(l).copied().flatten().ok_or(Error::ShapeMismatch)
}

/// The first scratch index not in `used`.
fn free(used: &[usize]) -> usize {
    (0..4).find(|i| !used.contains(i)).unwrap_or(3)
}

fn part(s: &[i8], n: usize) -> Result<&[i8], Error> {
    s.get(..n).ok_or(Error::ShapeMismatch)
}

fn part_mut(s: &mut [i8], n: usize) -> Result<&mut [i8], Error> {
    s.get_mut(..n).ok_or(Error::BufferTooSmall {
        what: "activation scratch",
        needed: u32::try_from(n).unwrap_or(u32::MAX),
    })
}

struct Stage<'g, 'm, 'a> {
    exec: &'g dyn Executor,
    kern: Kernels,
    /// The format of every layer after the stem.
    act: Act,
    model: &'g QuantizedModel<'a>,
    cur: Cursor<'m, 'a>,
    add: usize,
}

impl Stage<'_, '_, '_> {
    /// Runs the blocks of `stage` on scratch `x` (`n` voxels, kernel map `k3`); returns the
    /// scratch index holding the stage output.
    fn blocks(
        &mut self,
        stage: u8,
        n: usize,
        k3: &KernelMap<'_>,
        s: &mut [&mut [i8]; 4],
        mut x: usize,
    ) -> Result<usize, Error> {
        let nb = self
            .model
            .config
            .layers
            .get(usize::from(stage.saturating_sub(1)))
            .copied()
            .unwrap_or(0);
        for block in 0..nb {
            let (l1, q1) = self.cur.next(LayerId::BlockConv {
                stage,
                block,
                conv: 1,
            })?;
            let a = free(&[x]);
            let b = free(&[x, a]);
            let c = free(&[x, a, b]);
            // Row widths in bytes.
            let ab = self.act.out_bytes();
            let c_in = mul(usize::from(l1.c_in), ab)?;
            let c_mid = mul(usize::from(l1.c_out), ab)?;
            {
                let (src, dst) = pair(s, x, a)?;
                conv(
                    self.exec,
                    self.kern,
                    self.act,
                    q1,
                    Some(k3),
                    n,
                    n,
                    part(src, mul(n, c_in)?)?,
                    part_mut(dst, mul(n, c_mid)?)?,
                )?;
            }
            let (_, q2) = self.cur.next(LayerId::BlockConv {
                stage,
                block,
                conv: 2,
            })?;
            {
                let (src, dst) = pair(s, a, b)?;
                conv(
                    self.exec,
                    self.kern,
                    self.act,
                    q2,
                    Some(k3),
                    n,
                    n,
                    part(src, mul(n, c_mid)?)?,
                    part_mut(dst, mul(n, c_mid)?)?,
                )?;
            }
            let res = if block == 0 && l1.c_in != l1.c_out {
                let (_, qd) = self.cur.next(LayerId::BlockDownsample { stage, block })?;
                let (src, dst) = pair(s, x, c)?;
                conv(
                    self.exec,
                    self.kern,
                    self.act,
                    qd,
                    None,
                    n,
                    n,
                    part(src, mul(n, c_in)?)?,
                    part_mut(dst, mul(n, c_mid)?)?,
                )?;
                c
            } else {
                x
            };
            let p = self.model.adds.get(self.add).ok_or(Error::ShapeMismatch)?;
            self.add += 1;
            let m = mul(n, c_mid)?;
            // The fourth scratch buffer is dead here (the block's input or its unused
            // shortcut buffer): it holds the addition's table when the tensor is large.
            let (ya, yb, out, spare) = quad(s, b, res, a, free(&[a, b, res]))?;
            let (ya, yb) = (part(ya, m)?, part(yb, m)?);
            let table = match spare.get_mut(..ADD_TABLE_LEN) {
                Some(t) if m >= ADD_TABLE_MIN_ELEMENTS && self.act == Act::S8 => {
                    par_rows(self.exec, t, 256, 256, 16, |r0, rows| {
                        add_table_s8(self.kern, p, r0, rows)
                    })?;
                    Some(&*t)
                }
                _ => None,
            };
            par_rows(
                self.exec,
                part_mut(out, m)?,
                n,
                c_mid,
                MIN_ROWS_PER_TASK,
                |r0, out| {
                    let span = mul(r0, c_mid)?..mul(r0, c_mid)? + out.len();
                    let (Some(a), Some(b)) = (ya.get(span.clone()), yb.get(span)) else {
                        return Err(Error::ShapeMismatch);
                    };
                    match (self.act, table) {
                        (Act::A16(..), _) => add_a16(p, usize::from(l1.c_out), a, b, out),
                        (Act::S8, Some(t)) => add_s8_table(t, a, b, out),
                        (Act::S8, None) => add_s8(self.kern, p, a, b, out),
                    }
                },
            )?;
            x = a;
        }
        Ok(x)
    }
}

/// The kernel maps other than the stem's: 3x3x3 at every level, 2x2x2 down and up between
/// consecutive levels.
type OtherMaps<'t> = (
    [Option<KernelMap<'t>>; LEVELS],
    [Option<KernelMap<'t>>; 4],
    [Option<KernelMap<'t>>; 4],
);

fn get_level<'l, 'a>(
    lv: &'l [Option<Level<'a>>; LEVELS],
    l: usize,
) -> Result<&'l Level<'a>, Error> {
    lv.get(l)
        .and_then(Option::as_ref)
        .ok_or(Error::ShapeMismatch)
}

/// Builds [`OtherMaps`] into `maps`, in the order the workspace sizes them.
fn other_maps<'t>(
    lv: &[Option<Level<'_>>; LEVELS],
    mut maps: &'t mut [u32],
) -> Result<OtherMaps<'t>, Error> {
    let n = |l: usize| get_level(lv, l).map(|x| x.len() as usize);
    let mut k3: [Option<KernelMap<'_>>; LEVELS] = [None; LEVELS];
    let mut dn: [Option<KernelMap<'_>>; 4] = [None; 4];
    let mut up: [Option<KernelMap<'_>>; 4] = [None; 4];
    for l in 0..LEVELS {
        let m = sparse::submanifold(
            get_level(lv, l)?,
            3,
            take(&mut maps, mul(n(l)?, 27)?, "workspace index")?,
        )?;
        if let Some(e) = k3.get_mut(l) {
            *e = Some(m);
        }
        if l + 1 < LEVELS {
            let d = sparse::down(
                get_level(lv, l)?,
                get_level(lv, l + 1)?,
                take(&mut maps, mul(n(l + 1)?, 8)?, "workspace index")?,
            )?;
            let u = sparse::up(
                get_level(lv, l + 1)?,
                get_level(lv, l)?,
                take(&mut maps, mul(n(l)?, 8)?, "workspace index")?,
            )?;
            if let (Some(a), Some(b)) = (dn.get_mut(l), up.get_mut(l)) {
                *a = Some(d);
                *b = Some(u);
            }
        }
    }
    Ok((k3, dn, up))
}

/// The five levels of a pass in the workspace's slots and coordinates: level 0 over the
/// first `n0` coordinates (written by the voxelisation), each coarser one by
/// [`Level::coarsen`].
fn levels<'x>(
    cap: NetworkCapacity,
    mut slots: &'x mut [Slot],
    mut coords: &'x mut [VoxelCoord],
    n0: usize,
) -> Result<[Option<Level<'x>>; LEVELS], Error> {
    let capv = |l: usize| cap.max_voxels.get(l).copied().unwrap_or(0) as usize;
    if n0 > capv(0) {
        return Err(Error::TooManyVoxels {
            level: 0,
            max: capv(0) as u32,
        });
    }
    if n0 == 0 {
        return Err(Error::NothingInCrop);
    }
    let s0 = take(&mut slots, slots_for(capv(0) as u32), "workspace slots")?;
    let c0 = take(&mut coords, capv(0), "workspace coords")?;
    let c0: &[VoxelCoord] = c0;
    let l0 = Level::new(c0.get(..n0).ok_or(Error::ShapeMismatch)?, 1, s0)?;
    let mut lv: [Option<Level<'_>>; LEVELS] = [Some(l0), None, None, None, None];
    for l in 1..LEVELS {
        let s = take(&mut slots, slots_for(capv(l) as u32), "workspace slots")?;
        let c = take(&mut coords, capv(l), "workspace coords")?;
        let fine = lv
            .get(l - 1)
            .and_then(Option::as_ref)
            .ok_or(Error::ShapeMismatch)?;
        let coarse = fine.coarsen(s, c, l as u8)?;
        if let Some(e) = lv.get_mut(l) {
            *e = Some(coarse);
        }
    }
    Ok(lv)
}

/// Every kernel map of a pass: the stem's 5x5x5 map in `shared` and all the others in
/// `rest`, built as two tasks of `exec` (each writes only its own buffer, so the split does
/// not change them).
fn kernel_maps<'s, 'r>(
    lv: &[Option<Level<'_>>; LEVELS],
    shared: &'s mut [u32],
    rest: &'r mut [u32],
    exec: &dyn Executor,
) -> Result<(KernelMap<'s>, OtherMaps<'r>), Error> {
    const NOT_BUILT: Error = Error::Internal {
        what: "executor: a task was not run",
    };
    let mut k5_res: Result<KernelMap<'_>, Error> = Err(NOT_BUILT);
    let mut rest_res: Result<OtherMaps<'_>, Error> = Err(NOT_BUILT);
    {
        let (mut k5_buf, mut rest_buf) = (Some(shared), Some(rest));
        let (r5, rr) = (&mut k5_res, &mut rest_res);
        let mut t5 = move || {
            if let Some(b) = k5_buf.take() {
                *r5 = get_level(lv, 0).and_then(|l0| sparse::submanifold(l0, 5, b));
            }
        };
        let mut tr = move || {
            if let Some(b) = rest_buf.take() {
                *rr = other_maps(lv, b);
            }
        };
        exec.run(&mut [&mut t5, &mut tr]);
    }
    Ok((k5_res?, rest_res?))
}

/// The sparse geometry of a pass on `n0` level-0 voxels (what [`forward`] builds before its
/// first convolution), left in the workspace's buffers and returned as a view of them.
pub(crate) fn geometry<'x>(
    model: &QuantizedModel<'_>,
    p: Parts<'x>,
    n0: usize,
    exec: &dyn Executor,
) -> Result<SparseGeometry<'x>, Error> {
    let cap = p.cap;
    let lv = levels(cap, p.slots, p.coords, n0)?;
    let mut maps = p.maps;
    let shared = take(
        &mut maps,
        shared_words(&model.config, &cap),
        "workspace index",
    )?;
    let (stem, (k3, down, up)) = kernel_maps(&lv, shared, maps, exec)?;
    let mut coords: [&[VoxelCoord]; LEVELS] = [&[]; LEVELS];
    for (c, l) in coords.iter_mut().zip(&lv) {
        *c = l.as_ref().ok_or(Error::ShapeMismatch)?.coords();
    }
    Ok(SparseGeometry {
        levels: coords,
        stem,
        k3: filled(k3)?,
        down: filled(down)?,
        up: filled(up)?,
    })
}

/// The maps of a fully built array (every entry is set by [`other_maps`]).
fn filled<'t, const N: usize>(m: [Option<KernelMap<'t>>; N]) -> Result<[KernelMap<'t>; N], Error> {
    if m.iter().any(Option::is_none) {
        return Err(Error::ShapeMismatch);
    }
    let empty = KernelMap {
        k: 0,
        n_out: 0,
        nbr: &[],
    };
    Ok(m.map(|x| x.unwrap_or(empty)))
}

/// Runs the network on the `n0` level-0 voxels whose coordinates are the first `n0` entries
/// of `p.coords` and whose features are `p.feats`; writes the u8 probability of every voxel
/// into `p.probs[..n0]` and returns them, with the voxels of every level.
pub(crate) fn forward<'x>(
    model: &QuantizedModel<'_>,
    p: Parts<'x>,
    n0: usize,
    exec: &dyn Executor,
    kern: Kernels,
) -> Result<(&'x [u8], [u32; LEVELS]), Error> {
    let cfg = &model.config;
    let cap = p.cap;
    let capv = |l: usize| cap.max_voxels.get(l).copied().unwrap_or(0) as usize;
    let lv = levels(cap, p.slots, p.coords, n0)?;
    let mut counts = [0u32; LEVELS];
    for (c, l) in counts.iter_mut().zip(&lv) {
        *c = l.as_ref().ok_or(Error::ShapeMismatch)?.len();
    }
    let level = |l: usize| {
        lv.get(l)
            .and_then(Option::as_ref)
            .ok_or(Error::ShapeMismatch)
    };
    let n = |l: usize| level(l).map(|x| x.len() as usize);
    let mut maps = p.maps;
    let shared = take(&mut maps, shared_words(cfg, &cap), "workspace index")?;
    let (k5, (k3, dn, up)) = kernel_maps(&lv, &mut *shared, maps, exec)?;
    // Activations that live for the whole pass (the scratch comes after the stem).
    let mut act = p.act;
    // Bytes per activation after the stem (1: int8, 2: the 16-bit planes of `a16`).
    let fmt = Act::of(model);
    let ab = fmt.out_bytes();
    let input = take(&mut act, 2 * capv(0), "workspace act")?;
    let mut skips: [&mut [i8]; 4] = [&mut [], &mut [], &mut [], &mut []];
    for (l, sk) in skips.iter_mut().enumerate() {
        *sk = take(
            &mut act,
            mul(capv(l), mul(skip_channels(cfg, l), ab)?)?,
            "workspace act",
        )?;
    }
    let logit8 = take(&mut act, capv(0), "workspace act")?;

    // Input quantisation: the one float -> int step.
    for (q, f) in input.chunks_exact_mut(2).zip(p.feats.iter().take(n0)) {
        for ((d, &x), &inv) in q.iter_mut().zip(f.iter()).zip(model.input_inv_scale.iter()) {
            let v = (libm::roundf(x * inv) as i32).saturating_add(model.input_zero_point);
            *d = v.clamp(-128, 127) as i8;
        }
    }
    let mut st = Stage {
        exec,
        kern,
        act: fmt,
        model,
        cur: Cursor {
            layers: cfg.conv_layers(),
            convs: model.convs.iter(),
        },
        add: 0,
    };
    // Stem: int8 features in (one plane), the network's format out.
    let stem_act = match fmt {
        Act::S8 => Act::S8,
        Act::A16(_, parts) => Act::A16(InputPlanes::One, parts),
    };
    let (ls, qs) = st.cur.next(LayerId::Stem)?;
    {
        let [s0, ..] = &mut skips;
        conv(
            st.exec,
            st.kern,
            stem_act,
            qs,
            Some(&k5),
            n0,
            n0,
            part(input, mul(n0, 2)?)?,
            part_mut(s0, mul(n0, mul(usize::from(ls.c_out), ab)?)?)?,
        )?;
    }
    // The stem's map is dead: its words become the activation scratch.
    let mut scratch_bytes: &mut [i8] =
        bytemuck::try_cast_slice_mut(shared).map_err(|_| Error::ShapeMismatch)?;
    let sl = scratch_len(cfg, &cap);
    let mut scratch: [&mut [i8]; SCRATCH] = [&mut [], &mut [], &mut [], &mut []];
    for sc in scratch.iter_mut() {
        *sc = take(&mut scratch_bytes, sl, "workspace index (scratch)")?;
    }
    // Encoder.
    let mut x = 0usize;
    for s in 1..=4u8 {
        let l = usize::from(s);
        let (ld, qd) = st.cur.next(LayerId::Down(s))?;
        let c = mul(usize::from(ld.c_in), ab)?;
        let (nf, nc) = (n(l - 1)?, n(l)?);
        {
            let src = skips.get(l - 1).ok_or(Error::ShapeMismatch)?;
            let dst = scratch.get_mut(0).ok_or(Error::ShapeMismatch)?;
            conv(
                st.exec,
                st.kern,
                fmt,
                qd,
                Some(&get(&dn, l - 1)?),
                nf,
                nc,
                part(src, mul(nf, c)?)?,
                part_mut(dst, mul(nc, c)?)?,
            )?;
        }
        x = st.blocks(s, nc, &get(&k3, l)?, &mut scratch, 0)?;
        if l < 4 {
            let m = mul(nc, mul(skip_channels(cfg, l), ab)?)?;
            let src = scratch.get(x).ok_or(Error::ShapeMismatch)?;
            let dst = skips.get_mut(l).ok_or(Error::ShapeMismatch)?;
            part_mut(dst, m)?.copy_from_slice(part(src, m)?);
        }
    }
    // Decoder.
    for s in 4..=7u8 {
        let lc = usize::from(8 - s); // coarse level of the up-sampling input (stage s)
        let lf = lc - 1;
        let (lu, qu) = st.cur.next(LayerId::Up(s))?;
        let (nc, nf) = (n(lc)?, n(lf)?);
        let u = free(&[x]);
        {
            let (src, dst) = pair(&mut scratch, x, u)?;
            let cu = mul(usize::from(lu.c_out), ab)?;
            conv(
                st.exec,
                st.kern,
                fmt,
                qu,
                Some(&get(&up, lf)?),
                nc,
                nf,
                part(src, mul(nc, mul(usize::from(lu.c_in), ab)?)?)?,
                part_mut(dst, mul(nf, cu)?)?,
            )?;
        }
        // Channels, and bytes per row, of the two halves.
        let (ca, cb) = (usize::from(lu.c_out), skip_channels(cfg, lf));
        let (wa, wb) = (mul(ca, ab)?, mul(cb, ab)?);
        let cat = free(&[u]);
        {
            let cp = model
                .concats
                .get(usize::from(s - 4))
                .ok_or(Error::ShapeMismatch)?;
            let (a, dst) = pair(&mut scratch, u, cat)?;
            let b = skips.get(lf).ok_or(Error::ShapeMismatch)?;
            let (a, b) = (part(a, mul(nf, wa)?)?, part(b, mul(nf, wb)?)?);
            let width = wa + wb;
            par_rows(
                st.exec,
                part_mut(dst, mul(nf, width)?)?,
                nf,
                width,
                MIN_ROWS_PER_TASK,
                |r0, out| {
                    let rows = out.len() / width.max(1);
                    let (Some(ra), Some(rb)) = (
                        a.get(mul(r0, wa)?..mul(r0 + rows, wa)?),
                        b.get(mul(r0, wb)?..mul(r0 + rows, wb)?),
                    ) else {
                        return Err(Error::ShapeMismatch);
                    };
                    match fmt {
                        Act::S8 => concat_channels_s8(cp, rows, ra, ca, rb, cb, out),
                        Act::A16(..) => concat_a16(cp, rows, ra, ca, rb, cb, out),
                    }
                },
            )?;
        }
        x = st.blocks(s + 1, nf, &get(&k3, lf)?, &mut scratch, cat)?;
    }
    // Head.
    let (lf, qf) = st.cur.next(LayerId::Final)?;
    if !matches!(lf.kind, ConvKind::Submanifold { size: 1 }) || lf.c_out != 1 {
        return Err(Error::Internal {
            what: "final must be k1 with one output",
        });
    }
    let wide = p.wide.get_mut(..n0).ok_or(Error::BufferTooSmall {
        what: "workspace wide",
        needed: n0 as u32,
    })?;
    let rq = *model.logit_requant.first().ok_or(Error::ShapeMismatch)?;
    let decision = Decision::new(&model.sigmoid_lut, model.threshold_u8, model.threshold_acc);
    let logit8 = part_mut(logit8, n0)?;
    {
        let src = scratch.get(x).ok_or(Error::ShapeMismatch)?;
        let d = ConvDims {
            n_in: n0,
            n_out: n0,
            k: 1,
            c_in: usize::from(qf.c_in),
            c_out: 1,
        };
        let packed: &[i8] = bytemuck::cast_slice(qf.packed);
        let src = part(src, mul(n0, mul(usize::from(qf.c_in), ab)?)?)?;
        match fmt {
            Act::S8 => {
                conv1x1_s8_s32(qf.params.input_offset, &d, packed, qf.bias, src, wide)?;
                for (q, &acc) in logit8.iter_mut().zip(wide.iter()) {
                    let code = requant_clamp(acc, rq, model.logit_zero_point, -128, 127);
                    *q = decision.apply(code, i64::from(acc));
                }
            }
            Act::A16(_, parts) => conv1x1_a16_logits(
                qf.params.input_offset,
                &d,
                packed,
                qf.bias,
                rq,
                model.logit_zero_point,
                &decision,
                parts,
                src,
                wide,
                logit8,
            )?,
        }
    }
    let probs: &'x mut [u8] = p.probs;
    let probs = probs.get_mut(..n0).ok_or(Error::BufferTooSmall {
        what: "workspace probs",
        needed: n0 as u32,
    })?;
    sigmoid_lut_u8(&model.sigmoid_lut, logit8, probs)?;
    if st.cur.layers.next().is_some() || st.add != model.adds.len() {
        return Err(Error::Internal {
            what: "quantized model: layers left over",
        });
    }
    Ok((probs, counts))
}
