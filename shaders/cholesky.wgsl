// Cholesky factorisation A = L·Lᵀ of a dense SPD n×n f32 matrix (row-major) and the triangular
// solves of A·X = B, for the Gaussian-process matcher of RoMa (K_yy + σ_noise·I, n = h·w
// coarse cells). Right-looking blocked algorithm over block columns of NB: factor the diagonal
// block in one workgroup (potrf_diag), solve the panel below it (trsm_panel), update the
// trailing lower triangle (syrk_update); then tril zeroes the strict upper triangle. The solve
// is blocked the same way: for each block row, subtract the solved rows' contribution
// (fwd_update / bwd_update), then substitute inside the diagonal block (fwd_block / bwd_block).
//
// Bindings: a (the matrix, factorised in place), then aux: potrf_diag writes the 1-based column
// of the first non-positive pivot to aux[0] (0 = SPD); the solve kernels use aux as the
// right-hand side B [n, m], overwritten by X.

struct Params {
    n: u32,   // matrix side
    m: u32,   // right-hand-side columns (solves)
    j0: u32,  // first row/column of the current block
    nb: u32,  // rows/columns of the current block (<= NB)
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> a: array<f32>;
@group(0) @binding(2) var<storage, read_write> aux: array<f32>;

const NB: u32 = 32u;
const WG: u32 = 64u;

var<workgroup> tile: array<array<f32, 32>, 32>;

// flat(gid, nwg), the index of a 1-D dispatch split over x and y: prelude_index.wgsl.

// Unblocked right-looking Cholesky of the nb×nb diagonal block at (j0, j0), in workgroup
// memory; invocation i owns row i of the block.
@compute @workgroup_size(32)
fn potrf_diag(@builtin(local_invocation_index) i: u32) {
    let n = p.n;
    let j0 = p.j0;
    let nb = p.nb;
    for (var k = 0u; k < nb; k++) {
        if (i < nb) {
            tile[i][k] = a[(j0 + i) * n + j0 + k];
        }
    }
    workgroupBarrier();
    for (var c = 0u; c < nb; c++) {
        if (i == c) {
            let d = tile[c][c];
            if (!(d > 0.0) && aux[0] == 0.0) {
                aux[0] = f32(j0 + c + 1u);
            }
            tile[c][c] = sqrt(d);
        }
        workgroupBarrier();
        if (i > c && i < nb) {
            tile[i][c] = tile[i][c] / tile[c][c];
        }
        workgroupBarrier();
        if (i > c && i < nb) {
            let lic = tile[i][c];
            for (var k = c + 1u; k <= i; k++) {
                tile[i][k] -= lic * tile[k][c];
            }
        }
        workgroupBarrier();
    }
    if (i < nb) {
        for (var k = 0u; k <= i; k++) {
            a[(j0 + i) * n + j0 + k] = tile[i][k];
        }
    }
}

// Panel below the diagonal block: row r of L[j0+nb.., j0..j0+nb] solves x·L11ᵀ = A[r, block]
// (forward substitution). One invocation per row; L11 reads are uniform across invocations.
@compute @workgroup_size(64)
fn trsm_panel(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = p.j0 + p.nb + flat(gid, nwg);
    if (r >= p.n) { return; }
    let n = p.n;
    let j0 = p.j0;
    var x: array<f32, 32>;
    for (var c = 0u; c < p.nb; c++) {
        var s = a[r * n + j0 + c];
        for (var k = 0u; k < c; k++) {
            s -= x[k] * a[(j0 + c) * n + j0 + k];
        }
        x[c] = s / a[(j0 + c) * n + j0 + c];
    }
    for (var c = 0u; c < p.nb; c++) {
        a[r * n + j0 + c] = x[c];
    }
}

// Trailing update A[r, q] -= Σ_c L[r, j0+c]·L[q, j0+c] for j0+nb <= q <= r < n.
@compute @workgroup_size(64)
fn syrk_update(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j1 = p.j0 + p.nb;
    let side = p.n - j1;
    let i = flat(gid, nwg);
    if (i >= side * side) { return; }
    let r = j1 + i / side;
    let q = j1 + i % side;
    if (q > r) { return; }
    let n = p.n;
    var s = 0.0;
    for (var c = 0u; c < p.nb; c++) {
        s += a[r * n + p.j0 + c] * a[q * n + p.j0 + c];
    }
    a[r * n + q] -= s;
}

// Zeroes the strict upper triangle, so the factor reads as L.
@compute @workgroup_size(64)
fn tril(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= p.n * p.n) { return; }
    if (i % p.n > i / p.n) {
        a[i] = 0.0;
    }
}

// Forward solve L·Y = B, block row at j0: B[j0+i, col] -= Σ_{k < j0} L[j0+i, k]·Y[k, col].
@compute @workgroup_size(64)
fn fwd_update(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= p.nb * p.m) { return; }
    let row = p.j0 + i / p.m;
    let col = i % p.m;
    var s = 0.0;
    for (var k = 0u; k < p.j0; k++) {
        s += a[row * p.n + k] * aux[k * p.m + col];
    }
    aux[row * p.m + col] -= s;
}

// Forward substitution inside the diagonal block; one invocation per right-hand-side column.
@compute @workgroup_size(64)
fn fwd_block(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let col = flat(gid, nwg);
    if (col >= p.m) { return; }
    let n = p.n;
    let j0 = p.j0;
    var y: array<f32, 32>;
    for (var i = 0u; i < p.nb; i++) {
        var s = aux[(j0 + i) * p.m + col];
        for (var k = 0u; k < i; k++) {
            s -= a[(j0 + i) * n + j0 + k] * y[k];
        }
        y[i] = s / a[(j0 + i) * n + j0 + i];
        aux[(j0 + i) * p.m + col] = y[i];
    }
}

// Backward solve Lᵀ·X = Y, block row at j0: Y[j0+i, col] -= Σ_{k >= j0+nb} L[k, j0+i]·X[k, col].
@compute @workgroup_size(64)
fn bwd_update(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= p.nb * p.m) { return; }
    let row = p.j0 + i / p.m;
    let col = i % p.m;
    var s = 0.0;
    for (var k = p.j0 + p.nb; k < p.n; k++) {
        s += a[k * p.n + row] * aux[k * p.m + col];
    }
    aux[row * p.m + col] -= s;
}

// Backward substitution inside the diagonal block (Lᵀ is upper triangular).
@compute @workgroup_size(64)
fn bwd_block(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let col = flat(gid, nwg);
    if (col >= p.m) { return; }
    let n = p.n;
    let j0 = p.j0;
    var x: array<f32, 32>;
    for (var t = 0u; t < p.nb; t++) {
        let i = p.nb - 1u - t;
        var s = aux[(j0 + i) * p.m + col];
        for (var k = i + 1u; k < p.nb; k++) {
            s -= a[(j0 + k) * n + j0 + i] * x[k];
        }
        x[i] = s / a[(j0 + i) * n + j0 + i];
        aux[(j0 + i) * p.m + col] = x[i];
    }
}
