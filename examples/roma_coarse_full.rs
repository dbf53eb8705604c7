// RoMa's coarse global matcher (src/matching/roma/coarse.rs) at full width with random weights:
// gp_dim 512, features 512, decoder width 1024, 8 heads, res 64 (4097 outputs), on a 40×40 token
// grid (560² coarse input), the reference's sizes (roma_models.py). Prints per-stage wall times
// and peak device bytes, and with `check` compares the GP posterior (K_yy is 1600×1600) with an
// f64 CPU computation, so the full-size solve is verified on the adapter at hand.
//   cargo run --example roma_coarse_full -- [blocks=1] [batch=1] [check]
use std::time::Instant;

use safetensors::tensor::{Dtype, TensorView};
use scc_loc::cpu::{cholesky as ccho, roma_coarse as cref};
use scc_loc::gpu::{GpuContext, GpuOptions, Tensor};
use scc_loc::matching::roma::coarse::{CoarseMatcher, COS_KERNEL_EPS, GP_SIGMA_NOISE, GP_TEMPERATURE};
use scc_loc::matching::roma::{weights, GlobalMatcher};
use scc_loc::util::rng::Rng;

/// roma_models.py: gp_dim, feat_dim, decoder_dim, cls_to_coord_res; DINOv2 tokens at 560².
const GP_DIM: usize = 512;
const FEAT_DIM: usize = 512;
const RES: usize = 64;
const GRID: usize = 40;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let blocks: usize = args.first().map(|s| s.parse()).transpose()?.unwrap_or(1);
    let batch: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let check = args.iter().any(|a| a == "check");
    let dim = GP_DIM + FEAT_DIM;
    let mut rng = Rng::new(20261213);
    // Random weights at nn.Linear's default scale (uniform ±1/sqrt(fan_in)).
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> = Vec::new();
    let mut lin = |name: &str, out: usize, inp: usize, bias: bool, r: &mut Rng| {
        let s = 1.0 / (inp as f32).sqrt();
        tensors.push((format!("{name}.weight"), vec![out, inp], r.vec_f32(out * inp, -s, s)));
        if bias {
            tensors.push((format!("{name}.bias"), vec![out], r.vec_f32(out, -s, s)));
        }
    };
    lin("decoder.gps.16.pos_conv", GP_DIM, 2, true, &mut rng);
    for b in 0..blocks {
        let p = format!("decoder.embedding_decoder.blocks.{b}");
        lin(&format!("{p}.attn.qkv"), 3 * dim, dim, false, &mut rng);
        lin(&format!("{p}.attn.proj"), dim, dim, true, &mut rng);
        lin(&format!("{p}.mlp.fc1"), 4 * dim, dim, true, &mut rng);
        lin(&format!("{p}.mlp.fc2"), dim, 4 * dim, true, &mut rng);
    }
    lin("decoder.embedding_decoder.to_out", RES * RES + 1, dim, true, &mut rng);
    for b in 0..blocks {
        for n in ["norm1", "norm2"] {
            let p = format!("decoder.embedding_decoder.blocks.{b}.{n}");
            tensors.push((format!("{p}.weight"), vec![dim], rng.vec_f32(dim, 0.5, 1.5)));
            tensors.push((format!("{p}.bias"), vec![dim], rng.vec_f32(dim, -0.2, 0.2)));
        }
    }
    tensors.iter_mut().filter(|t| t.0.ends_with("pos_conv.weight")).for_each(|t| t.1 = vec![GP_DIM, 2, 1, 1]);
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors.into_iter().map(|(n, s, v)| (n, s, bytemuck::cast_slice(&v).to_vec())).collect();
    let views: Vec<(String, TensorView<'_>)> = bytes.iter().map(|(n, s, b)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), b).unwrap())).collect();
    let file = safetensors::serialize(views, &None)?;

    let ctx = GpuContext::new(&GpuOptions::default())?;
    println!("adapter: {}", ctx.adapter_label());
    let m = CoarseMatcher::from_safetensors(&ctx, &weights::parse(&file)?)?;
    println!("gp_dim {} feat {} width {} blocks {} res {}; batch {batch}, {GRID}x{GRID} tokens", m.gp_dim(), m.feat_dim(), m.dim(), m.num_blocks(), m.res());
    // Smooth, correlated features (as projected DINOv2 features are), B a shifted copy of A plus
    // noise, so K_yy is far from the identity.
    let n = GRID * GRID;
    let freq: Vec<(f32, f32, f32)> = (0..FEAT_DIM).map(|_| (rng.uniform_f32(-0.4, 0.4), rng.uniform_f32(-0.4, 0.4), rng.uniform_f32(0.0, 6.3))).collect();
    let field = |shift: f32, r: &mut Rng| -> Vec<f32> {
        let mut v = Vec::with_capacity(batch * FEAT_DIM * n);
        for b in 0..batch {
            for &(fr, fc, ph) in &freq {
                for i in 0..n {
                    let (row, col) = ((i / GRID) as f32, (i % GRID) as f32 + shift + b as f32);
                    v.push((fr * row + fc * col + ph).sin() + 0.3 * r.uniform_f32(-1.0, 1.0));
                }
            }
        }
        v
    };
    let (a, b) = (field(0.0, &mut rng), field(3.0, &mut rng));
    let f_a = Tensor::from_f32(&ctx, "f_a", &[batch, FEAT_DIM, GRID, GRID], &a)?;
    let f_b = Tensor::from_f32(&ctx, "f_b", &[batch, FEAT_DIM, GRID, GRID], &b)?;
    ctx.wait("upload")?;

    let t = Instant::now();
    let gp = m.gp_forward(&ctx, &f_a, &f_b)?;
    ctx.wait("gp")?;
    let t_gp = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let logits = m.decoder_logits(&ctx, &gp, &f_a)?;
    ctx.wait("decoder")?;
    let t_dec = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let (flow, cert) = m.global_match(&ctx, &f_a, &f_b)?;
    let flow_v = flow.to_f32(&ctx)?;
    let t_all = t.elapsed().as_secs_f64();
    let finite = flow_v.iter().chain(cert.to_f32(&ctx)?.iter()).all(|v| v.is_finite());
    println!("logits {:?}, flow {:?}, certainty {:?}, all finite: {finite}", logits.shape(), flow.shape(), cert.shape());
    println!("gp {t_gp:.2} s, decoder ({blocks} blocks) {t_dec:.2} s, global_match {t_all:.2} s; peak device {:.1} MB", ctx.alloc().peak_bytes() as f64 / 1e6);

    if check {
        // f64 CPU posterior of batch item 0: tokens, cosine kernels, Cholesky, solve, K_xy·X.
        let tok = |v: &[f32]| -> Vec<f32> { (0..n).flat_map(|i| (0..FEAT_DIM).map(move |c| v[c * n + i])).collect() };
        let (x, y) = (tok(&a[..FEAT_DIM * n]), tok(&b[..FEAT_DIM * n]));
        let k_yy = cref::cos_kernel(&y, &y, 1, n, n, FEAT_DIM, GP_TEMPERATURE, COS_KERNEL_EPS, GP_SIGMA_NOISE);
        let k_xy = cref::cos_kernel(&x, &y, 1, n, n, FEAT_DIM, GP_TEMPERATURE, COS_KERNEL_EPS, 0.0);
        let f = m.pos_enc(GRID, GRID);
        let l = ccho::cholesky(&k_yy, n).ok_or_else(|| anyhow::anyhow!("K_yy not SPD on the CPU"))?;
        let sol = ccho::cholesky_solve(&l, n, &f, GP_DIM);
        let got = gp.to_f32(&ctx)?;
        let (mut worst, mut scale) = (0f64, 1f64);
        for i in 0..n {
            for d in 0..GP_DIM {
                let want: f64 = (0..n).map(|j| k_xy[i * n + j] as f64 * sol[j * GP_DIM + d]).sum();
                scale = scale.max(want.abs());
                worst = worst.max((got[d * n + i] as f64 - want).abs());
            }
        }
        println!("gp check (batch 0, f64 CPU): relative error {:.3e}", worst / scale);
    }
    Ok(())
}
