//! Build-time model generation: quantises the selected checkpoint with its calibration into
//! `OUT_DIR/weights.rs` (shapes, multipliers, shifts, offsets as consts) plus one aligned
//! blob per convolution (`include_bytes!`), which `trav_core::weights` includes.
//!
//! Model selection: `TRAV_MODEL=/path/M.safetensors` (or `.pth`) with `M.calib.json` and
//! the optional card `M.json` beside it (`TRAV_CALIB` overrides the calibration path);
//! otherwise the shipped `models/minkunet34c_v0.2.safetensors` when it and its calibration
//! exist; otherwise the narrow MinkowskiEngine fixture with the calibration committed in
//! `core/weights/`. No Python and no network.
//!
//! `trav-weights-gen` cannot be a build-dependency (it depends on `trav-core`, and Cargo
//! refuses the cycle), so its loader and quantisation plan are compiled here from source by
//! `#[path]`; the core's `quant.rs` and `model/config.rs` likewise.
#![allow(dead_code, unused_imports, missing_docs)]
#![allow(clippy::all, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

#[path = "../weights-gen/src/checkpoint.rs"]
mod checkpoint;
#[path = "src/model/config.rs"]
mod config;
#[path = "../weights-gen/src/dtype.rs"]
mod dtype;
#[path = "../weights-gen/src/load.rs"]
mod load;
#[path = "../weights-gen/src/pickle.rs"]
mod pickle;
#[path = "../weights-gen/src/quantize/plan.rs"]
mod plan;
#[path = "../weights-gen/src/pth.rs"]
mod pth;
#[path = "src/quant.rs"]
mod quant;
#[path = "../weights-gen/src/safetensors.rs"]
mod safetensors;

use checkpoint::Checkpoint;
use config::{ConvKind, ConvLayer, LayerId, MinkUNetConfig};
use quant::{Requant, quantize_multiplier};

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

const SHIPPED: &str = "../models/minkunet34c_v0.2.safetensors";
const FIXTURE: &str = "../tests/fixtures/minkowski/narrow_os1_64_v0.2/model.pth";
const FIXTURE_CALIB: &str = "weights/narrow_os1_64_v0.2.calib.json";

fn rq(r: &Requant) -> String {
    format!(
        "Requant {{ multiplier: {}, shift: {} }}",
        r.multiplier, r.shift
    )
}

fn main() {
    // The `defmt` derives are keyed on a cfg of their own, set here for the library only:
    // this build script compiles some of the library's files itself (without defmt), and
    // Cargo gives build scripts the package's `feature = ".."` cfgs too.
    println!("cargo::rustc-check-cfg=cfg(trav_defmt)");
    if std::env::var_os("CARGO_FEATURE_DEFMT").is_some() {
        println!("cargo::rustc-cfg=trav_defmt");
    }
    if let Err(e) = run() {
        eprintln!("trav-core build: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let t0 = std::time::Instant::now();
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").map_err(|e| e.to_string())?);
    let out = PathBuf::from(std::env::var("OUT_DIR").map_err(|e| e.to_string())?);
    println!("cargo:rerun-if-env-changed=TRAV_MODEL");
    println!("cargo:rerun-if-env-changed=TRAV_CALIB");
    for f in [
        "build.rs",
        "src/quant.rs",
        "src/model/config.rs",
        "../weights-gen/src/quantize/plan.rs",
        "../weights-gen/src/checkpoint.rs",
        "../weights-gen/src/dtype.rs",
        "../weights-gen/src/load.rs",
        "../weights-gen/src/pickle.rs",
        "../weights-gen/src/pth.rs",
        "../weights-gen/src/safetensors.rs",
        "../models",
        FIXTURE_CALIB,
    ] {
        println!("cargo:rerun-if-changed={}", manifest.join(f).display());
    }
    let (model, calib) = match std::env::var_os("TRAV_MODEL") {
        Some(m) => {
            let m = PathBuf::from(m);
            let c = std::env::var_os("TRAV_CALIB")
                .map(PathBuf::from)
                .unwrap_or_else(|| plan::sidecars(&m).0);
            (m, c)
        }
        None => {
            let shipped = manifest.join(SHIPPED);
            let sc = plan::sidecars(&shipped).0;
            if shipped.exists() && sc.exists() {
                (shipped, sc)
            } else {
                if shipped.exists() {
                    println!(
                        "cargo:warning=shipped model has no {}; building the narrow fixture",
                        sc.display()
                    );
                }
                (manifest.join(FIXTURE), manifest.join(FIXTURE_CALIB))
            }
        }
    };
    let card = plan::sidecars(&model).1;
    for f in [&model, &calib, &card] {
        println!("cargo:rerun-if-changed={}", f.display());
    }
    let ck = load::load(&model).map_err(|e| format!("{}: {e:#}", model.display()))?;
    let cfg = plan::config_from_checkpoint(&ck)?;
    let cal: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&calib).map_err(|e| format!("calibration {}: {e}", calib.display()))?,
    )
    .map_err(|e| format!("{}: {e}", calib.display()))?;
    let ranges = plan::ranges_from_json(&cal)?;
    let cardv: Option<serde_json::Value> = std::fs::read(&card)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    let p = plan::plan(&ck, &cfg, &ranges, plan::card_threshold(cardv.as_ref()))?;
    // Voxel size of the model card (the fixture fallback has no card: it is the 0.2 m one).
    let voxel = cardv
        .as_ref()
        .and_then(|v| v.get("voxel_size"))
        .and_then(serde_json::Value::as_f64)
        .unwrap_or(0.2);
    let src = emit(&p, &out, &model, voxel)?;
    std::fs::write(out.join("weights.rs"), src).map_err(|e| e.to_string())?;
    println!(
        "cargo:rustc-env=TRAV_MODEL_BUILD_MS={}",
        t0.elapsed().as_millis()
    );
    Ok(())
}

fn emit(p: &plan::Plan, out: &Path, model: &Path, voxel: f64) -> Result<String, String> {
    let mut s = String::new();
    let c = &p.config;
    let w = |s: &mut String, t: String| s.push_str(&t);
    w(
        &mut s,
        format!(
            "// Generated by trav-core/build.rs from {}. Do not edit.\n",
            model.display()
        ),
    );
    w(
        &mut s,
        format!(
            "/// Source checkpoint of the generated model.\npub const MODEL_PATH: &str = {:?};\n",
            model.display().to_string()
        ),
    );
    w(
        &mut s,
        format!(
            "/// Architecture.\npub const CONFIG: MinkUNetConfig = MinkUNetConfig {{ layers: {:?}, planes: {:?}, init_dim: {}, in_channels: {}, out_channels: {} }};\n",
            c.layers, c.planes, c.init_dim, c.in_channels, c.out_channels
        ),
    );
    w(
        &mut s,
        format!(
            "/// Decision threshold (probability) of the model card.\npub const THRESHOLD: f64 = {:?};\n",
            p.threshold
        ),
    );
    w(
        &mut s,
        format!(
            "/// Voxel size (metres) the model was trained at, from its card.\npub const VOXEL_SIZE: f64 = {voxel:?};\n"
        ),
    );
    let mut total = 0usize;
    let mut convs = String::new();
    for (i, q) in p.convs.iter().enumerate() {
        let bytes: Vec<u8> = q.packed.iter().map(|&b| b as u8).collect();
        total += bytes.len();
        let f = format!("w{i}.bin");
        std::fs::write(out.join(&f), &bytes).map_err(|e| e.to_string())?;
        w(
            &mut s,
            format!(
                "static W{i}: &Aligned<[u8; {}]> = &Aligned(*include_bytes!(concat!(env!(\"OUT_DIR\"), \"/{f}\")));\n",
                bytes.len()
            ),
        );
        let rqs: Vec<String> = q.requant.iter().map(rq).collect();
        w(
            &mut s,
            format!(
                "static RQ{i}: [Requant; {}] = [{}];\n",
                rqs.len(),
                rqs.join(", ")
            ),
        );
        w(
            &mut s,
            format!("static B{i}: [i32; {}] = {:?};\n", q.bias.len(), q.bias),
        );
        let _ = write!(
            convs,
            "    // {}\n    QConv {{ k: {}, c_in: {}, c_out: {}, params: ConvParams {{ input_offset: {}, output_offset: {}, act_min: {}, act_max: {} }}, requant: &RQ{i}, bias: &B{i}, packed: &W{i}.0 }},\n",
            q.name,
            q.layer.kind.kernel_volume(),
            q.layer.c_in,
            q.layer.c_out,
            q.input_offset,
            q.output_offset,
            q.act_min,
            q.act_max
        );
    }
    w(
        &mut s,
        format!(
            "/// Convolutions in state-dict order.\npub static CONVS: [QConv<'static>; {}] = [\n{convs}];\n",
            p.convs.len()
        ),
    );
    let adds: Vec<String> = p
        .adds
        .iter()
        .map(|a| {
            format!(
                "    // {}\n    AddParams {{ a_offset: {}, a_requant: {}, b_offset: {}, b_requant: {}, left_shift: {}, out_requant: {}, output_offset: {}, act_min: {}, act_max: 127 }},\n",
                a.name,
                a.a_offset,
                rq(&a.a_requant),
                a.b_offset,
                rq(&a.b_requant),
                a.left_shift,
                rq(&a.out_requant),
                a.output_offset,
                a.output_offset.clamp(-128, 127)
            )
        })
        .collect();
    w(
        &mut s,
        format!(
            "/// Residual additions.\npub static ADDS: [AddParams; {}] = [\n{}];\n",
            adds.len(),
            adds.concat()
        ),
    );
    let cats: Vec<String> = p
        .concats
        .iter()
        .map(|a| {
            format!(
                "    ConcatParams {{ a_offset: {}, a_requant: {}, b_offset: {}, b_requant: {}, output_offset: {} }},\n",
                a.a_offset,
                rq(&a.a_requant),
                a.b_offset,
                rq(&a.b_requant),
                a.output_offset
            )
        })
        .collect();
    w(
        &mut s,
        format!(
            "/// Decoder concatenations.\npub static CONCATS: [ConcatParams; {}] = [\n{}];\n",
            cats.len(),
            cats.concat()
        ),
    );
    let lrq: Vec<String> = p.logit_requant.iter().map(rq).collect();
    w(
        &mut s,
        format!(
            "static LOGIT_RQ: [Requant; {}] = [{}];\n",
            lrq.len(),
            lrq.join(", ")
        ),
    );
    w(
        &mut s,
        format!("/// Bytes of packed weights.\npub const WEIGHT_BYTES: usize = {total};\n"),
    );
    w(
        &mut s,
        format!(
            "/// The generated model.\npub static MODEL: QuantizedModel<'static> = QuantizedModel {{ config: CONFIG, input_inv_scale: [{:?}f32, {:?}f32], input_zero_point: {}, convs: &CONVS, adds: &ADDS, concats: &CONCATS, logit_requant: &LOGIT_RQ, logit_zero_point: {}, sigmoid_lut: {:?}, threshold_u8: {} }};\n",
            p.input_inv_scale[0],
            p.input_inv_scale[1],
            p.input_zero_point,
            p.logit_zero_point,
            p.sigmoid_lut,
            p.threshold_u8
        ),
    );
    Ok(s)
}
