//! The parallel-execution hook. The core never spawns threads (it is `no_std`); a host hands
//! an [`Executor`] to the [`crate::engine::Engine`], which splits each convolution's output
//! rows into disjoint chunks, [`TASKS_PER_WORKER`] per worker (at most [`MAX_TASKS`]), and
//! asks the executor to run them. More chunks than workers let an executor that hands the
//! next chunk to whichever worker is free balance rows of uneven cost and cores of uneven
//! speed (a busy sibling, a little core); an executor may also run them in fixed groups.
//!
//! Every output row is computed by the same code from the same inputs whichever chunk holds
//! it, so the results are bit-identical for any executor and any worker count (tested).
//! [`Serial`] runs the chunks one after another and is what firmware uses.
//!
//! Must not: spawn, allocate, or let a task that was not run go unnoticed: a chunk whose task
//! the executor skipped reports [`crate::Error::InvalidConfig`].

/// Most workers an [`Executor`] may report.
pub const MAX_WORKERS: usize = 8;

/// Chunks a section is split into per worker (when its work allows).
pub const TASKS_PER_WORKER: usize = 4;

/// Most chunks one section (a layer, the normals) is split into.
pub const MAX_TASKS: usize = MAX_WORKERS * TASKS_PER_WORKER;

/// How many chunks a section of `units` work units is split into on `exec`, each at
/// least `min_units` (1 when the executor has one worker or the section is small).
pub fn task_count(exec: &dyn Executor, units: usize, min_units: usize) -> usize {
    let workers = exec.workers().clamp(1, MAX_WORKERS);
    if workers == 1 {
        return 1;
    }
    (workers * TASKS_PER_WORKER)
        .min(units.checked_div(min_units).unwrap_or(units))
        .clamp(1, MAX_TASKS)
}

/// Runs independent tasks, possibly concurrently.
pub trait Executor: Sync {
    /// How many workers run tasks at once (1: no split). Clamped to `1..=MAX_WORKERS`; a
    /// section is split into up to [`TASKS_PER_WORKER`] times as many tasks.
    fn workers(&self) -> usize;

    /// Calls every task exactly once, in any order, possibly on other threads, and returns
    /// when all have finished.
    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]);
}

/// One task after another on the calling thread.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Serial;

impl Executor for Serial {
    fn workers(&self) -> usize {
        1
    }

    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]) {
        for t in tasks {
            t();
        }
    }
}
