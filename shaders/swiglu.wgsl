// SwiGLU gate of DINOv2's SwiGLUFFN (ViT-g/14): x12 [rows, 2H] (the fused `mlp.w12` output)
// -> out [rows, H], out[r, j] = silu(x12[r, j]) * x12[r, H + j], silu(a) = a / (1 + exp(-a)).
// One invocation per output element; flat index over gid.x and gid.y (gpu::groups_2d).

struct Params {
    rows: u32,
    hidden: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x12: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

const WG: u32 = 256u;

@compute @workgroup_size(256)
fn swiglu(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= p.rows * p.hidden) { return; }
    let r = i / p.hidden;
    let j = i % p.hidden;
    let a = x12[r * 2u * p.hidden + j];
    let g = x12[r * 2u * p.hidden + p.hidden + j];
    out[i] = a / (1.0 + exp(-a)) * g;
}
