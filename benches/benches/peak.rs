//! Peak MAC rate of each supported path's int8 instruction mix on this machine, and of two
//! f32 mixes (SSE2, FMA3) for the int8-against-float ratio (`trav_kernels_simd::peak`):
//! register-only loops of 12 independent chains. The denominator of the efficiency figures
//! in docs/BENCHMARKS.md; run it in the same session as the `kernels` bench. Must not
//! assert on timings.
#![allow(missing_docs)] // criterion_group! generates an undocumented pub fn
#![allow(clippy::unwrap_used)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;
use trav_kernels_simd::Kernels;
use trav_kernels_simd::peak::{Mix, run};

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("int8_peak");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2));
    const ITERS: u64 = 1 << 20;
    for mix in Mix::ALL {
        let Some(k) = Kernels::new(mix.isa()) else {
            eprintln!("skipped: {} (not supported by this CPU)", mix.name());
            continue;
        };
        let Some((macs, _)) = run(k, mix, 1) else {
            eprintln!("skipped: {} (this CPU has no FMA3)", mix.name());
            continue;
        };
        g.throughput(Throughput::Elements(macs * ITERS));
        g.bench_function(mix.name(), |b| {
            b.iter(|| black_box(run(k, mix, black_box(ITERS))))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
