//! # Pieces of a distributed batch job (`trav-batch`, the Python package's Ray driver)
//!
//! A scheduler splits a job into items (a scan, a range of a bag's messages, one scan of an
//! evaluation) that workers run anywhere, and puts the results together where the job
//! started. This module is what each side calls, so that the results are those of the
//! single-machine commands, bit for bit:
//!
//! - [`InferJob`]: one scan to `trav infer`'s files ([`InferJob::scan`]), or clouds of a
//!   bag, read where the job started ([`BagStream`]), to their `.npy` and the messages of
//!   `labels.mcap` ([`InferJob::clouds`]); [`BagOutputs`] writes `labels.mcap` and
//!   `latency.csv` from those messages in bag order, as `trav infer BAG --topic T` does;
//! - [`EvalNetworks`] (on the workers): the networks of a `trav eval` command line and each
//!   scan's per-point probabilities, at the angles the rotation study asks;
//!   [`EvalJob`] (where the job started): the scans of that command, which probabilities it
//!   still needs, and the evaluation itself, run by [`crate::eval::evaluate`] on the
//!   probabilities the workers computed (a [`Spooled`] engine per network), then written as
//!   `trav eval` writes it (`eval.json`, the CSVs, the plots, the PLY and PNG files).
//!
//! Must not: schedule, retry, print, or know which scheduler runs it.

use crate::cli::eval::Args as EvalArgs;
use crate::cli::eval::{ModelSpec, NetEngine, spec_for};
use crate::cli::infer::Args as InferArgs;
use crate::eval::report::{RunInfo, Table1Row};
use crate::eval::{
    BaselineEngine, Engine, EvalOptions, EvalScan, Evaluation, evaluate, rotate_z, sanitize,
};
use crate::io::bag::{self, BagWriter};
use crate::io::ros2::{self, PointCloud2, Values};
use crate::io::{LabelMap, ScanEntry, SequenceFilter, npy, walk};
use crate::model_card::{ModelRef, default_model};
use crate::pipeline::{LABEL_DROPPED, LABEL_TRAVERSABLE, Network, Resolved};
use crate::threads::Threads;
use anyhow::{Context, Result, anyhow, bail};
use clap::Parser;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;
use trav_core::grid::GridConfig;
use trav_core::preprocess::PreprocessConfig;

/// Header of a bag's `latency.csv` (as `trav infer BAG` writes it).
pub const LATENCY_HEADER: &str = "index,log_time_ns,stamp_sec,stamp_nanosec,points,kept,traversable,voxels,decode_ms,infer_ms,write_ms,total_ms\n";

#[derive(Parser, Debug)]
#[command(name = "trav infer", no_binary_name = true)]
struct InferCli {
    #[command(flatten)]
    args: InferArgs,
}

#[derive(Parser, Debug)]
#[command(name = "trav eval", no_binary_name = true)]
struct EvalCli {
    #[command(flatten)]
    args: EvalArgs,
}

/// The network of a `trav infer` command line, loaded once for many scans.
pub struct InferJob {
    net: Network,
    run: Resolved,
    pre: PreprocessConfig,
    exec: Threads,
    grid: GridConfig,
}

/// What one scan gave.
#[derive(Clone, Debug)]
pub struct ScanDone {
    /// The files written, in the order `trav infer` writes them.
    pub files: Vec<PathBuf>,
    /// Points in the scan.
    pub points: usize,
    /// Points with a prediction.
    pub kept: usize,
    /// Points called traversable.
    pub traversable: usize,
}

/// One cloud of a bag through the network: its `.npy` is written, the rest goes into
/// `labels.mcap` and `latency.csv` ([`BagOutputs`]).
#[derive(Clone, Debug)]
pub struct BagCloud {
    /// Index of the cloud among the topic's messages (bag order, from 0).
    pub index: usize,
    /// The `.npy` written.
    pub npy: PathBuf,
    /// Log time of the input message, ns.
    pub log_time: u64,
    /// Publish time of the input message, ns.
    pub publish_time: u64,
    /// The cloud with `traversability` and `label` appended, CDR.
    pub cloud_cdr: Vec<u8>,
    /// Its `nav_msgs/msg/OccupancyGrid`, CDR.
    pub grid_cdr: Vec<u8>,
    /// Its `latency.csv` row (with the newline).
    pub csv_row: String,
}

impl InferJob {
    /// Loads the network that `trav infer ARGS` runs; `argv` are its options without the
    /// scan and `--out` (`--model M --engine float --threads 2 ...`); `--grid` is not one
    /// (each scan names its own map, [`Self::scan`]).
    ///
    /// # Errors
    /// Options `trav infer` rejects, an unloadable model.
    pub fn from_argv(argv: &[String]) -> Result<Self> {
        let mut full: Vec<String> = vec!["-".into(), "--out".into(), "-".into()];
        full.extend(argv.iter().cloned());
        let args = InferCli::try_parse_from(&full)
            .map_err(|e| anyhow!("{}", e.to_string().trim_end()))?
            .args;
        if args.grid.is_some() {
            bail!("give each scan's map to InferJob::scan, not --grid");
        }
        let run =
            crate::pipeline::resolve_model(args.model.as_deref(), args.voxel, args.threshold)?;
        let net = Network::for_run(&args.engine, &run, args.arch.as_deref())?
            .with_kernels(crate::pipeline::kernels(&args.isa)?);
        let exec = args.threads.map_or_else(Threads::all_cores, Threads::new);
        let grid = GridConfig {
            max_z: args.grid_max_z,
            ..GridConfig::centred(args.grid_resolution, args.grid_cells)
        };
        Ok(Self {
            net,
            run,
            pre: args.pre.config(),
            exec,
            grid,
        })
    }

    /// The instruction set of the int8 convolutions (`float` for the float engine).
    pub fn isa_name(&self) -> &'static str {
        self.net.isa().map_or("float", |i| i.name())
    }

    /// Engine name (`int8`, `float`).
    pub fn engine(&self) -> &'static str {
        self.net.engine()
    }

    /// Runs one scan and writes what `trav infer SCAN --out OUT [--grid GRID]` writes:
    /// `OUT.npy`, `OUT.ply` and, for the int8 engine, `GRID.pgm` + `GRID.yaml`.
    ///
    /// # Errors
    /// An unreadable scan, engine errors, unwritable outputs.
    pub fn scan(&self, scan: &Path, out: &Path, grid: Option<&Path>) -> Result<ScanDone> {
        let points = crate::pipeline::read_points(scan)?;
        let p = self
            .net
            .predict(&points, &self.pre, self.run.voxel, &self.exec)
            .with_context(|| format!("running {}", scan.display()))?;
        let npy_path = with_suffix(out, ".npy");
        let ply_path = npy_path.with_extension("ply");
        npy::write_f32(&npy_path, &[p.probs.len()], &p.probs)
            .with_context(|| format!("writing {}", npy_path.display()))?;
        crate::cli::infer::write_label_ply(&ply_path, &points, &p.labels)?;
        let mut files = vec![npy_path, ply_path];
        // `trav infer --grid` writes a map for the int8 engine only.
        if let (Some(prefix), Network::Int8(..)) = (grid, &self.net) {
            let mut cells = vec![0i8; self.grid.cells()];
            trav_core::grid::occupancy(&points[..], &p.probs_u8, &p.labels, &self.grid, &mut cells)
                .map_err(|e| anyhow!("occupancy grid: {e}"))?;
            let (pgm, yaml) = crate::io::occupancy::write_map(prefix, &cells, &self.grid)?;
            files.push(pgm);
            files.push(yaml);
        }
        Ok(ScanDone {
            files,
            points: points.len(),
            kept: p.labels.iter().filter(|&&l| l != LABEL_DROPPED).count(),
            traversable: p.labels.iter().filter(|&&l| l == LABEL_TRAVERSABLE).count(),
        })
    }

    /// Runs clouds read from a bag ([`BagStream`]) and writes each one's `NNNNNN.npy`
    /// into `dir`; one result per cloud, in order (an error for a cloud that does not
    /// decode or run; the others go on).
    ///
    /// # Errors
    /// An uncreatable `dir`.
    pub fn clouds(
        &self,
        topic: &str,
        clouds: &[RawCloud],
        dir: &Path,
    ) -> Result<Vec<Result<BagCloud>>> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        Ok(clouds
            .iter()
            .map(|c| {
                self.cloud(c, dir).with_context(|| {
                    format!(
                        "message {} of {topic} (log time {} ns)",
                        c.index, c.log_time
                    )
                })
            })
            .collect())
    }

    /// One cloud, as the loop of `trav infer BAG` runs it.
    fn cloud(&self, m: &RawCloud, dir: &Path) -> Result<BagCloud> {
        let n = m.index;
        let t0 = Instant::now();
        let mut cloud = PointCloud2::from_cdr(&m.data)?;
        let points = cloud.points()?;
        let t1 = Instant::now();
        let p = self
            .net
            .predict(&points, &self.pre, self.run.voxel, &self.exec)?;
        let t2 = Instant::now();
        let npy_path = dir.join(format!("{n:06}.npy"));
        npy::write_f32(&npy_path, &[p.probs.len()], &p.probs)
            .with_context(|| format!("writing {}", npy_path.display()))?;
        cloud.add_field("traversability", Values::F32(&p.probs), 0)?;
        cloud.add_field("label", Values::U8(&p.labels), 0)?;
        let cloud_cdr = cloud.to_cdr(false);
        let mut cells = vec![0i8; self.grid.cells()];
        trav_core::grid::occupancy(&points[..], &p.probs_u8, &p.labels, &self.grid, &mut cells)
            .map_err(|e| anyhow!("occupancy grid: {e}"))?;
        let grid_cdr = ros2::occupancy_grid_cdr(&cloud.header, &cells, &self.grid);
        let t3 = Instant::now();
        let kept = p.labels.iter().filter(|&&l| l != LABEL_DROPPED).count();
        let trav = p.labels.iter().filter(|&&l| l == LABEL_TRAVERSABLE).count();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        let csv_row = format!(
            "{n},{},{},{},{},{kept},{trav},{},{:.3},{:.3},{:.3},{:.3}\n",
            m.log_time,
            cloud.header.sec,
            cloud.header.nanosec,
            points.len(),
            p.voxels,
            ms(t0, t1),
            ms(t1, t2),
            ms(t2, t3),
            ms(t0, t3)
        );
        Ok(BagCloud {
            index: n,
            npy: npy_path,
            log_time: m.log_time,
            publish_time: m.publish_time,
            cloud_cdr,
            grid_cdr,
            csv_row,
        })
    }
}

/// One message of a bag's cloud topic, as read: what a worker needs to run it.
#[derive(Clone, Debug)]
pub struct RawCloud {
    /// Index among the topic's messages (bag order, from 0).
    pub index: usize,
    /// Log time, ns.
    pub log_time: u64,
    /// Publish time, ns.
    pub publish_time: u64,
    /// The `sensor_msgs/msg/PointCloud2`, CDR.
    pub data: Vec<u8>,
}

/// The clouds of a bag topic in bag order, read once (streamed, as `trav infer BAG`
/// reads them) and handed out in batches, so workers need not see the bag nor read it.
pub struct BagStream {
    path: PathBuf,
    topic: String,
    messages: Box<dyn Iterator<Item = mcap::McapResult<mcap::Message<'static>>> + Send>,
    next: usize,
}

impl BagStream {
    /// Opens `topic` of a bag.
    ///
    /// # Errors
    /// As [`bag_clouds`].
    pub fn open(bag_path: &Path, topic: &str) -> Result<Self> {
        bag_clouds(bag_path, topic)?;
        Ok(Self {
            path: bag_path.to_path_buf(),
            topic: topic.to_owned(),
            // crate::io::bag::messages's reader, owning its file (that function's iterator
            // borrows the path).
            messages: Box::new(mcap::io::MessageReader::new(std::io::BufReader::new(
                std::fs::File::open(bag_path)
                    .with_context(|| format!("opening {}", bag_path.display()))?,
            ))),
            next: 0,
        })
    }

    /// The next at most `n` clouds (none at the end).
    ///
    /// # Errors
    /// A malformed record (the stream cannot go on past it).
    pub fn next_batch(&mut self, n: usize) -> Result<Vec<RawCloud>> {
        let mut out = Vec::new();
        while out.len() < n {
            let Some(m) = self.messages.next() else {
                break;
            };
            let m = m.with_context(|| {
                format!("reading {} after cloud {}", self.path.display(), self.next)
            })?;
            if m.channel.topic != self.topic {
                continue;
            }
            out.push(RawCloud {
                index: self.next,
                log_time: m.log_time,
                publish_time: m.publish_time,
                data: m.data.into_owned(),
            });
            self.next += 1;
        }
        Ok(out)
    }
}

/// `path` with `suffix` appended (`a/b` -> `a/b.npy`), unless it already ends in it.
fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    if path.to_string_lossy().ends_with(suffix) {
        return path.to_path_buf();
    }
    let mut s = path.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

/// Number of clouds on `topic` of a bag, checking that it is a CDR PointCloud2 topic.
///
/// # Errors
/// An unreadable bag, a topic it lacks or that carries other messages (the error lists
/// its PointCloud2 topics).
pub fn bag_clouds(bag_path: &Path, topic: &str) -> Result<u64> {
    let topics = bag::topics(bag_path)?;
    let clouds = || {
        let l: Vec<String> = topics
            .iter()
            .filter(|t| t.schema == ros2::POINTCLOUD2)
            .map(|t| t.name.clone())
            .collect();
        if l.is_empty() {
            "none".to_owned()
        } else {
            l.join(", ")
        }
    };
    let Some(t) = topics.iter().find(|t| t.name == topic) else {
        bail!(
            "topic `{topic}` is not in {} (its sensor_msgs/msg/PointCloud2 topics: {})",
            bag_path.display(),
            clouds()
        );
    };
    if t.schema != ros2::POINTCLOUD2 || t.encoding != "cdr" {
        bail!(
            "topic `{topic}` of {} carries `{}` messages in `{}`, not {} in cdr (its PointCloud2 topics: {})",
            bag_path.display(),
            t.schema,
            t.encoding,
            ros2::POINTCLOUD2,
            clouds()
        );
    }
    Ok(t.messages)
}

/// `dir/labels.mcap` and `dir/latency.csv` of a bag topic written from its clouds in bag
/// order, one at a time, as `trav infer BAG --topic TOPIC --out DIR` writes them (the same
/// channels, records and order).
pub struct BagOutputs {
    dir: PathBuf,
    out: BagWriter,
    cloud_ch: u16,
    grid_ch: u16,
    csv: String,
}

impl BagOutputs {
    /// Creates `dir/labels.mcap` with the channels of `topic`.
    ///
    /// # Errors
    /// An unwritable folder.
    pub fn create(dir: &Path, topic: &str) -> Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut out = BagWriter::create(&dir.join("labels.mcap"))?;
        let cloud_ch = out.channel(
            &format!("{topic}/traversability"),
            ros2::POINTCLOUD2,
            &ros2::pointcloud2_schema(),
        )?;
        let grid_ch = out.channel(
            &format!("{topic}/occupancy_grid"),
            ros2::OCCUPANCY_GRID,
            &ros2::occupancy_grid_schema(),
        )?;
        Ok(Self {
            dir: dir.to_path_buf(),
            out,
            cloud_ch,
            grid_ch,
            csv: String::from(LATENCY_HEADER),
        })
    }

    /// The next cloud: its log and publish times, the labelled cloud and its grid (CDR,
    /// [`BagCloud`]), its `latency.csv` row.
    ///
    /// # Errors
    /// A write error.
    pub fn write(
        &mut self,
        log_time: u64,
        publish_time: u64,
        cloud: &[u8],
        grid: &[u8],
        csv_row: &str,
    ) -> Result<()> {
        self.out
            .write(self.cloud_ch, log_time, publish_time, cloud)?;
        self.out.write(self.grid_ch, log_time, publish_time, grid)?;
        self.csv.push_str(csv_row);
        Ok(())
    }

    /// Closes `labels.mcap` and writes `latency.csv`.
    ///
    /// # Errors
    /// A write error.
    pub fn finish(self) -> Result<()> {
        self.out.finish()?;
        let p = self.dir.join("latency.csv");
        std::fs::write(&p, self.csv).with_context(|| format!("writing {}", p.display()))
    }
}

/// The files a model consists of: the weights, and the card and calibration that go with
/// them (for a card: the card, its weights and calibration), those that exist. A worker
/// with copies of them at the same relative places runs the same model.
///
/// # Errors
/// An unreadable card.
pub fn model_files(model: &Path) -> Result<Vec<PathBuf>> {
    let m = ModelRef::resolve(model)?;
    let mut files = vec![m.weights.clone()];
    if crate::model_card::is_card(model) {
        files.push(model.to_path_buf());
    }
    let (calib, card) = trav_weights_gen::quantize::sidecars(&m.weights);
    files.extend(m.calibration.clone());
    files.push(calib);
    files.push(card);
    let mut out: Vec<PathBuf> = Vec::new();
    for f in files {
        if f.is_file() && !out.contains(&f) {
            out.push(f);
        }
    }
    Ok(out)
}

fn parse_eval(argv: &[String]) -> Result<EvalArgs> {
    let a = EvalCli::try_parse_from(argv)
        .map_err(|e| anyhow!("{}", e.to_string().trim_end()))?
        .args;
    if a.table {
        bail!("--table is not distributed: run `trav eval --table`");
    }
    Ok(a)
}

/// The settings `trav eval` runs its networks with.
struct Spec {
    model: ModelSpec,
    calib: Option<PathBuf>,
    int8_threshold: Option<f32>,
}

fn spec_of(a: &EvalArgs) -> Result<Spec> {
    let model = ModelRef::resolve(&a.model.clone().unwrap_or_else(default_model))?;
    Ok(Spec {
        model: spec_for(&model, a.voxel, a.threshold)?,
        calib: a.calib.clone().or_else(|| model.calibration.clone()),
        int8_threshold: a.threshold.or_else(|| model.card_threshold()),
    })
}

/// A network engine of an evaluation.
type Net = NetEngine;

/// The network engines `trav eval --engine E` runs.
fn network_engines(kind: &str, s: &Spec) -> Result<Vec<Net>> {
    crate::cli::eval::network_engines(kind, &s.model, s.calib.as_deref(), s.int8_threshold)
}

/// The networks of a `trav eval` command line, on a worker.
pub struct EvalNetworks {
    engines: Vec<Net>,
}

/// One scan's probabilities from one network at one rotation angle.
#[derive(Clone, Debug)]
pub struct Probabilities {
    /// The spool file name ([`spool_name`]).
    pub name: String,
    /// The probabilities as a float32 `.npy`.
    pub npy: Vec<u8>,
}

impl EvalNetworks {
    /// Loads the networks `trav eval ARGV` evaluates (`argv`: its options, as typed).
    ///
    /// # Errors
    /// Options `trav eval` rejects, an unloadable model.
    pub fn from_argv(argv: &[String]) -> Result<Self> {
        let a = parse_eval(argv)?;
        let spec = spec_of(&a)?;
        Ok(Self {
            engines: network_engines(&a.engine, &spec)?,
        })
    }

    /// The probabilities of scan number `index` (of [`EvalJob::needs`]) at each angle of
    /// `angles` (degrees; 0: as recorded), from every network, as `trav eval` computes them.
    ///
    /// # Errors
    /// An unreadable scan, engine errors.
    pub fn probabilities(
        &self,
        index: usize,
        scan: &Path,
        angles: &[f64],
    ) -> Result<Vec<Probabilities>> {
        let s =
            crate::io::read_scan(scan).with_context(|| format!("reading {}", scan.display()))?;
        let entry = ScanEntry {
            scan: scan.to_path_buf(),
            labels: None,
            sequence: String::new(),
            frame: String::new(),
            layout: crate::io::Layout::Plain,
        };
        let mut out = Vec::new();
        for e in &self.engines {
            for &a in angles {
                let pts = if a == 0.0 {
                    s.points.clone()
                } else {
                    rotate_z(&s.points, a)
                };
                let view = EvalScan {
                    entry: &entry,
                    points: &pts,
                    rotation_deg: a,
                };
                let p = e
                    .probabilities(&view)
                    .with_context(|| format!("engine {} on {}", e.name(), scan.display()))?;
                let data: Vec<u8> = p.iter().flat_map(|v| v.to_le_bytes()).collect();
                out.push(Probabilities {
                    name: spool_name(index, e.name(), a),
                    npy: npy::to_bytes(&[p.len()], npy::Dtype::F32, &data),
                });
            }
        }
        Ok(out)
    }
}

/// Spool file name of scan `index`'s probabilities from `engine` at `angle` degrees.
pub fn spool_name(index: usize, engine: &str, angle: f64) -> String {
    format!(
        "{index:06}_{}_{:016x}.npy",
        sanitize(engine),
        angle.to_bits()
    )
}

/// A network's probabilities read from the spool the workers filled; its name and threshold
/// are the network's, so the evaluation is the one `trav eval` computes.
pub struct Spooled<'a> {
    inner: &'a dyn Engine,
    dir: PathBuf,
    index: &'a HashMap<PathBuf, usize>,
}

impl Engine for Spooled<'_> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn probabilities(&self, scan: &EvalScan<'_>) -> Result<Vec<f32>> {
        let i = self
            .index
            .get(&scan.entry.scan)
            .ok_or_else(|| anyhow!("{} is not in the job", scan.entry.scan.display()))?;
        let p = self
            .dir
            .join(spool_name(*i, self.inner.name(), scan.rotation_deg));
        npy::read(&p)
            .with_context(|| format!("reading {}", p.display()))?
            .to_f32()
    }

    fn threshold(&self) -> f32 {
        self.inner.threshold()
    }

    fn supports_rotation(&self) -> bool {
        self.inner.supports_rotation()
    }
}

/// A `trav eval` command line, where the job started: its scans, what the workers must
/// compute, and the evaluation from their results.
pub struct EvalJob {
    args: EvalArgs,
    entries: Vec<ScanEntry>,
    map: LabelMap,
    spec: Spec,
    engines: Vec<Net>,
    baseline: Option<(PathBuf, BaselineEngine)>,
}

/// What the evaluation wrote.
#[derive(Clone, Debug)]
pub struct EvalDone {
    /// Scans evaluated.
    pub scans: usize,
    /// Report files (`eval.json`, CSVs, plots), then the PLY / PNG files.
    pub files: Vec<PathBuf>,
    /// Per engine: name, per-scan mean F1, pooled F1.
    pub f1: Vec<(String, f64, f64)>,
}

impl EvalJob {
    /// The scans and networks of `trav eval ARGV` (the same scans, in the same order).
    ///
    /// # Errors
    /// As `trav eval`: bad options, no labelled scans, an unloadable model or baseline.
    pub fn from_argv(argv: &[String]) -> Result<Self> {
        let args = parse_eval(argv)?;
        let map = match &args.label_map {
            Some(p) => LabelMap::from_file(p)?,
            None => LabelMap::for_dataset(&args.dataset)?,
        };
        let filter = SequenceFilter::parse(&args.sequences);
        let mut entries = walk(&args.root, &filter)?;
        entries.retain(|e| e.labels.is_some() || e.layout == crate::io::Layout::Plain);
        if let Some(n) = args.max_scans {
            entries.truncate(n);
        }
        if entries.is_empty() {
            bail!("no labelled scans under {}", args.root.display());
        }
        let spec = spec_of(&args)?;
        let engines = network_engines(&args.engine, &spec)?;
        let baseline = args
            .baseline
            .clone()
            .or_else(|| {
                Some(args.out.join(crate::cli::eval::BASELINE_INDEX)).filter(|p| p.is_file())
            })
            .map(|p| BaselineEngine::load(&p).map(|b| (p, b)))
            .transpose()?;
        Ok(Self {
            args,
            entries,
            map,
            spec,
            engines,
            baseline,
        })
    }

    /// The scans, in evaluation order.
    pub fn scans(&self) -> Vec<PathBuf> {
        self.entries.iter().map(|e| e.scan.clone()).collect()
    }

    /// The output folder.
    pub fn out(&self) -> &Path {
        &self.args.out
    }

    fn options(&self, out: Option<PathBuf>) -> EvalOptions {
        EvalOptions {
            range_m: self.args.range,
            rotation_step_deg: self.args.rotation_step,
            rotation_scans: self.args.rotation_scans,
            jobs: self.args.jobs.unwrap_or_else(|| {
                std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
            }),
            out,
            ply_scans: self.args.ply_scans.unwrap_or(usize::MAX),
            bev_scans: self.args.bev_scans,
            progress: false,
        }
    }

    /// What the evaluation of the scans not in `excluded` (indices into [`Self::scans`])
    /// reads: per scan index, the angles (degrees, 0 first) and the spool file names of the
    /// networks' probabilities at them. A scan is in the rotation study by its place among
    /// the scans evaluated, so leaving one out can move the study to another.
    pub fn needs(&self, excluded: &[usize]) -> Vec<(usize, Vec<f64>, Vec<String>)> {
        let angles = self.options(None).angles();
        let mut out = Vec::new();
        for (place, i) in (0..self.entries.len())
            .filter(|i| !excluded.contains(i))
            .enumerate()
        {
            let a: Vec<f64> = if place < self.args.rotation_scans && !angles.is_empty() {
                angles.clone()
            } else {
                vec![0.0]
            };
            let names = self
                .engines
                .iter()
                .flat_map(|e| a.iter().map(|&x| spool_name(i, e.name(), x)))
                .collect();
            out.push((i, a, names));
        }
        out
    }

    /// Evaluates the scans not in `excluded` from the probabilities in `spool` and writes
    /// what `trav eval` writes into the output folder.
    ///
    /// # Errors
    /// Missing spool files, unreadable scans or labels, unwritable outputs.
    pub fn finish(&self, spool: &Path, excluded: &[usize]) -> Result<EvalDone> {
        let entries: Vec<ScanEntry> = self
            .entries
            .iter()
            .enumerate()
            .filter(|(i, _)| !excluded.contains(i))
            .map(|(_, e)| e.clone())
            .collect();
        if entries.is_empty() {
            bail!("no scan left to evaluate");
        }
        let index: HashMap<PathBuf, usize> = self
            .entries
            .iter()
            .enumerate()
            .map(|(i, e)| (e.scan.clone(), i))
            .collect();
        let spooled: Vec<Spooled<'_>> = self
            .engines
            .iter()
            .map(|e| Spooled {
                inner: e.as_ref(),
                dir: spool.to_path_buf(),
                index: &index,
            })
            .collect();
        let mut refs: Vec<&dyn Engine> = spooled.iter().map(|s| s as &dyn Engine).collect();
        if let Some((_, b)) = &self.baseline {
            refs.push(b);
        }
        let out = &self.args.out;
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        let ev: Evaluation =
            evaluate(&entries, &self.map, &refs, &self.options(Some(out.clone())))?;
        let model_name = self.spec.model.path.display().to_string();
        let table1 = Table1Row::from_evaluation(&ev, &model_name, self.spec.model.voxel);
        let run = RunInfo {
            dataset: self.args.dataset.clone(),
            root: self.args.root.display().to_string(),
            sequences: self
                .args
                .sequences
                .split(',')
                .map(str::trim)
                .filter(|s| !s.is_empty())
                .map(str::to_string)
                .collect(),
            model: model_name,
            voxel: self.spec.model.voxel,
            threshold: self.spec.model.threshold,
            baseline: self.baseline.as_ref().map(|(p, _)| p.display().to_string()),
            version: env!("CARGO_PKG_VERSION").to_string(),
        };
        let mut files = crate::eval::report::write_all(out, &run, &ev, &table1)?;
        files.extend(crate::eval::plots::write_all(&ev, out)?);
        files.extend(ev.files.iter().cloned());
        Ok(EvalDone {
            scans: ev.scans,
            files,
            f1: ev
                .summary
                .iter()
                .map(|s| (s.engine.clone(), s.per_scan_mean.f1, s.pooled.f1))
                .collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suffix_is_appended_once() {
        assert_eq!(with_suffix(Path::new("a/b"), ".npy"), Path::new("a/b.npy"));
        assert_eq!(
            with_suffix(Path::new("a/b.npy"), ".npy"),
            Path::new("a/b.npy")
        );
        assert_eq!(
            with_suffix(Path::new("a/b.c"), ".npy"),
            Path::new("a/b.c.npy")
        );
    }

    #[test]
    fn spool_names_tell_scans_engines_and_angles_apart() {
        let a = spool_name(3, "patchwork++", 0.0);
        assert_eq!(a, "000003_patchworkpp_0000000000000000.npy");
        assert_ne!(spool_name(3, "int8", 15.0), spool_name(3, "int8", 30.0));
        assert_ne!(spool_name(3, "int8", 0.0), spool_name(4, "int8", 0.0));
    }

    #[test]
    fn bad_options_are_refused_as_the_cli_refuses_them() {
        let e = InferJob::from_argv(&["--engine".into(), "fp64".into()])
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("fp64"), "{e}");
        let e = EvalJob::from_argv(&["--root".into(), "x".into()])
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("--dataset"), "{e}");
        let e = parse_eval(&[
            "--dataset".into(),
            "semantickitti".into(),
            "--root".into(),
            "x".into(),
            "--out".into(),
            "y".into(),
            "--table".into(),
        ])
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
        assert!(e.contains("--table"), "{e}");
    }
}
