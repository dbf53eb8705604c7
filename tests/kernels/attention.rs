use scc_loc::cpu;
use scc_loc::gpu::attention::AttentionTuning;
use scc_loc::gpu::{attention, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

fn run(b: usize, n: usize, heads: usize, dh: usize, rows: Option<Vec<usize>>, name: &str) {
    run_with(b, n, heads, dh, rows, name, AttentionTuning::default())
}

fn run_with(b: usize, n: usize, heads: usize, dh: usize, rows: Option<Vec<usize>>, name: &str, tuning: AttentionTuning) {
    let ctx = ctx();
    let mut r = rng(name);
    // Scores up to ~|q||k|/sqrt(dh) ~ a few units: softmax neither flat nor one-hot.
    let qkv = r.vec_f32(b * n * 3 * heads * dh, -1.5, 1.5);
    let t = Tensor::from_f32(ctx, "qkv", &[b, n, 3, heads, dh], &qkv).unwrap();
    let out = Tensor::empty(ctx, "out", &[b, n, heads * dh], DType::F32).unwrap();
    out.fill_u32(ctx, POISON);
    attention::attention_qkv_into_with(ctx, &t, heads, None, &out, &tuning).unwrap();
    let got = out.to_f32(ctx).unwrap();
    let scale = 1.0 / (dh as f32).sqrt();
    let want = cpu::attention::attention_qkv(&qkv, b, n, heads, dh, scale, rows.as_deref());
    let hd = heads * dh;
    let (g, w): (Vec<f32>, Vec<f32>) = match &rows {
        None => (got, want),
        Some(rs) => {
            // Compare the listed rows only, and check every other row is finite (not poison).
            assert!(got.iter().all(|v| v.is_finite()), "{name}: a row was left unwritten");
            let pick = |v: &[f32]| -> Vec<f32> {
                (0..b).flat_map(|bi| rs.iter().flat_map(move |&i| ((bi * n + i) * hd..(bi * n + i + 1) * hd).collect::<Vec<_>>())).map(|k| v[k]).collect()
            };
            (pick(&got), pick(&want))
        }
    };
    // f32 dot products of dh terms and an online softmax over n keys against an f64
    // reference: outputs are averages of values in [-1.5, 1.5].
    assert_close(name, &g, &w, 1e-5);
}

#[test]
fn attention_matches_cpu_small_heads() {
    // N = 77: not a multiple of the 16-key tile or the 64-query workgroup; Dh = 16.
    run(2, 77, 3, 16, None, "attention_dh16");
}

#[test]
fn attention_matches_cpu_dh64() {
    // Dh = 64 takes an unrolled kernel: with subgroups (lavapipe has them) and without.
    run(1, 131, 2, 64, None, "attention_dh64");
    run_with(2, 70, 3, 64, None, "attention_dh64_no_subgroups", AttentionTuning { subgroups: Some(false), ..Default::default() });
    if attention::subgroup_kernel_available(ctx()) {
        run_with(2, 70, 3, 64, None, "attention_dh64_subgroups", AttentionTuning { subgroups: Some(true), ..Default::default() });
    }
}

#[test]
fn attention_state_carries_across_key_passes() {
    // 3 and 5 passes of at most 32 keys (the last one partial): both kernels.
    let passes = |subgroups| AttentionTuning { max_keys_per_pass: Some(32), subgroups };
    run_with(2, 77, 2, 16, None, "attention_passes_dh16", passes(None));
    run_with(1, 150, 2, 64, None, "attention_passes_dh64", passes(Some(false)));
    if attention::subgroup_kernel_available(ctx()) {
        run_with(1, 150, 2, 64, None, "attention_passes_dh64_subgroups", passes(Some(true)));
    }
}

#[test]
fn attention_peak_memory_at_vit_l_size() {
    // N = 1601 (ViT-L at 560²), 16 heads of 64: peak device memory below twice inputs plus
    // output, and a sample of rows checked against the reference.
    let ctx = ctx();
    let (n, heads, dh) = (1601usize, 16usize, 64usize);
    let mut r = rng("attention_1601");
    let qkv = r.vec_f32(n * 3 * heads * dh, -1.5, 1.5);
    let t = Tensor::from_f32(ctx, "qkv", &[1, n, 3, heads, dh], &qkv).unwrap();
    let inout = (qkv.len() + n * heads * dh) as u64 * 4;
    let before = ctx.alloc().live_bytes() - t.buffer().size();
    ctx.alloc().reset_peak();
    let out = attention::attention_qkv(ctx, &t, heads, None).unwrap();
    ctx.wait("attention").unwrap();
    // Read the peak before the readback, whose staging buffer is the test's, not the kernel's.
    let peak = ctx.alloc().peak_bytes() - before;
    let got = out.to_f32(ctx).unwrap();
    eprintln!("attention N={n} H={heads} Dh={dh}: peak {peak} bytes, inputs+output {inout} bytes");
    assert!(peak < 2 * inout, "peak {peak} >= 2 * {inout}");
    let rows: Vec<usize> = r.sample_indices(n, 6).into_iter().chain([0, n - 1]).collect();
    let want = cpu::attention::attention_qkv(&qkv, 1, n, heads, dh, 1.0 / 8.0, Some(&rows));
    let hd = heads * dh;
    let pick = |v: &[f32]| -> Vec<f32> { rows.iter().flat_map(|&i| v[i * hd..(i + 1) * hd].to_vec()).collect() };
    assert!(got.iter().all(|v| v.is_finite()));
    assert_close("attention N=1601", &pick(&got), &pick(&want), 1e-5);
}

#[test]
fn attention_rejects_bad_widths() {
    let ctx = ctx();
    let t = Tensor::from_f32(ctx, "qkv", &[1, 4, 50], &[0.0; 200]).unwrap();
    let e = attention::attention_qkv(ctx, &t, 4, None).unwrap_err().to_string();
    assert!(e.contains("50") && e.contains("heads (4)"), "{e}");
    let t = Tensor::from_f32(ctx, "qkv", &[1, 2, 3 * 2 * 130], &vec![0.0; 2 * 780]).unwrap();
    let e = attention::attention_qkv(ctx, &t, 2, None).unwrap_err().to_string();
    assert!(e.contains("130"), "{e}");
    let t = Tensor::from_f32(ctx, "qkv", &[1, 2, 3 * 2 * 6], &[0.0; 72]).unwrap();
    let e = attention::attention_qkv(ctx, &t, 2, None).unwrap_err().to_string();
    assert!(e.contains("multiple of 4"), "{e}");
}
