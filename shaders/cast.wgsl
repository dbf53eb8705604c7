// Dtype conversion: packed f16 (two per u32 word, element 2i in the low half, gpu::DType::F16)
// widened to f32. Used where a kernel wants an f32 operand of an f16 weight for a moment (the
// RoMa 1x1 convs as matmuls, whose weight is the `a` operand), so the weight itself stays f16.
// One invocation per output element; the flat index spans gid.x and gid.y (gpu::groups_2d).

struct Params {
    n: u32,       // elements
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

const WG: u32 = 256u;

@compute @workgroup_size(256)
fn f16_to_f32(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= p.n) { return; }
    let pair = unpack2x16float(src[i >> 1u]);
    out[i] = select(pair.x, pair.y, (i & 1u) == 1u);
}
