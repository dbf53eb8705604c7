// Pre- and post-processing of the RoMa matcher (src/gpu/roma_post.rs; CPU reference in
// src/cpu/roma_post.rs).
//
// quantize_u8:     y = clamp(floor(x * 255 + 0.5), 0, 255) / 255 (an 8-bit image, as PIL's
//                  8-bit resampling rounds and saturates each pass).
// finalize:        RegressionMatcher.match's tail: certainty logits minus the attenuation
//                  0.5 * a * (a < 0) (a: the upsampled coarse stride-16 certainty; att_on = 0
//                  disables it), sigmoid, certainty 0 where |flow_x| > 1 or |flow_y| > 1, flow
//                  clamped to [-1, 1]; written in the reference's layout: warp [h, B*w, 4] with
//                  batch k at columns k*w .. (k+1)*w, (xA, yA, xB, yB) per pixel, where batch 0
//                  (A->B) is (grid, flow) and batch 1 (B->A, symmetric) is (flow, grid); grid
//                  x = -1 + (2c + 1)/w, y = -1 + (2r + 1)/h (pixel centres).
// One invocation per output element / pixel; the flat index spans gid.x and gid.y
// (gpu::groups_2d).

struct Params {
    // quantize_u8: element count. finalize: batch (1 or 2).
    n: u32,
    // finalize: h.
    m: u32,
    // finalize: w.
    k: u32,
    // finalize: 1 when the attenuation input is used.
    att_on: u32,
}

const WG: u32 = 256u;

@group(0) @binding(0) var<uniform> p: Params;

// flat(gid, nwg), the index of a 1-D dispatch split over x and y: prelude_index.wgsl.

// ---------------------------------------------------------------- quantize_u8
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

@compute @workgroup_size(256)
fn quantize_u8(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= p.n) { return; }
    dst[i] = clamp(floor(src[i] * 255.0 + 0.5), 0.0, 255.0) / 255.0;
}

// ---------------------------------------------------------------- finalize
@group(0) @binding(1) var<storage, read> flow: array<f32>;
@group(0) @binding(2) var<storage, read> cert: array<f32>;
@group(0) @binding(3) var<storage, read> att: array<f32>;
@group(0) @binding(4) var<storage, read_write> warp_out: array<f32>;
@group(0) @binding(5) var<storage, read_write> cert_out: array<f32>;

@compute @workgroup_size(256)
fn finalize(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let hw = p.m * p.k;
    if (i >= p.n * hw) { return; }
    let b = i / hw;
    let rem = i - b * hw;
    let r = rem / p.k;
    let c = rem - r * p.k;
    let fx = flow[(b * 2u) * hw + rem];
    let fy = flow[(b * 2u + 1u) * hw + rem];
    var logit = cert[i];
    if (p.att_on == 1u) {
        let a = att[i];
        if (a < 0.0) {
            logit = logit - 0.5 * a;
        }
    }
    var prob = 1.0 / (1.0 + exp(-logit));
    if (abs(fx) > 1.0 || abs(fy) > 1.0) {
        prob = 0.0;
    }
    let gx = -1.0 + (2.0 * f32(c) + 1.0) / f32(p.k);
    let gy = -1.0 + (2.0 * f32(r) + 1.0) / f32(p.m);
    let cx = clamp(fx, -1.0, 1.0);
    let cy = clamp(fy, -1.0, 1.0);
    let o = r * (p.n * p.k) + b * p.k + c;
    cert_out[o] = prob;
    if (b == 0u) {
        warp_out[o * 4u] = gx;
        warp_out[o * 4u + 1u] = gy;
        warp_out[o * 4u + 2u] = cx;
        warp_out[o * 4u + 3u] = cy;
    } else {
        warp_out[o * 4u] = cx;
        warp_out[o * 4u + 1u] = cy;
        warp_out[o * 4u + 2u] = gx;
        warp_out[o * 4u + 3u] = gy;
    }
}
