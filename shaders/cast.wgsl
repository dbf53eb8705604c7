// Dtype conversion between f32 and packed f16 (two per u32 word, element 2i in the low half,
// gpu::DType::F16), over row ranges of the planes of NCHW maps.
// f16_to_f32: widens, exact. Used where a kernel wants an f32 operand of an f16 weight for a
//   moment (the RoMa 1x1 convs as matmuls), and for a row band of an f16 feature map (RoMa's
//   projected pyramids in f16 mode, read band by band by the refiners).
// f32_to_f16: narrows (WGSL pack2x16float: one of the two nearest f16 values; values past the
//   f16 range are indeterminate), whole words: every plane's range is an even number of
//   elements at an even offset, so no word is shared by two invocations.
// Both: output item i (an element for f16_to_f32, a word for f32_to_f16) is item j = i % plane
// of plane i / plane; its source element is plane·src_plane + src_off + j (f16_to_f32) or
// plane·src_plane + src_off + 2j and the next (f32_to_f16); it is written at
// plane·dst_plane + dst_off + j (elements or words, as the output counts). A whole tensor is
// one plane of n items. One invocation per output item; the flat index spans gid.x and gid.y
// (gpu::groups_2d).

struct Params {
    n: u32,          // output items in all
    plane: u32,      // output items per plane
    src_plane: u32,  // source elements per plane
    src_off: u32,    // first source element of every plane
    dst_plane: u32,  // output items per plane of the output tensor
    dst_off: u32,    // first output item of every plane
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;

const WG: u32 = 256u;

@group(0) @binding(1) var<storage, read> src_h: array<u32>;
@group(0) @binding(2) var<storage, read_write> out_f: array<f32>;

@compute @workgroup_size(256)
fn f16_to_f32(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= p.n) { return; }
    let q = i / p.plane;
    let j = i % p.plane;
    let e = q * p.src_plane + p.src_off + j;
    let pair = unpack2x16float(src_h[e >> 1u]);
    out_f[q * p.dst_plane + p.dst_off + j] = select(pair.x, pair.y, (e & 1u) == 1u);
}

@group(0) @binding(1) var<storage, read> src_f: array<f32>;
@group(0) @binding(2) var<storage, read_write> out_h: array<u32>;

@compute @workgroup_size(256)
fn f32_to_f16(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= p.n) { return; }
    let q = i / p.plane;
    let j = i % p.plane;
    let e = q * p.src_plane + p.src_off + 2u * j;
    out_h[q * p.dst_plane + p.dst_off + j] = pack2x16float(vec2<f32>(src_f[e], src_f[e + 1u]));
}
