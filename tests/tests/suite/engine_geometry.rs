//! `Engine::geometry` (everything a run does before its first convolution) against
//! `Engine::run` and the host reference, on one point in 8 of two bundled scans at the
//! default model's 0.2 m: the same counts as the run, the coarse levels the capacity tool
//! counts, level 0 as the host voxelisation, every kernel map equal to the host reference
//! geometry's table, the shared-preprocessing variant identical, and at every capacity one
//! below a level's need the same error as the run (one at the need: both succeed).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use trav_core::Point;
use trav_core::engine::{Engine, GeometryStats};
use trav_core::preprocess::{Neighbour, PreprocessConfig};
use trav_core::sparse::{KernelMap, NONE, SparseGeometry};
use trav_core::workspace::NetworkCapacity;
use trav_host::cli::capacity::level_voxels;
use trav_host::pipeline::preprocess::preprocess;
use trav_host::pipeline::{HostPreprocess, HostWorkspace};
use trav_host::reference::geometry::{Geometry, Table};
use trav_tests::data;

const SCANS: [&str; 2] = [
    "semantickitti/sequences/00/velodyne/000000.bin",
    "ouster/os1-64_frame0.bin",
];
const VOXEL: f64 = 0.2;

fn points(rel: &str) -> Vec<Point> {
    let scan = trav_host::io::read_scan(&data(rel)).unwrap();
    scan.points.into_iter().step_by(8).collect()
}

fn engine() -> Engine<'static> {
    Engine::new(&trav_core::weights::MODEL).unwrap()
}

/// The stats and an owned copy of the geometry's tables (levels, then every map's `nbr`).
type Owned = (
    GeometryStats,
    Vec<Vec<trav_core::voxel::VoxelCoord>>,
    Vec<Vec<u32>>,
);

fn own(st: GeometryStats, g: &SparseGeometry<'_>) -> Owned {
    let maps: Vec<&KernelMap<'_>> = std::iter::once(&g.stem)
        .chain(&g.k3)
        .chain(&g.down)
        .chain(&g.up)
        .collect();
    (
        st,
        g.levels.iter().map(|c| c.to_vec()).collect(),
        maps.iter().map(|m| m.nbr.to_vec()).collect(),
    )
}

fn geometry(points: &[Point], cap: NetworkCapacity) -> Result<Owned, trav_core::Error> {
    let mut ws = HostWorkspace::new(trav_core::weights::MODEL.config, cap);
    let mut pre = HostPreprocess::for_points(points.len());
    let mut w = ws.workspace().unwrap();
    let (st, g) = engine().geometry(
        points,
        &PreprocessConfig::default(),
        &mut pre.buffers(),
        VOXEL,
        &mut w,
    )?;
    Ok(own(st, &g))
}

fn geometry_sharing(points: &[Point], cap: NetworkCapacity) -> Result<Owned, trav_core::Error> {
    let mut ws = HostWorkspace::sharing(trav_core::weights::MODEL.config, cap, cap.max_points);
    let mut nb = vec![Neighbour::ZERO; 256];
    let mut w = ws.workspace().unwrap();
    let (st, g) = engine().geometry_sharing(
        points,
        &PreprocessConfig::default(),
        cap.max_points as usize,
        &mut nb,
        VOXEL,
        &mut w,
    )?;
    Ok(own(st, &g))
}

fn run(
    points: &[Point],
    cap: NetworkCapacity,
) -> Result<trav_core::engine::RunStats, trav_core::Error> {
    let mut ws = HostWorkspace::new(trav_core::weights::MODEL.config, cap);
    let mut pre = HostPreprocess::for_points(points.len());
    let n = points.len();
    let (mut p, mut l) = (vec![0u8; n], vec![0u8; n]);
    engine().run(
        points,
        &PreprocessConfig::default(),
        &mut pre.buffers(),
        VOXEL,
        &mut ws.workspace().unwrap(),
        &mut p,
        &mut l,
    )
}

fn pairs(t: &Table) -> u64 {
    t.nbr.iter().filter(|&&i| i != NONE).count() as u64
}

#[test]
fn the_geometry_is_the_runs_and_the_references() {
    for rel in SCANS {
        let pts = points(rel);
        let np = u32::try_from(pts.len()).unwrap();
        let ample = NetworkCapacity::new(np, np);
        let (st, levels, maps) = geometry(&pts, ample).unwrap();
        let rs = run(&pts, ample).unwrap();
        assert_eq!(
            (st.preprocess, st.voxels, st.levels),
            (rs.preprocess, rs.voxels, rs.levels),
            "{rel}"
        );
        let (features, _, _) = preprocess(&pts, &PreprocessConfig::default()).unwrap();
        assert_eq!(
            st.levels,
            level_voxels(&pts, &features, VOXEL).unwrap(),
            "{rel}"
        );
        let vox = trav_host::reference::voxelize_owned(&pts, &features, VOXEL).unwrap();
        assert_eq!(levels[0], vox.coords, "{rel}: level 0");
        let reference = Geometry::build(&levels[0]).unwrap();
        assert_eq!(levels, reference.coords, "{rel}: levels");
        let tables: Vec<&Table> = std::iter::once(&reference.k5)
            .chain(&reference.k3)
            .chain(&reference.down)
            .chain(&reference.up)
            .collect();
        assert_eq!(maps.len(), tables.len());
        for (i, (m, t)) in maps.iter().zip(&tables).enumerate() {
            assert_eq!(m, &t.nbr, "{rel}: map {i}");
        }
        // The pair count the view reports.
        let mut ws = HostWorkspace::new(trav_core::weights::MODEL.config, ample);
        let mut pre = HostPreprocess::for_points(pts.len());
        let mut w = ws.workspace().unwrap();
        let (_, g) = engine()
            .geometry(
                &pts,
                &PreprocessConfig::default(),
                &mut pre.buffers(),
                VOXEL,
                &mut w,
            )
            .unwrap();
        assert_eq!(g.pairs(), tables.iter().map(|t| pairs(t)).sum::<u64>());
        assert!(
            g.pairs() > u64::from(st.levels[0]) * 27,
            "{rel}: {}",
            g.pairs()
        );
        // Preprocessing inside the index arena: the same geometry.
        assert_eq!(
            geometry_sharing(&pts, ample).unwrap(),
            (st, levels, maps),
            "{rel}"
        );
    }
}

#[test]
fn capacities_fail_the_geometry_as_they_fail_the_run() {
    let pts = points(SCANS[0]);
    let np = u32::try_from(pts.len()).unwrap();
    let (st, _, _) = geometry(&pts, NetworkCapacity::new(np, np)).unwrap();
    for level in 0..5 {
        let mut v = st.levels;
        v[level] -= 1;
        let short = NetworkCapacity::per_level(np, v);
        let g = geometry(&pts, short).map(|o| o.0);
        let r = run(&pts, short);
        let want = trav_core::Error::TooManyVoxels {
            level: level as u8,
            max: v[level],
        };
        assert_eq!(g, Err(want), "level {level}");
        assert_eq!(r, Err(want), "level {level}");
        assert_eq!(geometry_sharing(&pts, short).map(|o| o.0), Err(want));
    }
    let exact = NetworkCapacity::per_level(np, st.levels);
    assert_eq!(geometry(&pts, exact).unwrap().0, st);
    assert!(run(&pts, exact).is_ok());
    let few = NetworkCapacity::per_level(np - 1, st.levels);
    let want = trav_core::Error::TooManyPoints { max: np - 1 };
    assert_eq!(geometry(&pts, few).map(|o| o.0), Err(want));
    assert_eq!(run(&pts, few), Err(want));
}
