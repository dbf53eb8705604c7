// PyTorch grid_sample (mode bilinear, padding zeros, align_corners False) over NCHW f32 maps,
// and RoMa's local correlation fused with it (the (2r+1)² window of bilinear samples is never
// stored).
//
// A grid holds normalised (x, y) in [-1, 1] (outside = partly or wholly zero padding); pixel
// coordinates are x_pix = ((x + 1) W - 1) / 2, so -1 and 1 are the outer edges of the border
// pixels and pixel centres sit at +0.5 (docs/architecture.md §5). Grid layout is given by strides:
// [B, Ho, Wo, 2] (PyTorch's grid: comp 1, pix 2) or [B, 2, Ho, Wo] (RoMa's flow: comp Ho*Wo,
// pix 1).
//
// Bindings: src (sampled map), grid, out, then for local_corr the query features and the window
// offsets; each entry's bindings are 0..n in order.

struct Params {
    batch: u32,
    c: u32,             // channels
    h: u32,             // sampled map height
    w: u32,             // sampled map width
    out_h: u32,         // grid height (= output height)
    out_w: u32,         // grid width
    grid_cstride: u32,  // elements between the x and y components of a grid point
    grid_pstride: u32,  // elements between grid points
    grid_bstride: u32,  // elements between batches of the grid
    taps: u32,          // local_corr: window side 2r+1
    sqrt_c: f32,        // local_corr: sqrt(C), the divisor of the query features
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;       // [B, C, h, w]
@group(0) @binding(2) var<storage, read> grid: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<storage, read> query: array<f32>;     // [B, C, out_h, out_w]
@group(0) @binding(5) var<storage, read> offsets: array<f32>;   // [taps x-offsets, taps y-offsets]

const WG: u32 = 64u;

// flat(gid, nwg), the index of a 1-D dispatch split over x and y: prelude_index.wgsl.

// The four bilinear taps of a normalised point: element offsets inside one plane and weights
// (weight 0 and offset 0 for taps in the zero padding).
struct Taps {
    idx: vec4<u32>,
    wt: vec4<f32>,
}

fn taps(gx: f32, gy: f32) -> Taps {
    let ix = ((gx + 1.0) * f32(p.w) - 1.0) * 0.5;
    let iy = ((gy + 1.0) * f32(p.h) - 1.0) * 0.5;
    let fx = floor(ix);
    let fy = floor(iy);
    // Weights as PyTorch forms them: distances to the opposite corner.
    let wx1 = ix - fx;
    let wx0 = (fx + 1.0) - ix;
    let wy1 = iy - fy;
    let wy0 = (fy + 1.0) - iy;
    let x0 = i32(fx);
    let y0 = i32(fy);
    let in_x0 = x0 >= 0 && x0 < i32(p.w);
    let in_x1 = x0 + 1 >= 0 && x0 + 1 < i32(p.w);
    let in_y0 = y0 >= 0 && y0 < i32(p.h);
    let in_y1 = y0 + 1 >= 0 && y0 + 1 < i32(p.h);
    let cx0 = u32(clamp(x0, 0, i32(p.w) - 1));
    let cx1 = u32(clamp(x0 + 1, 0, i32(p.w) - 1));
    let cy0 = u32(clamp(y0, 0, i32(p.h) - 1));
    let cy1 = u32(clamp(y0 + 1, 0, i32(p.h) - 1));
    var t: Taps;
    t.idx = vec4<u32>(cy0 * p.w + cx0, cy0 * p.w + cx1, cy1 * p.w + cx0, cy1 * p.w + cx1);
    t.wt = vec4<f32>(
        select(0.0, wx0 * wy0, in_x0 && in_y0),
        select(0.0, wx1 * wy0, in_x1 && in_y0),
        select(0.0, wx0 * wy1, in_x0 && in_y1),
        select(0.0, wx1 * wy1, in_x1 && in_y1),
    );
    // A NaN coordinate samples zero (its corners fail every bounds test in PyTorch).
    if (!(ix == ix) || !(iy == iy)) {
        t.wt = vec4<f32>(0.0);
    }
    return t;
}

fn sample(base: u32, t: Taps) -> f32 {
    return src[base + t.idx.x] * t.wt.x + src[base + t.idx.y] * t.wt.y + src[base + t.idx.z] * t.wt.z + src[base + t.idx.w] * t.wt.w;
}

// out[b, c, i, j] = bilinear(src[b, c], grid[b, i, j]); one invocation per output element.
@compute @workgroup_size(64)
fn grid_sample(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let ohw = p.out_h * p.out_w;
    if (i >= p.batch * p.c * ohw) { return; }
    let pix = i % ohw;
    let plane = i / ohw;      // b * C + c
    let b = plane / p.c;
    let g = b * p.grid_bstride + pix * p.grid_pstride;
    let t = taps(grid[g], grid[g + p.grid_cstride]);
    out[i] = sample(plane * p.h * p.w, t);
}

// RoMa local correlation: out[b, k, i, j] = Σ_c query[b, c, i, j] / sqrt(C) ·
// bilinear(src[b, c], grid[b, i, j] + (offsets_x[k % taps], offsets_y[k / taps])).
// One invocation per (b, i, j, k) with k fastest, so a workgroup shares its query pixels.
@compute @workgroup_size(64)
fn local_corr(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let kk = p.taps * p.taps;
    let ohw = p.out_h * p.out_w;
    if (i >= p.batch * ohw * kk) { return; }
    let k = i % kk;
    let rest = i / kk;
    let pix = rest % ohw;
    let b = rest / ohw;
    let g = b * p.grid_bstride + pix * p.grid_pstride;
    let gx = grid[g] + offsets[k % p.taps];
    let gy = grid[g + p.grid_cstride] + offsets[p.taps + k / p.taps];
    let t = taps(gx, gy);
    let hw = p.h * p.w;
    var acc = 0.0;
    for (var c = 0u; c < p.c; c++) {
        let q = query[(b * p.c + c) * ohw + pix] / p.sqrt_c;
        acc += q * sample((b * p.c + c) * hw, t);
    }
    out[(b * kk + k) * ohw + pix] = acc;
}
