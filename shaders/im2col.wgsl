// im2col for a stride-p, kernel-p convolution (ViT patch embedding, no padding):
// x [B, C, H, W] -> out [B, gh*gw, C*p*p], gh = H / p, gw = W / p (floor, as Conv2d), patches
// row-major over the grid, columns ordered (c, ky, kx) like a PyTorch Conv2d weight
// [out, C, kh, kw] flattened, so the convolution is out @ W^T + bias.
// One invocation per output element; the flat index spans gid.x and gid.y (gpu::groups_2d).

struct Params {
    b: u32,
    c: u32,
    h: u32,
    w: u32,
    psize: u32,
    gh: u32,
    gw: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

const WG: u32 = 256u;

@compute @workgroup_size(256)
fn im2col(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    let pp = p.psize * p.psize;
    let cols = p.c * pp;
    let npatch = p.gh * p.gw;
    if (i >= p.b * npatch * cols) { return; }
    let col = i % cols;
    let row = i / cols;
    let pidx = row % npatch;
    let b = row / npatch;
    let c = col / pp;
    let ky = (col % pp) / p.psize;
    let kx = col % p.psize;
    let y = (pidx / p.gw) * p.psize + ky;
    let xx = (pidx % p.gw) * p.psize + kx;
    out[i] = x[((b * p.c + c) * p.h + y) * p.w + xx];
}
