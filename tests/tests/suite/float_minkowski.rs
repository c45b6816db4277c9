//! The float reference MinkUNet (`trav_host::reference`) against MinkowskiEngine on the golden
//! fixtures under `tests/fixtures/minkowski/*/`: per voxel sigmoid within 1e-4 absolute and
//! logits within 1e-3 relative (relative to `max(|z|, 1)`) of `voxel_logits.npy`, per point within 1e-4 of
//! `point_probs.npy`. Narrow-member fixtures carry `model.pth`; MinkUNet34C fixtures carry
//! BN tensors and `final.bias` (`bn_and_bias.pth`) with kernels from the synthetic spec.
//!
//! Also internal checks that need no fixture: sparse convolution over every kernel-map kind
//! against a direct coordinate-lookup convolution, and named errors for bad checkpoints.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: fail loudly

use std::collections::HashMap;
use std::path::Path;
use trav_core::Point;
use trav_core::model::MinkUNetConfig;
use trav_core::voxel::VoxelCoord;
use trav_host::io::npy;
use trav_host::reference::{self, Features, FloatModel, Geometry, model::sparse_conv};
use trav_weights_gen::Checkpoint;

fn fixture_dirs() -> Vec<std::path::PathBuf> {
    let Ok(rd) = std::fs::read_dir(trav_tests::fixture("minkowski")) else {
        return Vec::new();
    };
    let mut dirs: Vec<_> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("voxel_logits.npy").is_file())
        .collect();
    dirs.sort();
    dirs
}

fn config_of(meta: &serde_json::Value) -> MinkUNetConfig {
    let arr = |k: &str| -> Vec<u64> {
        meta[k]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap())
            .collect()
    };
    let l = arr("layers");
    let p = arr("planes");
    MinkUNetConfig {
        layers: core::array::from_fn(|i| l[i] as u8),
        planes: core::array::from_fn(|i| p[i] as u16),
        init_dim: meta["init_dim"].as_u64().unwrap() as u16,
        in_channels: meta["in_channels"].as_u64().unwrap() as u16,
        out_channels: meta["out_channels"].as_u64().unwrap() as u16,
        activation_bytes: 1,
        weight_bytes: 1,
    }
}

fn checkpoint_of(dir: &Path, cfg: &MinkUNetConfig) -> Checkpoint {
    for name in ["model.pth", "model.safetensors"] {
        if dir.join(name).is_file() {
            return trav_weights_gen::load(&dir.join(name)).unwrap();
        }
    }
    let bn = ["bn_and_bias.pth", "bn_and_bias.safetensors"]
        .iter()
        .map(|n| dir.join(n))
        .find(|p| p.is_file())
        .unwrap_or_else(|| panic!("{dir:?}: no checkpoint"));
    let base = trav_weights_gen::load(&bn).unwrap();
    let mut ck = trav_weights_gen::synthetic::synthetic_kernels(cfg, 2.0);
    for (k, t) in base.tensors {
        ck.insert(k, t);
    }
    ck
}

fn check_dir(dir: &Path) {
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("meta.json")).unwrap()).unwrap();
    let cfg = config_of(&meta);
    let v = meta["voxel_size"].as_f64().unwrap();
    let model = FloatModel::from_checkpoint(cfg, &checkpoint_of(dir, &cfg)).unwrap();
    let p = npy::read(&dir.join("points.npy"))
        .unwrap()
        .to_f32()
        .unwrap();
    let pts: Vec<Point> = p
        .chunks_exact(3)
        .map(|c| Point::new(c[0], c[1], c[2]))
        .collect();
    let f = npy::read(&dir.join("features.npy"))
        .unwrap()
        .to_f32()
        .unwrap();
    let feats: Vec<[f32; 2]> = f.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
    let vox = reference::voxelize_owned(&pts, &feats, v).unwrap();
    let geom = Geometry::build(&vox.coords).unwrap();
    let out = model.forward(&geom, &vox.feature_matrix(), false).unwrap();

    let me_c = npy::read(&dir.join("voxel_coords.npy"))
        .unwrap()
        .to_i64()
        .unwrap();
    let me_logits = npy::read(&dir.join("voxel_logits.npy"))
        .unwrap()
        .to_f32()
        .unwrap();
    let me_index: HashMap<VoxelCoord, usize> = me_c
        .chunks_exact(3)
        .enumerate()
        .map(|(i, c)| (VoxelCoord::new(c[0] as i32, c[1] as i32, c[2] as i32), i))
        .collect();
    assert_eq!(me_index.len(), vox.coords.len(), "{dir:?}: voxel count");
    let (mut worst_p, mut worst_rel, mut worst_abs) = (0.0f32, 0.0f32, 0.0f32);
    for (i, c) in vox.coords.iter().enumerate() {
        let j = me_index[c];
        let (ours, theirs) = (out.logits.data[i], me_logits[j]);
        let sig = |z: f32| 1.0 / (1.0 + (-z).exp());
        worst_p = worst_p.max((sig(ours) - sig(theirs)).abs());
        // Relative error, with |z| floored at 1: near z = 0 a relative bound is meaningless
        // (there the sigmoid bound above is the binding one).
        let rel = (ours - theirs).abs() / theirs.abs().max(1.0);
        worst_rel = worst_rel.max(rel);
        worst_abs = worst_abs.max((ours - theirs).abs());
    }
    let point_probs = reference::slice_to_points(&out.probs, &vox.point_to_voxel);
    let me_pp = npy::read(&dir.join("point_probs.npy"))
        .unwrap()
        .to_f32()
        .unwrap();
    assert_eq!(me_pp.len(), point_probs.len());
    let mut worst_pt = 0.0f32;
    for (a, b) in point_probs.iter().zip(&me_pp) {
        assert_eq!(a.is_nan(), b.is_nan());
        if !a.is_nan() {
            worst_pt = worst_pt.max((a - b).abs());
        }
    }
    println!(
        "{}: {} voxels, max |dsigmoid| {worst_p:e}, max rel dlogit {worst_rel:e} (abs {worst_abs:e}), max |dp| per point {worst_pt:e}",
        dir.display(),
        vox.coords.len()
    );
    assert!(worst_p <= 1e-4, "{dir:?}: sigmoid off by {worst_p}");
    assert!(
        worst_rel <= 1e-3,
        "{dir:?}: logits off by {worst_rel} relative"
    );
    assert!(
        worst_pt <= 1e-4,
        "{dir:?}: point probabilities off by {worst_pt}"
    );
}

#[test]
fn float_forward_equals_minkowski_on_fixtures() {
    let dirs = fixture_dirs();
    if dirs.is_empty() {
        eprintln!("no MinkowskiEngine fixtures under tests/fixtures/minkowski: nothing compared");
        return;
    }
    for d in &dirs {
        check_dir(d);
    }
}

/// A cloud with negative coordinates and clustered voxels.
fn cloud(n: usize, seed: u64) -> Vec<VoxelCoord> {
    let mut st = seed;
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::new();
    while out.len() < n {
        st = st
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let c = VoxelCoord::new(
            ((st >> 20) % 33) as i32 - 17,
            ((st >> 30) % 29) as i32 - 14,
            ((st >> 40) % 7) as i32 - 3,
        );
        if seen.insert(c) {
            out.push(c);
        }
    }
    out
}

fn rand_vec(n: usize, seed: u64) -> Vec<f32> {
    let mut st = seed;
    (0..n)
        .map(|_| {
            st = st
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((st >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Direct sparse convolution from coordinates: output at `oc` sums `W[j]^T x[ic]` over the
/// kernel offsets `j` whose input coordinate `ic = oc + off(j)` exists (down/sub-manifold),
/// or, for the transposed case, over the coarse parent.
fn direct(
    out_coords: &[VoxelCoord],
    in_coords: &[VoxelCoord],
    x: &[f32],
    w: &[f32],
    (n, s, transposed): (i32, i32, bool),
    (ci, co): (usize, usize),
) -> Vec<f32> {
    let idx: HashMap<VoxelCoord, usize> =
        in_coords.iter().enumerate().map(|(i, &c)| (c, i)).collect();
    let k = (n * n * n) as usize;
    let mut y = vec![0.0f32; out_coords.len() * co];
    for (o, oc) in out_coords.iter().enumerate() {
        for j in 0..k {
            let (ix, iy, iz) = ((j as i32) % n, (j as i32 / n) % n, j as i32 / (n * n));
            let c = if n % 2 == 1 { n / 2 } else { 0 };
            let off = [(ix - c) * s, (iy - c) * s, (iz - c) * s];
            let ic = if transposed {
                VoxelCoord::new(oc.x - off[0], oc.y - off[1], oc.z - off[2])
            } else {
                VoxelCoord::new(oc.x + off[0], oc.y + off[1], oc.z + off[2])
            };
            if let Some(&i) = idx.get(&ic) {
                for a in 0..ci {
                    for b in 0..co {
                        y[o * co + b] += x[i * ci + a] * w[(j * ci + a) * co + b];
                    }
                }
            }
        }
    }
    y
}

#[test]
fn sparse_conv_matches_direct_convolution_on_every_map_kind() {
    let coords = cloud(400, 11);
    let g = Geometry::build(&coords).unwrap();
    let (ci, co) = (3usize, 4usize);
    let close = |a: &[f32], b: &[f32]| {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= 1e-4 * (1.0 + y.abs()), "{x} vs {y}");
        }
    };
    // k5 at level 0, k3 at levels 0..5.
    let x0 = Features {
        n: g.len(0),
        c: ci,
        data: rand_vec(g.len(0) * ci, 1),
    };
    let w5 = rand_vec(125 * ci * co, 2);
    close(
        &sparse_conv(&g.k5, &x0, &w5, ci, co).unwrap().data,
        &direct(&coords, &coords, &x0.data, &w5, (5, 1, false), (ci, co)),
    );
    let w3 = rand_vec(27 * ci * co, 3);
    let w2 = rand_vec(8 * ci * co, 4);
    for l in 0..5 {
        let s = 1 << l;
        let xl = Features {
            n: g.len(l),
            c: ci,
            data: rand_vec(g.len(l) * ci, 5 + l as u64),
        };
        close(
            &sparse_conv(&g.k3[l], &xl, &w3, ci, co).unwrap().data,
            &direct(
                &g.coords[l],
                &g.coords[l],
                &xl.data,
                &w3,
                (3, s, false),
                (ci, co),
            ),
        );
        if l < 4 {
            // Down l -> l+1 reads the fine level at offsets i * s.
            close(
                &sparse_conv(&g.down[l], &xl, &w2, ci, co).unwrap().data,
                &direct(
                    &g.coords[l + 1],
                    &g.coords[l],
                    &xl.data,
                    &w2,
                    (2, s, false),
                    (ci, co),
                ),
            );
            // Up l+1 -> l: fine f reads coarse f - i * s.
            let xc = Features {
                n: g.len(l + 1),
                c: ci,
                data: rand_vec(g.len(l + 1) * ci, 50 + l as u64),
            };
            close(
                &sparse_conv(&g.up[l], &xc, &w2, ci, co).unwrap().data,
                &direct(
                    &g.coords[l],
                    &g.coords[l + 1],
                    &xc.data,
                    &w2,
                    (2, s, true),
                    (ci, co),
                ),
            );
        }
        assert!(
            g.coords[l]
                .iter()
                .all(|c| c.x % s == 0 && c.y % s == 0 && c.z % s == 0)
        );
    }
    assert!(g.coords[1].iter().any(|c| c.x < 0));
}

#[test]
fn forward_is_deterministic_and_macs_add_up() {
    let cfg = MinkUNetConfig::by_name("MinkUNet14A").unwrap();
    let model = FloatModel::from_checkpoint(
        cfg,
        &trav_weights_gen::synthetic::synthetic_checkpoint(&cfg, 0),
    )
    .unwrap();
    let coords = cloud(300, 5);
    let g = Geometry::build(&coords).unwrap();
    let x = Features {
        n: g.len(0),
        c: 2,
        data: rand_vec(g.len(0) * 2, 9).iter().map(|v| v.abs()).collect(),
    };
    let a = model.forward(&g, &x, true).unwrap();
    let b = model.forward(&g, &x, false).unwrap();
    assert_eq!(a.logits.data.len(), g.len(0));
    assert!(a.logits.data.iter().all(|v| v.is_finite()));
    let bits = |o: &reference::Output| {
        o.logits
            .data
            .iter()
            .map(|v| v.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.dumps.len(), cfg.conv_count());
    assert!(a.dumps.contains_key("block8.0.downsample.0"));
    // MACs: the stem alone is k5 pairs x 2 x 32.
    let m = reference::macs(&cfg, &g);
    assert!(m > g.k5.pairs() * 2 * 32);
    let mut manual = 0u64;
    for l in cfg.conv_layers() {
        let name = l.id.to_string();
        let d = &a.dumps[&name];
        assert_eq!(d.c, usize::from(l.c_out), "{name}");
        manual += u64::from(l.c_in) * u64::from(l.c_out);
    }
    assert!(m > manual);
}

#[test]
fn bad_checkpoints_name_the_key() {
    let cfg = MinkUNetConfig::by_name("MinkUNet14A").unwrap();
    let mut ck = trav_weights_gen::synthetic::synthetic_checkpoint(&cfg, 0);
    ck.tensors.remove("block3.0.conv2.kernel");
    let t = ck.tensors.get_mut("bn0.bn.running_var").unwrap();
    t.shape = vec![31];
    t.data.pop();
    let e = FloatModel::from_checkpoint(cfg, &ck)
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing key `block3.0.conv2.kernel`"), "{e}");
    assert!(e.contains("`bn0.bn.running_var` has shape [31]"), "{e}");
}
