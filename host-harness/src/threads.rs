//! A `std::thread` executor for the core's parallel-execution hook
//! (`trav_core::exec::Executor`): each section's chunks run on scoped threads, the calling
//! thread among them, and every thread takes the next chunk not yet claimed (an atomic
//! counter) until none is left. A core that runs slower (a busy sibling, a hypervisor
//! neighbour) therefore takes fewer chunks instead of holding the section back. The core's
//! results do not depend on the worker count or on which thread ran a chunk (tested in
//! `trav-tests`), so this changes speed only.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};
use trav_core::exec::{Executor, MAX_WORKERS};

/// Runs the chunks of a section on `workers` threads (scoped; spawned per section), each
/// claiming the next unclaimed chunk.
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
        let helpers = self.workers.min(tasks.len()).saturating_sub(1);
        if helpers == 0 {
            for t in tasks {
                t();
            }
            return;
        }
        // Each task behind its own lock: the counter hands index i to one thread only, so
        // every lock is taken once, uncontended; `take` makes a second call impossible.
        let slots: Vec<Mutex<Option<&mut (dyn FnMut() + Send)>>> = tasks
            .iter_mut()
            .map(|t| Mutex::new(Some(&mut **t)))
            .collect();
        let next = AtomicUsize::new(0);
        let work = || {
            while let Some(slot) = slots.get(next.fetch_add(1, Ordering::Relaxed)) {
                let task = slot.lock().unwrap_or_else(PoisonError::into_inner).take();
                if let Some(t) = task {
                    t();
                }
            }
        };
        std::thread::scope(|s| {
            for _ in 0..helpers {
                s.spawn(work);
            }
            work();
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU32;

    /// Every task runs exactly once, for fewer, as many and more tasks than workers.
    #[test]
    fn each_task_runs_once() {
        for workers in [1, 2, 3, 8] {
            for n in [0, 1, 2, 5, 32] {
                let runs: Vec<AtomicU32> = (0..n).map(|_| AtomicU32::new(0)).collect();
                let mut tasks: Vec<_> = runs
                    .iter()
                    .map(|r| {
                        move || {
                            r.fetch_add(1, Ordering::Relaxed);
                        }
                    })
                    .collect();
                let mut refs: Vec<&mut (dyn FnMut() + Send)> = tasks
                    .iter_mut()
                    .map(|t| t as &mut (dyn FnMut() + Send))
                    .collect();
                Threads::new(workers).run(&mut refs);
                assert!(
                    runs.iter().all(|r| r.load(Ordering::Relaxed) == 1),
                    "{workers} workers, {n} tasks"
                );
            }
        }
    }
}
