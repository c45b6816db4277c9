//! Where a whole-pipeline run spends its time at 1 and at N threads: the int8 engine
//! (`Engine::run`: preprocessing, voxelisation, kernel maps, every layer, slicing; the
//! compiled-in model) on the bundled SemanticKITTI 00/000000 at 0.2 and 0.5 m, through an
//! executor that records when each parallel section (`Executor::run`) starts and ends and
//! how long each of its tasks took.
//!
//! Three plans, interleaved run by run so that a shared machine's drift hits all alike:
//! 1 thread; N threads taking the section's chunks in fixed contiguous groups (what an
//! executor with one chunk per worker does); N threads each taking the next unclaimed chunk
//! (`trav_host::threads::Threads`). Per plan, medians of: the run, its serial time (outside
//! every section: bounds the scaling, Amdahl), the summed task time (grows when the cores
//! slow each other down), and the time the sections waited on their slowest worker.
//!
//! `cargo bench -p trav-benches --bench timeline [-- RUNS]` (default 7). Not criterion: it
//! prints a breakdown, not one figure. `TRAV_TIMELINE_SECTIONS=1` also lists every section of
//! the last N-thread run in order (a per-layer profile: stem, then each layer and addition).
#![allow(missing_docs)]
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench aborts on bad bundled data

use std::sync::Mutex;
use std::time::Instant;
use trav_core::engine::Engine;
use trav_core::exec::Executor;
use trav_core::kernels::Kernels;
use trav_core::preprocess::PreprocessCapacity;
use trav_core::preprocess::config::PreprocessConfig;
use trav_core::workspace::NetworkCapacity;
use trav_host::pipeline::HostPreprocess;
use trav_host::pipeline::HostWorkspace;
use trav_host::threads::Threads;

/// Runs the tasks of a section in `workers` fixed contiguous groups, one thread per group.
struct FixedGroups(usize);

impl Executor for FixedGroups {
    fn workers(&self) -> usize {
        self.0
    }

    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]) {
        let per = tasks.len().div_ceil(self.0.max(1)).max(1);
        std::thread::scope(|s| {
            let mut groups = tasks.chunks_mut(per);
            let first = groups.next();
            for g in groups {
                s.spawn(move || g.iter_mut().for_each(|t| t()));
            }
            if let Some(g) = first {
                g.iter_mut().for_each(|t| t());
            }
        });
    }
}

/// What one run measured, seconds.
#[derive(Clone, Copy, Default)]
struct Figures {
    total: f64,
    serial: f64,
    task_work: f64,
    waiting: f64,
}

/// An executor that times every section and task of `inner`.
struct Recording<'e> {
    inner: &'e dyn Executor,
    /// When the run began.
    origin: Mutex<Instant>,
    /// (start since `origin`, section wall time, summed task time, tasks) per section.
    log: Mutex<Vec<(f64, f64, f64, usize)>>,
}

impl Executor for Recording<'_> {
    fn workers(&self) -> usize {
        self.inner.workers()
    }

    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]) {
        let start = Instant::now();
        let times: Vec<Mutex<f64>> = tasks.iter().map(|_| Mutex::new(0.0)).collect();
        let mut timed: Vec<_> = tasks
            .iter_mut()
            .zip(&times)
            .map(|(t, slot)| {
                move || {
                    let s = Instant::now();
                    t();
                    *slot.lock().unwrap() = s.elapsed().as_secs_f64();
                }
            })
            .collect();
        let mut refs: Vec<&mut (dyn FnMut() + Send)> = timed
            .iter_mut()
            .map(|t| t as &mut (dyn FnMut() + Send))
            .collect();
        self.inner.run(&mut refs);
        let wall = start.elapsed().as_secs_f64();
        let work: f64 = times.into_iter().map(|m| m.into_inner().unwrap()).sum();
        let at = (start - *self.origin.lock().unwrap()).as_secs_f64();
        self.log.lock().unwrap().push((at, wall, work, tasks.len()));
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The CPU's model name from /proc/cpuinfo ("unknown" elsewhere).
fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|n| n.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

fn main() {
    let runs: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(7);
    let pts = trav_benches::kitti_points_in_crop().unwrap();
    let model = &trav_core::weights::MODEL;
    let cfg = PreprocessConfig::new();
    let np = u32::try_from(pts.len()).unwrap();
    let mut hw = HostWorkspace::new(model.config, NetworkCapacity::new(np, np));
    let mut hp = HostPreprocess::new(PreprocessCapacity::for_points(pts.len()));
    let mut probs = vec![0u8; pts.len()];
    let mut labels = vec![0u8; pts.len()];
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let kern = Kernels::detect();
    println!(
        "CPU: {}, {cores} cores; ISA {}; KITTI 00/000000, {} points in the crop; {runs} runs per plan, interleaved",
        cpu_name(),
        kern.isa(),
        pts.len()
    );
    let one = Threads::new(1);
    let fixed = FixedGroups(cores);
    let next_free = Threads::new(cores);
    let mut plans: Vec<(String, &dyn Executor)> = vec![("1 thread".into(), &one)];
    if cores > 1 {
        plans.push((format!("{cores} threads, fixed groups"), &fixed));
        plans.push((format!("{cores} threads, next free chunk"), &next_free));
    }
    for voxel in [0.2, 0.5] {
        let mut figs: Vec<Vec<Figures>> = vec![Vec::new(); plans.len()];
        for run in 0..=runs {
            for (k, (_, exec)) in plans.iter().enumerate() {
                let rec = Recording {
                    inner: *exec,
                    origin: Mutex::new(Instant::now()),
                    log: Mutex::new(Vec::new()),
                };
                let engine = Engine::new(model)
                    .unwrap()
                    .with_executor(&rec)
                    .with_kernels(kern);
                let mut w = hw.workspace().unwrap();
                let t0 = Instant::now();
                *rec.origin.lock().unwrap() = t0;
                engine
                    .run(
                        &pts,
                        &cfg,
                        &mut hp.buffers(),
                        voxel,
                        &mut w,
                        &mut probs,
                        &mut labels,
                    )
                    .unwrap();
                let total = t0.elapsed().as_secs_f64();
                let log = rec.log.into_inner().unwrap();
                let workers = exec.workers() as f64;
                let f = Figures {
                    total,
                    serial: total - log.iter().map(|s| s.1).sum::<f64>(),
                    task_work: log.iter().map(|s| s.2).sum(),
                    // a section's wall time beyond its work shared evenly by its workers
                    waiting: log
                        .iter()
                        .map(|&(_, wall, work, n)| wall - work / workers.min(n as f64))
                        .sum(),
                };
                if run == runs && k + 1 == plans.len() && cores > 1 {
                    // the last run's sections that waited longest, with their position
                    let mut w: Vec<(usize, f64, f64, usize)> = log
                        .iter()
                        .enumerate()
                        .map(|(i, &(_, wall, work, n))| (i, wall, work, n))
                        .collect();
                    w.sort_by(|a, b| {
                        let wait =
                            |x: &(usize, f64, f64, usize)| x.1 - x.2 / workers.min(x.3 as f64);
                        wait(b).total_cmp(&wait(a))
                    });
                    for &(i, wall, work, n) in w.iter().take(4) {
                        eprintln!(
                            "  {voxel} m, section {i} of {}: {n} tasks, {:.1} ms wall, {:.1} ms of work",
                            log.len(),
                            wall * 1e3,
                            work * 1e3
                        );
                    }
                    if std::env::var_os("TRAV_TIMELINE_SECTIONS").is_some() {
                        // every section of the run, in order (the layer profile)
                        for (i, &(at, wall, work, n)) in log.iter().enumerate() {
                            eprintln!(
                                "  {voxel} m, section {i:>3} at {:>7.1} ms: {n:>2} tasks, {:>6.1} ms wall, {:>6.1} ms of work",
                                at * 1e3,
                                wall * 1e3,
                                work * 1e3
                            );
                        }
                    }
                    // and the longest serial gaps before a section (or the end)
                    let mut gaps: Vec<(f64, usize)> = Vec::new();
                    let mut prev = 0.0;
                    for (i, &(at, wall, _, _)) in log.iter().enumerate() {
                        gaps.push((at - prev, i));
                        prev = at + wall;
                    }
                    gaps.push((total - prev, log.len()));
                    gaps.sort_by(|a, b| b.0.total_cmp(&a.0));
                    for &(g, i) in gaps.iter().take(5) {
                        eprintln!("  {voxel} m, serial {:.1} ms before section {i}", g * 1e3);
                    }
                }
                if run > 0 {
                    figs[k].push(f); // run 0 warms the pages and the caches
                }
            }
        }
        let base = median(figs[0].iter().map(|f| f.total).collect());
        println!(
            "{voxel} m:\n  plan                              total ms  speed-up  serial ms  task work ms  waiting ms"
        );
        for ((name, _), fs) in plans.iter().zip(&figs) {
            let m = |g: fn(&Figures) -> f64| median(fs.iter().map(g).collect()) * 1e3;
            let total = m(|f| f.total);
            println!(
                "  {name:<32} {total:>8.0} {:>8.2}x {:>10.0} {:>13.0} {:>11.0}",
                base * 1e3 / total,
                m(|f| f.serial),
                m(|f| f.task_work),
                m(|f| f.waiting)
            );
        }
    }
}
