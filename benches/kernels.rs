//! Criterion benchmarks of the GPU kernels at ViT shapes (few samples: lavapipe is slow).
//! `cargo bench --bench kernels`; throughput is reported in FLOP/s (2·M·K·N per matmul).
//! `sccloc bench kernels` prints the same cases as a table with peak device memory.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use scc_loc::gpu::matmul::{matmul_into, MatmulOpts};
use scc_loc::gpu::{DType, GpuContext, GpuOptions, Tensor};
use scc_loc::util::rng::Rng;

/// ViT MLP shapes M×K×N (tokens × in × out): ViT-S/14 at 224², ViT-L/14 at 336² and 560².
const MATMUL_SHAPES: [(usize, usize, usize); 3] = [(257, 384, 1536), (577, 1024, 4096), (1601, 1024, 4096)];

fn matmul(c: &mut Criterion) {
    let ctx = GpuContext::new(&GpuOptions::default()).expect("benchmarks need a GPU adapter");
    eprintln!("adapter: {} (variant {:?})", ctx.adapter_label(), ctx.variant());
    let mut g = c.benchmark_group("matmul_linear_f32");
    // The largest case takes about a second per call on lavapipe: minimum samples, short windows.
    g.sample_size(10);
    g.warm_up_time(std::time::Duration::from_millis(500));
    g.measurement_time(std::time::Duration::from_secs(5));
    let mut r = Rng::new(7);
    for (m, k, n) in MATMUL_SHAPES {
        let a = Tensor::from_f32(&ctx, "a", &[m, k], &r.vec_f32(m * k, -1.0, 1.0)).unwrap();
        let b = Tensor::from_f32(&ctx, "b", &[n, k], &r.vec_f32(n * k, -1.0, 1.0)).unwrap();
        let out = Tensor::empty(&ctx, "out", &[m, n], DType::F32).unwrap();
        let opts = MatmulOpts { trans_b: true, gelu: false };
        g.throughput(Throughput::Elements((2 * m * k * n) as u64));
        g.bench_function(format!("{m}x{k}x{n}"), |bch| {
            bch.iter(|| {
                matmul_into(&ctx, &a, &b, None, &opts, &out).unwrap();
                ctx.wait("bench").unwrap();
            })
        });
    }
    g.finish();
}

criterion_group!(benches, matmul);
criterion_main!(benches);
