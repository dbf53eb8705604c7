// Image resampling over planar f32 tensors [P, H, W] (P = B*C planes, last axis fastest).
//
// bicubic:    PyTorch F.interpolate(mode="bicubic", align_corners=False, antialias=False):
//             src = ratio*(dst+0.5) - 0.5, taps floor(src)-1 .. floor(src)+2 clamped to the
//             border, cubic convolution with a = -0.75.
// bilinear:   PyTorch F.interpolate(mode="bilinear", align_corners=False, antialias=False):
//             src = max(ratio*(dst+0.5) - 0.5, 0), right/bottom neighbour clamped.
// aa_h, aa_v: PIL Image.resize(BICUBIC) one axis at a time: a = -0.5 kernel stretched by the
//             downscale factor (support 2*max(1, in/out)), taps [xmin, xmax) around
//             centre = (dst+0.5)*in/out, weights normalised to sum 1.
// normalize:  per-plane y = (clamp(x, lo, hi) - mean[c]) * inv_std[c], c = plane % channels.
// One invocation per output element; the flat index spans gid.x and gid.y (gpu::groups_2d).

struct Params {
    planes: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    _pad0: u32,
    // Source-pixels per destination-pixel, height and width (PyTorch's `scale`: 1/scale_factor
    // when a scale factor was given, in/out otherwise).
    ratio_h: f32,
    ratio_w: f32,
}

struct NormParams {
    n: u32,
    plane_size: u32,
    channels: u32,
    _pad0: u32,
    lo: f32,
    hi: f32,
    _pad1: u32,
    _pad2: u32,
    mean: vec4<f32>,
    inv_std: vec4<f32>,
}

const WG: u32 = 256u;

// flat(gid, nwg), the index of a 1-D dispatch split over x and y: prelude_index.wgsl.

// ---------------------------------------------------------------- bicubic / bilinear
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

// PyTorch's cubic_convolution1/2 with A = -0.75: weights of the four taps at t in [0, 1).
fn cubic_weights(t: f32) -> vec4<f32> {
    let a = -0.75;
    let x0 = t + 1.0;
    let x1 = t;
    let x2 = 1.0 - t;
    let x3 = 2.0 - t;
    let w0 = ((a * x0 - 5.0 * a) * x0 + 8.0 * a) * x0 - 4.0 * a;
    let w1 = ((a + 2.0) * x1 - (a + 3.0)) * x1 * x1 + 1.0;
    let w2 = ((a + 2.0) * x2 - (a + 3.0)) * x2 * x2 + 1.0;
    let w3 = ((a * x3 - 5.0 * a) * x3 + 8.0 * a) * x3 - 4.0 * a;
    return vec4<f32>(w0, w1, w2, w3);
}

fn clampi(i: i32, n: u32) -> u32 {
    return u32(clamp(i, 0, i32(n) - 1));
}

@compute @workgroup_size(256)
fn bicubic(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let per_plane = p.out_h * p.out_w;
    if (i >= p.planes * per_plane) { return; }
    let plane = i / per_plane;
    let rem = i - plane * per_plane;
    let oy = rem / p.out_w;
    let ox = rem - oy * p.out_w;

    // area_pixel_compute_source_index(cubic=true): no clamp to 0; then guard_index_and_lambda.
    let ry = p.ratio_h * (f32(oy) + 0.5) - 0.5;
    let rx = p.ratio_w * (f32(ox) + 0.5) - 0.5;
    let iy = min(i32(floor(ry)), i32(p.in_h) - 1);
    let ix = min(i32(floor(rx)), i32(p.in_w) - 1);
    let ty = clamp(ry - f32(iy), 0.0, 1.0);
    let tx = clamp(rx - f32(ix), 0.0, 1.0);
    let wy = cubic_weights(ty);
    let wx = cubic_weights(tx);

    let base = plane * p.in_h * p.in_w;
    let c0 = clampi(ix - 1, p.in_w);
    let c1 = clampi(ix, p.in_w);
    let c2 = clampi(ix + 1, p.in_w);
    let c3 = clampi(ix + 2, p.in_w);
    var acc = 0.0;
    for (var k = 0; k < 4; k = k + 1) {
        let row = base + clampi(iy - 1 + k, p.in_h) * p.in_w;
        let r = src[row + c0] * wx.x + src[row + c1] * wx.y + src[row + c2] * wx.z + src[row + c3] * wx.w;
        acc = acc + wy[k] * r;
    }
    dst[i] = acc;
}

@compute @workgroup_size(256)
fn bilinear(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let per_plane = p.out_h * p.out_w;
    if (i >= p.planes * per_plane) { return; }
    let plane = i / per_plane;
    let rem = i - plane * per_plane;
    let oy = rem / p.out_w;
    let ox = rem - oy * p.out_w;

    let ry = max(p.ratio_h * (f32(oy) + 0.5) - 0.5, 0.0);
    let rx = max(p.ratio_w * (f32(ox) + 0.5) - 0.5, 0.0);
    let y0 = min(u32(ry), p.in_h - 1u);
    let x0 = min(u32(rx), p.in_w - 1u);
    let y1 = min(y0 + 1u, p.in_h - 1u);
    let x1 = min(x0 + 1u, p.in_w - 1u);
    let ly = ry - f32(y0);
    let lx = rx - f32(x0);

    let base = plane * p.in_h * p.in_w;
    let r0 = base + y0 * p.in_w;
    let r1 = base + y1 * p.in_w;
    let top = (1.0 - lx) * src[r0 + x0] + lx * src[r0 + x1];
    let bot = (1.0 - lx) * src[r1 + x0] + lx * src[r1 + x1];
    dst[i] = (1.0 - ly) * top + ly * bot;
}

// ---------------------------------------------------------------- PIL antialiased bicubic
// PIL's bicubic filter, a = -0.5, support 2.
fn pil_cubic(x_in: f32) -> f32 {
    let a = -0.5;
    let x = abs(x_in);
    if (x < 1.0) {
        return ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0;
    }
    if (x < 2.0) {
        return (((x - 5.0) * x + 8.0) * x - 4.0) * a;
    }
    return 0.0;
}

// Weighted sum along one axis of length `n_in` at output index `o` of `n_out`, reading
// src[base + k*stride] for tap k.
fn pil_axis(base: u32, stride: u32, o: u32, n_in: u32, n_out: u32) -> f32 {
    let scale = f32(n_in) / f32(n_out);
    let filterscale = max(scale, 1.0);
    let support = 2.0 * filterscale;
    let ss = 1.0 / filterscale;
    let center = (f32(o) + 0.5) * scale;
    // PIL rounds the window ends by truncating x + 0.5 (truncation and floor agree after the
    // clamp to 0).
    let xmin = u32(max(center - support + 0.5, 0.0));
    let xmax = min(u32(max(center + support + 0.5, 0.0)), n_in);
    var acc = 0.0;
    var ww = 0.0;
    for (var x = xmin; x < xmax; x = x + 1u) {
        let w = pil_cubic((f32(x) - center + 0.5) * ss);
        acc = acc + w * src[base + x * stride];
        ww = ww + w;
    }
    if (ww != 0.0) {
        acc = acc / ww;
    }
    return acc;
}

// Horizontal pass: [P, in_h, in_w] -> [P, in_h, out_w].
@compute @workgroup_size(256)
fn aa_h(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let rows = p.planes * p.in_h;
    if (i >= rows * p.out_w) { return; }
    let row = i / p.out_w;
    let ox = i - row * p.out_w;
    dst[i] = pil_axis(row * p.in_w, 1u, ox, p.in_w, p.out_w);
}

// Vertical pass: [P, in_h, out_w] -> [P, out_h, out_w] (p.in_w holds the row width, out_w).
@compute @workgroup_size(256)
fn aa_v(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let per_plane = p.out_h * p.out_w;
    if (i >= p.planes * per_plane) { return; }
    let plane = i / per_plane;
    let rem = i - plane * per_plane;
    let oy = rem / p.out_w;
    let ox = rem - oy * p.out_w;
    dst[i] = pil_axis(plane * p.in_h * p.out_w + ox, p.out_w, oy, p.in_h, p.out_h);
}

// ---------------------------------------------------------------- channel normalisation
// A second uniform at binding 0: allowed because no entry point uses both.
@group(0) @binding(0) var<uniform> np: NormParams;

@compute @workgroup_size(256)
fn normalize(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= np.n) { return; }
    let c = (i / np.plane_size) % np.channels;
    dst[i] = (clamp(src[i], np.lo, np.hi) - np.mean[c]) * np.inv_std[c];
}
