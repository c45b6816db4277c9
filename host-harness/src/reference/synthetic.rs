//! Deterministic synthetic MinkUNet weights, the spec of `tools/reference/synthetic_weights.py`:
//! element `i` of the kernel with key `K` is
//! `f32(((2u - 1) * sqrt(3 / fan_in)) * 2)` with
//! `u = (splitmix64(fnv1a64(K) ^ i * 0x9E3779B97F4A7C15) >> 11) * 2^-53`.
//!
//! Used by benches and by tests that need a full network without a checkpoint file. It does
//! no I/O.

use trav_core::model::MinkUNetConfig;
use trav_weights_gen::{Checkpoint, Tensor};

/// The spec's gain.
pub const GAIN: f64 = 2.0;
const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// FNV-1a, 64 bit.
pub fn fnv1a64(data: &[u8]) -> u64 {
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    for &b in data {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

/// splitmix64 (the generator's output for state `x`).
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(GOLDEN);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The synthetic kernel of `key` with MinkowskiEngine shape `shape` (`[K, C_in, C_out]` or
/// `[C_in, C_out]`).
pub fn kernel(key: &str, shape: &[usize]) -> Vec<f32> {
    let n: usize = shape.iter().product();
    let fan_in = match shape {
        [k, c, _] => k * c,
        [c, _] => *c,
        _ => 1,
    };
    let seed = fnv1a64(key.as_bytes());
    let scale = (3.0 / fan_in as f64).sqrt();
    (0..n as u64)
        .map(|i| {
            let h = splitmix64(seed ^ i.wrapping_mul(GOLDEN));
            let u = (h >> 11) as f64 * (-53f64).exp2();
            (((2.0 * u - 1.0) * scale) * GAIN) as f32
        })
        .collect()
}

/// A checkpoint of `config` with synthetic kernels, identity BN (weight 1, bias 0, mean 0,
/// var 1) and a zero final bias; existing entries of `base` (for example BN statistics from a
/// fixture) take precedence.
pub fn checkpoint(config: &MinkUNetConfig, base: Option<&Checkpoint>) -> Checkpoint {
    let mut ck = Checkpoint::default();
    for l in config.conv_layers() {
        let name = l.id.to_string();
        let (s, rank) = l.kernel_shape();
        let shape: Vec<usize> = s.iter().take(rank).map(|&v| v as usize).collect();
        let key = format!("{name}.kernel");
        let data = kernel(&key, &shape);
        ck.insert(key, Tensor::new(shape, data));
        let c = usize::from(l.c_out);
        if l.has_bn {
            let mut bn = String::new();
            let _ = l.id.fmt_bn(&mut bn);
            for (suffix, v) in [
                ("weight", 1.0),
                ("bias", 0.0),
                ("running_mean", 0.0),
                ("running_var", 1.0),
            ] {
                ck.insert(
                    format!("{bn}.bn.{suffix}"),
                    Tensor::new(vec![c], vec![v; c]),
                );
            }
        }
        if l.has_bias {
            ck.insert(
                format!("{name}.bias"),
                Tensor::new(vec![1, c], vec![0.0; c]),
            );
        }
    }
    if let Some(b) = base {
        for (k, t) in &b.tensors {
            ck.insert(k.clone(), t.clone());
        }
    }
    ck
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_values_of_the_spec() {
        assert_eq!(fnv1a64(b""), 0xCBF2_9CE4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xAF63_DC4C_8601_EC8C);
        assert_eq!(splitmix64(0), 0xE220_A839_7B1D_CDAF);
        let k = kernel("conv0p1s1.kernel", &[125, 2, 32]);
        let bound = (3.0f64 / 250.0).sqrt() * GAIN;
        assert!(k.iter().all(|&w| f64::from(w).abs() <= bound + 1e-6));
        assert_eq!(k.len(), 8000);
    }
}
