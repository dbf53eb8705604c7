// Layout changes between NCHW feature maps [B, C, H*W] and token matrices [B, H*W, Ctot]
// (row-major, one token per row), reading or writing the channel slice [c0, c0 + C) of the
// token matrix so that a channel concat costs nothing (RoMa's decoder: cat(GP posterior,
// features) -> tokens). One invocation per element of the NCHW side; the flat index spans
// gid.x and gid.y (see gpu::groups_2d).

struct Params {
    b: u32,
    c: u32,
    hw: u32,
    ctot: u32,
    c0: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const WG: u32 = 256u;

// flat(gid, nwg), the index of a 1-D dispatch split over x and y: prelude_index.wgsl.

// src NCHW [B, C, HW] -> dst tokens [B, HW, Ctot] at columns c0.. (other columns untouched).
@compute @workgroup_size(256)
fn nchw_to_tokens(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= p.b * p.c * p.hw) { return; }
    let s = i % p.hw;
    let bc = i / p.hw;
    let ch = bc % p.c;
    let bi = bc / p.c;
    dst[(bi * p.hw + s) * p.ctot + p.c0 + ch] = src[i];
}

// src tokens [B, HW, Ctot], columns c0..c0+C -> dst NCHW [B, C, HW].
@compute @workgroup_size(256)
fn tokens_to_nchw(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= p.b * p.c * p.hw) { return; }
    let s = i % p.hw;
    let bc = i / p.hw;
    let ch = bc % p.c;
    let bi = bc / p.c;
    dst[i] = src[(bi * p.hw + s) * p.ctot + p.c0 + ch];
}
