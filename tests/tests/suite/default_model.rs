//! The shipped default model (`models/minkunet34c_v0.2.*`): its card is complete and honest,
//! its weights are the ones the card hashes, and the Rust float path reproduces the training
//! tool's own per-point probabilities on a bundled scan (fixture written by
//! `tools/train/verify_export.py`).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: fail loudly

use sha2::{Digest, Sha256};
use trav_host::model_card::{ModelCard, default_model};
use trav_host::pipeline::preprocess::{preprocess, read_points};
use trav_host::reference::{FloatModel, Geometry, slice_to_points, voxelize_owned};
use trav_tests::{data, fixture};

/// The card is complete, its weights are the ones it hashes, and it claims what its training
/// allows: trained by `tools/train/folds.sh all` on every labelled scan, it has no validation
/// or held-out figure of its own; its recipe's leave-one-sequence-out figures are recorded
/// instead (`tools/train/cv_card.py`), a fold per KITTI sequence it trained on, and its
/// threshold is the median of the thresholds those folds chose without their own scans.
/// It also records its recipe's off-road check (`tools/train/offroad.sh`), ahead of Patchwork++.
#[test]
fn card_names_what_trav_needs_and_reports_its_recipes_cross_validation() {
    let weights = default_model();
    let card = ModelCard::beside(&weights)
        .unwrap()
        .expect("the default model has a card");
    assert_eq!(card.architecture, "MinkUNet34C");
    assert_eq!(card.voxel_size, 0.2);
    assert!(card.threshold > 0.0 && card.threshold < 1.0);
    assert_eq!(card.preprocessing.crop_radius_m, 45.0);
    assert_eq!(card.preprocessing.normal_radius_m, 0.15);
    assert_eq!(card.preprocessing.normal_max_nn, 40);
    assert!(!card.training_data.is_empty());
    let bytes = std::fs::read(&weights).unwrap();
    let digest: String = Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert_eq!(
        Some(digest),
        card.sha256,
        "weights differ from the card's sha256"
    );

    let raw: serde_json::Value =
        serde_json::from_slice(&std::fs::read(weights.with_extension("json")).unwrap()).unwrap();
    assert!(raw.get("validation").is_none() && raw["held_out"].is_null());
    let cv = &raw["cross_validation"];
    let folds = cv["folds"].as_array().expect("cross_validation.folds");
    let mut trained: Vec<&str> = card
        .training_data
        .iter()
        .filter_map(|s| s.strip_prefix("semantickitti/")?.split('/').next())
        .collect();
    trained.dedup();
    let scored: Vec<&str> = folds
        .iter()
        .map(|f| f["sequence"].as_str().unwrap())
        .collect();
    // Exactly one fold per KITTI sequence it trained on, in order.
    assert_eq!(scored, trained, "folds against the trained sequences");
    assert!(
        cv.get("folds_not_run")
            .is_none_or(|v| v.as_array().is_some_and(|a| a.is_empty())),
        "{}",
        cv["folds_not_run"]
    );
    let f1: Vec<f64> = folds.iter().map(|f| f["f1"].as_f64().unwrap()).collect();
    let mean = f1.iter().sum::<f64>() / f1.len() as f64;
    assert!((mean - cv["f1_mean"].as_f64().unwrap()).abs() < 1e-9);
    assert!(mean >= 0.9, "cross-validated F1 {mean}");
    let mut t: Vec<f64> = folds
        .iter()
        .map(|f| f["threshold"].as_f64().unwrap())
        .collect();
    t.sort_by(f64::total_cmp);
    let median = (t[(t.len() - 1) / 2] + t[t.len() / 2]) / 2.0;
    assert!(
        (card.threshold - median).abs() < 1e-6,
        "threshold {}",
        card.threshold
    );

    // The off-road check of its recipe (tools/train/offroad.sh): trained on KITTI alone,
    // threshold chosen on those KITTI scans, scored on the RELLIS-3D scan; the figure the
    // next candidate recipe is held to (cv_compare.py --offroad). It must be there, be
    // consistent with itself, and be ahead of Patchwork++ on that scan.
    let off = &raw["offroad"];
    let num = |k: &str| {
        off[k]
            .as_f64()
            .unwrap_or_else(|| panic!("offroad.{k} in {off}"))
    };
    assert_eq!(off["scans"].as_u64(), Some(1), "{off}");
    let (p, r, f) = (num("precision"), num("recall"), num("f1"));
    assert!(
        (2.0 * p * r / (p + r) - f).abs() < 1e-9,
        "F1 of P and R: {off}"
    );
    assert!(
        num("oracle_f1") >= f,
        "the scan's own optimum is at least {f}"
    );
    assert!(num("threshold") > 0.0 && num("threshold") < 1.0);
    assert!(
        f > num("baseline_f1"),
        "off-road F1 {f} behind Patchwork++ {}",
        num("baseline_f1")
    );
    assert!(
        off["command"]
            .as_str()
            .is_some_and(|c| c.contains("offroad.sh")),
        "{off}"
    );
}

#[test]
fn rust_float_path_matches_the_training_tool_on_a_bundled_scan() {
    let weights = default_model();
    let card = ModelCard::beside(&weights).unwrap().unwrap();
    let ck = trav_weights_gen::load(&weights).unwrap();
    let (_, config) = trav_weights_gen::detect_architecture(&ck).unwrap();
    let model = FloatModel::from_checkpoint(config, &ck).unwrap();
    let points = read_points(&data("semantickitti/sequences/00/velodyne/000002.bin")).unwrap();
    let (features, _, _) = preprocess(&points, &Default::default()).unwrap();
    let vox = voxelize_owned(&points, &features, card.voxel_size).unwrap();
    let geom = Geometry::build(&vox.coords).unwrap();
    let out = model.forward(&geom, &vox.feature_matrix(), false).unwrap();
    let probs = slice_to_points(&out.probs, &vox.point_to_voxel);

    let stem = "model/minkunet34c_v0.2_data_semantickitti_sequences_00_velodyne_000002";
    let idx = trav_host::io::npy::read(&fixture(&format!("{stem}_index.npy"))).unwrap();
    let want = trav_host::io::npy::read(&fixture(&format!("{stem}_prob.npy"))).unwrap();
    let idx = idx.to_i64().unwrap();
    let want = want.to_f32().unwrap();
    assert_eq!(idx.len(), want.len());
    assert!(idx.len() > 10_000);
    let mut worst = 0f32;
    for (&i, &w) in idx.iter().zip(&want) {
        let got = probs[usize::try_from(i).unwrap()];
        worst = worst.max((got - w).abs());
    }
    println!(
        "max |p_rust - p_training| over {} points: {worst:e}",
        idx.len()
    );
    assert!(worst <= 1e-4, "max difference {worst}");
}

/// A card named as the model (`--model models/minkunet34c_v0.5.json`, the Python package's
/// `model=`) runs its weights (the previous default's, `minkunet34c_v0.2-r1.safetensors`)
/// with the card's voxel size, threshold and calibration, in both engines, and the int8
/// engine agrees with the float one there; the default weights named directly still take
/// the model compiled into the core.
#[test]
fn the_0_5_m_card_runs_its_weights_with_its_own_settings() {
    use trav_host::pipeline::network::{Network, int8_model};
    use trav_host::pipeline::resolve_model;
    let models = default_model().parent().unwrap().to_path_buf();
    let card = models.join("minkunet34c_v0.5.json");
    let run = resolve_model(Some(&card), None, None).unwrap();
    assert_eq!(
        run.model.canonicalize().unwrap(),
        models
            .join("minkunet34c_v0.2-r1.safetensors")
            .canonicalize()
            .unwrap()
    );
    assert_eq!(run.voxel, 0.5);
    assert_eq!(run.threshold, 0.714);
    assert_eq!(
        run.calibration,
        Some(models.join("minkunet34c_v0.5.calib.json"))
    );
    assert!(run.int8_takes_threshold);

    let int8 = Network::for_run("int8", &run, None).unwrap();
    assert!(
        matches!(int8, Network::Int8(Some(_), _, None)),
        "a card with its own calibration is quantised at run time, not the compiled-in model"
    );
    assert!(
        (int8.threshold() - 0.714).abs() < 1e-6,
        "{}",
        int8.threshold()
    );
    let float = Network::for_run("float", &run, None).unwrap();
    assert_eq!(float.threshold(), 0.714);

    let points = read_points(&data("semantickitti/sequences/00/velodyne/000002.bin")).unwrap();
    let exec = trav_host::threads::Threads::new(2);
    let pre = Default::default();
    let a = int8.predict(&points, &pre, run.voxel, &exec).unwrap();
    let b = float.predict(&points, &pre, run.voxel, &exec).unwrap();
    let (mut same, mut kept) = (0usize, 0usize);
    for (x, y) in a.labels.iter().zip(&b.labels) {
        if *y != 255 {
            kept += 1;
            same += usize::from(x == y);
        }
    }
    let agreement = same as f64 / kept as f64;
    assert!(kept > 100_000 && agreement >= 0.995, "{same} / {kept}");
    // The card's calibration, not the one beside the weights, made those probabilities.
    let beside = Network::load("int8", &run.model, None, None, Some(0.714)).unwrap();
    let c = beside.predict(&points, &pre, run.voxel, &exec).unwrap();
    assert_ne!(a.probs_u8, c.probs_u8);

    // The default weights by name: the compiled-in model, at its own threshold.
    let default = resolve_model(None, None, None).unwrap();
    assert!(!default.int8_takes_threshold && default.calibration.is_none());
    assert!(int8_model(&default.model, None, None).unwrap().is_none());
}
