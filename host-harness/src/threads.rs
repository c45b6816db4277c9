//! A `std::thread` executor for the core's parallel-execution hook
//! (`trav_core::exec::Executor`): each layer's row chunks run on scoped threads, one on the
//! calling thread. The core's results do not depend on the worker count (tested in
//! `trav-tests`), so this changes speed only.

use trav_core::exec::{Executor, MAX_WORKERS};

/// Runs the chunks of a layer on `workers` threads (scoped; spawned per layer).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Threads {
    workers: usize,
}

impl Threads {
    /// `workers` threads, clamped to `1..=MAX_WORKERS`.
    pub fn new(workers: usize) -> Self {
        Self {
            workers: workers.clamp(1, MAX_WORKERS),
        }
    }

    /// One worker per available core (capped at `MAX_WORKERS`).
    pub fn all_cores() -> Self {
        Self::new(std::thread::available_parallelism().map_or(1, |n| n.get()))
    }
}

impl Executor for Threads {
    fn workers(&self) -> usize {
        self.workers
    }

    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]) {
        let Some((first, rest)) = tasks.split_first_mut() else {
            return;
        };
        std::thread::scope(|s| {
            for t in rest.iter_mut() {
                let t: &mut (dyn FnMut() + Send) = &mut **t;
                s.spawn(t);
            }
            first();
        });
    }
}
