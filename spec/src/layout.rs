//! The packed weight layout of the int8 convolutions, and the name and version of the
//! model format as a whole.
//!
//! Weights arrive in MinkowskiEngine's layout `[K][C_in][C_out]` (`[C_in][C_out]` for
//! K = 1). Packed, per output-channel panel `cb` (of [`NR`] channels) and offset `j`, one
//! block of [`packed_block_len`] bytes: `ceil(C_in / 4)` groups of `[NR][4]` weights (4
//! consecutive input channels per output channel, zero-padded: the `vpdpbusd` operand
//! layout), then the per-(offset, channel) weight sums `Σ_ci w[j][ci][co]` as [`NR`]
//! little-endian `i32` (the VNNI path computes `Σ (x + 128) * w` with inputs as `u8` and adds
//! `(input_offset - 128) * wsum[j]` for each present neighbour). Blocks are ordered
//! panel-major: block `cb * K + j`.
//!
//! The quantiser writes this layout ([`pack_conv_weights`]), the kernels read it
//! ([`block_sums`], the group loops of `trav-core` and `trav-kernels-simd`). Must not:
//! allocate or panic (every length is checked; lengths saturate).

/// Name of the model format (this layout, the [`crate::quant`] encoding and rounding, the
/// [`crate::sigmoid`] table, the [`crate::config`] layer order), recorded in generated weights.
pub const LAYOUT_NAME: &str = "trav-int8-minkunet-nr16";

/// Version of the model format named by [`LAYOUT_NAME`]. Bump it whenever the meaning of any
/// generated datum changes (packing, requantisation encoding or rounding, the sigmoid table,
/// the order of the convolutions); `trav-core` refuses at compile time to build weights
/// generated for another version.
pub const LAYOUT_VERSION: u32 = 2;

/// Output channels per packed weight panel (one 512-bit register of `i32` accumulators).
pub const NR: usize = 16;

/// Bytes of one packed weight group: 4 input channels x [`NR`] output channels.
pub const GROUP: usize = 4 * NR;

/// Bytes of the weight sums at the end of a block ([`NR`] x `i32`).
pub const WSUM: usize = 4 * NR;

/// Bytes of one (panel, offset) block: `ceil(C_in / 4) * 64 + 64` (saturating).
pub const fn packed_block_len(c_in: usize) -> usize {
    c_in.div_ceil(4).saturating_mul(GROUP).saturating_add(WSUM)
}

/// Length of the packed weight buffer for a `K x C_in x C_out` convolution:
/// `ceil(C_out / NR) * K * packed_block_len(C_in)` (saturating).
pub const fn packed_conv_len(k: usize, c_in: usize, c_out: usize) -> usize {
    c_out
        .div_ceil(NR)
        .saturating_mul(k)
        .saturating_mul(packed_block_len(c_in))
}

/// Length of the packed weights of a `K x C_in x C_out` convolution with 16-bit weights
/// ([`crate::quant::w16`]): two int8 panels per panel of `NR` output channels,
/// `packed_conv_len(K, C_in, 2 NR ceil(C_out / NR))` (saturating).
pub const fn packed_conv_len_w16(k: usize, c_in: usize, c_out: usize) -> usize {
    packed_conv_len(k, c_in, c_out.div_ceil(NR).saturating_mul(2 * NR))
}

/// Why [`pack_conv_weights`] wrote nothing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PackError {
    /// `k`, `c_in` or `c_out` is 0.
    ZeroDimension,
    /// `weights` is shorter than `K * C_in * C_out` (`None`: that product overflows).
    ShortWeights {
        /// Elements needed.
        needed: Option<usize>,
    },
    /// `packed` is shorter than [`packed_conv_len`].
    ShortPacked {
        /// Elements needed.
        needed: usize,
    },
    /// A 16-bit weight code lies outside `±w16::MAX` ([`pack_conv_weights_w16`]), which the
    /// two int8 parts cannot hold (clamping it would change the layer silently).
    WeightOutOfRange {
        /// Index of the first such code in `weights`.
        index: usize,
        /// The code.
        code: i16,
    },
}

/// Packs MinkowskiEngine weights `[K][C_in][C_out]` into the layout of the module
/// documentation. Every byte of `packed[..packed_conv_len(..)]` is written.
///
/// # Errors
/// [`PackError`]: a zero dimension, a short `weights` or `packed` buffer.
pub fn pack_conv_weights(
    k: usize,
    c_in: usize,
    c_out: usize,
    weights: &[i8],
    packed: &mut [i8],
) -> Result<(), PackError> {
    check_pack(k, c_in, c_out, weights.len())?;
    let w_at = |j: usize, ci: usize, co: usize| -> i8 {
        if ci < c_in && co < c_out {
            weights
                .get((j * c_in + ci) * c_out + co)
                .copied()
                .unwrap_or(0)
        } else {
            0
        }
    };
    pack_with(k, c_in, packed_conv_len(k, c_in, c_out), w_at, packed)
}

/// Packs 16-bit weight codes `[K][C_in][C_out]` (each in `±w16::MAX`, [`crate::quant::w16`])
/// as int8 panels: packed panel `2 cb` holds the high parts of output channels
/// `NR cb..NR (cb + 1)`, panel `2 cb + 1` their low parts, each in the layout of the module
/// documentation. Every byte of `packed[..packed_conv_len_w16(..)]` is written.
///
/// # Errors
/// As [`pack_conv_weights`], and [`PackError::WeightOutOfRange`] for a code beyond
/// `±w16::MAX` (nothing is written then either).
pub fn pack_conv_weights_w16(
    k: usize,
    c_in: usize,
    c_out: usize,
    weights: &[i16],
    packed: &mut [i8],
) -> Result<(), PackError> {
    check_pack(k, c_in, c_out, weights.len())?;
    let max = crate::quant::w16::MAX;
    if let Some((index, &code)) = weights
        .iter()
        .enumerate()
        .find(|(_, w)| i32::from(**w).abs() > max)
    {
        return Err(PackError::WeightOutOfRange { index, code });
    }
    let w_at = |j: usize, ci: usize, vco: usize| -> i8 {
        let (panel, lane) = (vco / NR, vco % NR);
        let co = (panel / 2) * NR + lane;
        if ci < c_in && co < c_out {
            let w = weights
                .get((j * c_in + ci) * c_out + co)
                .copied()
                .unwrap_or(0);
            let (hi, lo) = crate::quant::w16::split(i32::from(w));
            if panel % 2 == 0 { hi } else { lo }
        } else {
            0
        }
    };
    pack_with(k, c_in, packed_conv_len_w16(k, c_in, c_out), w_at, packed)
}

/// The dimension and weight-length checks of the packers.
fn check_pack(k: usize, c_in: usize, c_out: usize, weights: usize) -> Result<(), PackError> {
    if k == 0 || c_in == 0 || c_out == 0 {
        return Err(PackError::ZeroDimension);
    }
    let needed = k.checked_mul(c_in).and_then(|x| x.checked_mul(c_out));
    if needed.is_none_or(|n| weights < n) {
        return Err(PackError::ShortWeights { needed });
    }
    Ok(())
}

/// Writes `len` packed bytes of the int8 weights `w_at(j, ci, co)` (packed output channel
/// `co`).
fn pack_with<W>(
    k: usize,
    c_in: usize,
    len: usize,
    w_at: W,
    packed: &mut [i8],
) -> Result<(), PackError>
where
    W: Fn(usize, usize, usize) -> i8,
{
    if packed.len() < len {
        return Err(PackError::ShortPacked { needed: len });
    }
    let blen = packed_block_len(c_in);
    for (b, block) in packed.chunks_exact_mut(blen).take(len / blen).enumerate() {
        let (j, cb) = (b % k, b / k);
        let (groups, sums) = block.split_at_mut(blen - WSUM);
        for (g, grp) in groups.chunks_exact_mut(GROUP).enumerate() {
            for (i, dst) in grp.iter_mut().enumerate() {
                *dst = w_at(j, 4 * g + i % 4, cb * NR + i / 4);
            }
        }
        for (c, s) in sums.chunks_exact_mut(4).enumerate() {
            let co = cb * NR + c;
            let sum: i32 = (0..c_in).map(|ci| i32::from(w_at(j, ci, co))).sum();
            for (d, v) in s.iter_mut().zip(sum.to_le_bytes()) {
                *d = v as i8;
            }
        }
    }
    Ok(())
}

/// The weight sums stored at the end of a block.
#[inline(always)]
pub fn block_sums(block: &[i8]) -> [i32; NR] {
    let mut out = [0i32; NR];
    let sums = block.get(block.len().saturating_sub(WSUM)..).unwrap_or(&[]);
    for (o, b) in out.iter_mut().zip(sums.chunks_exact(4)) {
        if let [b0, b1, b2, b3] = *b {
            *o = i32::from_le_bytes([b0 as u8, b1 as u8, b2 as u8, b3 as u8]);
        }
    }
    out
}

/// Whether every weight of a packed buffer lies in `[-127, 127]` (the weight sums at the end
/// of each block are not weights and are skipped). One pass over the weights, vectorised.
pub fn packed_weights_symmetric(packed: &[i8], c_in: usize) -> bool {
    let blen = packed_block_len(c_in);
    let glen = blen.saturating_sub(WSUM);
    // Block by block with split_at_checked (not `chunks`, whose zero-size check is a
    // reachable panic for the C ABI's link check).
    let mut rest = packed;
    let mut minus_128 = false;
    while let Some((block, tail)) = rest.split_at_checked(blen.min(rest.len()).max(1)) {
        minus_128 |= block
            .iter()
            .take(glen)
            .fold(false, |m, &w| m | (w == i8::MIN));
        rest = tail;
    }
    !minus_128
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec;
    use std::vec::Vec;

    /// The layout by its formula: weight `w[j][ci][co]` at byte `(ci / 4) * GROUP + (co % NR)
    /// * 4 + ci % 4` of block `(co / NR) * K + j`, zero padded, then the per-channel sums.
    #[test]
    fn packing_follows_the_documented_formula() {
        for &(k, ci, co) in &[
            (1usize, 1usize, 1usize),
            (27, 5, 17),
            (8, 32, 16),
            (125, 2, 8),
        ] {
            let w: Vec<i8> = (0..k * ci * co)
                .map(|i| ((i * 37 + 11) % 255) as i8)
                .collect();
            let mut p = vec![0x55i8; packed_conv_len(k, ci, co)];
            pack_conv_weights(k, ci, co, &w, &mut p).unwrap();
            let blen = packed_block_len(ci);
            assert_eq!(p.len(), co.div_ceil(NR) * k * blen);
            for (b, block) in p.chunks_exact(blen).enumerate() {
                let (cb, j) = (b / k, b % k);
                let sums = block_sums(block);
                for c in 0..NR {
                    let o = cb * NR + c;
                    let at = |i: usize| {
                        if i < ci && o < co {
                            w[(j * ci + i) * co + o]
                        } else {
                            0
                        }
                    };
                    for i in 0..ci.div_ceil(4) * 4 {
                        assert_eq!(
                            block[(i / 4) * GROUP + c * 4 + i % 4],
                            at(i),
                            "k {k} {i} {o}"
                        );
                    }
                    let sum: i32 = (0..ci).map(|i| i32::from(at(i))).sum();
                    assert_eq!(sums[c], sum);
                }
            }
        }
    }

    #[test]
    fn packing_errors_write_nothing() {
        let w = [1i8; 8];
        let mut p = vec![7i8; packed_conv_len(1, 2, 4)];
        assert_eq!(
            pack_conv_weights(0, 2, 4, &w, &mut p),
            Err(PackError::ZeroDimension)
        );
        assert_eq!(
            pack_conv_weights(1, 2, 5, &w, &mut p),
            Err(PackError::ShortWeights { needed: Some(10) })
        );
        assert_eq!(
            pack_conv_weights(usize::MAX, 2, 4, &w, &mut p),
            Err(PackError::ShortWeights { needed: None })
        );
        assert_eq!(
            pack_conv_weights(2, 2, 2, &w, &mut p[..1]),
            Err(PackError::ShortPacked {
                needed: packed_conv_len(2, 2, 2)
            })
        );
        assert!(p.iter().all(|&b| b == 7));
        assert!(packed_weights_symmetric(&p, 2));
    }

    #[test]
    fn w16_codes_beyond_the_format_are_refused_not_clamped() {
        let max = crate::quant::w16::MAX as i16;
        let mut p = vec![7i8; packed_conv_len_w16(1, 2, 2)];
        let ok = [max, -max, 0, 1];
        assert_eq!(pack_conv_weights_w16(1, 2, 2, &ok, &mut p), Ok(()));
        let mut q = vec![7i8; p.len()];
        for (bad, index) in [([0, max + 1, 0, 0], 1), ([0, 0, 0, i16::MIN], 3)] {
            assert_eq!(
                pack_conv_weights_w16(1, 2, 2, &bad, &mut q),
                Err(PackError::WeightOutOfRange {
                    index,
                    code: bad[index]
                })
            );
            assert!(q.iter().all(|&b| b == 7), "nothing written");
        }
    }
}
