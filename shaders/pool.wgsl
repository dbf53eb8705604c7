// Pooling and similarity over token tensors (row-major, last axis fastest).
//
// gem:     [B, N, D] -> [B, D], (mean_n clamp(x, eps)^p)^(1/p)            (SCC-Loc eq. 1)
// l2_rows: [R, D] -> [R, D], x / max(|x|, 1e-12)                          (F.normalize)
// cosine:  v [Bv, D] (Bv = 1 broadcasts, else Bv = B), tokens [B, N, D] -> [B, N],
//          <v/max(|v|,1e-12), t/max(|t|,1e-12)>                            (SGVA heatmap, eq. 2)
// topk:    [R, C] -> values [R, K], indices [R, K]: the K largest per row, descending, ties
//          by lower index first; NaN is never selected; slots beyond the non-NaN count hold
//          -inf and index 0xffffffff. One workgroup per row, K selection rounds.

struct Params {
    rows: u32,  // B (gem, cosine) or R (l2_rows, topk)
    n: u32,     // tokens N (gem, cosine), columns C (topk)
    d: u32,     // channels D
    k: u32,     // topk: K
    p: f32,
    inv_p: f32,
    eps: f32,
    v_rows: u32, // cosine: rows of v (1 or B)
}

@group(0) @binding(0) var<uniform> prm: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;
// cosine reads a second input at binding 2 and writes at 3; topk writes values at 2 and
// indices at 3. No entry point uses two variables of one binding.
@group(0) @binding(2) var<storage, read> tokens: array<f32>;
@group(0) @binding(3) var<storage, read_write> out3: array<f32>;
@group(0) @binding(3) var<storage, read_write> out_idx: array<u32>;

const WG: u32 = 256u;
// F.normalize's default eps.
const NORM_EPS: f32 = 1e-12;

// flat(gid, nwg), the index of a 1-D dispatch split over x and y: prelude_index.wgsl.

// Integer GeM exponent fixed at pipeline creation (0: use pow with prm.p), so the
// multiplication chain below unrolls.
override GEM_INT_P: u32 = 0u;

// x^k by repeated multiplication (exact for the paper's p = 4), pow otherwise.
fn gem_pow(v: f32) -> f32 {
    if (GEM_INT_P == 0u) {
        return pow(v, prm.p);
    }
    var r = v;
    for (var j = 1u; j < GEM_INT_P; j = j + 1u) {
        r = r * v;
    }
    return r;
}

@compute @workgroup_size(256)
fn gem(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= prm.rows * prm.d) { return; }
    let b = i / prm.d;
    let c = i - b * prm.d;
    var base = b * prm.n * prm.d + c;
    var acc = 0.0;
    for (var t = 0u; t < prm.n; t = t + 1u) {
        acc = acc + gem_pow(max(x[base], prm.eps));
        base = base + prm.d;
    }
    out[i] = pow(acc / f32(prm.n), prm.inv_p);
}

var<workgroup> red: array<f32, 256>;

@compute @workgroup_size(256)
fn l2_rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let row = wid.x + wid.y * nwg.x;
    if (row >= prm.rows) { return; }
    let base = row * prm.d;
    var s = 0.0;
    for (var j = lid; j < prm.d; j = j + WG) {
        let v = x[base + j];
        s = s + v * v;
    }
    red[lid] = s;
    workgroupBarrier();
    for (var h = WG / 2u; h > 0u; h = h / 2u) {
        if (lid < h) {
            red[lid] = red[lid] + red[lid + h];
        }
        workgroupBarrier();
    }
    let inv = 1.0 / max(sqrt(red[0]), NORM_EPS);
    for (var j = lid; j < prm.d; j = j + WG) {
        out[base + j] = x[base + j] * inv;
    }
}

@compute @workgroup_size(256)
fn cosine(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= prm.rows * prm.n) { return; }
    let b = i / prm.n;
    let vb = select(b, 0u, prm.v_rows == 1u) * prm.d;
    let tb = i * prm.d;
    var dot = 0.0;
    var vv = 0.0;
    var tt = 0.0;
    for (var j = 0u; j < prm.d; j = j + 1u) {
        let a = x[vb + j];
        let t = tokens[tb + j];
        dot = dot + a * t;
        vv = vv + a * a;
        tt = tt + t * t;
    }
    out3[i] = dot / (max(sqrt(vv), NORM_EPS) * max(sqrt(tt), NORM_EPS));
}

var<workgroup> sel_v: array<f32, 256>;
var<workgroup> sel_i: array<u32, 256>;

const NONE: u32 = 0xffffffffu;

// (v1, i1) ranks before (v2, i2): larger value, then smaller index.
fn better(v1: f32, i1: u32, v2: f32, i2: u32) -> bool {
    return v1 > v2 || (v1 == v2 && i1 < i2);
}

@compute @workgroup_size(256)
fn topk(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let row = wid.x + wid.y * nwg.x;
    if (row >= prm.rows) { return; }
    let base = row * prm.n;
    let neg_inf = bitcast<f32>(0xff800000u);
    var pv = 0.0;
    var pi = 0u;
    for (var r = 0u; r < prm.k; r = r + 1u) {
        var bv = neg_inf;
        var bi = NONE;
        for (var j = lid; j < prm.n; j = j + WG) {
            let v = x[base + j];
            // After the previous pick in rank order (every non-NaN value in round 0).
            let eligible = v == v && (r == 0u || v < pv || (v == pv && j > pi));
            if (eligible && better(v, j, bv, bi)) {
                bv = v;
                bi = j;
            }
        }
        sel_v[lid] = bv;
        sel_i[lid] = bi;
        workgroupBarrier();
        for (var h = WG / 2u; h > 0u; h = h / 2u) {
            if (lid < h && better(sel_v[lid + h], sel_i[lid + h], sel_v[lid], sel_i[lid])) {
                sel_v[lid] = sel_v[lid + h];
                sel_i[lid] = sel_i[lid + h];
            }
            workgroupBarrier();
        }
        pv = sel_v[0];
        pi = sel_i[0];
        if (lid == 0u) {
            out[row * prm.k + r] = pv;
            out_idx[row * prm.k + r] = pi;
        }
        // Everyone has read the winner before the next round overwrites it.
        workgroupBarrier();
    }
}
