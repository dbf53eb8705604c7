// RoMa's coarse global matcher (romatch matcher.py CosKernel / GP, utils.py cls_to_flow_refine):
// row norms, the cosine kernel applied in place to a Gram matrix, and the class-to-flow decoding
// of the transformer decoder's anchor logits. One invocation per output element (norms: per row;
// kernel: per Gram entry; flow: per token); flat index over gid.x and gid.y (gpu::groups_2d).

struct Params {
    // row_norms: rows; cos_kernel: batches; cls_to_flow: tokens (B * HW).
    rows: u32,
    // row_norms: row length D; cos_kernel: N (rows of each Gram matrix); cls_to_flow: HW.
    n: u32,
    // cos_kernel: M (columns of each Gram matrix); cls_to_flow: res (anchors per side).
    m: u32,
    // cls_to_flow: row stride of the logits (res^2 + 1 with the certainty column).
    stride: u32,
    // cos_kernel: temperature T.
    t: f32,
    // cos_kernel: eps added to the product of the norms.
    eps: f32,
    // cos_kernel: added on the diagonal (sigma_noise for K_yy, 0 for K_xy).
    diag: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;

const WG: u32 = 256u;

// flat(gid, nwg), the index of a 1-D dispatch split over x and y: prelude_index.wgsl.

// ---- row_norms: out[r] = |x[r, :]|_2 (torch.linalg.norm over the last axis) ----
@group(0) @binding(1) var<storage, read> rn_x: array<f32>;
@group(0) @binding(2) var<storage, read_write> rn_out: array<f32>;

@compute @workgroup_size(256)
fn row_norms(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = flat(gid, nwg);
    if (r >= p.rows) { return; }
    var s = 0.0;
    let base = r * p.n;
    for (var k = 0u; k < p.n; k++) {
        let v = rn_x[base + k];
        s += v * v;
    }
    rn_out[r] = sqrt(s);
}

// ---- cos_kernel: G[b, i, j] <- exp((G / (|x_i| |y_j| + eps) - 1) / T) (+ diag if i == j) ----
@group(0) @binding(1) var<storage, read_write> ck_g: array<f32>;
@group(0) @binding(2) var<storage, read> ck_nx: array<f32>;
@group(0) @binding(3) var<storage, read> ck_ny: array<f32>;

@compute @workgroup_size(256)
fn cos_kernel(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat(gid, nwg);
    if (e >= p.rows * p.n * p.m) { return; }
    let j = e % p.m;
    let bi = e / p.m;
    let i = bi % p.n;
    let b = bi / p.n;
    let c = ck_g[e] / (ck_nx[b * p.n + i] * ck_ny[b * p.m + j] + p.eps);
    var k = exp((c - 1.0) / p.t);
    if (i == j) { k += p.diag; }
    ck_g[e] = k;
}

// ---- cls_to_flow: anchor logits (tokens [B*HW, stride], classes in columns 0..res^2) ->
// flow NCHW [B, 2, HW]: softmax over the classes, argmax (first maximum), probabilities of
// the argmax and its neighbours at -1, +1, -res, +res (flat indices clamped to [0, res^2 - 1],
// as the reference clamps, so they wrap across anchor rows), and their probability-weighted
// mean of the anchor coordinates (x = linspace(-1 + 1/res, 1 - 1/res)[k % res], y = ..[k / res]).
@group(0) @binding(1) var<storage, read> cf_logits: array<f32>;
@group(0) @binding(2) var<storage, read_write> cf_flow: array<f32>;

fn anchor(k: u32, res: u32) -> vec2<f32> {
    let r = f32(res);
    return vec2<f32>(-1.0 + (2.0 * f32(k % res) + 1.0) / r, -1.0 + (2.0 * f32(k / res) + 1.0) / r);
}

@compute @workgroup_size(256)
fn cls_to_flow(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = flat(gid, nwg);
    if (t >= p.rows) { return; }
    let res = p.m;
    let classes = res * res;
    let base = t * p.stride;
    var best = cf_logits[base];
    var mode = 0u;
    for (var k = 1u; k < classes; k++) {
        let v = cf_logits[base + k];
        if (v > best) { best = v; mode = k; }
    }
    var s = 0.0;
    for (var k = 0u; k < classes; k++) {
        s += exp(cf_logits[base + k] - best);
    }
    let last = i32(classes) - 1;
    let m = i32(mode);
    let r = i32(res);
    var idx = array<i32, 5>(m - 1, m, m + 1, m - r, m + r);
    var num = vec2<f32>(0.0, 0.0);
    var tot = 0.0;
    for (var q = 0u; q < 5u; q++) {
        let k = u32(clamp(idx[q], 0, last));
        let prob = exp(cf_logits[base + k] - best) / s;
        num += prob * anchor(k, res);
        tot += prob;
    }
    let f = num / tot;
    let b = t / p.n;
    let sp = t % p.n;
    cf_flow[(b * 2u) * p.n + sp] = f.x;
    cf_flow[(b * 2u + 1u) * p.n + sp] = f.y;
}
