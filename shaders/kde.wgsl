// Gaussian kernel density of a point set at its own points (romatch/utils/kde.py `kde` with
// down = None): density[i] = sum_j exp(-|x_i - x_j|^2 / (2 std^2)), the j = i term included.
// Points are rows of x [n, d], d <= 4, zero-padded to vec4 (padding adds 0 to every distance).
// One invocation per point i; the other points j stream through workgroup memory in tiles of
// WG. One dispatch sums j over [j_begin, j_end): lavapipe (Mesa 22.3) silently leaves the loops
// of an invocation after 65535 iterations in total, so gpu::kde splits j into passes that add
// to the output. The flat index of i spans gid.x and gid.y (see gpu::groups_2d). f32
// throughout (the reference casts to f16 first).

struct Params {
    n: u32,
    d: u32,
    // 1 / (2 std^2)
    inv_two_var: f32,
    j_begin: u32,
    j_end: u32,
    // 1: first pass (write), 0: add to the previous passes' sum
    first: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> density: array<f32>;

const WG: u32 = 128u;

var<workgroup> tile: array<vec4<f32>, WG>;

// Row j of x zero-padded to 4, or 0 for j >= end.
fn point(j: u32, end: u32) -> vec4<f32> {
    var v = vec4<f32>(0.0);
    if (j < end) {
        for (var k = 0u; k < p.d; k = k + 1u) {
            v[k] = x[j * p.d + k];
        }
    }
    return v;
}

@compute @workgroup_size(128)
fn kde_gauss(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = (wid.x + wid.y * nwg.x) * WG + lid;
    let xi = point(i, p.n);
    var acc = 0.0;
    // Every invocation of the workgroup runs every tile (uniform control flow for the barriers);
    // rows past n only help load tiles and write nothing.
    for (var t0 = p.j_begin; t0 < p.j_end; t0 = t0 + WG) {
        tile[lid] = point(t0 + lid, p.j_end);
        workgroupBarrier();
        let cnt = min(WG, p.j_end - t0);
        for (var jj = 0u; jj < cnt; jj = jj + 1u) {
            let diff = xi - tile[jj];
            acc = acc + exp(-dot(diff, diff) * p.inv_two_var);
        }
        workgroupBarrier();
    }
    if (i < p.n) {
        if (p.first == 1u) {
            density[i] = acc;
        } else {
            density[i] = density[i] + acc;
        }
    }
}
