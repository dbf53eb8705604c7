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
    // warp: a rotated, scaled crop of a small 2-plane image.
    let (ww, wh) = (45usize, 33usize);
    let wsrc = r.vec_f32(2 * ww * wh, 0.0, 1.0);
    let wt = Tensor::from_f32(ctx, "warp src", &[2, wh, ww], &wsrc)?;
    let wm = [[0.8f32, -0.6, 20.0], [0.6, 0.8, -5.0]];
    let wg = super::warp::warp_f32(ctx, &wt, &wm, 41, 37)?.to_f32(ctx)?;
    out.push(result("warp_f32", &wg, &cpu::warp::warp_f32(&wsrc, ww, wh, 2, &wm, 41, 37), 5e-5));
    // RoMa CNN layers (roma): 3×3 conv + ReLU, depthwise 5×5, 2×2 max-pool.
    let (cb, ci, co, ch, cw) = (1, 5, 11, 13, 9);
    let (cx, cwt, cbias) = (r.vec_f32(cb * ci * ch * cw, -1.0, 1.0), r.vec_f32(co * ci * 9, -0.5, 0.5), r.vec_f32(co, -0.5, 0.5));
    let tcx = Tensor::from_f32(ctx, "x", &[cb, ci, ch, cw], &cx)?;
    let (tcw, tcb) = (Tensor::from_f32(ctx, "w", &[co, ci, 3, 3], &cwt)?, Tensor::from_f32(ctx, "b", &[co], &cbias)?);
    let relu = super::conv::ConvOpts { relu: true };
    let g = super::conv::conv2d(ctx, &tcx, &tcw, &tcb, &relu)?.to_f32(ctx)?;
    out.push(result("conv::conv2d", &g, &cpu::conv::conv2d(&cx, cb, ci, ch, cw, &cwt, &cbias, co, 3, true), 1e-5));
    let (dw, db) = (Tensor::from_f32(ctx, "w", &[ci, 1, 5, 5], &cwt[..ci * 25])?, Tensor::from_f32(ctx, "b", &[ci], &cbias[..ci])?);
    let g = super::conv::depthwise_conv2d(ctx, &tcx, &dw, &db, &relu)?.to_f32(ctx)?;
    out.push(result("conv::depthwise_conv2d", &g, &cpu::conv::depthwise_conv2d(&cx, cb, ci, ch, cw, &cwt[..ci * 25], &cbias[..ci], 5, true), 1e-5));
    let g = super::conv::max_pool2x2(ctx, &tcx)?.to_f32(ctx)?;
    out.push(result("conv::max_pool2x2", &g, &cpu::conv::max_pool2x2(&cx, cb * ci, ch, cw), 0.0));
    // f16 weights (RoMa's f16 checkpoints): the reference convolves the f16-rounded weights.
    let tcw16 = Tensor::from_f32_as_f16(ctx, "w f16", &[co, ci, 3, 3], &cwt)?;
    let g = super::conv::conv2d(ctx, &tcx, &tcw16, &tcb, &relu)?.to_f32(ctx)?;
    out.push(result("conv::conv2d (f16 weights)", &g, &cpu::conv::conv2d(&cx, cb, ci, ch, cw, &cpu::matmul::round_f16(&cwt), &cbias, co, 3, true), 1e-5));
    let g = super::cast::to_f32(ctx, &tcw16)?.to_f32(ctx)?;
    out.push(result("cast::f16_to_f32", &g, &cpu::matmul::round_f16(&cwt), 0.0));
    // grid_sample and RoMa's local correlation (roma), grid partly outside [-1, 1].
    let grid = r.vec_f32(2 * ch * cw, -1.2, 1.2);
    let tg = Tensor::from_f32(ctx, "flow", &[cb, 2, ch, cw], &grid)?;
    let planes = super::grid_sample::GridLayout::Planes;
    let g = super::grid_sample::grid_sample(ctx, &tcx, &tg, planes)?.to_f32(ctx)?;
    let pts: Vec<f32> = (0..ch * cw).flat_map(|p| [grid[p], grid[ch * cw + p]]).collect();
    out.push(result("grid_sample::grid_sample", &g, &cpu::grid_sample::grid_sample(&cx, cb, ci, ch, cw, &pts, ch, cw), 1e-5));
    let f1 = r.vec_f32(cb * ci * ch * cw, -1.0, 1.0);
    let tf1 = Tensor::from_f32(ctx, "f1", &[cb, ci, ch, cw], &f1)?;
    let g = super::grid_sample::local_correlation(ctx, &tcx, &tf1, &tg, planes, 2)?.to_f32(ctx)?;
    let (ox, oy) = super::grid_sample::local_window(2, ch, cw);
    out.push(result("grid_sample::local_correlation", &g, &cpu::grid_sample::local_correlation(&cx, &f1, cb, ci, ch, cw, ch, cw, &grid, &ox, &oy), 2e-5));
    // SPD solve of the GP (roma): diagonally dominant SPD matrix, n off the 32 block.
    let (sn, sm) = (45, 3);
    let mut spd = r.vec_f32(sn * sn, -0.5, 0.5);
    for i in 0..sn {
        for j in 0..i {
            spd[j * sn + i] = spd[i * sn + j];
        }
        spd[i * sn + i] = sn as f32;
    }
    let rhs = r.vec_f32(sn * sm, -1.0, 1.0);
    let g = super::cholesky::spd_solve(ctx, &Tensor::from_f32(ctx, "a", &[sn, sn], &spd)?, &Tensor::from_f32(ctx, "b", &[sn, sm], &rhs)?)?.to_f32(ctx)?;
    let want: Vec<f32> = match cpu::cholesky::cholesky(&spd, sn) {
        Some(l) => cpu::cholesky::cholesky_solve(&l, sn, &rhs, sm).iter().map(|&v| v as f32).collect(),
        None => vec![f32::NAN; sn * sm],
    };
    out.push(result("cholesky::spd_solve", &g, &want, 1e-5));
    // kde (RoMa match sampling): 4-d points off the tile size, std 0.1.
    let kx = r.vec_f32(301 * 4, -0.3, 0.3);
    let g = super::kde::kde(ctx, &Tensor::from_f32(ctx, "x", &[301, 4], &kx)?, 0.1)?.to_f32(ctx)?;
    out.push(result("kde", &g, &cpu::kde::kde(&kx, 4, 0.1), 1e-5));
    // Structural matcher: template ZNCC (textures) and the all-pairs correlation (a matmul).
    let (pc, ph, pw) = (9, 17, 19);
    let (pf1, pf2) = (r.vec_f32(pc * ph * pw, -1.0, 1.0), r.vec_f32(pc * ph * pw, -1.0, 1.0));
    let (tp1, tp2) = (Tensor::from_f32(ctx, "f1", &[pc, ph, pw], &pf1)?, Tensor::from_f32(ctx, "f2", &[pc, ph, pw], &pf2)?);
    let pts: Vec<[f32; 4]> =
        (0..7).map(|_| [r.uniform_f32(0.0, pw as f32), r.uniform_f32(0.0, ph as f32), r.uniform_f32(0.0, pw as f32), r.uniform_f32(0.0, ph as f32)]).collect();
    let g = super::correlation::corr_patch(ctx, &tp1, &tp2, &pts, 2, 2, 2)?.to_f32(ctx)?;
    out.push(result("correlation::corr_patch", &g, &cpu::correlation::corr_patch(&pf1, ph, pw, &pf2, ph, pw, pc, &pts, 2, 2, 2), 1e-4));
    let g = super::correlation::corr_all(ctx, &tp1, &tp2)?.to_f32(ctx)?;
    out.push(result("correlation::corr_all", &g, &cpu::correlation::corr_all(&pf1, &pf2, pc, ph * pw, ph * pw), 1e-5));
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
