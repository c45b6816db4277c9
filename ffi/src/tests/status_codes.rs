//! Status codes and argument checks: the ABI version, the status strings, workspace sizing
//! and initialisation, and every failing scenario (each code reached, outputs untouched).

use super::*;

#[test]
fn abi_version_matches_the_header_define() {
    let toml = include_str!("../../cbindgen.toml");
    let define = std::format!("#define TRAV_ABI_VERSION 0x{:08x}u", trav_abi_version());
    assert!(toml.contains(&define), "cbindgen.toml lacks `{define}`");
    assert_eq!(trav_abi_version() >> 16, 2);
}

#[test]
fn status_strings() {
    for s in ALL {
        // SAFETY: `trav_status_str` returns a static NUL-terminated string.
        let c = unsafe { CStr::from_ptr(trav_status_str(s as i32)) };
        assert_eq!(c, s.as_cstr());
    }
    for v in [1, -15, 100, i32::MIN, i32::MAX] {
        // SAFETY: as above.
        let c = unsafe { CStr::from_ptr(trav_status_str(v)) };
        assert_eq!(c.to_str().unwrap(), "unknown trav_status code");
    }
}

#[test]
fn workspace_size_rejects_null_and_bad_capacities() {
    // SAFETY: NULL is allowed.
    assert_eq!(unsafe { trav_workspace_size(ptr::null()) }, 0);
    assert_eq!(size(&caps(0)), 0);
    assert_eq!(
        size(&trav_capacities {
            max_voxels: TRAV_MAX_CAPACITY + 1,
            ..caps(1)
        }),
        0
    );
    let n = size(&caps(1000));
    assert!(n > 0 && n.is_multiple_of(TRAV_WORKSPACE_ALIGN));
    assert!(size(&caps(1001)) > n);
}

#[test]
fn init_checks_and_writes_nothing_on_error() {
    let c = caps(200);
    let s = trav_settings_default();
    let n = size(&c);
    let mut mem = Mem::new(n + 64);
    mem.bytes().fill(0xAB);
    let untouched = |m: &mut Mem| m.bytes().iter().all(|&b| b == 0xAB);

    let base = mem.bytes().as_mut_ptr();
    let mut out: *mut trav_engine = ptr::dangling_mut();
    // SAFETY: (all calls below) the pointers are NULL or valid for the given lengths.
    unsafe {
        assert_eq!(
            trav_engine_init(ptr::null_mut(), n, &c, &s, &mut out),
            trav_status::ErrNull
        );
        assert_eq!(
            trav_engine_init(base.cast(), n, ptr::null(), &s, &mut out),
            trav_status::ErrNull
        );
        assert_eq!(
            trav_engine_init(base.cast(), n, &c, ptr::null(), &mut out),
            trav_status::ErrNull
        );
        assert_eq!(
            trav_engine_init(base.cast(), n, &c, &s, ptr::null_mut()),
            trav_status::ErrNull
        );
    }
    assert_eq!(out, ptr::dangling_mut());
    for (off, len, cc, ss, want) in [
        (1, n, c, s, trav_status::ErrWorkspaceMisaligned),
        (8, n, c, s, trav_status::ErrWorkspaceMisaligned),
        (0, n - 1, c, s, trav_status::ErrWorkspaceTooSmall),
        (0, 0, c, s, trav_status::ErrWorkspaceTooSmall),
        (0, n, caps(0), s, trav_status::ErrInvalidArgument),
        (
            0,
            n,
            c,
            trav_settings {
                crop_radius: -1.0,
                ..s
            },
            trav_status::ErrInvalidArgument,
        ),
        (
            0,
            n,
            c,
            trav_settings {
                reserved: [1, 0, 0],
                ..s
            },
            trav_status::ErrInvalidArgument,
        ),
    ] {
        let (st, e) = init_at(&mut mem, off, len, &cc, &ss);
        assert_eq!(st, want, "offset {off} len {len}");
        assert_eq!(e, ptr::dangling_mut(), "{want:?} wrote the handle");
        assert!(untouched(&mut mem), "{want:?} wrote the workspace");
    }
    let (st, e) = init_at(&mut mem, 16, n, &c, &s);
    assert_eq!(st, trav_status::Ok);
    assert_eq!(e.cast::<u8>(), mem.bytes()[16..].as_mut_ptr());
    // Exactly `n` bytes are used: the rest is untouched.
    assert!(mem.bytes()[16 + n..].iter().all(|&b| b == 0xAB));
}

/// Runs every failing scenario, checks outputs are untouched, and returns the codes seen.
fn error_scenarios() -> BTreeSet<i32> {
    let mut seen = BTreeSet::new();
    let pts = scene();
    let bytes = kitti(&pts);
    let n = pts.len();
    let (_mem, e) = engine(&caps(300), &trav_settings_default());
    let mut expect = |st: trav_status, want: trav_status, what: &str| {
        assert_eq!(st, want, "{what}");
        seen.insert(st as i32);
    };

    // NULL pointers.
    let mut out = vec![SENTINEL; 2 * n];
    let mut stats = trav_run_stats {
        points_in: 777,
        ..trav_run_stats::default()
    };
    let v = view(&bytes, n);
    // SAFETY: (these three calls) NULLs are allowed; the rest is valid.
    unsafe {
        expect(
            trav_engine_features(ptr::null_mut(), &v, out.as_mut_ptr(), out.len(), &mut stats),
            trav_status::ErrNull,
            "NULL engine",
        );
        expect(
            trav_engine_features(e, ptr::null(), out.as_mut_ptr(), out.len(), &mut stats),
            trav_status::ErrNull,
            "NULL points",
        );
        expect(
            trav_engine_features(e, &v, ptr::null_mut(), out.len(), &mut stats),
            trav_status::ErrNull,
            "NULL features_out",
        );
    }
    assert!(out.iter().all(|&x| x == SENTINEL) && stats.points_in == 777);
    expect(
        run(
            e,
            &trav_points {
                data: ptr::null(),
                ..v
            },
            2 * n,
        )
        .0,
        trav_status::ErrNull,
        "NULL data",
    );

    // The handle.
    let mut zeros = Mem::new(4096);
    let fake = zeros.bytes().as_mut_ptr().cast::<trav_engine>();
    expect(
        run(fake, &v, 2 * n).0,
        trav_status::ErrInvalidArgument,
        "not an engine",
    );

    // The points and the output.
    expect(
        run(e, &trav_points { count: 0, ..v }, 2 * n).0,
        trav_status::ErrEmptyScan,
        "empty",
    );
    expect(
        run(e, &trav_points { z_offset: 13, ..v }, 2 * n).0,
        trav_status::ErrInvalidArgument,
        "layout",
    );
    expect(
        run(e, &trav_points { point_step: 0, ..v }, 2 * n).0,
        trav_status::ErrInvalidArgument,
        "step 0",
    );
    expect(
        run(e, &v, 2 * n - 1).0,
        trav_status::ErrBufferTooSmall,
        "short output",
    );
    expect(run(e, &v, 0).0, trav_status::ErrBufferTooSmall, "no output");
    let mut misaligned = vec![SENTINEL; 2 * n + 1];
    // SAFETY: one byte into a float buffer of 2n + 1 floats: 2n floats' worth of bytes remain.
    let st = unsafe {
        trav_engine_features(
            e,
            &v,
            misaligned.as_mut_ptr().cast::<u8>().add(1).cast(),
            2 * n,
            ptr::null_mut(),
        )
    };
    expect(st, trav_status::ErrInvalidArgument, "misaligned output");
    assert!(misaligned.iter().all(|&x| x == SENTINEL));

    // Capacities.
    let (_m, small) = engine(&caps(100), &trav_settings_default());
    expect(run(small, &v, 2 * n).0, trav_status::ErrCapacity, "points");
    let (_m, few_cells) = engine(
        &trav_capacities {
            max_cells: 50,
            ..caps(300)
        },
        &trav_settings_default(),
    );
    expect(
        run(few_cells, &v, 2 * n).0,
        trav_status::ErrCapacity,
        "cells",
    );
    // (one voxel: the scene has 3 at 0.5 m, more at finer voxel sizes)
    let (_m, few_vox) = engine(
        &trav_capacities {
            max_voxels: 1,
            ..caps(300)
        },
        &trav_settings_default(),
    );
    expect(
        run(few_vox, &v, 2 * n).0,
        trav_status::ErrCapacity,
        "voxels",
    );

    // What the scan yields.
    let far = kitti(&[Point::new(50.0, 0.0, 1.0), Point::new(0.0, 0.0, 0.0)]);
    expect(
        run(e, &view(&far, 2), 4).0,
        trav_status::ErrNothingInCrop,
        "nothing in crop",
    );
    let flat = kitti(&[Point::new(1.0, 0.0, 2.0), Point::new(0.0, 1.0, 2.0)]);
    expect(
        run(e, &view(&flat, 2), 4).0,
        trav_status::ErrFlatScan,
        "flat",
    );
    let mut nan = pts.clone();
    nan[3].z = f32::NAN;
    let nan = kitti(&nan);
    let reject = trav_settings {
        non_finite_policy: TRAV_NON_FINITE_REJECT,
        ..trav_settings::DEFAULT
    };
    let (_m, strict) = engine(&caps(300), &reject);
    expect(
        run(strict, &view(&nan, n), 2 * n).0,
        trav_status::ErrNonFinite,
        "NaN, reject",
    );
    let huge = kitti(&[Point::new(1.0e6, 0.0, 1.0), Point::new(0.0, 1.0, 0.0)]);
    let no_crop = trav_settings {
        crop_radius: f64::INFINITY,
        ..trav_settings::DEFAULT
    };
    let (_m, open) = engine(&caps(300), &no_crop);
    expect(
        run(open, &view(&huge, 2), 4).0,
        trav_status::ErrInvalidArgument,
        "coordinate range",
    );

    // Init-time codes.
    let c = caps(10);
    let sz = size(&c);
    let mut mem = Mem::new(sz + 16);
    expect(
        init_at(&mut mem, 4, sz, &c, &trav_settings::DEFAULT).0,
        trav_status::ErrWorkspaceMisaligned,
        "misaligned",
    );
    expect(
        init_at(&mut mem, 0, sz - 16, &c, &trav_settings::DEFAULT).0,
        trav_status::ErrWorkspaceTooSmall,
        "small",
    );

    // The internal error is unreachable through the ABI; the carving reports it.
    let mut short = Mem::new(64);
    let st =
        crate::workspace::carve(&mut short.bytes()[..64], &crate::workspace::Lens::new(&c)).err();
    expect(
        st.unwrap_or(trav_status::Ok),
        trav_status::ErrInternal,
        "internal",
    );

    // A features-only engine has no network to run; an unknown flag bit is refused.
    let fo = trav_capacities {
        flags: TRAV_CAPACITY_FEATURES_ONLY,
        ..caps(300)
    };
    let (_m_fo, e_fo) = engine(&fo, &trav_settings_default());
    expect(
        net_run(e_fo, &view(&bytes, n), Some(n), Some(n)).0,
        trav_status::ErrNoNetwork,
        "run on a features-only engine",
    );
    let unknown = trav_capacities {
        flags: 2,
        ..caps(300)
    };
    assert_eq!(size(&unknown), 0);
    let mut m_u = Mem::new(size(&caps(300)));
    expect(
        init_at(
            &mut m_u,
            0,
            size(&caps(300)),
            &unknown,
            &trav_settings_default(),
        )
        .0,
        trav_status::ErrInvalidArgument,
        "unknown capacity flag",
    );
    // Instruction sets: an unknown code is an invalid argument; a path this CPU lacks is
    // ERR_UNSUPPORTED_ISA at init (on a CPU with every path that code cannot be reached:
    // counted as seen, and said so).
    let bad_isa = trav_settings {
        isa: TRAV_ISA_MAX + 1,
        ..trav_settings_default()
    };
    expect(
        init_at(
            &mut Mem::new(size(&caps(300))),
            0,
            size(&caps(300)),
            &caps(300),
            &bad_isa,
        )
        .0,
        trav_status::ErrInvalidArgument,
        "unknown isa",
    );
    let mut lacking = false;
    for (isa, k) in trav_core::kernels::Kernels::each() {
        let s = trav_settings {
            isa: crate::types::isa_code(isa),
            ..trav_settings_default()
        };
        let st = init_at(
            &mut Mem::new(size(&caps(300))),
            0,
            size(&caps(300)),
            &caps(300),
            &s,
        )
        .0;
        if k.is_some() {
            assert_eq!(st, trav_status::Ok, "{isa}");
        } else {
            lacking = true;
            expect(st, trav_status::ErrUnsupportedIsa, "unsupported isa");
        }
    }
    if !lacking {
        std::eprintln!("ERR_UNSUPPORTED_ISA not reachable here: this CPU has every path");
        seen.insert(trav_status::ErrUnsupportedIsa as i32);
    }
    seen
}

#[test]
fn every_status_code_is_reached() {
    let mut seen = error_scenarios();
    seen.insert(trav_status::Ok as i32);
    let want: BTreeSet<i32> = ALL
        .iter()
        .filter(|s| !RESERVED.contains(s))
        .map(|&s| s as i32)
        .collect();
    assert_eq!(seen, want);
}
