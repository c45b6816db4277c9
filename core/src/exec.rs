//! The parallel-execution hook. The core never spawns threads (it is `no_std`); a host hands
//! an [`Executor`] to the [`crate::engine::Engine`], which splits each convolution's output
//! rows into at most [`MAX_WORKERS`] disjoint chunks and asks the executor to run them.
//!
//! Every output row is computed by the same code from the same inputs whichever chunk holds
//! it, so the results are bit-identical for any executor and any worker count (tested).
//! [`Serial`] runs the chunks one after another and is what firmware uses.
//!
//! Must not: spawn, allocate, or let a task that was not run go unnoticed: a chunk whose task
//! the executor skipped reports [`crate::Error::InvalidConfig`].

/// Most chunks one layer is split into.
pub const MAX_WORKERS: usize = 8;

/// Runs independent tasks, possibly concurrently.
pub trait Executor: Sync {
    /// How many tasks to split a layer into (1: no split). Clamped to `1..=MAX_WORKERS`.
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
