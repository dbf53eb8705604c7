// Numerically stable softmax along the last axis of a [rows, n] array:
// out = exp(x - max) / sum(exp(x - max)). One workgroup per row.

struct Params {
    rows: u32,
    n: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

const WG: u32 = 64u;
var<workgroup> red: array<f32, 64>;

fn wg_max(lid: u32, v: f32) -> f32 {
    red[lid] = v;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s >> 1u) {
        if (lid < s) {
            red[lid] = max(red[lid], red[lid + s]);
        }
        workgroupBarrier();
    }
    let r = red[0];
    workgroupBarrier();
    return r;
}

fn wg_sum(lid: u32, v: f32) -> f32 {
    red[lid] = v;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s >> 1u) {
        if (lid < s) {
            red[lid] = red[lid] + red[lid + s];
        }
        workgroupBarrier();
    }
    let r = red[0];
    workgroupBarrier();
    return r;
}

@compute @workgroup_size(64)
fn softmax_rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
                @builtin(num_workgroups) nwg: vec3<u32>) {
    let row = wid.x + wid.y * nwg.x;
    if (row >= p.rows) { return; }
    let base = row * p.n;
    // -3.4e38 rather than -inf: WGSL has no infinity literal, and any finite input exceeds it.
    var m = -3.4e38;
    for (var i = lid; i < p.n; i = i + WG) {
        m = max(m, x[base + i]);
    }
    let mx = wg_max(lid, m);
    var s = 0.0;
    for (var i = lid; i < p.n; i = i + WG) {
        s = s + exp(x[base + i] - mx);
    }
    let inv = 1.0 / wg_sum(lid, s);
    for (var i = lid; i < p.n; i = i + WG) {
        out[base + i] = exp(x[base + i] - mx) * inv;
    }
}
