//! Checking a checkpoint against a MinkUNet architecture, and inferring the architecture
//! from the checkpoint's keys and shapes.

use std::fmt;

use trav_spec::config::MinkUNetConfig;

use crate::checkpoint::Checkpoint;

/// Every key a checkpoint of this architecture holds, with its shape, in MinkowskiEngine's
/// state-dict order: `<conv>.kernel` (`[K, C_in, C_out]`, `[C_in, C_out]` for k1), then the
/// conv's BN `<bn>.bn.{weight,bias,running_mean,running_var}` (`[C_out]`), and `final.bias`
/// (`[1, C_out]`). `num_batches_tracked` buffers are not listed.
pub fn expected_keys(config: &MinkUNetConfig) -> Vec<(String, Vec<usize>)> {
    let mut out = Vec::new();
    for l in config.conv_layers() {
        let (dims, rank) = l.kernel_shape();
        let shape: Vec<usize> = dims[..rank].iter().map(|&d| d as usize).collect();
        out.push((format!("{}.kernel", l.id), shape));
        if l.has_bias {
            out.push((format!("{}.bias", l.id), vec![1, usize::from(l.c_out)]));
        }
        if l.has_bn {
            let mut bn = String::new();
            // Writing into a String cannot fail.
            let _ = l.id.fmt_bn(&mut bn);
            for p in ["weight", "bias", "running_mean", "running_var"] {
                out.push((format!("{bn}.bn.{p}"), vec![usize::from(l.c_out)]));
            }
        }
    }
    out
}

/// True for keys validation ignores (BN's integer `num_batches_tracked` buffer).
pub fn is_ignored_key(key: &str) -> bool {
    key.ends_with("num_batches_tracked")
}

/// Every problem of a checkpoint against an architecture.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ValidationError {
    /// Expected keys the checkpoint lacks, in state-dict order.
    pub missing: Vec<String>,
    /// Keys the architecture does not have, sorted.
    pub unexpected: Vec<String>,
    /// `(key, expected shape, found shape)`, in state-dict order.
    pub misshaped: Vec<(String, Vec<usize>, Vec<usize>)>,
}

impl ValidationError {
    /// True when there is no problem.
    pub fn is_empty(&self) -> bool {
        self.missing.is_empty() && self.unexpected.is_empty() && self.misshaped.is_empty()
    }

    /// Number of problems.
    pub fn len(&self) -> usize {
        self.missing.len() + self.unexpected.len() + self.misshaped.len()
    }
}

impl fmt::Display for ValidationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "checkpoint does not match the architecture: {} missing, {} unexpected, {} mis-shaped key(s)",
            self.missing.len(),
            self.unexpected.len(),
            self.misshaped.len()
        )?;
        for k in &self.missing {
            write!(f, "\n  missing:     {k}")?;
        }
        for k in &self.unexpected {
            write!(f, "\n  unexpected:  {k}")?;
        }
        for (k, want, got) in &self.misshaped {
            write!(f, "\n  mis-shaped:  {k}: expected {want:?}, found {got:?}")?;
        }
        Ok(())
    }
}

impl std::error::Error for ValidationError {}

/// Checks every key of `config` in `ckpt`, reporting all problems at once. A tensor whose
/// data length disagrees with its (correct) shape counts as mis-shaped, found `[data len]`.
pub fn validate(ckpt: &Checkpoint, config: &MinkUNetConfig) -> Result<(), ValidationError> {
    let expected = expected_keys(config);
    let mut err = ValidationError::default();
    for (key, shape) in &expected {
        match ckpt.get(key) {
            None => err.missing.push(key.clone()),
            Some(t) if t.shape != *shape => {
                err.misshaped
                    .push((key.clone(), shape.clone(), t.shape.clone()));
            }
            Some(t) if !t.is_consistent() => {
                err.misshaped
                    .push((key.clone(), shape.clone(), vec![t.data.len()]));
            }
            Some(_) => {}
        }
    }
    let known: std::collections::HashSet<&str> = expected.iter().map(|(k, _)| k.as_str()).collect();
    err.unexpected = ckpt
        .tensors
        .keys()
        .filter(|k| !known.contains(k.as_str()) && !is_ignored_key(k))
        .cloned()
        .collect();
    if err.is_empty() { Ok(()) } else { Err(err) }
}

/// Infers the architecture of a MinkUNet checkpoint: blocks per stage from the
/// `block<N>.<i>.conv1.kernel` keys, planes from their output channels, `init_dim` and the
/// input channels from the stem kernel, the output channels from `final.kernel`. Named after
/// the [`MinkUNetConfig::FAMILY`] member with the same layers, planes and `init_dim` (where
/// several names describe one network, as MinkUNet34 and MinkUNet34C do, the later and more
/// specific one), `"custom"` otherwise. `None` when the keys needed are absent. The result
/// is not validated: run [`validate`] on it.
pub fn detect_architecture(ckpt: &Checkpoint) -> Option<(&'static str, MinkUNetConfig)> {
    let last_dim = |key: &str| ckpt.get(key).and_then(|t| t.shape.last().copied());
    let stem = ckpt.get("conv0p1s1.kernel")?;
    let (in_channels, init_dim) = match stem.shape[..] {
        [_, i, o] | [i, o] => (i, o),
        _ => return None,
    };
    let out_channels = last_dim("final.kernel")?;
    let mut layers = [0u8; 8];
    let mut planes = [0u16; 8];
    for s in 0..8 {
        let mut n = 0u8;
        while ckpt
            .get(&format!("block{}.{n}.conv1.kernel", s + 1))
            .is_some()
        {
            n = n.checked_add(1)?;
        }
        if n == 0 {
            return None;
        }
        layers[s] = n;
        planes[s] = u16::try_from(last_dim(&format!("block{}.0.conv1.kernel", s + 1))?).ok()?;
    }
    let config = MinkUNetConfig {
        layers,
        planes,
        init_dim: u16::try_from(init_dim).ok()?,
        in_channels: u16::try_from(in_channels).ok()?,
        out_channels: u16::try_from(out_channels).ok()?,
        activation_bytes: 1,
        weight_bytes: 1,
    };
    let name = MinkUNetConfig::FAMILY
        .iter()
        .rev()
        .find(|(_, c)| c.layers == layers && c.planes == planes && c.init_dim == config.init_dim)
        .map_or("custom", |(n, _)| *n);
    Some((name, config))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checkpoint::Tensor;

    fn full(config: &MinkUNetConfig) -> Checkpoint {
        let mut c = Checkpoint::default();
        for (k, s) in expected_keys(config) {
            let n = s.iter().product();
            c.insert(k, Tensor::new(s, vec![0.0; n]));
        }
        c
    }

    #[test]
    fn expected_keys_of_34c() {
        let k = expected_keys(&MinkUNetConfig::MINKUNET34C);
        // 63 kernels, 62 BNs x 4, final.bias.
        assert_eq!(k.len(), 63 + 62 * 4 + 1);
        assert_eq!(k[0], ("conv0p1s1.kernel".to_owned(), vec![125, 2, 32]));
        assert_eq!(k[1].0, "bn0.bn.weight");
        assert!(k.contains(&("block2.0.downsample.0.kernel".to_owned(), vec![32, 64])));
        assert!(k.contains(&("block2.0.downsample.1.bn.running_var".to_owned(), vec![64])));
        assert!(k.contains(&("convtr4p16s2.kernel".to_owned(), vec![8, 256, 256])));
        assert_eq!(k[k.len() - 2], ("final.kernel".to_owned(), vec![96, 1]));
        assert_eq!(k[k.len() - 1], ("final.bias".to_owned(), vec![1, 1]));
        // Parameters (kernels, final bias, BN weight and bias) match the config's count.
        let params: usize = k
            .iter()
            .filter(|(n, _)| !n.contains("running_"))
            .map(|(_, s)| s.iter().product::<usize>())
            .sum();
        assert_eq!(params as u64, MinkUNetConfig::MINKUNET34C.parameter_count());
    }

    #[test]
    fn full_checkpoint_validates_and_is_detected() {
        for (name, cfg) in MinkUNetConfig::FAMILY {
            let c = full(&cfg);
            assert_eq!(validate(&c, &cfg), Ok(()), "{name}");
            let (found, fc) = detect_architecture(&c).unwrap();
            assert_eq!(fc, cfg, "{name}");
            let expect = if name == "MinkUNet34" {
                "MinkUNet34C"
            } else {
                name
            };
            assert_eq!(found, expect);
        }
    }

    #[test]
    fn reports_every_problem_at_once() {
        let cfg = MinkUNetConfig::MINKUNET34C;
        let mut c = full(&cfg);
        c.tensors.remove("block3.1.norm2.bn.running_mean");
        c.tensors.remove("final.bias");
        c.insert("extra.weight", Tensor::new(vec![1], vec![0.0]));
        c.insert("bn0.bn.num_batches_tracked", Tensor::new(vec![], vec![0.0]));
        c.insert(
            "block1.0.conv1.kernel",
            Tensor::new(vec![27, 32, 31], vec![0.0; 27 * 32 * 31]),
        );
        c.insert("bn1.bn.weight", Tensor::new(vec![32], vec![0.0; 3]));
        let e = validate(&c, &cfg).unwrap_err();
        assert_eq!(
            e.missing,
            vec!["block3.1.norm2.bn.running_mean", "final.bias"]
        );
        assert_eq!(e.unexpected, vec!["extra.weight"]);
        assert_eq!(
            e.misshaped,
            vec![
                // State-dict order: conv1p1s2 / bn1 come before block1.
                ("bn1.bn.weight".to_owned(), vec![32], vec![3]),
                (
                    "block1.0.conv1.kernel".to_owned(),
                    vec![27, 32, 32],
                    vec![27, 32, 31]
                ),
            ]
        );
        assert_eq!(e.len(), 5);
        let s = e.to_string();
        for k in [
            "block3.1.norm2.bn.running_mean",
            "extra.weight",
            "expected [27, 32, 32], found [27, 32, 31]",
        ] {
            assert!(s.contains(k), "{s}");
        }
    }

    #[test]
    fn custom_and_undetectable() {
        let mut cfg = MinkUNetConfig::MINKUNET34C;
        cfg.planes[7] = 48;
        cfg.in_channels = 3;
        cfg.out_channels = 20;
        let (n, found) = detect_architecture(&full(&cfg)).unwrap();
        assert_eq!((n, found), ("custom", cfg));
        let mut cfg = MinkUNetConfig::by_name("MinkUNet18A").unwrap();
        cfg.in_channels = 3;
        assert_eq!(detect_architecture(&full(&cfg)).unwrap().0, "MinkUNet18A");
        let mut c = full(&cfg);
        c.tensors.remove("block6.0.conv1.kernel");
        assert_eq!(detect_architecture(&c), None);
        assert_eq!(detect_architecture(&Checkpoint::default()), None);
    }
}
