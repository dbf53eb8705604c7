// matmul for CPU adapters with 8-lane subgroups (lavapipe on AVX2): out = a·B (+ bias) (GELU).
//
// Why this shape (measured on lavapipe 22.3 / LLVM 15 here, see docs/benchmarks.md): inside a
// loop, every storage-buffer or workgroup-memory load is compiled to a loop over the 8 SIMD lanes
// with a bounds check and a branch per element, uniform address or not (about 2 GFLOP/s for any
// SSBO-fed kernel we tried). Texel fetches are vectorised gathers instead. So both operands are
// first repacked into rgba32f textures (4 consecutive k per texel, zero padding to whole tiles,
// which removes every edge test from the inner loop), B as Bᵀ so a texel is 4 k of one column.
// A workgroup is one subgroup of 8 lanes computing SG_ROWS × SG_COLS outputs with no shared
// memory: lanes fetch different A rows and B columns, and A values reach all lanes through
// subgroupBroadcast (docs/architecture.md §3: sharing A across lanes).
//
// Batches are stacked along the texture height: batch z's rows start at z * mp (A) and z * np
// (Bᵀ). Every buffer index is relative to the bound range (the host binds sub-ranges).

struct Params {
    m: u32,          // rows of a per batch in this piece (before padding)
    k: u32,          // inner dimension
    n: u32,          // output columns
    kp: u32,         // k padded to a multiple of 4
    a_off: u32,      // element offset of the piece's a in its bound range
    b_off: u32,      // element offset (f32 or f16 elements) of the piece's b
    c_off: u32,      // element offset of the piece's out
    mp: u32,         // rows per batch in tex_a (m padded to SG_ROWS)
    np: u32,         // rows per batch in tex_b (n padded to SG_COLS)
    a_bstride: u32,  // elements between batches of a
    b_bstride: u32,  // elements between batches of b (0 when shared)
    c_bstride: u32,  // elements between batches of out
    _p0: u32,
    _p1: u32,
    _p2: u32,
    _p3: u32,
}

@group(0) @binding(0) var<uniform> p: Params;

override TRANS_B: bool = false;
override B_F16: bool = false;
override HAS_BIAS: bool = false;
override GELU: bool = false;

// Output tile of one workgroup (= the unrolling below: 4 × 8 rows, 4 × 8 columns). Swept on
// lavapipe at 1601×1024×4096 (8×16 ... 64×32): 32×32 and 48×32 were fastest, 32×32 pads less.
const SG_ROWS: u32 = 32u;
const SG_COLS: u32 = 32u;

// ---- packing: a → tex_a texel (q, z*mp + r) = a[z, r, 4q .. 4q+3]; zero outside.
@group(0) @binding(1) var<storage, read> a_src: array<f32>;
@group(0) @binding(2) var dst_a: texture_storage_2d<rgba32float, write>;

@compute @workgroup_size(8, 8, 1)
fn pack_a(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.x;
    let r = gid.y;
    if (q >= p.kp / 4u || r >= p.mp) { return; }
    var v = vec4<f32>(0.0);
    if (r < p.m) {
        let base = p.a_off + gid.z * p.a_bstride + r * p.k;
        for (var i = 0u; i < 4u; i = i + 1u) {
            let kk = q * 4u + i;
            if (kk < p.k) { v[i] = a_src[base + kk]; }
        }
    }
    textureStore(dst_a, vec2<u32>(q, gid.z * p.mp + r), v);
}

// ---- packing: b → tex_b texel (q, z*np + j) = B[z, 4q .. 4q+3, j]; zero outside.
@group(0) @binding(3) var<storage, read> b_src: array<u32>;
@group(0) @binding(4) var dst_b: texture_storage_2d<rgba32float, write>;

// Element (kk, j) of B = b or bᵀ; b holds f32 bits or f16 pairs (element 2i in the low half).
fn load_b(base: u32, kk: u32, j: u32) -> f32 {
    var idx: u32;
    if (TRANS_B) {
        idx = base + j * p.k + kk;
    } else {
        idx = base + kk * p.n + j;
    }
    if (B_F16) {
        let w = unpack2x16float(b_src[idx >> 1u]);
        return select(w.x, w.y, (idx & 1u) == 1u);
    }
    return bitcast<f32>(b_src[idx]);
}

@compute @workgroup_size(8, 8, 1)
fn pack_b(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.x;
    let j = gid.y;
    if (q >= p.kp / 4u || j >= p.np) { return; }
    var v = vec4<f32>(0.0);
    if (j < p.n) {
        let base = p.b_off + gid.z * p.b_bstride;
        for (var i = 0u; i < 4u; i = i + 1u) {
            let kk = q * 4u + i;
            if (kk < p.k) { v[i] = load_b(base, kk, j); }
        }
    }
    textureStore(dst_b, vec2<u32>(q, gid.z * p.np + j), v);
}

// ---- the product
@group(0) @binding(5) var tex_a: texture_2d<f32>;
@group(0) @binding(6) var tex_b: texture_2d<f32>;
@group(0) @binding(7) var<storage, read> bias: array<f32>;
@group(0) @binding(8) var<storage, read_write> out: array<f32>;

// erf_approx(x), erf by Abramowitz & Stegun 7.1.26 (|error| <= 1.5e-7): prelude_erf.wgsl.

fn store(c_base: u32, r: u32, c: u32, v: f32) {
    if (r < p.m && c < p.n) {
        var x = v;
        if (HAS_BIAS) { x = x + bias[c]; }
        if (GELU) { x = 0.5 * x * (1.0 + erf_approx(x * 0.70710678118654752)); }
        out[c_base + r * p.n + c] = x;
    }
}

// Unrolled by hand (every array index and subgroupBroadcast lane must be a constant; the
// statements are ordered accumulator by accumulator so a spilled accumulator is loaded and stored
// once per 4 FMAs, which measured faster than k-major order): per step
// of 4 k, lane l fetches A rows row0 + l + 8 ra (ra < 4) and B columns col0 + l + 8 c
// (c < 4) as rgba texels; each A value is broadcast to all lanes and multiplies the lane's
// 4 B values, so acc<r> holds row row0 + r for the lane's 4 columns.
@compute @workgroup_size(8, 1, 1)
fn matmul_sg(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let lane = lid.x;
    let row0 = wg.y * SG_ROWS;
    let col0 = wg.x * SG_COLS;
    let a_row = wg.z * p.mp + row0 + lane;
    let b_row = wg.z * p.np + col0 + lane;
    let c_base = p.c_off + wg.z * p.c_bstride;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    var acc4 = vec4<f32>(0.0);
    var acc5 = vec4<f32>(0.0);
    var acc6 = vec4<f32>(0.0);
    var acc7 = vec4<f32>(0.0);
    var acc8 = vec4<f32>(0.0);
    var acc9 = vec4<f32>(0.0);
    var acc10 = vec4<f32>(0.0);
    var acc11 = vec4<f32>(0.0);
    var acc12 = vec4<f32>(0.0);
    var acc13 = vec4<f32>(0.0);
    var acc14 = vec4<f32>(0.0);
    var acc15 = vec4<f32>(0.0);
    var acc16 = vec4<f32>(0.0);
    var acc17 = vec4<f32>(0.0);
    var acc18 = vec4<f32>(0.0);
    var acc19 = vec4<f32>(0.0);
    var acc20 = vec4<f32>(0.0);
    var acc21 = vec4<f32>(0.0);
    var acc22 = vec4<f32>(0.0);
    var acc23 = vec4<f32>(0.0);
    var acc24 = vec4<f32>(0.0);
    var acc25 = vec4<f32>(0.0);
    var acc26 = vec4<f32>(0.0);
    var acc27 = vec4<f32>(0.0);
    var acc28 = vec4<f32>(0.0);
    var acc29 = vec4<f32>(0.0);
    var acc30 = vec4<f32>(0.0);
    var acc31 = vec4<f32>(0.0);
    let kq = p.kp / 4u;
    for (var q = 0u; q < kq; q = q + 1u) {
        let a0 = textureLoad(tex_a, vec2<u32>(q, a_row + 0u), 0);
        let a1 = textureLoad(tex_a, vec2<u32>(q, a_row + 8u), 0);
        let a2 = textureLoad(tex_a, vec2<u32>(q, a_row + 16u), 0);
        let a3 = textureLoad(tex_a, vec2<u32>(q, a_row + 24u), 0);
        let b0 = textureLoad(tex_b, vec2<u32>(q, b_row + 0u), 0);
        let b1 = textureLoad(tex_b, vec2<u32>(q, b_row + 8u), 0);
        let b2 = textureLoad(tex_b, vec2<u32>(q, b_row + 16u), 0);
        let b3 = textureLoad(tex_b, vec2<u32>(q, b_row + 24u), 0);
        let bk0 = vec4<f32>(b0.x, b1.x, b2.x, b3.x);
        let bk1 = vec4<f32>(b0.y, b1.y, b2.y, b3.y);
        let bk2 = vec4<f32>(b0.z, b1.z, b2.z, b3.z);
        let bk3 = vec4<f32>(b0.w, b1.w, b2.w, b3.w);
        acc0 = fma(vec4<f32>(subgroupBroadcast(a0.x, 0u)), bk0, acc0);
        acc0 = fma(vec4<f32>(subgroupBroadcast(a0.y, 0u)), bk1, acc0);
        acc0 = fma(vec4<f32>(subgroupBroadcast(a0.z, 0u)), bk2, acc0);
        acc0 = fma(vec4<f32>(subgroupBroadcast(a0.w, 0u)), bk3, acc0);
        acc1 = fma(vec4<f32>(subgroupBroadcast(a0.x, 1u)), bk0, acc1);
        acc1 = fma(vec4<f32>(subgroupBroadcast(a0.y, 1u)), bk1, acc1);
        acc1 = fma(vec4<f32>(subgroupBroadcast(a0.z, 1u)), bk2, acc1);
        acc1 = fma(vec4<f32>(subgroupBroadcast(a0.w, 1u)), bk3, acc1);
        acc2 = fma(vec4<f32>(subgroupBroadcast(a0.x, 2u)), bk0, acc2);
        acc2 = fma(vec4<f32>(subgroupBroadcast(a0.y, 2u)), bk1, acc2);
        acc2 = fma(vec4<f32>(subgroupBroadcast(a0.z, 2u)), bk2, acc2);
        acc2 = fma(vec4<f32>(subgroupBroadcast(a0.w, 2u)), bk3, acc2);
        acc3 = fma(vec4<f32>(subgroupBroadcast(a0.x, 3u)), bk0, acc3);
        acc3 = fma(vec4<f32>(subgroupBroadcast(a0.y, 3u)), bk1, acc3);
        acc3 = fma(vec4<f32>(subgroupBroadcast(a0.z, 3u)), bk2, acc3);
        acc3 = fma(vec4<f32>(subgroupBroadcast(a0.w, 3u)), bk3, acc3);
        acc4 = fma(vec4<f32>(subgroupBroadcast(a0.x, 4u)), bk0, acc4);
        acc4 = fma(vec4<f32>(subgroupBroadcast(a0.y, 4u)), bk1, acc4);
        acc4 = fma(vec4<f32>(subgroupBroadcast(a0.z, 4u)), bk2, acc4);
        acc4 = fma(vec4<f32>(subgroupBroadcast(a0.w, 4u)), bk3, acc4);
        acc5 = fma(vec4<f32>(subgroupBroadcast(a0.x, 5u)), bk0, acc5);
        acc5 = fma(vec4<f32>(subgroupBroadcast(a0.y, 5u)), bk1, acc5);
        acc5 = fma(vec4<f32>(subgroupBroadcast(a0.z, 5u)), bk2, acc5);
        acc5 = fma(vec4<f32>(subgroupBroadcast(a0.w, 5u)), bk3, acc5);
        acc6 = fma(vec4<f32>(subgroupBroadcast(a0.x, 6u)), bk0, acc6);
        acc6 = fma(vec4<f32>(subgroupBroadcast(a0.y, 6u)), bk1, acc6);
        acc6 = fma(vec4<f32>(subgroupBroadcast(a0.z, 6u)), bk2, acc6);
        acc6 = fma(vec4<f32>(subgroupBroadcast(a0.w, 6u)), bk3, acc6);
        acc7 = fma(vec4<f32>(subgroupBroadcast(a0.x, 7u)), bk0, acc7);
        acc7 = fma(vec4<f32>(subgroupBroadcast(a0.y, 7u)), bk1, acc7);
        acc7 = fma(vec4<f32>(subgroupBroadcast(a0.z, 7u)), bk2, acc7);
        acc7 = fma(vec4<f32>(subgroupBroadcast(a0.w, 7u)), bk3, acc7);
        acc8 = fma(vec4<f32>(subgroupBroadcast(a1.x, 0u)), bk0, acc8);
        acc8 = fma(vec4<f32>(subgroupBroadcast(a1.y, 0u)), bk1, acc8);
        acc8 = fma(vec4<f32>(subgroupBroadcast(a1.z, 0u)), bk2, acc8);
        acc8 = fma(vec4<f32>(subgroupBroadcast(a1.w, 0u)), bk3, acc8);
        acc9 = fma(vec4<f32>(subgroupBroadcast(a1.x, 1u)), bk0, acc9);
        acc9 = fma(vec4<f32>(subgroupBroadcast(a1.y, 1u)), bk1, acc9);
        acc9 = fma(vec4<f32>(subgroupBroadcast(a1.z, 1u)), bk2, acc9);
        acc9 = fma(vec4<f32>(subgroupBroadcast(a1.w, 1u)), bk3, acc9);
        acc10 = fma(vec4<f32>(subgroupBroadcast(a1.x, 2u)), bk0, acc10);
        acc10 = fma(vec4<f32>(subgroupBroadcast(a1.y, 2u)), bk1, acc10);
        acc10 = fma(vec4<f32>(subgroupBroadcast(a1.z, 2u)), bk2, acc10);
        acc10 = fma(vec4<f32>(subgroupBroadcast(a1.w, 2u)), bk3, acc10);
        acc11 = fma(vec4<f32>(subgroupBroadcast(a1.x, 3u)), bk0, acc11);
        acc11 = fma(vec4<f32>(subgroupBroadcast(a1.y, 3u)), bk1, acc11);
        acc11 = fma(vec4<f32>(subgroupBroadcast(a1.z, 3u)), bk2, acc11);
        acc11 = fma(vec4<f32>(subgroupBroadcast(a1.w, 3u)), bk3, acc11);
        acc12 = fma(vec4<f32>(subgroupBroadcast(a1.x, 4u)), bk0, acc12);
        acc12 = fma(vec4<f32>(subgroupBroadcast(a1.y, 4u)), bk1, acc12);
        acc12 = fma(vec4<f32>(subgroupBroadcast(a1.z, 4u)), bk2, acc12);
        acc12 = fma(vec4<f32>(subgroupBroadcast(a1.w, 4u)), bk3, acc12);
        acc13 = fma(vec4<f32>(subgroupBroadcast(a1.x, 5u)), bk0, acc13);
        acc13 = fma(vec4<f32>(subgroupBroadcast(a1.y, 5u)), bk1, acc13);
        acc13 = fma(vec4<f32>(subgroupBroadcast(a1.z, 5u)), bk2, acc13);
        acc13 = fma(vec4<f32>(subgroupBroadcast(a1.w, 5u)), bk3, acc13);
        acc14 = fma(vec4<f32>(subgroupBroadcast(a1.x, 6u)), bk0, acc14);
        acc14 = fma(vec4<f32>(subgroupBroadcast(a1.y, 6u)), bk1, acc14);
        acc14 = fma(vec4<f32>(subgroupBroadcast(a1.z, 6u)), bk2, acc14);
        acc14 = fma(vec4<f32>(subgroupBroadcast(a1.w, 6u)), bk3, acc14);
        acc15 = fma(vec4<f32>(subgroupBroadcast(a1.x, 7u)), bk0, acc15);
        acc15 = fma(vec4<f32>(subgroupBroadcast(a1.y, 7u)), bk1, acc15);
        acc15 = fma(vec4<f32>(subgroupBroadcast(a1.z, 7u)), bk2, acc15);
        acc15 = fma(vec4<f32>(subgroupBroadcast(a1.w, 7u)), bk3, acc15);
        acc16 = fma(vec4<f32>(subgroupBroadcast(a2.x, 0u)), bk0, acc16);
        acc16 = fma(vec4<f32>(subgroupBroadcast(a2.y, 0u)), bk1, acc16);
        acc16 = fma(vec4<f32>(subgroupBroadcast(a2.z, 0u)), bk2, acc16);
        acc16 = fma(vec4<f32>(subgroupBroadcast(a2.w, 0u)), bk3, acc16);
        acc17 = fma(vec4<f32>(subgroupBroadcast(a2.x, 1u)), bk0, acc17);
        acc17 = fma(vec4<f32>(subgroupBroadcast(a2.y, 1u)), bk1, acc17);
        acc17 = fma(vec4<f32>(subgroupBroadcast(a2.z, 1u)), bk2, acc17);
        acc17 = fma(vec4<f32>(subgroupBroadcast(a2.w, 1u)), bk3, acc17);
        acc18 = fma(vec4<f32>(subgroupBroadcast(a2.x, 2u)), bk0, acc18);
        acc18 = fma(vec4<f32>(subgroupBroadcast(a2.y, 2u)), bk1, acc18);
        acc18 = fma(vec4<f32>(subgroupBroadcast(a2.z, 2u)), bk2, acc18);
        acc18 = fma(vec4<f32>(subgroupBroadcast(a2.w, 2u)), bk3, acc18);
        acc19 = fma(vec4<f32>(subgroupBroadcast(a2.x, 3u)), bk0, acc19);
        acc19 = fma(vec4<f32>(subgroupBroadcast(a2.y, 3u)), bk1, acc19);
        acc19 = fma(vec4<f32>(subgroupBroadcast(a2.z, 3u)), bk2, acc19);
        acc19 = fma(vec4<f32>(subgroupBroadcast(a2.w, 3u)), bk3, acc19);
        acc20 = fma(vec4<f32>(subgroupBroadcast(a2.x, 4u)), bk0, acc20);
        acc20 = fma(vec4<f32>(subgroupBroadcast(a2.y, 4u)), bk1, acc20);
        acc20 = fma(vec4<f32>(subgroupBroadcast(a2.z, 4u)), bk2, acc20);
        acc20 = fma(vec4<f32>(subgroupBroadcast(a2.w, 4u)), bk3, acc20);
        acc21 = fma(vec4<f32>(subgroupBroadcast(a2.x, 5u)), bk0, acc21);
        acc21 = fma(vec4<f32>(subgroupBroadcast(a2.y, 5u)), bk1, acc21);
        acc21 = fma(vec4<f32>(subgroupBroadcast(a2.z, 5u)), bk2, acc21);
        acc21 = fma(vec4<f32>(subgroupBroadcast(a2.w, 5u)), bk3, acc21);
        acc22 = fma(vec4<f32>(subgroupBroadcast(a2.x, 6u)), bk0, acc22);
        acc22 = fma(vec4<f32>(subgroupBroadcast(a2.y, 6u)), bk1, acc22);
        acc22 = fma(vec4<f32>(subgroupBroadcast(a2.z, 6u)), bk2, acc22);
        acc22 = fma(vec4<f32>(subgroupBroadcast(a2.w, 6u)), bk3, acc22);
        acc23 = fma(vec4<f32>(subgroupBroadcast(a2.x, 7u)), bk0, acc23);
        acc23 = fma(vec4<f32>(subgroupBroadcast(a2.y, 7u)), bk1, acc23);
        acc23 = fma(vec4<f32>(subgroupBroadcast(a2.z, 7u)), bk2, acc23);
        acc23 = fma(vec4<f32>(subgroupBroadcast(a2.w, 7u)), bk3, acc23);
        acc24 = fma(vec4<f32>(subgroupBroadcast(a3.x, 0u)), bk0, acc24);
        acc24 = fma(vec4<f32>(subgroupBroadcast(a3.y, 0u)), bk1, acc24);
        acc24 = fma(vec4<f32>(subgroupBroadcast(a3.z, 0u)), bk2, acc24);
        acc24 = fma(vec4<f32>(subgroupBroadcast(a3.w, 0u)), bk3, acc24);
        acc25 = fma(vec4<f32>(subgroupBroadcast(a3.x, 1u)), bk0, acc25);
        acc25 = fma(vec4<f32>(subgroupBroadcast(a3.y, 1u)), bk1, acc25);
        acc25 = fma(vec4<f32>(subgroupBroadcast(a3.z, 1u)), bk2, acc25);
        acc25 = fma(vec4<f32>(subgroupBroadcast(a3.w, 1u)), bk3, acc25);
        acc26 = fma(vec4<f32>(subgroupBroadcast(a3.x, 2u)), bk0, acc26);
        acc26 = fma(vec4<f32>(subgroupBroadcast(a3.y, 2u)), bk1, acc26);
        acc26 = fma(vec4<f32>(subgroupBroadcast(a3.z, 2u)), bk2, acc26);
        acc26 = fma(vec4<f32>(subgroupBroadcast(a3.w, 2u)), bk3, acc26);
        acc27 = fma(vec4<f32>(subgroupBroadcast(a3.x, 3u)), bk0, acc27);
        acc27 = fma(vec4<f32>(subgroupBroadcast(a3.y, 3u)), bk1, acc27);
        acc27 = fma(vec4<f32>(subgroupBroadcast(a3.z, 3u)), bk2, acc27);
        acc27 = fma(vec4<f32>(subgroupBroadcast(a3.w, 3u)), bk3, acc27);
        acc28 = fma(vec4<f32>(subgroupBroadcast(a3.x, 4u)), bk0, acc28);
        acc28 = fma(vec4<f32>(subgroupBroadcast(a3.y, 4u)), bk1, acc28);
        acc28 = fma(vec4<f32>(subgroupBroadcast(a3.z, 4u)), bk2, acc28);
        acc28 = fma(vec4<f32>(subgroupBroadcast(a3.w, 4u)), bk3, acc28);
        acc29 = fma(vec4<f32>(subgroupBroadcast(a3.x, 5u)), bk0, acc29);
        acc29 = fma(vec4<f32>(subgroupBroadcast(a3.y, 5u)), bk1, acc29);
        acc29 = fma(vec4<f32>(subgroupBroadcast(a3.z, 5u)), bk2, acc29);
        acc29 = fma(vec4<f32>(subgroupBroadcast(a3.w, 5u)), bk3, acc29);
        acc30 = fma(vec4<f32>(subgroupBroadcast(a3.x, 6u)), bk0, acc30);
        acc30 = fma(vec4<f32>(subgroupBroadcast(a3.y, 6u)), bk1, acc30);
        acc30 = fma(vec4<f32>(subgroupBroadcast(a3.z, 6u)), bk2, acc30);
        acc30 = fma(vec4<f32>(subgroupBroadcast(a3.w, 6u)), bk3, acc30);
        acc31 = fma(vec4<f32>(subgroupBroadcast(a3.x, 7u)), bk0, acc31);
        acc31 = fma(vec4<f32>(subgroupBroadcast(a3.y, 7u)), bk1, acc31);
        acc31 = fma(vec4<f32>(subgroupBroadcast(a3.z, 7u)), bk2, acc31);
        acc31 = fma(vec4<f32>(subgroupBroadcast(a3.w, 7u)), bk3, acc31);
    }
    store(c_base, row0 + 0u, col0 + 0u + lane, acc0.x);
    store(c_base, row0 + 0u, col0 + 8u + lane, acc0.y);
    store(c_base, row0 + 0u, col0 + 16u + lane, acc0.z);
    store(c_base, row0 + 0u, col0 + 24u + lane, acc0.w);
    store(c_base, row0 + 1u, col0 + 0u + lane, acc1.x);
    store(c_base, row0 + 1u, col0 + 8u + lane, acc1.y);
    store(c_base, row0 + 1u, col0 + 16u + lane, acc1.z);
    store(c_base, row0 + 1u, col0 + 24u + lane, acc1.w);
    store(c_base, row0 + 2u, col0 + 0u + lane, acc2.x);
    store(c_base, row0 + 2u, col0 + 8u + lane, acc2.y);
    store(c_base, row0 + 2u, col0 + 16u + lane, acc2.z);
    store(c_base, row0 + 2u, col0 + 24u + lane, acc2.w);
    store(c_base, row0 + 3u, col0 + 0u + lane, acc3.x);
    store(c_base, row0 + 3u, col0 + 8u + lane, acc3.y);
    store(c_base, row0 + 3u, col0 + 16u + lane, acc3.z);
    store(c_base, row0 + 3u, col0 + 24u + lane, acc3.w);
    store(c_base, row0 + 4u, col0 + 0u + lane, acc4.x);
    store(c_base, row0 + 4u, col0 + 8u + lane, acc4.y);
    store(c_base, row0 + 4u, col0 + 16u + lane, acc4.z);
    store(c_base, row0 + 4u, col0 + 24u + lane, acc4.w);
    store(c_base, row0 + 5u, col0 + 0u + lane, acc5.x);
    store(c_base, row0 + 5u, col0 + 8u + lane, acc5.y);
    store(c_base, row0 + 5u, col0 + 16u + lane, acc5.z);
    store(c_base, row0 + 5u, col0 + 24u + lane, acc5.w);
    store(c_base, row0 + 6u, col0 + 0u + lane, acc6.x);
    store(c_base, row0 + 6u, col0 + 8u + lane, acc6.y);
    store(c_base, row0 + 6u, col0 + 16u + lane, acc6.z);
    store(c_base, row0 + 6u, col0 + 24u + lane, acc6.w);
    store(c_base, row0 + 7u, col0 + 0u + lane, acc7.x);
    store(c_base, row0 + 7u, col0 + 8u + lane, acc7.y);
    store(c_base, row0 + 7u, col0 + 16u + lane, acc7.z);
    store(c_base, row0 + 7u, col0 + 24u + lane, acc7.w);
    store(c_base, row0 + 8u, col0 + 0u + lane, acc8.x);
    store(c_base, row0 + 8u, col0 + 8u + lane, acc8.y);
    store(c_base, row0 + 8u, col0 + 16u + lane, acc8.z);
    store(c_base, row0 + 8u, col0 + 24u + lane, acc8.w);
    store(c_base, row0 + 9u, col0 + 0u + lane, acc9.x);
    store(c_base, row0 + 9u, col0 + 8u + lane, acc9.y);
    store(c_base, row0 + 9u, col0 + 16u + lane, acc9.z);
    store(c_base, row0 + 9u, col0 + 24u + lane, acc9.w);
    store(c_base, row0 + 10u, col0 + 0u + lane, acc10.x);
    store(c_base, row0 + 10u, col0 + 8u + lane, acc10.y);
    store(c_base, row0 + 10u, col0 + 16u + lane, acc10.z);
    store(c_base, row0 + 10u, col0 + 24u + lane, acc10.w);
    store(c_base, row0 + 11u, col0 + 0u + lane, acc11.x);
    store(c_base, row0 + 11u, col0 + 8u + lane, acc11.y);
    store(c_base, row0 + 11u, col0 + 16u + lane, acc11.z);
    store(c_base, row0 + 11u, col0 + 24u + lane, acc11.w);
    store(c_base, row0 + 12u, col0 + 0u + lane, acc12.x);
    store(c_base, row0 + 12u, col0 + 8u + lane, acc12.y);
    store(c_base, row0 + 12u, col0 + 16u + lane, acc12.z);
    store(c_base, row0 + 12u, col0 + 24u + lane, acc12.w);
    store(c_base, row0 + 13u, col0 + 0u + lane, acc13.x);
    store(c_base, row0 + 13u, col0 + 8u + lane, acc13.y);
    store(c_base, row0 + 13u, col0 + 16u + lane, acc13.z);
    store(c_base, row0 + 13u, col0 + 24u + lane, acc13.w);
    store(c_base, row0 + 14u, col0 + 0u + lane, acc14.x);
    store(c_base, row0 + 14u, col0 + 8u + lane, acc14.y);
    store(c_base, row0 + 14u, col0 + 16u + lane, acc14.z);
    store(c_base, row0 + 14u, col0 + 24u + lane, acc14.w);
    store(c_base, row0 + 15u, col0 + 0u + lane, acc15.x);
    store(c_base, row0 + 15u, col0 + 8u + lane, acc15.y);
    store(c_base, row0 + 15u, col0 + 16u + lane, acc15.z);
    store(c_base, row0 + 15u, col0 + 24u + lane, acc15.w);
    store(c_base, row0 + 16u, col0 + 0u + lane, acc16.x);
    store(c_base, row0 + 16u, col0 + 8u + lane, acc16.y);
    store(c_base, row0 + 16u, col0 + 16u + lane, acc16.z);
    store(c_base, row0 + 16u, col0 + 24u + lane, acc16.w);
    store(c_base, row0 + 17u, col0 + 0u + lane, acc17.x);
    store(c_base, row0 + 17u, col0 + 8u + lane, acc17.y);
    store(c_base, row0 + 17u, col0 + 16u + lane, acc17.z);
    store(c_base, row0 + 17u, col0 + 24u + lane, acc17.w);
    store(c_base, row0 + 18u, col0 + 0u + lane, acc18.x);
    store(c_base, row0 + 18u, col0 + 8u + lane, acc18.y);
    store(c_base, row0 + 18u, col0 + 16u + lane, acc18.z);
    store(c_base, row0 + 18u, col0 + 24u + lane, acc18.w);
    store(c_base, row0 + 19u, col0 + 0u + lane, acc19.x);
    store(c_base, row0 + 19u, col0 + 8u + lane, acc19.y);
    store(c_base, row0 + 19u, col0 + 16u + lane, acc19.z);
    store(c_base, row0 + 19u, col0 + 24u + lane, acc19.w);
    store(c_base, row0 + 20u, col0 + 0u + lane, acc20.x);
    store(c_base, row0 + 20u, col0 + 8u + lane, acc20.y);
    store(c_base, row0 + 20u, col0 + 16u + lane, acc20.z);
    store(c_base, row0 + 20u, col0 + 24u + lane, acc20.w);
    store(c_base, row0 + 21u, col0 + 0u + lane, acc21.x);
    store(c_base, row0 + 21u, col0 + 8u + lane, acc21.y);
    store(c_base, row0 + 21u, col0 + 16u + lane, acc21.z);
    store(c_base, row0 + 21u, col0 + 24u + lane, acc21.w);
    store(c_base, row0 + 22u, col0 + 0u + lane, acc22.x);
    store(c_base, row0 + 22u, col0 + 8u + lane, acc22.y);
    store(c_base, row0 + 22u, col0 + 16u + lane, acc22.z);
    store(c_base, row0 + 22u, col0 + 24u + lane, acc22.w);
    store(c_base, row0 + 23u, col0 + 0u + lane, acc23.x);
    store(c_base, row0 + 23u, col0 + 8u + lane, acc23.y);
    store(c_base, row0 + 23u, col0 + 16u + lane, acc23.z);
    store(c_base, row0 + 23u, col0 + 24u + lane, acc23.w);
    store(c_base, row0 + 24u, col0 + 0u + lane, acc24.x);
    store(c_base, row0 + 24u, col0 + 8u + lane, acc24.y);
    store(c_base, row0 + 24u, col0 + 16u + lane, acc24.z);
    store(c_base, row0 + 24u, col0 + 24u + lane, acc24.w);
    store(c_base, row0 + 25u, col0 + 0u + lane, acc25.x);
    store(c_base, row0 + 25u, col0 + 8u + lane, acc25.y);
    store(c_base, row0 + 25u, col0 + 16u + lane, acc25.z);
    store(c_base, row0 + 25u, col0 + 24u + lane, acc25.w);
    store(c_base, row0 + 26u, col0 + 0u + lane, acc26.x);
    store(c_base, row0 + 26u, col0 + 8u + lane, acc26.y);
    store(c_base, row0 + 26u, col0 + 16u + lane, acc26.z);
    store(c_base, row0 + 26u, col0 + 24u + lane, acc26.w);
    store(c_base, row0 + 27u, col0 + 0u + lane, acc27.x);
    store(c_base, row0 + 27u, col0 + 8u + lane, acc27.y);
    store(c_base, row0 + 27u, col0 + 16u + lane, acc27.z);
    store(c_base, row0 + 27u, col0 + 24u + lane, acc27.w);
    store(c_base, row0 + 28u, col0 + 0u + lane, acc28.x);
    store(c_base, row0 + 28u, col0 + 8u + lane, acc28.y);
    store(c_base, row0 + 28u, col0 + 16u + lane, acc28.z);
    store(c_base, row0 + 28u, col0 + 24u + lane, acc28.w);
    store(c_base, row0 + 29u, col0 + 0u + lane, acc29.x);
    store(c_base, row0 + 29u, col0 + 8u + lane, acc29.y);
    store(c_base, row0 + 29u, col0 + 16u + lane, acc29.z);
    store(c_base, row0 + 29u, col0 + 24u + lane, acc29.w);
    store(c_base, row0 + 30u, col0 + 0u + lane, acc30.x);
    store(c_base, row0 + 30u, col0 + 8u + lane, acc30.y);
    store(c_base, row0 + 30u, col0 + 16u + lane, acc30.z);
    store(c_base, row0 + 30u, col0 + 24u + lane, acc30.w);
    store(c_base, row0 + 31u, col0 + 0u + lane, acc31.x);
    store(c_base, row0 + 31u, col0 + 8u + lane, acc31.y);
    store(c_base, row0 + 31u, col0 + 16u + lane, acc31.z);
    store(c_base, row0 + 31u, col0 + 24u + lane, acc31.w);
}
