//! Checkpoint import: real `.pth` files written by torch (tests/fixtures/weights/, made by
//! tools/weights-fixtures/make_pth_fixtures.py, values in expected.json as torch reads them),
//! safetensors round trips, validation errors, corrupt inputs, and the MinkowskiEngine
//! golden checkpoints once they exist.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde_json::Value;
use trav_core::model::MinkUNetConfig;
use trav_tests::fixture;
use trav_weights_gen::{
    Checkpoint, DType, Format, Tensor, ValidationError, detect_architecture, load, load_detailed,
    safetensors, synthetic, validate,
};

fn weights(name: &str) -> PathBuf {
    fixture(&format!("weights/{name}"))
}

fn expected() -> Value {
    let s = std::fs::read_to_string(weights("expected.json")).unwrap();
    serde_json::from_str(&s).unwrap()
}

fn as_usizes(v: &Value) -> Vec<usize> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap() as usize)
        .collect()
}

/// Every float tensor of `file` equals torch's values exactly (they are f32, or f16/bf16/f64
/// values torch itself converted to f32), and the int64 buffers are skipped.
fn check_against_torch(file: &str, ck: &Checkpoint) {
    let exp = expected();
    let exp = exp[file].as_object().unwrap();
    let mut float_keys = 0;
    for (key, e) in exp {
        if key.starts_with("__") {
            continue;
        }
        if e["dtype"] == "int64" {
            assert!(ck.get(key).is_none(), "{file}: {key} should be skipped");
            continue;
        }
        float_keys += 1;
        let t = ck
            .get(key)
            .unwrap_or_else(|| panic!("{file}: {key} missing"));
        assert_eq!(t.shape, as_usizes(&e["shape"]), "{file}: {key}");
        assert!(t.is_consistent());
        if let Some(data) = e.get("data") {
            let want: Vec<f32> = data
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect();
            assert_eq!(t.data, want, "{file}: {key}");
        } else {
            let first: Vec<f32> = e["first"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect();
            assert_eq!(&t.data[..first.len()], first.as_slice(), "{file}: {key}");
            let sum: f64 = t.data.iter().map(|&x| f64::from(x)).sum();
            let want = e["sum"].as_f64().unwrap();
            assert!(
                (sum - want).abs() <= 1e-9 * want.abs().max(1.0),
                "{file}: {key} sum"
            );
        }
    }
    assert_eq!(ck.tensors.len(), float_keys, "{file}: no extra tensors");
}

#[test]
fn torch_written_pth_files_load_with_torchs_values() {
    for (file, dtype) in [
        ("tiny_f32.pth", DType::F32),
        ("tiny_f16.pth", DType::F16),
        ("tiny_bf16.pth", DType::BF16),
        ("tiny_f64.pth", DType::F64),
        ("tiny_proto4.pth", DType::F32),
        ("deflated.pth", DType::F32),
        ("noncontig.pth", DType::F32),
    ] {
        let l = load_detailed(&weights(file)).unwrap_or_else(|e| panic!("{file}: {e:#}"));
        assert_eq!(l.format, Format::Pth);
        assert_eq!(l.distinct_dtypes(), vec![dtype], "{file}");
        check_against_torch(file, &l.checkpoint);
    }
}

#[test]
fn non_contiguous_views_are_materialised_row_major() {
    let c = load(&weights("noncontig.pth")).unwrap();
    // base = arange(24).reshape(2, 3, 4) * 0.5 - 3; transposed = base.transpose(0, 2).
    let base = |i: usize, j: usize, k: usize| ((i * 12 + j * 4 + k) as f32) * 0.5 - 3.0;
    let t = c.get("transposed").unwrap();
    assert_eq!(t.shape, vec![4, 3, 2]);
    assert_eq!(t.data[1], base(1, 0, 0));
    assert_eq!(t.data[2 * 6 + 3], base(1, 1, 2));
    assert_eq!(c.get("scalar").unwrap().data, vec![base(1, 2, 1)]);
    assert_eq!(
        c.get("column").unwrap().data,
        vec![base(1, 0, 3), base(1, 1, 3), base(1, 2, 3)]
    );
    assert_eq!(
        c.get("expanded").unwrap().data,
        vec![1.5, 1.5, 1.5, -2.0, -2.0, -2.0]
    );
}

#[test]
fn wrapped_and_data_parallel_checkpoints_are_unwrapped_and_say_so() {
    let l = load_detailed(&weights("wrapped.pth")).unwrap();
    check_against_torch("wrapped.pth", &l.checkpoint);
    assert!(
        l.notes
            .iter()
            .any(|n| n.contains("`state_dict`") && n.contains("epoch")),
        "{:?}",
        l.notes
    );
    let l = load_detailed(&weights("dataparallel.pth")).unwrap();
    check_against_torch("dataparallel.pth", &l.checkpoint);
    assert!(
        l.notes.iter().any(|n| n.contains("module.")),
        "{:?}",
        l.notes
    );
    assert!(
        l.checkpoint
            .tensors
            .keys()
            .all(|k| !k.starts_with("module."))
    );
}

fn tiny_minkunet_config() -> MinkUNetConfig {
    let exp = expected();
    let c = &exp["tiny_minkunet.pth"]["__config__"];
    let arr8 = |v: &Value| -> [usize; 8] { as_usizes(v).try_into().unwrap() };
    MinkUNetConfig {
        layers: arr8(&c["layers"]).map(|x| x as u8),
        planes: arr8(&c["planes"]).map(|x| x as u16),
        init_dim: c["init_dim"].as_u64().unwrap() as u16,
        in_channels: c["in_channels"].as_u64().unwrap() as u16,
        out_channels: c["out_channels"].as_u64().unwrap() as u16,
        activation_bytes: 1,
        weight_bytes: 1,
    }
}

#[test]
fn tiny_minkunet_pth_loads_validates_and_is_detected() {
    let l = load_detailed(&weights("tiny_minkunet.pth")).unwrap();
    check_against_torch("tiny_minkunet.pth", &l.checkpoint);
    let cfg = tiny_minkunet_config();
    assert_eq!(detect_architecture(&l.checkpoint), Some(("custom", cfg)));
    assert_eq!(validate(&l.checkpoint, &cfg), Ok(()));
    // Against 34C every key is mis-shaped or missing; the error lists them, no panic.
    let e = validate(&l.checkpoint, &MinkUNetConfig::MINKUNET34C).unwrap_err();
    assert!(e.len() > 100, "{e}");
}

#[test]
fn missing_extra_and_misshaped_keys_are_all_named() {
    let mut c = load(&weights("tiny_minkunet.pth")).unwrap();
    let cfg = tiny_minkunet_config();
    c.tensors
        .remove("block5.0.downsample.1.bn.running_var")
        .unwrap();
    c.insert("head.extra.weight", Tensor::new(vec![2], vec![0.0, 1.0]));
    let k = c.tensors.get_mut("convtr6p4s2.kernel").unwrap();
    k.shape = vec![8, 8, 2];
    k.data.truncate(8 * 8 * 2);
    let e: ValidationError = validate(&c, &cfg).unwrap_err();
    assert_eq!(e.missing, vec!["block5.0.downsample.1.bn.running_var"]);
    assert_eq!(e.unexpected, vec!["head.extra.weight"]);
    assert_eq!(
        e.misshaped,
        vec![(
            "convtr6p4s2.kernel".to_owned(),
            vec![8, 8, 4],
            vec![8, 8, 2]
        )]
    );
    let s = e.to_string();
    for needle in [
        "1 missing, 1 unexpected, 1 mis-shaped",
        "missing:     block5.0.downsample.1.bn.running_var",
        "unexpected:  head.extra.weight",
        "convtr6p4s2.kernel: expected [8, 8, 4], found [8, 8, 2]",
    ] {
        assert!(s.contains(needle), "{needle} not in:\n{s}");
    }
}

#[test]
fn pth_to_safetensors_round_trips_in_f32_and_f16() {
    let src = load(&weights("tiny_minkunet.pth")).unwrap();
    let dir = std::env::temp_dir().join(format!("trav-weights-import-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let md = BTreeMap::from([("arch".to_owned(), "custom".to_owned())]);
    for dtype in [DType::F32, DType::F16] {
        let out = dir.join(format!("rt_{dtype}.safetensors"));
        safetensors::write(&src, &out, dtype, &md).unwrap();
        let l = load_detailed(&out).unwrap();
        assert_eq!(l.format, Format::Safetensors);
        assert_eq!(l.metadata, md);
        assert_eq!(l.distinct_dtypes(), vec![dtype]);
        assert_eq!(
            l.checkpoint.tensors.keys().collect::<Vec<_>>(),
            src.tensors.keys().collect::<Vec<_>>()
        );
        for (k, t) in &src.tensors {
            let r = l.checkpoint.get(k).unwrap();
            assert_eq!(r.shape, t.shape, "{k}");
            if dtype == DType::F32 {
                assert_eq!(r.data, t.data, "{k}");
            } else {
                for (a, b) in r.data.iter().zip(&t.data) {
                    // f16 has an 11-bit significand: relative error <= 2^-11 (normals), plus
                    // the subnormal spacing 2^-24 near zero.
                    assert!((a - b).abs() <= b.abs() * 4.9e-4 + 6e-8, "{k}: {a} vs {b}");
                }
            }
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn truncated_or_corrupt_files_are_errors_not_panics() {
    let good = std::fs::read(weights("tiny_f32.pth")).unwrap();
    let dir = std::env::temp_dir().join(format!("trav-weights-corrupt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("bad.pth");
    for cut in [4, 100, good.len() / 2, good.len() - 22] {
        std::fs::write(&p, &good[..cut]).unwrap();
        assert!(load(&p).is_err(), "truncated at {cut}");
    }
    // A flipped byte in a stored entry fails its CRC check.
    let l = trav_weights_gen::pth::parse(&good).unwrap();
    assert!(!l.checkpoint.tensors.is_empty());
    let mut bad = good.clone();
    let at = bad.windows(2).position(|w| w == [0x80, 0x02]).unwrap();
    bad[at + 2] = b'i';
    std::fs::write(&p, &bad).unwrap();
    assert!(load(&p).is_err());
    // Valid archives whose pickle has an opcode torch never emits, or a global outside the
    // whitelist (os.system): named errors, nothing executed.
    let e = format!("{:#}", load(&weights("bad_opcode.pth")).unwrap_err());
    assert!(e.contains("unsupported pickle opcode INST (0x69)"), "{e}");
    let e = format!("{:#}", load(&weights("evil_global.pth")).unwrap_err());
    assert!(e.contains("`os.system` is not allowed"), "{e}");
    // Legacy (non-zip) torch format: a clear message.
    let e = format!("{:#}", load(&weights("legacy.pth")).unwrap_err());
    assert!(e.contains("legacy"), "{e}");
    std::fs::write(&p, b"not a checkpoint at all").unwrap();
    assert!(load(&p).is_err());
    std::fs::remove_dir_all(&dir).ok();
}

fn config_of_meta(m: &Value) -> MinkUNetConfig {
    let arr8 = |k: &str| -> [usize; 8] { as_usizes(&m[k]).try_into().unwrap() };
    let u = |k: &str| m[k].as_u64().unwrap() as u16;
    MinkUNetConfig {
        layers: arr8("layers").map(|x| x as u8),
        planes: arr8("planes").map(|x| x as u16),
        init_dim: u("init_dim"),
        in_channels: u("in_channels"),
        out_channels: u("out_channels"),
        activation_bytes: 1,
        weight_bytes: 1,
    }
}

/// PyTorch's parameter count of a checkpoint: everything but BN running statistics.
fn parameter_count(c: &Checkpoint) -> u64 {
    c.tensors
        .iter()
        .filter(|(k, _)| !k.contains(".running_"))
        .map(|(_, t)| t.data.len() as u64)
        .sum()
}

/// MinkowskiEngine golden fixtures (`tests/fixtures/minkowski/<name>/meta.json` with
/// `model.pth` (+ `model.safetensors`) for the narrow net, or `bn_and_bias.pth` (+
/// `.safetensors`) for 34C whose kernels follow the synthetic spec), when they exist: each
/// loads, validates against the architecture of its meta.json, detection finds that
/// architecture, the safetensors twin (written by the Python safetensors package) holds the
/// same tensors, and the parameter count is meta.json's.
#[test]
fn minkowski_golden_checkpoints_load_validate_and_are_detected() {
    // TRAV_ME_FIXTURES points at another folder of the same layout (to check fixtures
    // before they are committed).
    let root =
        std::env::var_os("TRAV_ME_FIXTURES").map_or_else(|| fixture("minkowski"), PathBuf::from);
    let Ok(dirs) = std::fs::read_dir(&root) else {
        eprintln!("no {} yet: skipped", root.display());
        return;
    };
    let mut seen = 0;
    for d in dirs.flatten() {
        let dir = d.path();
        let Ok(meta) = std::fs::read_to_string(dir.join("meta.json")) else {
            continue;
        };
        let m: Value = serde_json::from_str(&meta).unwrap();
        let cfg = config_of_meta(&m);
        let (ck, twin) = if dir.join("model.pth").exists() {
            (
                load(&dir.join("model.pth")).unwrap(),
                dir.join("model.safetensors"),
            )
        } else if dir.join("bn_and_bias.pth").exists() {
            let bn = load(&dir.join("bn_and_bias.pth")).unwrap();
            if dir.join("bn_and_bias.safetensors").exists() {
                assert_eq!(
                    load(&dir.join("bn_and_bias.safetensors")).unwrap(),
                    bn,
                    "{}",
                    dir.display()
                );
            }
            let mut ck = synthetic::synthetic_kernels(&cfg, synthetic::GAIN);
            assert!(
                ck.tensors.keys().all(|k| bn.get(k).is_none()),
                "BN file holds kernels"
            );
            ck.tensors.extend(bn.tensors);
            (ck, PathBuf::new())
        } else {
            continue;
        };
        let what = dir.display();
        validate(&ck, &cfg).unwrap_or_else(|e| panic!("{what}: {e}"));
        let (name, found) = detect_architecture(&ck).unwrap();
        assert_eq!(found, cfg, "{what}");
        let arch = m["architecture"].as_str().unwrap_or("");
        let want = if MinkUNetConfig::by_name(arch).is_some() {
            arch
        } else {
            "custom"
        };
        assert_eq!(name, want, "{what}");
        if let Some(n) = m.get("n_parameters").and_then(Value::as_u64) {
            assert_eq!(parameter_count(&ck), n, "{what}");
            assert_eq!(cfg.parameter_count(), n, "{what}");
        }
        if twin.exists() {
            let l = load_detailed(&twin).unwrap();
            assert_eq!(l.format, Format::Safetensors);
            assert_eq!(
                l.checkpoint, ck,
                "{what}: safetensors twin differs from model.pth"
            );
        }
        seen += 1;
    }
    eprintln!("{seen} MinkowskiEngine golden checkpoint(s) checked");
}

fn hex(v: &Value) -> u64 {
    u64::from_str_radix(v.as_str().unwrap().trim_start_matches("0x"), 16).unwrap()
}

/// The synthetic kernels equal the Python reference (tools/reference/synthetic_kernels_34c.json,
/// written by synthetic_weights.py): every kernel's key hash, the listed elements' hashes and
/// f32 bits, and the f64 sum of all its elements.
#[test]
fn synthetic_kernels_match_the_python_reference_table() {
    let path = trav_tests::repo_root().join("tools/reference/synthetic_kernels_34c.json");
    let Ok(s) = std::fs::read_to_string(&path) else {
        eprintln!("no {}: skipped", path.display());
        return;
    };
    let r: Value = serde_json::from_str(&s).unwrap();
    let gain = r["gain"].as_f64().unwrap();
    let ck = synthetic::synthetic_kernels(&MinkUNetConfig::MINKUNET34C, gain);
    let kernels = r["kernels"].as_array().unwrap();
    assert_eq!(kernels.len(), ck.tensors.len());
    assert_eq!(
        r["n_kernel_elements"].as_u64().unwrap() as usize,
        ck.tensors.values().map(|t| t.data.len()).sum::<usize>()
    );
    for k in kernels {
        let key = k["key"].as_str().unwrap();
        let t = ck.get(key).unwrap_or_else(|| panic!("{key} missing"));
        assert_eq!(t.shape, as_usizes(&k["shape"]), "{key}");
        assert_eq!(
            synthetic::fan_in(&t.shape) as u64,
            k["fan_in"].as_u64().unwrap(),
            "{key}"
        );
        let seed = synthetic::fnv1a64(key.as_bytes());
        assert_eq!(seed, hex(&k["fnv1a64"]), "{key}");
        for e in k["elements"].as_array().unwrap() {
            let i = e["i"].as_u64().unwrap();
            assert_eq!(
                synthetic::splitmix64(seed ^ i.wrapping_mul(synthetic::GOLDEN)),
                hex(&e["h"]),
                "{key}[{i}]"
            );
            assert_eq!(
                u64::from(t.data[i as usize].to_bits()),
                hex(&e["f32_bits"]),
                "{key}[{i}]"
            );
        }
        let sum: f64 = t.data.iter().map(|&x| f64::from(x)).sum();
        let want = k["sum_f64"].as_f64().unwrap();
        // numpy sums pairwise, this sums left to right: equal up to rounding.
        assert!(
            (sum - want).abs() <= 1e-9 * (t.data.len() as f64).sqrt(),
            "{key}: {sum} vs {want}"
        );
    }
}
