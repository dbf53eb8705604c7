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
