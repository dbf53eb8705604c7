// Batched matrix product out = a·B (+ bias) (then exact GELU), B = b or bᵀ (b stored [N, K], the
// PyTorch Linear layout), b f32 or f16 packed two per u32.
//
// Two entry points, chosen by the host from the adapter (docs/architecture.md §3):
// - matmul_tiled: classic workgroup-shared-memory tiling for GPUs.
// - matmul_cpu: for CPU adapters without 8-lane subgroups (on lavapipe the faster
//   matmul_sg.wgsl is used instead). Every invocation is one SIMD lane; each lane owns a row of
//   A, all lanes read the same B elements, no shared memory, and edges are handled by clamping
//   indices rather than by branches. (lavapipe 22.3 turns every storage load inside a loop into a
//   loop over lanes, uniform address or not, which is why this kernel is slow there.)
//
// Every index is relative to the bound ranges: the host binds sub-ranges of large tensors (so no
// binding exceeds max_storage_buffer_binding_size) and passes element offsets here.

struct Params {
    m: u32,          // rows of a (and out) per batch in this dispatch
    k: u32,          // inner dimension
    n: u32,          // columns of out
    batch: u32,      // batches in this dispatch (workgroup z)
    a_off: u32,      // element offset of a's first element in the bound range
    b_off: u32,      // element offset (f32 or f16 elements) of b's first element
    c_off: u32,      // element offset of out's first element
    bias_off: u32,   // element offset of bias[0]
    a_bstride: u32,  // elements between batches of a
    b_bstride: u32,  // elements between batches of b (0 when b is shared)
    c_bstride: u32,  // elements between batches of out
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
// f32 bit patterns, or two f16 per word (element 2i in the low half), see gpu::DType::F16.
@group(0) @binding(2) var<storage, read> b: array<u32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

// Specialisation at pipeline creation, so the untaken paths cost nothing in the inner loop.
override TRANS_B: bool = false;
override B_F16: bool = false;
override HAS_BIAS: bool = false;
override GELU: bool = false;

// Element (kk, j) of B = b or bᵀ, `base` = the batch's first element of b.
fn load_b(base: u32, kk: u32, j: u32) -> f32 {
    var idx: u32;
    if (TRANS_B) {
        idx = base + j * p.k + kk;
    } else {
        idx = base + kk * p.n + j;
    }
    if (B_F16) {
        let w = unpack2x16float(b[idx >> 1u]);
        return select(w.x, w.y, (idx & 1u) == 1u);
    }
    return bitcast<f32>(b[idx]);
}

// erf_approx(x), erf by Abramowitz & Stegun 7.1.26 (|error| <= 1.5e-7): prelude_erf.wgsl.

// Bias and GELU epilogue for output column `j`.
fn epilogue(v: f32, j: u32) -> f32 {
    var r = v;
    if (HAS_BIAS) {
        r = r + bias[p.bias_off + j];
    }
    if (GELU) {
        r = 0.5 * r * (1.0 + erf_approx(r * 0.70710678118654752));
    }
    return r;
}

// ---------------------------------------------------------------------------------------------
// GPU variant: 64×64 output tile per workgroup of 16×16 invocations, 4×4 outputs each
// (rows lid.y + 16 i, columns lid.x + 16 j, so neighbouring invocations touch neighbouring
// columns), K in steps of 16 through workgroup memory.

const T_M: u32 = 64u;
const T_N: u32 = 64u;
const T_K: u32 = 16u;

var<workgroup> tile_a: array<f32, 1024>; // [T_K][T_M]
var<workgroup> tile_b: array<f32, 1024>; // [T_K][T_N]

@compute @workgroup_size(16, 16, 1)
fn matmul_tiled(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
                @builtin(local_invocation_index) li: u32) {
    let row0 = wg.y * T_M;
    let col0 = wg.x * T_N;
    let a_base = p.a_off + wg.z * p.a_bstride;
    let b_base = p.b_off + wg.z * p.b_bstride;
    var acc: array<f32, 16>;
    for (var k0 = 0u; k0 < p.k; k0 = k0 + T_K) {
        for (var t = 0u; t < 4u; t = t + 1u) {
            // A tile: consecutive invocations read consecutive k of one row.
            let e = li + t * 256u;
            let i = e / T_K;
            let kk = e % T_K;
            let r = row0 + i;
            let kg = k0 + kk;
            var v = 0.0;
            if (r < p.m && kg < p.k) {
                v = a[a_base + r * p.k + kg];
            }
            tile_a[kk * T_M + i] = v;
            // B tile: read along b's contiguous axis.
            var j: u32;
            var kb: u32;
            if (TRANS_B) {
                j = e / T_K;
                kb = e % T_K;
            } else {
                kb = e / T_N;
                j = e % T_N;
            }
            let c = col0 + j;
            let kgb = k0 + kb;
            var w = 0.0;
            if (c < p.n && kgb < p.k) {
                w = load_b(b_base, kgb, c);
            }
            tile_b[kb * T_N + j] = w;
        }
        workgroupBarrier();
        for (var kk = 0u; kk < T_K; kk = kk + 1u) {
            var av: array<f32, 4>;
            var bv: array<f32, 4>;
            for (var i = 0u; i < 4u; i = i + 1u) {
                av[i] = tile_a[kk * T_M + lid.y + 16u * i];
                bv[i] = tile_b[kk * T_N + lid.x + 16u * i];
            }
            for (var i = 0u; i < 4u; i = i + 1u) {
                for (var j = 0u; j < 4u; j = j + 1u) {
                    acc[i * 4u + j] = fma(av[i], bv[j], acc[i * 4u + j]);
                }
            }
        }
        workgroupBarrier();
    }
    let c_base = p.c_off + wg.z * p.c_bstride;
    for (var i = 0u; i < 4u; i = i + 1u) {
        let r = row0 + lid.y + 16u * i;
        for (var j = 0u; j < 4u; j = j + 1u) {
            let c = col0 + lid.x + 16u * j;
            if (r < p.m && c < p.n) {
                out[c_base + r * p.n + c] = epilogue(acc[i * 4u + j], c);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// CPU variant: a workgroup is one subgroup of 8 lanes; lane l owns row wg.y * 8 + l and the
// workgroup owns CPU_N consecutive columns. Per k, each lane loads its own a value (the only
// lane-varying load) and all lanes load the same CPU_N values of B (uniform loads).

const CPU_LANES: u32 = 8u;
const CPU_N: u32 = 16u;

@compute @workgroup_size(8, 1, 1)
fn matmul_cpu(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let row = wg.y * CPU_LANES + lid.x;
    let row_c = min(row, p.m - 1u);
    let col0 = wg.x * CPU_N;
    let a_row = p.a_off + wg.z * p.a_bstride + row_c * p.k;
    let b_base = p.b_off + wg.z * p.b_bstride;
    var acc: array<f32, CPU_N>;
    for (var kk = 0u; kk < p.k; kk = kk + 1u) {
        let av = a[a_row + kk];
        for (var j = 0u; j < CPU_N; j = j + 1u) {
            acc[j] = fma(av, load_b(b_base, kk, min(col0 + j, p.n - 1u)), acc[j]);
        }
    }
    let c_row = p.c_off + wg.z * p.c_bstride + row * p.n;
    for (var j = 0u; j < CPU_N; j = j + 1u) {
        let c = col0 + j;
        if (row < p.m && c < p.n) {
            out[c_row + c] = epilogue(acc[j], c);
        }
    }
}
