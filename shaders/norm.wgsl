// LayerNorm over the last axis: out = (x - mean) / sqrt(var + eps) * weight + bias, with the
// biased variance (as torch.nn.LayerNorm). One workgroup per row; two passes over the row
// (mean, then the centred sum of squares) so large offsets do not cancel.

struct Params {
    rows: u32,
    dim: u32,
    eps: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> weight: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

const WG: u32 = 64u;
var<workgroup> red: array<f32, 64>;

// Tree sum of `v` over the workgroup; every lane gets the total.
fn wg_sum(lid: u32, v: f32) -> f32 {
    red[lid] = v;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s >> 1u) {
        if (lid < s) {
            red[lid] = red[lid] + red[lid + s];
        }
        workgroupBarrier();
    }
    let total = red[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(64)
fn layernorm(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
             @builtin(num_workgroups) nwg: vec3<u32>) {
    let row = wid.x + wid.y * nwg.x;
    if (row >= p.rows) { return; }
    let base = row * p.dim;
    var s = 0.0;
    for (var i = lid; i < p.dim; i = i + WG) {
        s = s + x[base + i];
    }
    let mean = wg_sum(lid, s) / f32(p.dim);
    var q = 0.0;
    for (var i = lid; i < p.dim; i = i + WG) {
        let d = x[base + i] - mean;
        q = q + d * d;
    }
    let inv = inverseSqrt(wg_sum(lid, q) / f32(p.dim) + p.eps);
    for (var i = lid; i < p.dim; i = i + WG) {
        out[base + i] = (x[base + i] - mean) * inv * weight[i] + bias[i];
    }
}
