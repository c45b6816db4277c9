//! `trav infer`: per-point traversability of a scan with the float reference network.
//!
//! Scan -> `trav_core::preprocess` features -> `trav_core::voxel` voxels -> float MinkUNet
//! (`crate::reference`) -> per-point probabilities (NaN for dropped points) as an `N_input`
//! float32 `.npy`, a PLY coloured by label, and a one-line summary. This module wires stages
//! together; it computes nothing itself.

use crate::cli::features::PreprocessArgs;
use crate::io::{PlyColumn, npy, write_ply};
use crate::pipeline::network as predict;
use crate::pipeline::read_points;
use crate::reference::macs;
use anyhow::{Context, Result, anyhow, bail};

mod bag;

use crate::pipeline::{
    LABEL_DROPPED, LABEL_NOT_TRAVERSABLE, LABEL_TRAVERSABLE, Resolved, kernels, resolve_model,
};
use std::path::PathBuf;
use std::time::Instant;

const GREEN: [u8; 3] = [0, 200, 0];
const PURPLE: [u8; 3] = [128, 0, 160];
const GREY: [u8; 3] = [128, 128, 128];

/// Writes `trav infer`'s PLY: the points coloured by label (traversable green, not purple,
/// dropped grey) with a `label` column.
///
/// # Errors
/// I/O errors.
pub(crate) fn write_label_ply(
    path: &std::path::Path,
    points: &[trav_core::Point],
    labels: &[u8],
) -> Result<()> {
    let colors: Vec<[u8; 3]> = labels
        .iter()
        .map(|&l| match l {
            LABEL_TRAVERSABLE => GREEN,
            LABEL_NOT_TRAVERSABLE => PURPLE,
            _ => GREY,
        })
        .collect();
    write_ply(path, points, &colors, &[("label", PlyColumn::U8(labels))])
}

/// Arguments of `trav infer`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scan file (`.bin` KITTI / RELLIS-3D, `.ply`, `.pcd`), or a ROS 2 bag (`.mcap`, with
    /// `--topic`; OUT is then a folder, see `bag`).
    pub scan: PathBuf,
    /// The `sensor_msgs/msg/PointCloud2` topic to read from a bag.
    #[arg(long)]
    pub topic: Option<String>,
    /// Checkpoint: `.pth` (MinkowskiEngine `state_dict`) or `.safetensors`; default: the
    /// shipped model (`models/minkunet34c_v0.2.safetensors`). Its card (`<stem>.json`
    /// beside it) gives the voxel size and threshold. Or a model card (`.json`): its
    /// weights, voxel size, threshold and int8 calibration (`models/minkunet34c_v0.5.json`:
    /// the default weights at 0.5 m).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Architecture name (`MinkUNet34C`, `MinkUNet14A`, ...); detected from the keys if absent.
    #[arg(long)]
    pub arch: Option<String>,
    /// Engine: `int8` (the integer core, quantised from the model and its `.calib.json`)
    /// or `float` (the reference network).
    #[arg(long, default_value = "int8")]
    pub engine: String,
    /// Voxel size, metres; default: the model card's (a model is trained at one voxel size).
    #[arg(long)]
    pub voxel: Option<f64>,
    /// Probability at or above which a point is traversable; default: the model card's.
    #[arg(long)]
    pub threshold: Option<f32>,
    /// Output prefix: writes `OUT.npy` (probabilities) and `OUT.ply` (labels); a path ending
    /// in `.npy` names the `.npy` and the PLY goes beside it.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write a planner's occupancy grid (`nav_msgs/OccupancyGrid` values from the int8
    /// labels, `trav_core::grid`) as the ROS map_server pair `GRID.pgm` + `GRID.yaml`.
    #[arg(long)]
    pub grid: Option<PathBuf>,
    /// Occupancy grid cell edge, metres.
    #[arg(long, default_value_t = 0.2)]
    pub grid_resolution: f32,
    /// Occupancy grid side, cells (centred on the sensor; 460 x 0.2 m covers the 45 m crop).
    #[arg(long, default_value_t = 460)]
    pub grid_cells: u32,
    /// Leave points higher than this (metres, sensor frame) out of the grid: overhangs.
    #[arg(long, default_value_t = f32::INFINITY)]
    pub grid_max_z: f32,
    /// Worker threads of the int8 engine (each layer's output rows split between them; the
    /// output bits do not depend on it); default: one per core.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Instruction set of the int8 convolutions: `auto` (the fastest this CPU has), or one
    /// of `portable`, `avx2`, `avx-vnni`, `avx512-vnni`, `neon`, `neon-dot`, `neon-i8mm` (an
    /// error if the CPU lacks it). The
    /// output bits are the same on every path.
    #[arg(long, default_value = "auto")]
    pub isa: String,
    /// Preprocessing options.
    #[command(flatten)]
    pub pre: PreprocessArgs,
}

fn resolve(args: &Args) -> Result<Resolved> {
    resolve_model(args.model.as_deref(), args.voxel, args.threshold)
}

/// Runs `trav infer`.
///
/// # Errors
/// Unknown engine or architecture, unreadable scan or checkpoint, a checkpoint that does not
/// fit the architecture, preprocessing or voxelisation errors, unwritable outputs.
pub fn run(args: &Args) -> Result<()> {
    let r = resolve(args)?;
    if bag::is_bag(&args.scan) {
        return bag::run(args, &r);
    }
    if args.engine == "int8" {
        return run_int8_engine(args, &r);
    }
    if args.engine != "float" {
        bail!(
            "engine `{}` is not available; use `--engine int8` or `--engine float`",
            args.engine
        );
    }
    let (model, config) = predict::load_float(&r.model, args.arch.as_deref())?;

    let points = read_points(&args.scan)?;
    let t0 = Instant::now();
    let fwd = predict::float_forward(&model, &points, &args.pre.config(), r.voxel)?;
    let (probs, stats) = (&fwd.probs, &fwd.stats);
    let dt = t0.elapsed();

    let (npy_path, ply_path) = if args.out.extension().is_some_and(|e| e == "npy") {
        (args.out.clone(), args.out.with_extension("ply"))
    } else {
        let s = args.out.as_os_str().to_owned();
        let mut a = s.clone();
        a.push(".npy");
        let mut b = s;
        b.push(".ply");
        (PathBuf::from(a), PathBuf::from(b))
    };
    npy::write_f32(&npy_path, &[probs.len()], probs)
        .with_context(|| format!("writing {}", npy_path.display()))?;
    let labels = predict::float_labels(probs, r.threshold);
    write_label_ply(&ply_path, &points, &labels)?;
    let kept = labels.iter().filter(|&&l| l != LABEL_DROPPED).count();
    let trav = labels.iter().filter(|&&l| l == LABEL_TRAVERSABLE).count();
    let share = if kept > 0 {
        100.0 * trav as f64 / kept as f64
    } else {
        0.0
    };
    println!(
        "{}: {} points ({} kept, {} dropped), {} voxels at {} m, {:.1} % traversable (p >= {}, {}), {:.2} GMACs, {:.0} ms (float {}); wrote {} and {}",
        args.scan.display(),
        points.len(),
        kept,
        stats.dropped(),
        fwd.voxels,
        r.voxel,
        share,
        r.threshold,
        r.source,
        macs(&config, &fwd.geom) as f64 / 1e9,
        dt.as_secs_f64() * 1e3,
        config.family_name().unwrap_or("custom"),
        npy_path.display(),
        ply_path.display()
    );
    Ok(())
}

/// `--engine int8`: quantises the model with the calibration beside it and runs the core's
/// integer engine; writes probabilities (`u8 / 255`, NaN for dropped points) and the PLY.
fn run_int8_engine(args: &Args, res: &Resolved) -> Result<()> {
    let kern = kernels(&args.isa)?;
    // The shipped model at its own threshold is compiled into the core (bit-identical to
    // the run-time quantiser, tests/int8_vs_float.rs): no quantisation at start-up.
    let hm = predict::int8_model(
        &res.model,
        res.calibration.as_deref(),
        res.int8_takes_threshold.then_some(res.threshold),
    )?;
    let compiled = hm.is_none();
    let points = read_points(&args.scan)?;
    let t0 = Instant::now();
    let exec = args.threads.map_or_else(
        crate::threads::Threads::all_cores,
        crate::threads::Threads::new,
    );
    let (r, threshold_u8, format) = predict::with_int8_model(hm.as_ref(), |model| {
        let r = crate::pipeline::run_int8_with(
            model,
            &points,
            &args.pre.config(),
            res.voxel,
            &exec,
            kern,
        )?;
        // int8 or 16-bit weights (`trav_spec::quant::w16`); int8 or 16-bit activations
        // (`trav_spec::quant::a16`)
        let format = match (model.config.weight_bytes, model.config.activation_bytes) {
            (2, 2) => "16-bit weights and activations,",
            (_, 2) => "int8 weights, 16-bit activations,",
            _ => "int8",
        };
        anyhow::Ok((r, model.threshold_u8, format))
    })?;
    let dt = t0.elapsed();
    let probs = predict::int8_probs(&r.probs, &r.labels);
    let npy_path = if args.out.extension().is_some_and(|e| e == "npy") {
        args.out.clone()
    } else {
        let mut a = args.out.as_os_str().to_owned();
        a.push(".npy");
        PathBuf::from(a)
    };
    let ply_path = npy_path.with_extension("ply");
    npy::write_f32(&npy_path, &[probs.len()], &probs)
        .with_context(|| format!("writing {}", npy_path.display()))?;
    write_label_ply(&ply_path, &points, &r.labels)?;
    if let Some(prefix) = &args.grid {
        let c = trav_core::grid::GridConfig {
            max_z: args.grid_max_z,
            ..trav_core::grid::GridConfig::centred(args.grid_resolution, args.grid_cells)
        };
        let mut grid = vec![0i8; c.cells()];
        let st = trav_core::grid::occupancy(&points[..], &r.probs, &r.labels, &c, &mut grid)
            .map_err(|e| anyhow!("occupancy grid: {e}"))?;
        let (pgm, yaml) = crate::io::occupancy::write_map(prefix, &grid, &c)?;
        println!(
            "occupancy grid {} x {} at {} m: {} known cells from {} points ({} above max_z, {} outside); wrote {} and {}",
            c.width,
            c.height,
            c.resolution,
            st.known_cells,
            st.used,
            st.above,
            st.outside,
            pgm.display(),
            yaml.display()
        );
    }
    let kept = r.labels.iter().filter(|&&l| l != LABEL_DROPPED).count();
    let trav = r.labels.iter().filter(|&&l| l == LABEL_TRAVERSABLE).count();
    println!(
        "{}: {} points ({} kept), {} voxels at {} m, {:.1} % traversable (u8 >= {}, threshold {} from {}), {:.0} ms ({} {}{}, {} kernels, incl. preprocessing); wrote {} and {}",
        args.scan.display(),
        points.len(),
        kept,
        r.voxels,
        res.voxel,
        if kept > 0 {
            100.0 * trav as f64 / kept as f64
        } else {
            0.0
        },
        threshold_u8,
        res.threshold,
        res.source,
        dt.as_secs_f64() * 1e3,
        format,
        res.model
            .file_name()
            .map(|f| f.to_string_lossy())
            .unwrap_or_default(),
        if compiled { ", compiled in" } else { "" },
        r.isa,
        npy_path.display(),
        ply_path.display()
    );
    Ok(())
}
