//! `trav_engine_features`: results equal the core's, drops counted, strided layouts,
//! NaN policies, features-only engines, a moved workspace and a real KITTI scan.

use super::*;

#[test]
fn features_match_the_core_and_count_drops() {
    let pts = scene();
    let bytes = kitti(&pts);
    let (_mem, e) = engine(&caps(300), &trav_settings_default());
    let (st, out, stats) = run(e, &view(&bytes, pts.len()), 2 * pts.len() + 3);
    assert_eq!(st, trav_status::Ok);
    let want = core_features(&pts, &trav_settings::DEFAULT.to_config().unwrap());
    assert!(same_bits(&out[..2 * pts.len()], want.as_flattened()));
    assert!(
        out[2 * pts.len()..].iter().all(|&v| v == SENTINEL),
        "wrote past 2 * count"
    );
    assert_eq!(stats.points_in, 183);
    assert_eq!(stats.points_used, 180);
    assert_eq!(stats.dropped_no_return, 2);
    assert_eq!(stats.dropped_outside_crop, 1);
    assert_eq!(stats.dropped_non_finite, 0);
    assert_eq!(stats.cells, 180);
    assert!(stats.voxels[0] > 0 && stats.voxels[0] <= 180);
    assert_eq!(stats.voxels[1..], [0; 4]);
    assert_eq!(
        (
            stats.points_traversable,
            stats.threshold,
            stats.isa,
            stats.reserved
        ),
        (0, 0.0, 0, [0; 3])
    );
    // Floor points face up, the wall sideways.
    assert!(out[0] > 0.99 && out[2 * 150] < 0.01);

    // The same engine again gives the same bits; so does a NULL stats pointer.
    let mut again = vec![0.0f32; 2 * pts.len()];
    // SAFETY: as in `run`; NULL stats is allowed.
    let st = unsafe {
        trav_engine_features(
            e,
            &view(&bytes, pts.len()),
            again.as_mut_ptr(),
            again.len(),
            ptr::null_mut(),
        )
    };
    assert_eq!(st, trav_status::Ok);
    assert!(same_bits(&again, &out[..2 * pts.len()]));
}

#[test]
fn strided_layouts_are_read_in_place() {
    // 20-byte records, z first, then a pad, x, y and one more field.
    let pts = scene();
    let mut bytes = Vec::new();
    for p in &pts {
        for v in [p.z, 9.0, p.x, p.y, 1.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    let layout = trav_points {
        data: bytes[..].as_ptr().cast(),
        count: pts.len(),
        point_step: 20,
        x_offset: 8,
        y_offset: 12,
        z_offset: 0,
    };
    let (_mem, e) = engine(&caps(300), &trav_settings_default());
    let (st, out, _) = run(e, &layout, 2 * pts.len());
    assert_eq!(st, trav_status::Ok);
    let k = kitti(&pts);
    let (st, out_kitti, _) = run(e, &view(&k, pts.len()), 2 * pts.len());
    assert_eq!(st, trav_status::Ok);
    assert!(same_bits(&out, &out_kitti));
    // Unaligned data: start the KITTI records at an odd address.
    let mut odd = vec![0u8; 1];
    odd.extend_from_slice(&k);
    let (st, out_odd, _) = run(e, &view(&odd[1..], pts.len()), 2 * pts.len());
    assert_eq!(st, trav_status::Ok);
    assert!(same_bits(&out_odd, &out_kitti));
}

#[test]
fn nan_points_are_skipped_and_counted_or_rejected() {
    let mut pts = scene();
    pts[5] = Point::new(f32::NAN, 0.0, 0.0);
    pts[9] = Point::new(0.0, f32::INFINITY, 0.0);
    let bytes = kitti(&pts);
    let (_mem, e) = engine(&caps(300), &trav_settings_default());
    let (st, out, stats) = run(e, &view(&bytes, pts.len()), 2 * pts.len());
    assert_eq!(st, trav_status::Ok);
    assert_eq!(stats.dropped_non_finite, 2);
    assert_eq!(stats.points_used, 178);
    assert!(out[10].is_nan() && out[11].is_nan() && out[18].is_nan());

    let reject = trav_settings {
        non_finite_policy: TRAV_NON_FINITE_REJECT,
        ..trav_settings::DEFAULT
    };
    let (_mem, e) = engine(&caps(300), &reject);
    let (st, _, _) = run(e, &view(&bytes, pts.len()), 2 * pts.len());
    assert_eq!(st, trav_status::ErrNonFinite);
}

#[test]
fn a_features_only_engine_is_smaller_and_gives_the_same_features() {
    let pts = scene();
    let bytes = kitti(&pts);
    let n = pts.len();
    let full = caps(300);
    let fo = trav_capacities {
        flags: TRAV_CAPACITY_FEATURES_ONLY,
        ..full
    };
    let (full_bytes, fo_bytes) = (size(&full), size(&fo));
    let net = trav_core::workspace::workspace_bytes(
        &trav_core::weights::CONFIG,
        &trav_core::workspace::NetworkCapacity::new(300, 300),
    );
    assert!(fo_bytes > 0 && fo_bytes % TRAV_WORKSPACE_ALIGN == 0);
    // The full engine holds the network's workspace, and lends its index arena to the
    // preprocessing until the kernel maps are built: more than the network alone and than
    // the features-only engine, less than both together.
    assert!(fo_bytes < full_bytes && net < full_bytes);
    assert!(
        full_bytes < fo_bytes + net,
        "full {full_bytes} >= features-only {fo_bytes} + network {net}: nothing shared"
    );
    let (_m1, e1) = engine(&full, &trav_settings_default());
    let (_m2, e2) = engine(&fo, &trav_settings_default());
    let (s1, f1, st1) = run(e1, &view(&bytes, n), 2 * n);
    let (s2, f2, st2) = run(e2, &view(&bytes, n), 2 * n);
    assert_eq!((s1, s2), (trav_status::Ok, trav_status::Ok));
    assert!(same_bits(&f1, &f2));
    assert_eq!(st1, st2);
}

#[test]
fn the_workspace_can_be_moved() {
    let pts = scene();
    let bytes = kitti(&pts);
    let c = caps(300);
    let (mut mem, e) = engine(&c, &trav_settings_default());
    let (_, first, _) = run(e, &view(&bytes, pts.len()), 2 * pts.len());
    let mut copy = Mem::new(size(&c));
    let n = size(&c);
    copy.bytes()[..n].copy_from_slice(&mem.bytes()[..n]);
    let moved = copy.bytes().as_mut_ptr().cast::<trav_engine>();
    let (st, second, _) = run(moved, &view(&bytes, pts.len()), 2 * pts.len());
    assert_eq!(st, trav_status::Ok);
    assert!(same_bits(&first, &second));
}

#[test]
fn a_real_kitti_scan_matches_the_core() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/semantickitti/sequences/00/velodyne/000000.bin"
    );
    let bytes = std::fs::read(path).unwrap();
    let n = bytes.len() / 16;
    assert!(n > 100_000);
    let pts: Vec<Point> = bytes
        .chunks_exact(16)
        .map(|r| {
            let f = |k: usize| f32::from_le_bytes([r[k], r[k + 1], r[k + 2], r[k + 3]]);
            Point::new(f(0), f(4), f(8))
        })
        .collect();
    let c = caps(n as u32);
    let (_mem, e) = engine(&c, &trav_settings_default());
    let (st, out, stats) = run(e, &view(&bytes, n), 2 * n);
    assert_eq!(st, trav_status::Ok);
    let want = core_features(&pts, &trav_settings::DEFAULT.to_config().unwrap());
    assert!(same_bits(&out, want.as_flattened()));
    assert_eq!(stats.points_in as usize, n);
    assert_eq!(
        stats.points_used
            + stats.dropped_non_finite
            + stats.dropped_no_return
            + stats.dropped_outside_crop,
        stats.points_in
    );
    assert!(
        // (9,372 voxels at 0.5 m, 29,506 at 0.2 m: any model compiled in)
        stats.cells > 50_000 && stats.voxels[0] > 5_000,
        "{stats:?}"
    );
}
