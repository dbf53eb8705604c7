// Multi-head scaled-dot-product attention, flash-attention style: keys and values stream
// through workgroup memory in tiles and each query keeps a running max m, a running sum l and
// an unnormalised output accumulator (online softmax), so the N x N score matrix never exists.
//
// Input: the qkv Linear output [B, N, 3, H, Dh] (DINOv2 `attn.qkv`), read in place.
// Output: [B, N, H*Dh] with out[b, n, h*Dh + d] = sum_j softmax_j(scale * q.k_j) v_j[d], i.e.
// the heads already concatenated as `attn.proj` expects.
//
// The keys are processed in passes over [k_begin, k_end): lavapipe (Mesa 22.3 gallivm) caps
// the loop iterations of one invocation at 65535 in total and silently leaves the loops after
// that, so one pass must not see all keys of a long sequence. Between passes the state lives in
// `out` (the unnormalised accumulator) and `ml` ([B, N, H, 2]: m, l); the last pass divides
// by l. Dh must be a multiple of 4 (vec4 loads; DINOv2 uses 64).
// `attention_pass` workgroups: (x: query tile, y: head, z: batch); one query per lane.

struct Params {
    b: u32,
    n: u32,
    heads: u32,
    dh: u32,
    scale: f32,
    k_begin: u32,
    k_end: u32,
    flags: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> qkv: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> out: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> ml: array<vec2<f32>>;

// Queries per workgroup (one per lane).
const WQ: u32 = 64u;
// Keys per tile: 2 * TK * DH_MAX floats of workgroup memory = 16 KiB, half of lavapipe's 32 KiB.
const TK: u32 = 16u;
// Largest supported head dimension / 4 (DINOv2 uses Dh = 64); the wrapper checks it.
const DH4_MAX: u32 = 32u;
// Start value of the running max: below any finite score (WGSL has no infinity literal).
const NEG_BIG: f32 = -3.4e38;
// Bits of Params.flags: FIRST starts from an empty state, LAST writes the normalised output.
const FIRST: u32 = 1u;
const LAST: u32 = 2u;

var<workgroup> ks: array<vec4<f32>, 512>; // TK * DH4_MAX
var<workgroup> vs: array<vec4<f32>, 512>;

@compute @workgroup_size(64)
fn attention_pass(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let h = wid.y;
    let b = wid.z;
    let n = wid.x * WQ + lid;
    let dh4 = p.dh / 4u;
    let hd4 = p.heads * dh4;
    let valid = n < p.n;
    let nq = min(n, p.n - 1u);
    // Row stride of [B, N, 3, H, Dh] is 3*H*Dh; q, k, v sit at +0, +H*Dh, +2*H*Dh.
    let qbase = (b * p.n + nq) * 3u * hd4 + h * dh4;
    let obase = (b * p.n + nq) * hd4 + h * dh4;
    let mlidx = (b * p.n + nq) * p.heads + h;
    var q: array<vec4<f32>, 32>;
    var acc: array<vec4<f32>, 32>;
    var m = NEG_BIG;
    var l = 0.0;
    if ((p.flags & FIRST) != 0u) {
        for (var d = 0u; d < dh4; d = d + 1u) {
            q[d] = qkv[qbase + d] * p.scale;
            acc[d] = vec4<f32>(0.0);
        }
    } else {
        for (var d = 0u; d < dh4; d = d + 1u) {
            q[d] = qkv[qbase + d] * p.scale;
            acc[d] = out[obase + d];
        }
        let s = ml[mlidx];
        m = s.x;
        l = s.y;
    }
    var s: array<f32, 16>;
    for (var k0 = p.k_begin; k0 < p.k_end; k0 = k0 + TK) {
        let tk = min(TK, p.k_end - k0);
        for (var i = lid; i < tk * dh4; i = i + WQ) {
            let kb = (b * p.n + k0 + i / dh4) * 3u * hd4 + h * dh4 + i % dh4;
            ks[i] = qkv[kb + hd4];
            vs[i] = qkv[kb + 2u * hd4];
        }
        workgroupBarrier();
        var mt = m;
        for (var j = 0u; j < tk; j = j + 1u) {
            var d4 = vec4<f32>(0.0);
            for (var d = 0u; d < dh4; d = d + 1u) {
                d4 = d4 + q[d] * ks[j * dh4 + d];
            }
            let sc = d4.x + d4.y + d4.z + d4.w;
            s[j] = sc;
            mt = max(mt, sc);
        }
        let corr = exp(m - mt);
        l = l * corr;
        for (var d = 0u; d < dh4; d = d + 1u) {
            acc[d] = acc[d] * corr;
        }
        for (var j = 0u; j < tk; j = j + 1u) {
            let e = exp(s[j] - mt);
            l = l + e;
            for (var d = 0u; d < dh4; d = d + 1u) {
                acc[d] = acc[d] + e * vs[j * dh4 + d];
            }
        }
        m = mt;
        workgroupBarrier();
    }
    if (valid) {
        // The last pass normalises; earlier ones keep the state for the next.
        let inv = select(1.0, 1.0 / l, (p.flags & LAST) != 0u);
        for (var d = 0u; d < dh4; d = d + 1u) {
            out[obase + d] = acc[d] * inv;
        }
        ml[mlidx] = vec2<f32>(m, l);
    }
}

// Head dimension 64 (every published DINOv2): the same online softmax without workgroup
// memory. K and V rows are read straight from storage at addresses that are the same for
// every lane of the workgroup (one batch item, one head, one key at a time), which CPU
// adapters turn into one load and a broadcast; q and the accumulator are 16 vec4 values each,
// unrolled, so the inner work is 32 vec4 multiply-adds per key instead of two loops of 16
// iterations (lavapipe pays a mask update and a loop-limiter decrement per iteration).
// Keys go in chunks of KC: one rescale of the accumulator per chunk.
const KC: u32 = 8u;

@compute @workgroup_size(64)
fn attention_pass_d64(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let h = wid.y;
    let b = wid.z;
    let n = wid.x * WQ + lid;
    let hd4 = p.heads * 16u;
    let valid = n < p.n;
    let nq = min(n, p.n - 1u);
    let qbase = (b * p.n + nq) * 3u * hd4 + h * 16u;
    let obase = (b * p.n + nq) * hd4 + h * 16u;
    let mlidx = (b * p.n + nq) * p.heads + h;
    var q0 = qkv[qbase + 0u] * p.scale;
    var q1 = qkv[qbase + 1u] * p.scale;
    var q2 = qkv[qbase + 2u] * p.scale;
    var q3 = qkv[qbase + 3u] * p.scale;
    var q4 = qkv[qbase + 4u] * p.scale;
    var q5 = qkv[qbase + 5u] * p.scale;
    var q6 = qkv[qbase + 6u] * p.scale;
    var q7 = qkv[qbase + 7u] * p.scale;
    var q8 = qkv[qbase + 8u] * p.scale;
    var q9 = qkv[qbase + 9u] * p.scale;
    var q10 = qkv[qbase + 10u] * p.scale;
    var q11 = qkv[qbase + 11u] * p.scale;
    var q12 = qkv[qbase + 12u] * p.scale;
    var q13 = qkv[qbase + 13u] * p.scale;
    var q14 = qkv[qbase + 14u] * p.scale;
    var q15 = qkv[qbase + 15u] * p.scale;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    var a4 = vec4<f32>(0.0);
    var a5 = vec4<f32>(0.0);
    var a6 = vec4<f32>(0.0);
    var a7 = vec4<f32>(0.0);
    var a8 = vec4<f32>(0.0);
    var a9 = vec4<f32>(0.0);
    var a10 = vec4<f32>(0.0);
    var a11 = vec4<f32>(0.0);
    var a12 = vec4<f32>(0.0);
    var a13 = vec4<f32>(0.0);
    var a14 = vec4<f32>(0.0);
    var a15 = vec4<f32>(0.0);
    var m = NEG_BIG;
    var l = 0.0;
    if ((p.flags & FIRST) == 0u) {
        a0 = out[obase + 0u];
        a1 = out[obase + 1u];
        a2 = out[obase + 2u];
        a3 = out[obase + 3u];
        a4 = out[obase + 4u];
        a5 = out[obase + 5u];
        a6 = out[obase + 6u];
        a7 = out[obase + 7u];
        a8 = out[obase + 8u];
        a9 = out[obase + 9u];
        a10 = out[obase + 10u];
        a11 = out[obase + 11u];
        a12 = out[obase + 12u];
        a13 = out[obase + 13u];
        a14 = out[obase + 14u];
        a15 = out[obase + 15u];
        let st = ml[mlidx];
        m = st.x;
        l = st.y;
    }
    var s: array<f32, 8>;
    for (var k0 = p.k_begin; k0 < p.k_end; k0 = k0 + KC) {
        let kc = min(KC, p.k_end - k0);
        var mt = m;
        for (var j = 0u; j < kc; j = j + 1u) {
            let kb = (b * p.n + k0 + j) * 3u * hd4 + hd4 + h * 16u;
            var d4 = q0 * qkv[kb + 0u] + q1 * qkv[kb + 1u] + q2 * qkv[kb + 2u] + q3 * qkv[kb + 3u] +
                q4 * qkv[kb + 4u] + q5 * qkv[kb + 5u] + q6 * qkv[kb + 6u] + q7 * qkv[kb + 7u] +
                q8 * qkv[kb + 8u] + q9 * qkv[kb + 9u] + q10 * qkv[kb + 10u] + q11 * qkv[kb + 11u] +
                q12 * qkv[kb + 12u] + q13 * qkv[kb + 13u] + q14 * qkv[kb + 14u] + q15 * qkv[kb + 15u];
            let sc = d4.x + d4.y + d4.z + d4.w;
            s[j] = sc;
            mt = max(mt, sc);
        }
        let corr = exp(m - mt);
        l = l * corr;
        a0 = a0 * corr;
        a1 = a1 * corr;
        a2 = a2 * corr;
        a3 = a3 * corr;
        a4 = a4 * corr;
        a5 = a5 * corr;
        a6 = a6 * corr;
        a7 = a7 * corr;
        a8 = a8 * corr;
        a9 = a9 * corr;
        a10 = a10 * corr;
        a11 = a11 * corr;
        a12 = a12 * corr;
        a13 = a13 * corr;
        a14 = a14 * corr;
        a15 = a15 * corr;
        for (var j = 0u; j < kc; j = j + 1u) {
            let vb = (b * p.n + k0 + j) * 3u * hd4 + 2u * hd4 + h * 16u;
            let e = exp(s[j] - mt);
            l = l + e;
            a0 = a0 + e * qkv[vb + 0u];
            a1 = a1 + e * qkv[vb + 1u];
            a2 = a2 + e * qkv[vb + 2u];
            a3 = a3 + e * qkv[vb + 3u];
            a4 = a4 + e * qkv[vb + 4u];
            a5 = a5 + e * qkv[vb + 5u];
            a6 = a6 + e * qkv[vb + 6u];
            a7 = a7 + e * qkv[vb + 7u];
            a8 = a8 + e * qkv[vb + 8u];
            a9 = a9 + e * qkv[vb + 9u];
            a10 = a10 + e * qkv[vb + 10u];
            a11 = a11 + e * qkv[vb + 11u];
            a12 = a12 + e * qkv[vb + 12u];
            a13 = a13 + e * qkv[vb + 13u];
            a14 = a14 + e * qkv[vb + 14u];
            a15 = a15 + e * qkv[vb + 15u];
        }
        m = mt;
    }
    if (valid) {
        let inv = select(1.0, 1.0 / l, (p.flags & LAST) != 0u);
        out[obase + 0u] = a0 * inv;
        out[obase + 1u] = a1 * inv;
        out[obase + 2u] = a2 * inv;
        out[obase + 3u] = a3 * inv;
        out[obase + 4u] = a4 * inv;
        out[obase + 5u] = a5 * inv;
        out[obase + 6u] = a6 * inv;
        out[obase + 7u] = a7 * inv;
        out[obase + 8u] = a8 * inv;
        out[obase + 9u] = a9 * inv;
        out[obase + 10u] = a10 * inv;
        out[obase + 11u] = a11 * inv;
        out[obase + 12u] = a12 * inv;
        out[obase + 13u] = a13 * inv;
        out[obase + 14u] = a14 * inv;
        out[obase + 15u] = a15 * inv;
        ml[mlidx] = vec2<f32>(m, l);
    }
}
