// Elementwise ops over flat f32 arrays: add, mul, scale (y = alpha*x + beta), exact GELU.
// One invocation per element; the flat index spans gid.x and gid.y (see gpu::groups_2d).

struct Params {
    n: u32,
    alpha: f32,
    beta: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

const WG: u32 = 256u;

// flat(gid, nwg), the index of a 1-D dispatch split over x and y: prelude_index.wgsl.
// erf_approx(x), erf by Abramowitz & Stegun 7.1.26 (|error| <= 1.5e-7): prelude_erf.wgsl.

fn gelu(x: f32) -> f32 {
    return 0.5 * x * (1.0 + erf_approx(x * 0.70710678118654752));
}

@compute @workgroup_size(256)
fn scale(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= p.n) { return; }
    out[i] = p.alpha * a[i] + p.beta;
}

@compute @workgroup_size(256)
fn gelu_erf(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= p.n) { return; }
    out[i] = gelu(a[i]);
}
