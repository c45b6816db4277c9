//! The shipped default model (`models/minkunet34c_v0.2.*`): its card is complete and honest,
//! its weights are the ones the card hashes, and the Rust float path reproduces the training
//! tool's own per-point probabilities on the held-out scan (fixture written by
//! `tools/train/verify_export.py`).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: fail loudly

use sha2::{Digest, Sha256};
use trav_host::cli::features::{preprocess, read_points};
use trav_host::model_card::{ModelCard, default_model};
use trav_host::reference::{FloatModel, Geometry, slice_to_points, voxelize_owned};
use trav_tests::{data, fixture};

#[test]
fn card_names_what_trav_needs_and_reports_validation_f1_of_at_least_0_9() {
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
    let f1 = card.validation["f1"].as_f64().unwrap();
    assert!(f1 >= 0.9, "validation F1 {f1}");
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
}

#[test]
fn rust_float_path_matches_the_training_tool_on_the_held_out_scan() {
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
