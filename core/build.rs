//! Build-time model generation: quantises the selected checkpoint with its calibration into
//! `OUT_DIR/weights.rs` (shapes, multipliers, shifts, offsets as consts) plus one aligned
//! blob per convolution (`include_bytes!`), which `trav_core::weights` includes.
//!
//! Model selection: `TRAV_MODEL=/path/M.safetensors` (or `.pth`) with `M.calib.json` and
//! the optional card `M.json` beside it (`TRAV_CALIB` overrides the calibration path), or
//! `TRAV_MODEL=/path/card.json`, a model card whose `weights` and `calibration` fields name
//! the files beside it and whose voxel size and threshold are built in
//! (`models/minkunet34c_v0.5.json`: the shipped weights at 0.5 m); otherwise the shipped `models/minkunet34c_v0.2.safetensors` when it and its calibration
//! exist; otherwise the narrow MinkowskiEngine fixture with the calibration committed in
//! `core/weights/`. No Python and no network.
//!
//! The loader and the quantisation plan are `trav-weights-gen`'s library and the formats are
//! `trav-spec`'s, both ordinary build-dependencies (neither depends on this crate), so Cargo
//! rebuilds and reruns this script when either changes. The inputs are tracked here: the
//! selected model, its calibration and card (the card's folder when it has none), `models/`
//! while no `TRAV_MODEL` is set (a model appearing there changes the selection), `TRAV_MODEL`,
//! and `TRAV_CALIB` while `TRAV_MODEL` is set. The generated
//! file records the format (`trav_spec::LAYOUT_NAME` / `LAYOUT_VERSION`, checked by the core
//! at compile time) and the SHA-256 of the model and calibration it came from.

use sha2::{Digest, Sha256};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use trav_spec::quant::Requant;
use trav_weights_gen::quantize::{Plan, card_threshold, is_card, load_plan_with, sidecars};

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
    // The `defmt` derives of the library are keyed on a cfg of their own, set here.
    println!("cargo::rustc-check-cfg=cfg(trav_defmt)");
    if std::env::var_os("CARGO_FEATURE_DEFMT").is_some() {
        println!("cargo::rustc-cfg=trav_defmt");
    }
    if let Err(e) = run() {
        eprintln!("trav-core build: {e}");
        std::process::exit(1);
    }
}

/// What to build: the checkpoint, its calibration, and its card.
struct Selection {
    model: PathBuf,
    calib: PathBuf,
    card: PathBuf,
    /// Whether the card was named (`TRAV_MODEL=card.json`): its threshold is built in, not
    /// the one of the card beside the weights.
    named_card: bool,
}

/// The weights and calibration a named card gives (`weights` / `calibration`, beside it).
fn from_card(card: &Path) -> Result<(PathBuf, Option<PathBuf>), String> {
    let v: serde_json::Value = serde_json::from_slice(
        &std::fs::read(card).map_err(|e| format!("{}: {e}", card.display()))?,
    )
    .map_err(|e| format!("{}: {e}", card.display()))?;
    let dir = card.parent().unwrap_or(Path::new("."));
    let field = |k: &str| {
        v.get(k)
            .and_then(serde_json::Value::as_str)
            .map(|f| dir.join(f))
    };
    let model = field("weights").unwrap_or_else(|| card.with_extension("safetensors"));
    Ok((model, field("calibration")))
}

/// The model to build, printing the `rerun-if` lines of the selection.
fn select(manifest: &Path) -> Result<Selection, String> {
    println!("cargo:rerun-if-env-changed=TRAV_MODEL");
    if let Some(m) = std::env::var_os("TRAV_MODEL") {
        // TRAV_CALIB is read only with TRAV_MODEL.
        println!("cargo:rerun-if-env-changed=TRAV_CALIB");
        let m = PathBuf::from(m);
        let user_calib = std::env::var_os("TRAV_CALIB").map(PathBuf::from);
        if is_card(&m) {
            let (model, card_calib) = from_card(&m)?;
            let calib = user_calib
                .or(card_calib)
                .unwrap_or_else(|| sidecars(&model).0);
            return Ok(Selection {
                model,
                calib,
                card: m,
                named_card: true,
            });
        }
        let (side_calib, card) = sidecars(&m);
        return Ok(Selection {
            calib: user_calib.unwrap_or(side_calib),
            model: m,
            card,
            named_card: false,
        });
    }
    println!(
        "cargo:rerun-if-changed={}",
        manifest.join("../models").display()
    );
    let shipped = manifest.join(SHIPPED);
    let (sc, card) = sidecars(&shipped);
    if shipped.exists() && sc.exists() {
        return Ok(Selection {
            model: shipped,
            calib: sc,
            card,
            named_card: false,
        });
    }
    if shipped.exists() {
        println!(
            "cargo:warning=shipped model has no {}; building the narrow fixture",
            sc.display()
        );
    }
    let model = manifest.join(FIXTURE);
    let card = sidecars(&model).1;
    Ok(Selection {
        model,
        calib: manifest.join(FIXTURE_CALIB),
        card,
        named_card: false,
    })
}

/// Lower-case hex SHA-256 of a file.
fn sha256_hex(path: &Path) -> Result<String, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut s = String::with_capacity(64);
    for b in Sha256::digest(&bytes) {
        let _ = write!(s, "{b:02x}");
    }
    Ok(s)
}

fn run() -> Result<(), String> {
    let t0 = std::time::Instant::now();
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").map_err(|e| e.to_string())?);
    let out = PathBuf::from(std::env::var("OUT_DIR").map_err(|e| e.to_string())?);
    let Selection {
        model,
        calib,
        card,
        named_card,
    } = select(&manifest)?;
    // A missing path would rerun the script on every build: for a model without a card,
    // watch the folder it would appear in.
    let card_watch = match card.parent() {
        Some(dir) if !card.exists() => dir.to_path_buf(),
        _ => card.clone(),
    };
    for f in [&model, &calib, &card_watch] {
        println!("cargo:rerun-if-changed={}", f.display());
    }
    let mut p = load_plan_with(&model, Some(&calib)).map_err(|e| format!("{e:#}"))?;
    let cardv: Option<serde_json::Value> = std::fs::read(&card)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    if named_card {
        // The plan took the threshold of the card beside the weights; the named card's wins.
        p.set_threshold(card_threshold(cardv.as_ref()));
    }
    // Voxel size of the model card (the fixture fallback has no card: it is the 0.2 m one).
    let voxel = cardv
        .as_ref()
        .and_then(|v| v.get("voxel_size"))
        .and_then(serde_json::Value::as_f64)
        .unwrap_or(0.2);
    let digests = [sha256_hex(&model)?, sha256_hex(&calib)?];
    let src = emit(&p, &out, &model, voxel, &digests)?;
    std::fs::write(out.join("weights.rs"), src).map_err(|e| e.to_string())?;
    println!(
        "cargo:rustc-env=TRAV_MODEL_BUILD_MS={}",
        t0.elapsed().as_millis()
    );
    Ok(())
}

fn emit(
    p: &Plan,
    out: &Path,
    model: &Path,
    voxel: f64,
    [model_sha, calib_sha]: &[String; 2],
) -> Result<String, String> {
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
            "/// Architecture.\npub const CONFIG: MinkUNetConfig = MinkUNetConfig {{ layers: {:?}, planes: {:?}, init_dim: {}, in_channels: {}, out_channels: {}, activation_bytes: {}, weight_bytes: {} }};\n",
            c.layers,
            c.planes,
            c.init_dim,
            c.in_channels,
            c.out_channels,
            c.activation_bytes,
            c.weight_bytes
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
    w(
        &mut s,
        format!(
            "/// Model format of this file (`trav_spec::LAYOUT_NAME`).\npub const GENERATED_LAYOUT_NAME: &str = {:?};\n/// Its version (`trav_spec::LAYOUT_VERSION` when generated); the core checks it at compile time.\npub const GENERATED_LAYOUT: u32 = {};\n/// SHA-256 (hex) of the source checkpoint file.\npub const MODEL_SHA256: &str = {model_sha:?};\n/// SHA-256 (hex) of the calibration file.\npub const CALIB_SHA256: &str = {calib_sha:?};\n",
            trav_spec::LAYOUT_NAME,
            trav_spec::LAYOUT_VERSION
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
            "/// The generated model.\npub static MODEL: QuantizedModel<'static> = QuantizedModel {{ config: CONFIG, input_inv_scale: [{:?}f32, {:?}f32], input_zero_point: {}, convs: &CONVS, adds: &ADDS, concats: &CONCATS, logit_requant: &LOGIT_RQ, logit_zero_point: {}, sigmoid_lut: {:?}, threshold_u8: {}, logit_acc_scale: {:?}f64, threshold_acc: {:?} }};\n",
            p.input_inv_scale[0],
            p.input_inv_scale[1],
            p.input_zero_point,
            p.logit_zero_point,
            p.sigmoid_lut,
            p.threshold_u8,
            p.logit_acc_scale,
            p.threshold_acc
        ),
    );
    Ok(s)
}
