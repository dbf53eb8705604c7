//! Throughput of the image and token kernels (resample, pool, texture) at pipeline shapes:
//! DINOv2-L positional-embedding interpolation (37² → 24² grid, 1024 channels), query and tile
//! resizes, GeM / heatmap over 32 tiles of 576 ViT-L tokens, top-k over 100k tiles, and the
//! 15 × 15 texture map of a 640 × 512 thermal frame. Each iteration dispatches and waits.
//! Prints each case's peak device bytes beyond its (already uploaded) inputs. Run: `cargo bench --bench imgkern`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use scc_loc::gpu::{pool, resample, texture, GpuContext, GpuOptions, Tensor};
use scc_loc::util::rng::Rng;

fn bench(c: &mut Criterion) {
    let ctx = GpuContext::new(&GpuOptions::default()).expect("a GPU adapter (lavapipe in CI)");
    eprintln!("adapter: {}", ctx.adapter_label());
    let mut r = Rng::new(7);
    let mut g = c.benchmark_group("imgkern");
    g.sample_size(10);
    g.measurement_time(std::time::Duration::from_secs(3));
    g.warm_up_time(std::time::Duration::from_millis(500));

    let mut case = |name: &str, bytes: u64, f: &mut dyn FnMut()| {
        ctx.alloc().reset_peak();
        let live = ctx.alloc().live_bytes();
        g.throughput(Throughput::Bytes(bytes));
        g.bench_function(name, |b| {
            b.iter(|| {
                f();
                ctx.wait("bench").unwrap();
            })
        });
        eprintln!("{name}: device bytes beyond the inputs at peak {}", ctx.alloc().peak_bytes() - live);
    };

    let pos = Tensor::from_f32(&ctx, "pos", &[1, 1024, 37, 37], &r.vec_f32(1024 * 37 * 37, -1.0, 1.0)).unwrap();
    let s = (24.1 / 37.0, 24.1 / 37.0);
    case("bicubic pos_embed 1024x37x37 -> 24x24 (scale_factor)", 1024 * 24 * 24 * 4, &mut || {
        resample::bicubic(&ctx, &pos, 24, 24, Some(s)).unwrap();
    });

    let frame = Tensor::from_f32(&ctx, "frame", &[1, 3, 512, 640], &r.vec_f32(3 * 512 * 640, 0.0, 1.0)).unwrap();
    case("resize_antialias_bicubic 3x512x640 -> 336x336", 3 * 512 * 640 * 4, &mut || {
        resample::resize_antialias_bicubic(&ctx, &frame, 336, 336).unwrap();
    });
    let tile = Tensor::from_f32(&ctx, "tile", &[1, 3, 1000, 1000], &r.vec_f32(3 * 1000 * 1000, 0.0, 1.0)).unwrap();
    case("bilinear 3x1000x1000 -> 336x336", 3 * 336 * 336 * 4, &mut || {
        resample::bilinear(&ctx, &tile, 336, 336).unwrap();
    });

    let (b, n, d) = (32, 576, 1024);
    let tokens = Tensor::from_f32(&ctx, "tokens", &[b, n, d], &r.vec_f32(b * n * d, -1.0, 3.0)).unwrap();
    case("gem 32x576x1024 (p=4)", (b * n * d * 4) as u64, &mut || {
        pool::gem(&ctx, &tokens, pool::GEM_P, pool::GEM_EPS).unwrap();
    });
    let v = Tensor::from_f32(&ctx, "cls", &[1, d], &r.vec_f32(d, -1.0, 1.0)).unwrap();
    case("cosine_heatmap 1024 vs 32x576x1024", (b * n * d * 4) as u64, &mut || {
        pool::cosine_heatmap(&ctx, &v, &tokens).unwrap();
    });
    let scores = Tensor::from_f32(&ctx, "scores", &[1, 100_000], &r.vec_f32(100_000, -1.0, 1.0)).unwrap();
    case("topk 1x100000 k=10", 100_000 * 4, &mut || {
        pool::topk_rows(&ctx, &scores, 10).unwrap();
    });

    let grey = Tensor::from_f32(&ctx, "grey", &[512, 640], &r.vec_f32(512 * 640, 0.0, 1.0)).unwrap();
    case("local_mean_std 512x640 k=15", 512 * 640 * 4, &mut || {
        texture::local_mean_std(&ctx, &grey, texture::TEXTURE_WINDOW).unwrap();
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
