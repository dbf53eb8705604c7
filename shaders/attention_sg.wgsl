// Multi-head attention for head dimension 64 on adapters with subgroups of at least 8 lanes
// (lavapipe: exactly 8). Same contract, passes and state as `attention.wgsl` (which see):
// qkv [B, N, 3, H, 64] in, out [B, N, H*64], running (m, l) in `ml` between key passes.
//
// Why: on lavapipe every storage-buffer load becomes a loop over the 8 SIMD lanes with a bounds
// check, whether or not the address is the same in every lane (see shaders/matmul_sg.wgsl). So
// instead of every lane loading the whole 64-float K (and V) row of a key, lane l of each
// subgroup loads 8 of its floats (two vec4) and the row reaches all lanes through
// subgroupBroadcast: 8x fewer loads. One query per lane; q and the accumulator are 16 vec4
// each, unrolled (broadcast lanes must be constants). Keys go in chunks of KC with one rescale
// of the accumulator per chunk.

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
// Keys per chunk.
const KC: u32 = 8u;
// Start value of the running max: below any finite score.
const NEG_BIG: f32 = -3.4e38;
// Bits of Params.flags: FIRST starts from an empty state, LAST writes the normalised output.
const FIRST: u32 = 1u;
const LAST: u32 = 2u;

@compute @workgroup_size(64)
fn attention_sg_d64(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
                    @builtin(subgroup_invocation_id) sl: u32) {
    let h = wid.y;
    let b = wid.z;
    let n = wid.x * WQ + lid;
    let hd4 = p.heads * 16u;
    let valid = n < p.n;
    let nq = min(n, p.n - 1u);
    let qbase = (b * p.n + nq) * 3u * hd4 + h * 16u;
    let obase = (b * p.n + nq) * hd4 + h * 16u;
    let mlidx = (b * p.n + nq) * p.heads + h;
    // This lane's two vec4 of every K and V row (lanes past 8 repeat lanes 0..7).
    let part = 2u * (sl % 8u);
    let q0 = qkv[qbase + 0u] * p.scale;
    let q1 = qkv[qbase + 1u] * p.scale;
    let q2 = qkv[qbase + 2u] * p.scale;
    let q3 = qkv[qbase + 3u] * p.scale;
    let q4 = qkv[qbase + 4u] * p.scale;
    let q5 = qkv[qbase + 5u] * p.scale;
    let q6 = qkv[qbase + 6u] * p.scale;
    let q7 = qkv[qbase + 7u] * p.scale;
    let q8 = qkv[qbase + 8u] * p.scale;
    let q9 = qkv[qbase + 9u] * p.scale;
    let q10 = qkv[qbase + 10u] * p.scale;
    let q11 = qkv[qbase + 11u] * p.scale;
    let q12 = qkv[qbase + 12u] * p.scale;
    let q13 = qkv[qbase + 13u] * p.scale;
    let q14 = qkv[qbase + 14u] * p.scale;
    let q15 = qkv[qbase + 15u] * p.scale;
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
    for (var c0 = p.k_begin; c0 < p.k_end; c0 = c0 + KC) {
        let kc = min(KC, p.k_end - c0);
        var mt = m;
        for (var j = 0u; j < kc; j = j + 1u) {
            let kb = (b * p.n + c0 + j) * 3u * hd4 + hd4 + h * 16u + part;
            let k0 = qkv[kb];
            let k1 = qkv[kb + 1u];
            let d4 = q0 * subgroupBroadcast(k0, 0u) + q1 * subgroupBroadcast(k1, 0u) +
                q2 * subgroupBroadcast(k0, 1u) + q3 * subgroupBroadcast(k1, 1u) +
                q4 * subgroupBroadcast(k0, 2u) + q5 * subgroupBroadcast(k1, 2u) +
                q6 * subgroupBroadcast(k0, 3u) + q7 * subgroupBroadcast(k1, 3u) +
                q8 * subgroupBroadcast(k0, 4u) + q9 * subgroupBroadcast(k1, 4u) +
                q10 * subgroupBroadcast(k0, 5u) + q11 * subgroupBroadcast(k1, 5u) +
                q12 * subgroupBroadcast(k0, 6u) + q13 * subgroupBroadcast(k1, 6u) +
                q14 * subgroupBroadcast(k0, 7u) + q15 * subgroupBroadcast(k1, 7u);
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
            let vb = (b * p.n + c0 + j) * 3u * hd4 + 2u * hd4 + h * 16u + part;
            let v0 = qkv[vb];
            let v1 = qkv[vb + 1u];
            let e = exp(s[j] - mt);
            l = l + e;
            a0 = a0 + e * subgroupBroadcast(v0, 0u);
            a1 = a1 + e * subgroupBroadcast(v1, 0u);
            a2 = a2 + e * subgroupBroadcast(v0, 1u);
            a3 = a3 + e * subgroupBroadcast(v1, 1u);
            a4 = a4 + e * subgroupBroadcast(v0, 2u);
            a5 = a5 + e * subgroupBroadcast(v1, 2u);
            a6 = a6 + e * subgroupBroadcast(v0, 3u);
            a7 = a7 + e * subgroupBroadcast(v1, 3u);
            a8 = a8 + e * subgroupBroadcast(v0, 4u);
            a9 = a9 + e * subgroupBroadcast(v1, 4u);
            a10 = a10 + e * subgroupBroadcast(v0, 5u);
            a11 = a11 + e * subgroupBroadcast(v1, 5u);
            a12 = a12 + e * subgroupBroadcast(v0, 6u);
            a13 = a13 + e * subgroupBroadcast(v1, 6u);
            a14 = a14 + e * subgroupBroadcast(v0, 7u);
            a15 = a15 + e * subgroupBroadcast(v1, 7u);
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
