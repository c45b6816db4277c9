//! `trav_engine_run` and `trav_model_info_get`: the network's outputs equal the core's on
//! every instruction set, errors leave outputs untouched, and the model info describes the
//! compiled-in model.

use super::*;

/// The core engine's own result for `pts` (buffers sized exactly for them).
/// `threshold`: a probability override, or the model's own.
fn core_run(
    pts: &[Point],
    threshold: Option<f64>,
) -> (Vec<u8>, Vec<u8>, trav_core::engine::RunStats) {
    use trav_core::voxel::{Slot, VoxelCoord};
    use trav_core::workspace::{NetworkCapacity as NetCap, Workspace, lengths};
    let cfg = trav_core::weights::CONFIG;
    let np = pts.len() as u32;
    let cap = NetCap::new(np, np);
    let l = lengths(&cfg, &cap);
    let mut slots = vec![Slot::EMPTY; l.slots];
    let mut coords = vec![VoxelCoord::new(0, 0, 0); l.coords];
    let mut index = vec![0u32; l.index];
    let mut act = vec![0i8; l.act];
    let mut wide = vec![0i32; l.wide];
    let mut feats = vec![[0.0f32; 2]; l.feats];
    let mut vprobs = vec![0u8; l.probs];
    let mut ws = Workspace::new(
        &cfg,
        cap,
        &mut slots,
        &mut coords,
        &mut index,
        &mut act,
        &mut wide,
        &mut feats,
        &mut vprobs,
    )
    .unwrap();
    let mut pre = PreBuffers::new(pts.len());
    let model = match threshold {
        Some(t) => trav_core::weights::MODEL.with_threshold(t),
        None => trav_core::weights::MODEL,
    };
    let eng = trav_core::engine::Engine::new(&model).unwrap();
    let mut probs = vec![0u8; pts.len()];
    let mut labels = vec![0u8; pts.len()];
    let st = eng
        .run(
            pts,
            &trav_settings::DEFAULT.to_config().unwrap(),
            &mut pre.lend(),
            trav_core::weights::VOXEL_SIZE,
            &mut ws,
            &mut probs,
            &mut labels,
        )
        .unwrap();
    (probs, labels, st)
}

#[test]
fn engine_run_on_a_real_crop_matches_the_core() {
    let pts = kitti_crop();
    let n = pts.len();
    assert!((300..20_000).contains(&n), "crop of {n} points");
    let bytes = kitti(&pts);
    let (_mem, e) = engine(&caps(n as u32), &trav_settings_default());
    let (st, probs, labels, stats) = net_run(e, &view(&bytes, n), Some(n), Some(n));
    assert_eq!(st, trav_status::Ok);
    let thr = trav_core::weights::MODEL.threshold_u8;
    let (want_p, want_l, want_st) = core_run(&pts, None);
    assert_eq!(probs, want_p);
    assert_eq!(labels, want_l);
    assert_eq!(stats.points_traversable, want_st.traversable);
    assert_eq!(stats.voxels[0], want_st.voxels.voxels);
    assert_eq!(stats.points_used, want_st.preprocess.kept);
    assert_eq!(stats.points_in as usize, n);
    assert!(
        stats.voxels.windows(2).all(|w| w[0] >= w[1]) && stats.voxels[4] > 0,
        "{stats:?}"
    );
    assert_eq!(stats.threshold, f32::from(thr) / 255.0);
    let trav = labels.iter().filter(|&&l| l == 1).count();
    assert_eq!(trav as u32, stats.points_traversable);
    for (&p, &l) in probs.iter().zip(&labels) {
        match l {
            trav_core::engine::LABEL_DROPPED => assert_eq!(p, 0),
            1 => assert!(p >= thr),
            0 => assert!(p < thr),
            _ => panic!("label {l}"),
        }
    }

    // Either output alone gives the same bytes.
    let (st, p_only, _, _) = net_run(e, &view(&bytes, n), Some(n), None);
    assert_eq!(st, trav_status::Ok);
    assert_eq!(p_only, probs);
    let (st, _, l_only, s2) = net_run(e, &view(&bytes, n), None, Some(n + 5));
    assert_eq!(st, trav_status::Ok);
    assert_eq!(&l_only[..n], &labels[..]);
    assert!(l_only[n..].iter().all(|&v| v == BYTE_SENTINEL));
    assert_eq!(s2, stats);

    // The threshold override applies in both forms (u8, prob_threshold_u8; accumulator): the
    // labels and probabilities are the core's at that threshold, and the probabilities move
    // only where the head's exact decision places a voxel near the new threshold.
    let s = trav_settings {
        threshold_override: 0.2,
        ..trav_settings::DEFAULT
    };
    let (_m2, e2) = engine(&caps(n as u32), &s);
    let (st, p2, l2, st2) = net_run(e2, &view(&bytes, n), Some(n), Some(n));
    assert_eq!(st, trav_status::Ok);
    let t2 = trav_core::kernels::prob_threshold_u8(f64::from(0.2f32));
    assert_eq!(st2.threshold, f32::from(t2) / 255.0);
    let (want_p2, want_l2, _) = core_run(&pts, Some(f64::from(0.2f32)));
    assert_eq!(l2, want_l2);
    assert_eq!(p2, want_p2);
    assert!(l2.iter().zip(&p2).all(|(&l, &p)| (l == 1) == (p >= t2)));
    assert!(
        p2.iter().zip(&probs).all(
            |(&a, &b)| a == b || (a.abs_diff(b) <= 8 && a.min(b) < t2 + 8 && a.max(b) + 8 > t2)
        ),
        "probabilities moved away from the new threshold"
    );
}

/// `trav_settings.isa`: every path this CPU has gives the same bits, and the statistics
/// name the path that ran.
#[test]
fn engine_run_gives_the_same_bits_on_every_isa() {
    let pts = kitti_crop();
    let n = pts.len();
    let bytes = kitti(&pts);
    let (_m0, e0) = engine(&caps(n as u32), &trav_settings_default());
    let (st, want_p, want_l, auto) = net_run(e0, &view(&bytes, n), Some(n), Some(n));
    assert_eq!(st, trav_status::Ok);
    let best = trav_core::kernels::Kernels::detect().isa();
    assert_eq!(auto.isa, crate::types::isa_code(best));
    for (isa, k) in trav_core::kernels::Kernels::each() {
        if k.is_none() {
            std::eprintln!("SKIPPED: the {isa} kernels (this CPU does not support them)");
            continue;
        }
        let s = trav_settings {
            isa: crate::types::isa_code(isa),
            ..trav_settings_default()
        };
        let (_m, e) = engine(&caps(n as u32), &s);
        let (st, p, l, stats) = net_run(e, &view(&bytes, n), Some(n), Some(n));
        assert_eq!(st, trav_status::Ok, "{isa}");
        assert_eq!(stats.isa, crate::types::isa_code(isa));
        assert!(p == want_p && l == want_l, "{isa} differs from auto");
    }
}

#[test]
fn engine_run_errors_leave_outputs_untouched() {
    let pts = scene();
    let bytes = kitti(&pts);
    let n = pts.len();
    let v = view(&bytes, n);
    let (_mem, e) = engine(&caps(300), &trav_settings_default());
    let null_e: *mut trav_engine = ptr::null_mut();
    let null_p: *const trav_points = ptr::null();
    let cases: [(&str, trav_status, NetRun); 9] = [
        (
            "NULL engine",
            trav_status::ErrNull,
            net_run(null_e, &v, Some(n), Some(n)),
        ),
        (
            "NULL points",
            trav_status::ErrNull,
            net_run(e, null_p, Some(n), Some(n)),
        ),
        (
            "both outputs NULL",
            trav_status::ErrNull,
            net_run(e, &v, None, None),
        ),
        (
            "short probs",
            trav_status::ErrBufferTooSmall,
            net_run(e, &v, Some(n - 1), Some(n)),
        ),
        (
            "short labels",
            trav_status::ErrBufferTooSmall,
            net_run(e, &v, Some(n), Some(n - 1)),
        ),
        (
            "short labels, no probs",
            trav_status::ErrBufferTooSmall,
            net_run(e, &v, None, Some(0)),
        ),
        (
            "empty scan",
            trav_status::ErrEmptyScan,
            net_run(e, &view(&bytes, 0), Some(n), Some(n)),
        ),
        (
            "NULL data",
            trav_status::ErrNull,
            net_run(
                e,
                &trav_points {
                    data: ptr::null(),
                    ..v
                },
                Some(n),
                Some(n),
            ),
        ),
        (
            "bad layout",
            trav_status::ErrInvalidArgument,
            net_run(e, &trav_points { z_offset: 13, ..v }, Some(n), Some(n)),
        ),
    ];
    for (what, want, got) in cases {
        assert_eq!(got.0, want, "{what}");
    }

    // A workspace too small for the scan: more points than max_points, too few voxels for a
    // level (the network's levels come from the same arena).
    let (_m1, small) = engine(&caps(100), &trav_settings_default());
    assert_eq!(
        net_run(small, &v, Some(n), Some(n)).0,
        trav_status::ErrCapacity
    );
    // (one voxel: the scene has 3 at 0.5 m, more at finer voxel sizes; so the test holds for
    // any model compiled in, `TRAV_MODEL`)
    let few_voxels = trav_capacities {
        max_points: 300,
        max_cells: 300,
        max_voxels: 1,
        flags: 0,
    };
    let (_m2, tiny) = engine(&few_voxels, &trav_settings_default());
    assert_eq!(
        net_run(tiny, &v, Some(n), Some(n)).0,
        trav_status::ErrCapacity
    );
    // A workspace shorter than trav_workspace_size is refused at init (nothing to run).
    let c = caps(300);
    let sz = size(&c);
    let mut mem = Mem::new(sz);
    assert_eq!(
        init_at(&mut mem, 0, sz - 16, &c, &trav_settings::DEFAULT).0,
        trav_status::ErrWorkspaceTooSmall
    );
    // A voxel size other than the model's.
    let s = trav_settings {
        voxel_size: 0.1,
        ..trav_settings::DEFAULT
    };
    let (_m3, e3) = engine(&c, &s);
    assert_eq!(
        net_run(e3, &v, Some(n), Some(n)).0,
        trav_status::ErrInvalidArgument
    );
    // A handle that is not an engine.
    let mut junk = Mem::new(sz);
    let je = junk.bytes().as_mut_ptr().cast::<trav_engine>();
    assert_eq!(
        net_run(je, &v, Some(n), Some(n)).0,
        trav_status::ErrInvalidArgument
    );
    // Nothing in the crop.
    let far = kitti(&[Point::new(80.0, 0.0, 0.0), Point::new(90.0, 1.0, 2.0)]);
    assert_eq!(
        net_run(e, &view(&far, 2), Some(2), Some(2)).0,
        trav_status::ErrNothingInCrop
    );
}

#[test]
fn model_info_describes_the_compiled_in_model() {
    // SAFETY: NULL is allowed.
    let st = unsafe { trav_model_info_get(ptr::null_mut()) };
    assert_eq!(st, trav_status::ErrNull);
    let mut info = core::mem::MaybeUninit::<trav_model_info>::uninit();
    // SAFETY: `info` is writable.
    let st = unsafe { trav_model_info_get(info.as_mut_ptr()) };
    assert_eq!(st, trav_status::Ok);
    // SAFETY: written on success.
    let info = unsafe { info.assume_init() };
    // SAFETY: static NUL-terminated strings.
    let (name, arch) = unsafe { (CStr::from_ptr(info.name), CStr::from_ptr(info.architecture)) };
    let path = std::path::Path::new(trav_core::weights::MODEL_PATH);
    assert_eq!(
        name.to_str().unwrap(),
        path.file_stem().unwrap().to_str().unwrap()
    );
    let cfg = trav_core::weights::CONFIG;
    let want = if cfg == trav_core::model::MinkUNetConfig::MINKUNET34C {
        "MinkUNet34C"
    } else {
        cfg.family_name().unwrap_or("MinkUNet (custom)")
    };
    assert_eq!(arch.to_str().unwrap(), want);
    assert_eq!(info.voxel_size, trav_core::weights::VOXEL_SIZE);
    assert_eq!(info.threshold, trav_core::weights::THRESHOLD);
    assert_eq!(
        info.threshold_u8,
        u32::from(trav_core::weights::MODEL.threshold_u8)
    );
    assert_eq!(info.weight_bytes as usize, trav_core::weights::WEIGHT_BYTES);
    let all: Vec<u8> = trav_core::weights::MODEL
        .convs
        .iter()
        .flat_map(|c| c.packed.iter().copied())
        .collect();
    assert_eq!(all.len(), trav_core::weights::WEIGHT_BYTES);
    let fnv = all.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    });
    assert_eq!(info.weights_fnv1a64, fnv);
    assert_eq!(info.reserved, [0; 1]);
    assert_eq!(
        info.activation_bits,
        8 * u32::from(trav_core::weights::MODEL.config.activation_bytes)
    );
    assert_eq!(
        info.weight_bits,
        8 * u32::from(trav_core::weights::MODEL.config.weight_bytes)
    );
    let best = trav_core::kernels::Kernels::detect().isa();
    assert_eq!(info.isa, crate::types::isa_code(best));
}
