//! A quick on-device check of every kernel family against its CPU reference, for
//! `sccloc info --check` (the tests do the thorough version).

use super::{GpuContext, GpuResult, Tensor};
use crate::cpu;
use crate::util::rng::Rng;

/// Outcome of one kernel check.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CheckResult {
    /// Kernel name.
    pub kernel: String,
    /// Relative error against the CPU reference (max abs diff / max(1, max |ref|)).
    pub rel_err: f32,
    /// The bound it must stay within.
    pub bound: f32,
    /// Whether it passed.
    pub ok: bool,
}

/// max |a-b| / max(1, max |b|); non-finite values count as infinite error.
pub fn rel_err(got: &[f32], want: &[f32]) -> f32 {
    if got.len() != want.len() {
        return f32::INFINITY;
    }
    let scale = want.iter().fold(1.0f32, |m, &v| m.max(v.abs()));
    got.iter().zip(want).fold(0.0f32, |m, (&g, &w)| if g.is_finite() { m.max((g - w).abs()) } else { f32::INFINITY }) / scale
}

fn result(kernel: &str, got: &[f32], want: &[f32], bound: f32) -> CheckResult {
    let e = rel_err(got, want);
    CheckResult { kernel: kernel.to_string(), rel_err: e, bound, ok: e <= bound }
}

/// Runs every kernel family once on small random inputs.
pub fn run_all(ctx: &GpuContext, seed: u64) -> GpuResult<Vec<CheckResult>> {
    let mut r = Rng::new(seed);
    let mut out = Vec::new();
    let a = r.vec_f32(1000, -4.0, 4.0);
    let b = r.vec_f32(1000, -4.0, 4.0);
    let ta = Tensor::from_f32(ctx, "a", &[1000], &a)?;
    let tb = Tensor::from_f32(ctx, "b", &[1000], &b)?;
    let g = super::elementwise::gelu(ctx, &ta)?.to_f32(ctx)?;
    out.push(result("gelu_erf", &g, &a.iter().map(|&x| cpu::elementwise::gelu(x)).collect::<Vec<_>>(), 2e-6));
    let s = super::elementwise::add(ctx, &ta, &tb, 0.5)?.to_f32(ctx)?;
    out.push(result("add", &s, &cpu::elementwise::add(&a, &b, 0.5), 1e-6));
    out.push(check_vit_kernels(ctx, &mut r)?);
    out.push(check_attention(ctx, &mut r)?);
    // matmul: Linear layout (a·bᵀ + bias, GELU), sizes off the tiles; f32 bound as in the tests.
    let (m, k, n) = (37, 50, 29);
    let (ma, mb, mbias) = (r.vec_f32(m * k, -1.0, 1.0), r.vec_f32(n * k, -1.0, 1.0), r.vec_f32(n, -1.0, 1.0));
    let mm_opts = super::matmul::MatmulOpts { trans_b: true, gelu: true };
    let (ta, tb, tbias) = (Tensor::from_f32(ctx, "a", &[m, k], &ma)?, Tensor::from_f32(ctx, "b", &[n, k], &mb)?, Tensor::from_f32(ctx, "bias", &[n], &mbias)?);
    let g = super::matmul::matmul(ctx, &ta, &tb, Some(&tbias), &mm_opts)?.to_f32(ctx)?;
    let dims = cpu::matmul::MatmulDims { batch: 1, m, k, n, b_batched: false };
    out.push(result("matmul", &g, &cpu::matmul::matmul(&ma, &mb, Some(&mbias), dims, true, true), 1e-5));
    // resample (imgkern)
    let img = r.vec_f32(2 * 23 * 31, 0.0, 1.0);
    let ti = Tensor::from_f32(ctx, "img", &[2, 23, 31], &img)?;
    let g = super::resample::bicubic(ctx, &ti, 10, 45, None)?.to_f32(ctx)?;
    let want = cpu::resample::bicubic(&img, 2, 23, 31, 10, 45, cpu::resample::torch_ratio(23, 10, None), cpu::resample::torch_ratio(31, 45, None));
    out.push(result("resample::bicubic", &g, &want, 1e-5));
    let g = super::resample::bilinear(ctx, &ti, 10, 45)?.to_f32(ctx)?;
    out.push(result("resample::bilinear", &g, &cpu::resample::bilinear(&img, 2, 23, 31, 10, 45), 1e-5));
    let g = super::resample::resize_antialias_bicubic(ctx, &ti, 9, 12)?.to_f32(ctx)?;
    out.push(result("resample::resize_antialias_bicubic", &g, &cpu::resample::resize_antialias_bicubic(&img, 2, 23, 31, 9, 12), 1e-5));
    // pool (imgkern)
    let tok = r.vec_f32(2 * 300 * 37, -1.0, 2.0);
    let tt = Tensor::from_f32(ctx, "tokens", &[2, 300, 37], &tok)?;
    let g = super::pool::gem(ctx, &tt, super::pool::GEM_P, super::pool::GEM_EPS)?.to_f32(ctx)?;
    let want = cpu::pool::l2_normalize_rows(&cpu::pool::gem(&tok, 2, 300, 37, super::pool::GEM_P, super::pool::GEM_EPS), 37);
    out.push(result("pool::gem", &g, &want, 1e-5));
    let tv = Tensor::from_f32(ctx, "v", &[37], &tok[..37])?;
    let g = super::pool::cosine_heatmap(ctx, &tv, &tt)?.to_f32(ctx)?;
    out.push(result("pool::cosine_heatmap", &g, &cpu::pool::cosine_heatmap(&tok[..37], 1, &tok, 2, 300, 37), 1e-5));
    let tr = Tensor::from_f32(ctx, "rows", &[20, 1110], &tok[..20 * 1110])?;
    let (gv, gi) = super::pool::topk_rows(ctx, &tr, 5)?;
    let (wv, wi) = cpu::pool::topk_rows(&tok[..20 * 1110], 1110, 5);
    let mut r_top = result("pool::topk_rows", &gv.to_f32(ctx)?, &wv, 0.0);
    if gi.to_u32(ctx)? != wi {
        r_top.rel_err = f32::INFINITY;
        r_top.ok = false;
    }
    out.push(r_top);
    // texture (imgkern)
    let tex = r.vec_f32(41 * 67, 0.0, 1.0);
    let tt = Tensor::from_f32(ctx, "texture", &[41, 67], &tex)?;
    let (gm, gs) = super::texture::local_mean_std(ctx, &tt, super::texture::TEXTURE_WINDOW)?;
    let (wm, ws) = cpu::texture::local_mean_std(&tex, 1, 41, 67, super::texture::TEXTURE_WINDOW);
    out.push(result("texture::local_mean", &gm.to_f32(ctx)?, &wm, 2e-6));
    out.push(result("texture::local_std", &gs.to_f32(ctx)?, &ws, 1.5e-3));
    // matmul: Linear layout (a·bᵀ + bias, GELU), sizes off the tiles; f32 bound as in the tests.
    let (m, k, n) = (37, 50, 29);
    let (ma, mb, mbias) = (r.vec_f32(m * k, -1.0, 1.0), r.vec_f32(n * k, -1.0, 1.0), r.vec_f32(n, -1.0, 1.0));
    let mm_opts = super::matmul::MatmulOpts { trans_b: true, gelu: true };
    let (ta, tb, tbias) = (Tensor::from_f32(ctx, "a", &[m, k], &ma)?, Tensor::from_f32(ctx, "b", &[n, k], &mb)?, Tensor::from_f32(ctx, "bias", &[n], &mbias)?);
    let g = super::matmul::matmul(ctx, &ta, &tb, Some(&tbias), &mm_opts)?.to_f32(ctx)?;
    let dims = cpu::matmul::MatmulDims { batch: 1, m, k, n, b_batched: false };
    out.push(result("matmul", &g, &cpu::matmul::matmul(&ma, &mb, Some(&mbias), dims, true, true), 1e-5));
    // warp: a rotated, scaled crop of a small 2-plane image.
    let (ww, wh) = (45usize, 33usize);
    let wsrc = r.vec_f32(2 * ww * wh, 0.0, 1.0);
    let wt = Tensor::from_f32(ctx, "warp src", &[2, wh, ww], &wsrc)?;
    let wm = [[0.8f32, -0.6, 20.0], [0.6, 0.8, -5.0]];
    let wg = super::warp::warp_f32(ctx, &wt, &wm, 41, 37)?.to_f32(ctx)?;
    out.push(result("warp_f32", &wg, &cpu::warp::warp_f32(&wsrc, ww, wh, 2, &wm, 41, 37), 5e-5));
    Ok(out)
}

/// LayerNorm, row softmax and im2col on one small input; the worst of the three.
fn check_vit_kernels(ctx: &GpuContext, r: &mut Rng) -> GpuResult<CheckResult> {
    let (rows, dim) = (7, 100);
    let x = r.vec_f32(rows * dim, -3.0, 3.0);
    let w = r.vec_f32(dim, -1.0, 1.0);
    let bias = r.vec_f32(dim, -1.0, 1.0);
    let tx = Tensor::from_f32(ctx, "x", &[rows, dim], &x)?;
    let tw = Tensor::from_f32(ctx, "w", &[dim], &w)?;
    let tb = Tensor::from_f32(ctx, "b", &[dim], &bias)?;
    let ln = super::norm::layernorm(ctx, &tx, &tw, &tb, super::norm::DINOV2_LN_EPS)?.to_f32(ctx)?;
    let e1 = rel_err(&ln, &cpu::norm::layernorm(&x, dim, &w, &bias, super::norm::DINOV2_LN_EPS));
    let sm = super::softmax::softmax_rows(ctx, &tx)?.to_f32(ctx)?;
    let e2 = rel_err(&sm, &cpu::softmax::softmax_rows(&x, dim));
    let img = Tensor::from_f32(ctx, "img", &[1, 1, 7, 100], &x)?;
    let cols = super::im2col::im2col(ctx, &img, 7)?.to_f32(ctx)?;
    let e3 = rel_err(&cols, &cpu::im2col::im2col(&x, 1, 1, 7, 100, 7));
    Ok(CheckResult { kernel: "layernorm+softmax+im2col".into(), rel_err: e1.max(e2).max(e3), bound: 2e-5, ok: e1.max(e2).max(e3) <= 2e-5 })
}

/// Tiled attention, 2 heads of 16 over 70 tokens.
fn check_attention(ctx: &GpuContext, r: &mut Rng) -> GpuResult<CheckResult> {
    let (n, heads, dh) = (70, 2, 16);
    let qkv = r.vec_f32(n * 3 * heads * dh, -1.5, 1.5);
    let t = Tensor::from_f32(ctx, "qkv", &[1, n, 3 * heads * dh], &qkv)?;
    let got = super::attention::attention_qkv(ctx, &t, heads, None)?.to_f32(ctx)?;
    let want = cpu::attention::attention_qkv(&qkv, 1, n, heads, dh, 0.25, None);
    Ok(result("attention", &got, &want, 1e-5))
}
