//! `trav_occupancy_grid`: the grid of a run equals the core's, errors leave it untouched.

use super::*;

/// `trav_occupancy_grid` with a sentinel-filled grid; asserts it is untouched on error.
fn grid_call(
    pts: *const trav_points,
    probs: &[u8],
    labels: &[u8],
    s: *const trav_grid_settings,
    len: usize,
) -> (trav_status, Vec<i8>, trav_grid_stats) {
    let mut grid = vec![77i8; len];
    let mut st = trav_grid_stats {
        used: 777,
        ..trav_grid_stats::default()
    };
    let gp = if len == 0 {
        ptr::null_mut()
    } else {
        grid.as_mut_ptr()
    };
    // SAFETY: `pts` and `s` are NULL or valid; `probs` / `labels` hold `count` bytes (the
    // callers pass the run's outputs); `grid` holds `len` bytes; `st` is writable.
    let r =
        unsafe { trav_occupancy_grid(pts, probs.as_ptr(), labels.as_ptr(), s, gp, len, &mut st) };
    if r != trav_status::Ok {
        assert!(grid.iter().all(|&v| v == 77), "{r:?} wrote the grid");
        assert_eq!(st.used, 777, "{r:?} wrote stats");
    }
    (r, grid, st)
}

#[test]
fn occupancy_grid_from_a_run_matches_the_core() {
    let pts = kitti_crop();
    let bytes = kitti(&pts);
    let n = pts.len();
    let v = view(&bytes, n);
    let (_mem, e) = engine(&caps(n as u32), &trav_settings_default());
    let (st, probs, labels, _) = net_run(e, &v, Some(n), Some(n));
    assert_eq!(st, trav_status::Ok);
    let s = trav_grid_settings {
        resolution: 0.5,
        width: 64,
        height: 48,
        origin_x: -16.0,
        origin_y: -12.0,
        ..trav_grid_settings_default()
    };
    let cells = 64 * 48;
    let (r, grid, gs) = grid_call(&v, &probs, &labels, &s, cells + 5);
    assert_eq!(r, trav_status::Ok);
    let c = trav_core::grid::GridConfig {
        resolution: 0.5,
        width: 64,
        height: 48,
        origin_x: -16.0,
        origin_y: -12.0,
        max_z: f32::INFINITY,
    };
    let mut want = vec![0i8; cells];
    let ws = trav_core::grid::occupancy(&pts[..], &probs, &labels, &c, &mut want).unwrap();
    assert_eq!(&grid[..cells], &want[..]);
    assert!(
        grid[cells..].iter().all(|&g| g == 77),
        "wrote past width * height"
    );
    assert_eq!(
        (gs.used, gs.dropped, gs.outside, gs.known_cells),
        (ws.used, ws.dropped, ws.outside, ws.known_cells)
    );
    assert_eq!((gs.used + gs.dropped + gs.above + gs.outside) as usize, n);
    // The crop is a 2 m x 3 m patch of road ahead: a handful of known, mostly free cells.
    assert!(gs.known_cells >= 6, "{gs:?}");
    assert!(
        grid[..cells].iter().any(|&g| (0..=20).contains(&g)),
        "no free cell"
    );

    // Errors: NULLs, short grid, bad settings; the grid and stats stay untouched.
    let null_p: *const trav_points = ptr::null();
    assert_eq!(
        grid_call(null_p, &probs, &labels, &s, cells).0,
        trav_status::ErrNull
    );
    assert_eq!(
        grid_call(&v, &probs, &labels, ptr::null(), cells).0,
        trav_status::ErrNull
    );
    assert_eq!(
        grid_call(&v, &probs, &labels, &s, 0).0,
        trav_status::ErrNull
    );
    assert_eq!(
        grid_call(&v, &probs, &labels, &s, cells - 1).0,
        trav_status::ErrBufferTooSmall
    );
    for bad in [
        trav_grid_settings {
            resolution: 0.0,
            ..s
        },
        trav_grid_settings { width: 5000, ..s },
        trav_grid_settings {
            origin_y: f32::NAN,
            ..s
        },
        trav_grid_settings {
            reserved: [1, 0, 0, 0],
            ..s
        },
    ] {
        assert_eq!(
            grid_call(&v, &probs, &labels, &bad, cells).0,
            trav_status::ErrInvalidArgument
        );
    }
    assert_eq!(
        grid_call(&view(&bytes, 0), &probs, &labels, &s, cells).0,
        trav_status::ErrEmptyScan
    );
}
