//! The `weights-gen` binary end to end: exit status and named problems.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::{Command, Output};

use trav_weights_gen::{DType, Tensor, load, load_detailed, safetensors};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/weights")
        .join(name)
}

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_weights-gen"))
        .args(args)
        .output()
        .unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("trav-weights-cli-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn inspect_reports_architecture_parameters_and_layers() {
    let o = run(&["inspect", fixture("tiny_minkunet.pth").to_str().unwrap()]);
    let s = text(&o);
    assert!(o.status.success(), "{s}");
    for needle in [
        "format:        PyTorch zip (.pth)",
        "dtypes:        float32",
        "architecture:  custom (layers [1, 1, 1, 1, 1, 1, 1, 1], planes [4, 8, 8, 8, 8, 8, 4, 4]",
        "parameters:    27749",
        "block2.0.downsample.0",
        "kernel [4, 8]",
        "validation:    ok",
    ] {
        assert!(s.contains(needle), "{needle} not in:\n{s}");
    }
}

#[test]
fn convert_then_inspect_f16() {
    let out = tmp("tiny.safetensors");
    let o = run(&[
        "convert",
        fixture("tiny_minkunet.pth").to_str().unwrap(),
        out.to_str().unwrap(),
        "--f16",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let l = load_detailed(&out).unwrap();
    assert_eq!(l.distinct_dtypes(), vec![DType::F16]);
    assert_eq!(
        l.metadata.get("trav.arch").map(String::as_str),
        Some("custom")
    );
    let o = run(&["inspect", out.to_str().unwrap()]);
    assert!(
        o.status.success() && text(&o).contains("dtypes:        float16"),
        "{}",
        text(&o)
    );
}

#[test]
fn invalid_checkpoints_exit_non_zero_naming_every_problem() {
    let mut c = load(&fixture("tiny_minkunet.pth")).unwrap();
    c.tensors.remove("bntr5.bn.running_mean").unwrap();
    c.insert("aux.head.kernel", Tensor::new(vec![1, 1], vec![0.0]));
    c.insert(
        "block3.0.conv2.kernel",
        Tensor::new(vec![27, 8, 7], vec![0.0; 27 * 8 * 7]),
    );
    let bad = tmp("bad.safetensors");
    safetensors::write(&c, &bad, DType::F32, &BTreeMap::new()).unwrap();
    for cmd in [
        vec!["inspect", bad.to_str().unwrap()],
        vec![
            "convert",
            bad.to_str().unwrap(),
            tmp("never.safetensors").to_str().unwrap(),
        ],
    ] {
        let o = run(&cmd);
        let s = text(&o);
        assert_eq!(o.status.code(), Some(1), "{cmd:?}: {s}");
        for needle in [
            "missing:     bntr5.bn.running_mean",
            "unexpected:  aux.head.kernel",
            "block3.0.conv2.kernel: expected [27, 8, 8], found [27, 8, 7]",
        ] {
            assert!(s.contains(needle), "{cmd:?}: {needle} not in:\n{s}");
        }
    }
    assert!(
        !tmp("never.safetensors").exists(),
        "no output for an invalid checkpoint"
    );
    // Not a MinkUNet at all, and not a checkpoint at all.
    let o = run(&[
        "convert",
        fixture("tiny_f32.pth").to_str().unwrap(),
        tmp("x.safetensors").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o).contains("no MinkUNet architecture found"),
        "{}",
        text(&o)
    );
    let o = run(&["inspect", fixture("bad_opcode.pth").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o).contains("unsupported pickle opcode"),
        "{}",
        text(&o)
    );
}

#[test]
fn synth_writes_a_valid_family_member() {
    let out = tmp("synth14a.safetensors");
    let o = run(&[
        "synth",
        "--arch",
        "MinkUNet14A",
        "--out",
        out.to_str().unwrap(),
        "--seed",
        "3",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let o = run(&["inspect", out.to_str().unwrap()]);
    let s = text(&o);
    assert!(o.status.success(), "{s}");
    assert!(
        s.contains("architecture:  MinkUNet14A") && s.contains("validation:    ok"),
        "{s}"
    );
    let o = run(&[
        "synth",
        "--arch",
        "MinkUNet99",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && text(&o).contains("unknown architecture"),
        "{}",
        text(&o)
    );
}
