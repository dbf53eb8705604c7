// RoMa ConvRefiner / Decoder elementwise steps over NCHW f32 maps (romatch matcher.py).
//
// displacement: out[b, c, i, j] = k · (flow[b, c, i, j] − cell_c(i, j)), the input of the
//   refiner's displacement embedding (k = 40/32 · scale_factor); cell_0 = xs[j], cell_1 = ys[i]
//   are the cell-centre grids linspace(−1 + 1/n, 1 − 1/n, n), computed on the host as torch
//   does and passed in `aux` as [xs (w values), ys (h values)].
// update: the decoder's step after a refiner, with delta = refiner output [B, 3, h, w]:
//   flow_out[b, 0] = flow[b, 0] + stride · (delta[b, 0] / (4·w1)),
//   flow_out[b, 1] = flow[b, 1] + stride · (delta[b, 1] / (4·h1)),
//   cert_out[b, 0] = cert[b, 0] + delta[b, 2].
// bias_channels: out[b, c, p] += bias[c] in place (`flow` holds the bias), the per-channel bias
//   of a 1x1 conv computed as a matrix product.
//
// Bindings: out (displacement, flow_out, or the map biased in place), flow (or the bias), aux
// (coords or delta), then for update the certainty in and out.

struct Params {
    batch: u32,
    h: u32,
    w: u32,
    channels: u32,  // bias_channels: channels of out
    scale_x: f32,   // displacement: k; update: stride
    scale_y: f32,   // displacement: k; update: stride
    div_x: f32,     // update: 4·w1
    div_y: f32,     // update: 4·h1
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> out: array<f32>;   // [B, 2, h, w]
@group(0) @binding(2) var<storage, read> flow: array<f32>;        // [B, 2, h, w]
@group(0) @binding(3) var<storage, read> aux: array<f32>;
@group(0) @binding(4) var<storage, read> cert: array<f32>;        // [B, 1, h, w]
@group(0) @binding(5) var<storage, read_write> cert_out: array<f32>;

const WG: u32 = 256u;

// flat(gid, nwg), the index of a 1-D dispatch split over x and y: prelude_index.wgsl.

// One invocation per element of [B, 2, h, w].
@compute @workgroup_size(256)
fn displacement(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let hw = p.h * p.w;
    if (i >= p.batch * 2u * hw) { return; }
    let pix = i % hw;
    let c = (i / hw) % 2u;
    var cell: f32;
    var k: f32;
    if (c == 0u) {
        cell = aux[pix % p.w];
        k = p.scale_x;
    } else {
        cell = aux[p.w + pix / p.w];
        k = p.scale_y;
    }
    out[i] = k * (flow[i] - cell);
}

// One invocation per pixel of [B, h, w].
@compute @workgroup_size(256)
fn update(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let hw = p.h * p.w;
    if (i >= p.batch * hw) { return; }
    let pix = i % hw;
    let b = i / hw;
    let f = b * 2u * hw + pix;
    let d = b * 3u * hw + pix;
    out[f] = flow[f] + p.scale_x * (aux[d] / p.div_x);
    out[f + hw] = flow[f + hw] + p.scale_y * (aux[d + hw] / p.div_y);
    cert_out[b * hw + pix] = cert[b * hw + pix] + aux[d + 2u * hw];
}

// One invocation per element of out [B, channels, h, w].
@compute @workgroup_size(256)
fn bias_channels(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let hw = p.h * p.w;
    if (i >= p.batch * p.channels * hw) { return; }
    out[i] = out[i] + flow[(i / hw) % p.channels];
}
