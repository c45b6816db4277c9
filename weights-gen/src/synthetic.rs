//! Deterministic synthetic weights, for tests and benchmarks without a trained model.
//!
//! Kernels follow `tools/reference/SYNTHETIC_WEIGHTS.md` / `synthetic_weights.py` (the
//! Python side computes the same values bit for bit): element `i` (flat, row-major) of the
//! kernel with state-dict key `K` and MinkowskiEngine shape `S` is
//!
//! ```text
//! h = splitmix64(fnv1a64(K) ^ i * 0x9E3779B97F4A7C15)      (wrapping)
//! u = (h >> 11) * 2^-53                                    in [0, 1)
//! w = f32(((2u - 1) * sqrt(3 / fan_in)) * gain)            in f64, one rounding
//! ```
//!
//! with `fan_in = K_vol * C_in` (`S = [K_vol, C_in, C_out]`, or `[C_in, C_out]`).
//!
//! [`synthetic_checkpoint`] adds the rest of a full checkpoint from the same generator with
//! `fnv1a64(key) ^ seed_mix(seed)` as the per-key seed (`seed_mix(0) = 0`, so seed 0 gives
//! exactly [`synthetic_kernels`] with [`GAIN`]; otherwise `seed_mix(s) = splitmix64(s)`):
//! BN `weight = 1 + 0.2 (2u - 1)`, `bias = 0.1 (2u - 1)`, `running_mean = 0.5 (2u - 1)`,
//! `running_var = 0.5 + 1.5 u`, `final.bias = 0.1 (2u - 1)`, each computed in f64 and
//! rounded once to f32. These BN values are a trav convention, not part of the shared spec.

use trav_spec::config::MinkUNetConfig;

use crate::checkpoint::{Checkpoint, Tensor};
use crate::validate::expected_keys;

/// The default gain of the shared spec (a power of two, so the product is exact).
pub const GAIN: f64 = 2.0;

/// The golden-ratio increment of splitmix64.
pub const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// FNV-1a, 64-bit.
pub const fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut i = 0;
    while i < bytes.len() {
        h ^= bytes[i] as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
        i += 1;
    }
    h
}

/// One splitmix64 step on state `x` (its output for state `x`).
pub const fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(GOLDEN);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The uniform `u` in `[0, 1)` of element `i` under a per-key seed.
pub fn unit(key_seed: u64, i: u64) -> f64 {
    let h = splitmix64(key_seed ^ i.wrapping_mul(GOLDEN));
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// `fan_in` of a MinkowskiEngine kernel shape: `K_vol * C_in`, or `C_in` for `[C_in, C_out]`.
pub fn fan_in(shape: &[usize]) -> usize {
    match shape {
        [k, c_in, _] => k * c_in,
        [c_in, _] => *c_in,
        _ => 1,
    }
}

fn kernel_with_seed(key_seed: u64, shape: &[usize], gain: f64) -> Tensor {
    let n: usize = shape.iter().product();
    let scale = (3.0 / fan_in(shape) as f64).sqrt();
    let data = (0..n as u64)
        .map(|i| ((2.0 * unit(key_seed, i) - 1.0) * scale * gain) as f32)
        .collect();
    Tensor::new(shape.to_vec(), data)
}

/// The synthetic kernel of this key and shape (the shared spec).
pub fn synthetic_kernel(key: &str, shape: &[usize], gain: f64) -> Tensor {
    kernel_with_seed(fnv1a64(key.as_bytes()), shape, gain)
}

/// Every `<conv>.kernel` of the architecture, by the shared spec.
pub fn synthetic_kernels(config: &MinkUNetConfig, gain: f64) -> Checkpoint {
    let mut c = Checkpoint::default();
    for (key, shape) in expected_keys(config) {
        if key.ends_with(".kernel") {
            let t = synthetic_kernel(&key, &shape, gain);
            c.insert(key, t);
        }
    }
    c
}

fn seed_mix(seed: u64) -> u64 {
    if seed == 0 { 0 } else { splitmix64(seed) }
}

/// A complete checkpoint of the architecture (kernels with [`GAIN`], BN parameters and
/// statistics, `final.bias`) that [`crate::validate::validate`] accepts; see the module doc.
pub fn synthetic_checkpoint(config: &MinkUNetConfig, seed: u64) -> Checkpoint {
    let mix = seed_mix(seed);
    let mut c = Checkpoint::default();
    for (key, shape) in expected_keys(config) {
        let ks = fnv1a64(key.as_bytes()) ^ mix;
        let t = if key.ends_with(".kernel") {
            kernel_with_seed(ks, &shape, GAIN)
        } else {
            let f: fn(f64) -> f64 = if key.ends_with(".bn.weight") {
                |u| 1.0 + 0.2 * (2.0 * u - 1.0)
            } else if key.ends_with(".bn.running_mean") {
                |u| 0.5 * (2.0 * u - 1.0)
            } else if key.ends_with(".bn.running_var") {
                |u| 0.5 + 1.5 * u
            } else {
                // `.bn.bias` and `final.bias`.
                |u| 0.1 * (2.0 * u - 1.0)
            };
            let n: usize = shape.iter().product();
            Tensor::new(
                shape,
                (0..n as u64).map(|i| f(unit(ks, i)) as f32).collect(),
            )
        };
        c.insert(key, t);
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::validate::validate;

    #[test]
    fn hash_reference_values() {
        assert_eq!(fnv1a64(b""), 0xCBF2_9CE4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xAF63_DC4C_8601_EC8C);
        assert_eq!(splitmix64(0), 0xE220_A839_7B1D_CDAF);
    }

    /// Bits cross-checked against tools/reference/synthetic_weights.py (numpy) and a
    /// pure-integer Python re-implementation.
    #[test]
    fn kernel_values_match_the_python_reference() {
        let bits = |key: &str, shape: &[usize], idx: &[usize]| -> Vec<u32> {
            let t = synthetic_kernel(key, shape, GAIN);
            idx.iter().map(|&i| t.data[i].to_bits()).collect()
        };
        assert_eq!(
            bits("conv0p1s1.kernel", &[125, 2, 32], &[0, 1, 2, 7999]),
            vec![3166009661, 3169726461, 3177183154, 1013879605]
        );
        assert_eq!(
            bits("final.kernel", &[96, 1], &[0, 95]),
            vec![1043623424, 3197678583]
        );
        assert_eq!(
            bits("block2.0.downsample.0.kernel", &[32, 64], &[0, 2047]),
            vec![3196273025, 3196077319]
        );
    }

    #[test]
    fn kernels_are_bounded_and_the_checkpoint_validates() {
        let cfg = MinkUNetConfig::by_name("MinkUNet14A").unwrap();
        let k = synthetic_kernels(&cfg, 1.0);
        assert_eq!(k.tensors.len(), cfg.conv_count());
        for (key, t) in &k.tensors {
            let bound = (3.0 / fan_in(&t.shape) as f64).sqrt() as f32;
            assert!(t.data.iter().all(|x| x.abs() <= bound), "{key}");
            let mean = t.data.iter().map(|&x| f64::from(x)).sum::<f64>() / t.data.len() as f64;
            assert!(mean.abs() < f64::from(bound) * 0.5, "{key}: mean {mean}");
        }
        let c0 = synthetic_checkpoint(&cfg, 0);
        assert_eq!(validate(&c0, &cfg), Ok(()));
        let g = synthetic_kernels(&cfg, GAIN);
        for (key, t) in &g.tensors {
            assert_eq!(c0.get(key), Some(t), "seed 0 kernels are the spec's");
        }
        let c1 = synthetic_checkpoint(&cfg, 1);
        assert_ne!(c1.get("conv0p1s1.kernel"), c0.get("conv0p1s1.kernel"));
        assert_eq!(c1, synthetic_checkpoint(&cfg, 1), "deterministic");
        let var = &c1.get("bn0.bn.running_var").unwrap().data;
        assert!(var.iter().all(|&v| (0.5..=2.0).contains(&v)));
        let w = &c1.get("block1.0.norm1.bn.weight").unwrap().data;
        assert!(w.iter().all(|&v| (0.8..=1.2).contains(&v)) && w.iter().any(|&v| v != 1.0));
    }
}
