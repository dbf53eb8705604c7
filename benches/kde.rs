//! Criterion benchmark of the match-sampling density kernel (`shaders/kde.wgsl`) at the sizes
//! RoMa's `sample()` runs it: 4·3000 candidates (SCC-Loc) and 4·10000 (the reference's default
//! `num`), 4-d points, std 0.1. `cargo bench --bench kde`; throughput in point pairs.
//! `sccloc bench roma` prints the same cases with the whole `sample()`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use scc_loc::gpu::{kde, DType, GpuContext, GpuOptions, Tensor};
use scc_loc::matching::roma::sampling::{BALANCED_EXPANSION, KDE_STD, SCC_LOC_NUM_MATCHES};
use scc_loc::util::rng::Rng;

fn density(c: &mut Criterion) {
    let ctx = GpuContext::new(&GpuOptions::default()).expect("benchmarks need a GPU adapter");
    eprintln!("adapter: {}", ctx.adapter_label());
    let mut g = c.benchmark_group("kde_gauss_4d");
    // Seconds per call on lavapipe at the larger size: minimum samples, short windows.
    g.sample_size(10);
    g.warm_up_time(std::time::Duration::from_millis(500));
    g.measurement_time(std::time::Duration::from_secs(10));
    let mut r = Rng::new(11);
    for n in [BALANCED_EXPANSION * SCC_LOC_NUM_MATCHES, BALANCED_EXPANSION * 10_000] {
        let x = Tensor::from_f32(&ctx, "points", &[n, 4], &r.vec_f32(4 * n, -1.0, 1.0)).unwrap();
        let out = Tensor::empty(&ctx, "density", &[n], DType::F32).unwrap();
        g.throughput(Throughput::Elements((n * n) as u64));
        g.bench_function(format!("n={n}"), |b| {
            b.iter(|| {
                kde::kde_into(&ctx, &x, KDE_STD, &out).unwrap();
                ctx.wait("bench").unwrap();
            })
        });
    }
    g.finish();
}

criterion_group!(benches, density);
criterion_main!(benches);
