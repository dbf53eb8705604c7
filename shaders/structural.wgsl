// Structural (oriented-gradient channel) features: the CFOG/HOPC family used for multimodal
// image registration. Images and feature maps are channel-major [C, H, W] f32 arrays.
//
//   gradient_bins  gray image -> C orientation channels (Sobel, orientation folded to 0..180°,
//                  magnitude split linearly between the two nearest bin centres)
//   blur_x/blur_y  separable spatial smoothing of every channel (weights from the host)
//   orient_norm    [1,2,1]/4 smoothing across (circular) orientation, then per-pixel L2
//                  normalisation with an eps that mutes flat areas
//   blur_y_run     blur_y with RUN outputs per invocation (same values, fewer loads)
//   blur_x_const   blur_x with the weights as pipeline constants (same values, no weight loads)
//   orient_norm_regs  orient_norm with one load and one store per bin (same values)
//   pool           average pooling by an integer factor (coarser scales)
//   stack          neighbour stacking: C x (2r+1)^2 channels from a dilated neighbourhood
//                  (a HOG-like patch descriptor per position)
//   l2norm         per-position L2 normalisation over channels, optionally zero-mean first
//   warp           bilinear resample of a gray image under a homography (zero outside), with
//                  a validity mask as a second plane
//
// One invocation per output position: gid.x is the column; the row and the plane are the
// workgroup's y and z (workgroups of one row), so they are uniform in the workgroup and no
// invocation divides by the width (integer division is slow on SIMD CPU adapters).

struct Params {
    w: u32,       // input width (pixels)
    h: u32,       // input height
    c: u32,       // channels (orientation bins for gradient_bins / orient_norm)
    radius: u32,  // blur radius / stack radius
    step: u32,    // pool factor / stack dilation / output width for warp_affine
    flag: u32,    // orient_norm: 1 = smooth across orientation; l2norm: 1 = zero-mean; warp: output height
    eps: f32,     // normalisation floor
    pitch: u32,   // gradient_bins_pooled output / pool input: elements per row (0: the width)
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;
// Only blur_x / blur_y (weights, 2*radius+1) and warp (matrix and source size) use it.
@group(0) @binding(3) var<storage, read> aux: array<f32>;

const PI: f32 = 3.14159265358979;
// Loop bounds as pipeline constants, so the loops have known trip counts and are unrolled
// (lavapipe runs storage loads inside a loop lane by lane). blur_x / blur_y: the radius.
override BLUR_R: i32 = 1;
// pool: the factor; gradient_bins / orient_norm: the orientation bins (= the uniform's step, c).
override POOL_S: u32 = 1u;
override BINS: u32 = 1u;

fn px(x: i32, y: i32) -> f32 {
    // Replicate the border (Sobel at the edge sees a flat continuation, not a step to zero).
    let xc = clamp(x, 0, i32(p.w) - 1);
    let yc = clamp(y, 0, i32(p.h) - 1);
    return src[u32(yc) * p.w + u32(xc)];
}

// Sobel magnitude m, the lower bin k0, the upper bin k1 and the share `frac` of k1 at pixel
// (x, y): the magnitude is split m (1 - frac) to k0, m frac to k1.
struct Binned {
    m: f32,
    frac: f32,
    k0: u32,
    k1: u32,
}

fn binned(x: i32, yi: i32) -> Binned {
    // Sobel divided by 8: the derivative in intensity units per pixel.
    let gx = ((px(x + 1, yi - 1) + 2.0 * px(x + 1, yi) + px(x + 1, yi + 1))
            - (px(x - 1, yi - 1) + 2.0 * px(x - 1, yi) + px(x - 1, yi + 1))) * 0.125;
    let gy = ((px(x - 1, yi + 1) + 2.0 * px(x, yi + 1) + px(x + 1, yi + 1))
            - (px(x - 1, yi - 1) + 2.0 * px(x, yi - 1) + px(x + 1, yi - 1))) * 0.125;
    let m = sqrt(gx * gx + gy * gy);
    var theta = atan2(gy, gx);
    // Fold to [0, pi): a gradient and its opposite (contrast inversion) share a channel.
    if (theta < 0.0) { theta = theta + PI; }
    if (theta >= PI) { theta = theta - PI; }
    let nb = BINS;
    let t = theta * f32(nb) / PI - 0.5;
    let tf = floor(t);
    // tf is in [-1, nb - 1] (theta in [0, pi)): the circular neighbours without a division.
    let k0 = select(u32(max(tf, 0.0)), nb - 1u, tf < 0.0);
    let k1 = select(k0 + 1u, 0u, k0 + 1u == nb);
    return Binned(m, t - tf, k0, k1);
}

// Channel k of a binned pixel.
fn bin_value(g: Binned, k: u32) -> f32 {
    var v = 0.0;
    if (k == g.k0) { v = v + g.m * (1.0 - g.frac); }
    if (k == g.k1) { v = v + g.m * g.frac; }
    return v;
}

@compute @workgroup_size(64)
fn gradient_bins(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    if (gid.x >= p.w) { return; }
    let n = p.w * p.h;
    let i = wid.y * p.w + gid.x;
    let g = binned(i32(gid.x), i32(wid.y));
    for (var k = 0u; k < BINS; k = k + 1u) {
        dst[k * n + i] = bin_value(g, k);
    }
}

// gradient_bins then pool by POOL_S in one pass (the full-resolution channels are never
// stored): output cell (gid.x, row wid.y) of [BINS, h / POOL_S, w / POOL_S]; each bin sums its
// pixels in pool's order, so the result is pool's. At most MAX_POOLED_BINS bins.
const MAX_POOLED_BINS: u32 = 32u;

@compute @workgroup_size(64)
fn gradient_bins_pooled(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let s = POOL_S;
    let ow = p.w / s;
    let oh = p.h / s;
    let ox = gid.x;
    if (ox >= ow) { return; }
    let oy = wid.y;
    var acc: array<f32, MAX_POOLED_BINS>;
    for (var k = 0u; k < BINS; k = k + 1u) { acc[k] = 0.0; }
    for (var dy = 0u; dy < s; dy = dy + 1u) {
        for (var dx = 0u; dx < s; dx = dx + 1u) {
            let g = binned(i32(ox * s + dx), i32(oy * s + dy));
            for (var k = 0u; k < BINS; k = k + 1u) { acc[k] = acc[k] + bin_value(g, k); }
        }
    }
    // Rows of `pitch` elements when the caller pads them (the padding is never written).
    let op = select(p.pitch, ow, p.pitch == 0u);
    for (var k = 0u; k < BINS; k = k + 1u) {
        dst[(k * oh + oy) * op + ox] = acc[k] / f32(s * s);
    }
}

@compute @workgroup_size(64)
fn blur_x(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    if (gid.x >= p.w) { return; }
    let n = p.w * p.h;
    let row = wid.z * n + wid.y * p.w;
    let x = i32(gid.x);
    var acc = 0.0;
    for (var d = -BLUR_R; d <= BLUR_R; d = d + 1) {
        let r = BLUR_R;
        let xc = clamp(x + d, 0, i32(p.w) - 1);
        acc = acc + aux[u32(d + r)] * src[row + u32(xc)];
    }
    dst[row + gid.x] = acc;
}

@compute @workgroup_size(64)
fn blur_y(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    if (gid.x >= p.w) { return; }
    let n = p.w * p.h;
    let plane = wid.z * n;
    let y = i32(wid.y);
    let r = BLUR_R;
    var acc = 0.0;
    for (var d = -r; d <= r; d = d + 1) {
        let yc = clamp(y + d, 0, i32(p.h) - 1);
        acc = acc + aux[u32(d + r)] * src[plane + u32(yc) * p.w + gid.x];
    }
    dst[plane + wid.y * p.w + gid.x] = acc;
}

// blur_y computing RUN consecutive outputs of a column per invocation from one window of
// RUN + 2 BLUR_R loads: each output sums the same taps in the same order as blur_y (the same
// values), with (RUN + 2 BLUR_R) / RUN loads per output instead of 2 BLUR_R + 1; neighbouring
// invocations still read neighbouring columns. The window loop has a known trip count; output j
// takes tap e - j of window element e. (A run along x, whose invocations read columns RUN
// apart, measured slower than blur_x on lavapipe.)
const RUN: i32 = 8;

fn run_tap(acc: f32, e: i32, j: i32, v: f32) -> f32 {
    let d = e - j;
    if (d >= 0 && d <= 2 * BLUR_R) { return acc + aux[u32(d)] * v; }
    return acc;
}

// Invocation (column gid.x, rows RUN wid.y .. + RUN - 1) of plane wid.z.
@compute @workgroup_size(64)
fn blur_y_run(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    if (gid.x >= p.w) { return; }
    let n = p.w * p.h;
    let plane = wid.z * n;
    let y0 = i32(wid.y) * RUN;
    var a0 = 0.0; var a1 = 0.0; var a2 = 0.0; var a3 = 0.0;
    var a4 = 0.0; var a5 = 0.0; var a6 = 0.0; var a7 = 0.0;
    for (var e = 0; e < RUN + 2 * BLUR_R; e = e + 1) {
        let yc = clamp(y0 - BLUR_R + e, 0, i32(p.h) - 1);
        let v = src[plane + u32(yc) * p.w + gid.x];
        a0 = run_tap(a0, e, 0, v); a1 = run_tap(a1, e, 1, v); a2 = run_tap(a2, e, 2, v); a3 = run_tap(a3, e, 3, v);
        a4 = run_tap(a4, e, 4, v); a5 = run_tap(a5, e, 5, v); a6 = run_tap(a6, e, 6, v); a7 = run_tap(a7, e, 7, v);
    }
    let acc = array<f32, 8>(a0, a1, a2, a3, a4, a5, a6, a7);
    for (var j = 0; j < RUN; j = j + 1) {
        if (y0 + j < i32(p.h)) { dst[plane + u32(y0 + j) * p.w + gid.x] = acc[j]; }
    }
}

// blur_x with the weights as pipeline constants BW0..BW24 (`blur_weight`, shaders/prelude_blur.wgsl),
// so the unrolled tap loop multiplies by constants instead of loading a weight per tap: the same
// sums as blur_x.

// Rows of one plane per workgroup of blur_x_const, orient_norm_regs and gradient_bins_pooled
// (the row loop is uniform in the workgroup): on CPU adapters every workgroup has a fixed cost
// of the order of the work of one short row, so a grid of one row per workgroup spent about as
// long starting workgroups as computing (lavapipe, docs/benchmarks.md, session 12).
const ROWS: u32 = 4u;

@compute @workgroup_size(64)
fn blur_x_const(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    if (gid.x >= p.w) { return; }
    let n = p.w * p.h;
    let x = i32(gid.x);
    for (var r = 0u; r < ROWS; r = r + 1u) {
        let y = wid.y * ROWS + r;
        if (y >= p.h) { break; }
        let row = wid.z * n + y * p.w;
        var acc = 0.0;
        for (var d = -BLUR_R; d <= BLUR_R; d = d + 1) {
            let xc = clamp(x + d, 0, i32(p.w) - 1);
            acc = acc + blur_weight(d + BLUR_R) * src[row + u32(xc)];
        }
        dst[row + gid.x] = acc;
    }
}

// orient_norm loading each pixel's bins once (the smoothing reads the neighbours from
// registers) and storing each output once: BINS loads and BINS stores per pixel instead of up
// to 4 BINS and 2 BINS; the same arithmetic as orient_norm. At most MAX_POOLED_BINS bins.
@compute @workgroup_size(64)
fn orient_norm_regs(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    if (gid.x >= p.w) { return; }
    let n = p.w * p.h;
    let i = wid.y * p.w + gid.x;
    let nb = BINS;
    var b: array<f32, MAX_POOLED_BINS>;
    var v: array<f32, MAX_POOLED_BINS>;
    for (var k = 0u; k < nb; k = k + 1u) { b[k] = src[k * n + i]; }
    var ss = 0.0;
    for (var k = 0u; k < nb; k = k + 1u) {
        var x = b[k];
        if (p.flag == 1u) {
            let km = select(k - 1u, nb - 1u, k == 0u);
            let kp = select(k + 1u, 0u, k + 1u == nb);
            x = 0.25 * b[km] + 0.5 * x + 0.25 * b[kp];
        }
        v[k] = x;
        ss = ss + x * x;
    }
    let inv = 1.0 / sqrt(ss + p.eps * p.eps);
    for (var k = 0u; k < nb; k = k + 1u) {
        dst[k * n + i] = v[k] * inv;
    }
}

@compute @workgroup_size(64)
fn orient_norm(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    if (gid.x >= p.w) { return; }
    let n = p.w * p.h;
    let i = wid.y * p.w + gid.x;
    let nb = BINS;
    var ss = 0.0;
    for (var k = 0u; k < nb; k = k + 1u) {
        var v = src[k * n + i];
        if (p.flag == 1u) {
            // Circular neighbours k - 1 and k + 1 (mod nb) without a division.
            let km = select(k - 1u, nb - 1u, k == 0u);
            let kp = select(k + 1u, 0u, k + 1u == nb);
            v = 0.25 * src[km * n + i] + 0.5 * v + 0.25 * src[kp * n + i];
        }
        dst[k * n + i] = v;
        ss = ss + v * v;
    }
    let inv = 1.0 / sqrt(ss + p.eps * p.eps);
    for (var k = 0u; k < nb; k = k + 1u) {
        dst[k * n + i] = dst[k * n + i] * inv;
    }
}

// Output cell (gid.x, row wid.y) of plane wid.z.
@compute @workgroup_size(64)
fn pool(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let s = p.step;
    let ow = p.w / s;
    let ox = gid.x;
    if (ox >= ow) { return; }
    let oh = p.h / s;
    let oy = wid.y;
    let plane = wid.z;
    // Input rows of `pitch` elements when the caller pads them.
    let ip = select(p.pitch, p.w, p.pitch == 0u);
    var acc = 0.0;
    for (var dy = 0u; dy < POOL_S; dy = dy + 1u) {
        for (var dx = 0u; dx < POOL_S; dx = dx + 1u) {
            acc = acc + src[plane * ip * p.h + (oy * s + dy) * ip + ox * s + dx];
        }
    }
    dst[(plane * oh + oy) * ow + ox] = acc / f32(s * s);
}

// Output plane wid.z = c (2r+1)^2 + j.
@compute @workgroup_size(64)
fn stack(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    if (gid.x >= p.w) { return; }
    let n = p.w * p.h;
    let k = 2u * p.radius + 1u;
    let kk = k * k;
    let oc = wid.z;
    let c = oc / kk;
    let j = oc % kk;
    let x = i32(gid.x) + (i32(j % k) - i32(p.radius)) * i32(p.step);
    let y = i32(wid.y) + (i32(j / k) - i32(p.radius)) * i32(p.step);
    var v = 0.0;
    // Zero outside: a border descriptor only sees the part of its neighbourhood in the image.
    if (x >= 0 && y >= 0 && x < i32(p.w) && y < i32(p.h)) {
        v = src[c * n + u32(y) * p.w + u32(x)];
    }
    dst[oc * n + wid.y * p.w + gid.x] = v;
}

@compute @workgroup_size(64)
fn l2norm(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    if (gid.x >= p.w) { return; }
    let n = p.w * p.h;
    let i = wid.y * p.w + gid.x;
    var mean = 0.0;
    if (p.flag == 1u) {
        for (var c = 0u; c < p.c; c = c + 1u) { mean = mean + src[c * n + i]; }
        mean = mean / f32(p.c);
    }
    var ss = 0.0;
    for (var c = 0u; c < p.c; c = c + 1u) {
        let v = src[c * n + i] - mean;
        ss = ss + v * v;
    }
    let inv = 1.0 / sqrt(ss + p.eps * p.eps);
    for (var c = 0u; c < p.c; c = c + 1u) {
        dst[c * n + i] = (src[c * n + i] - mean) * inv;
    }
}

// Bilinear tap of the source image at continuous (x, y), pixel centres at +0.5; zero outside.
fn tap(x: f32, y: f32, sw: u32, sh: u32) -> vec2<f32> {
    let fx = x - 0.5;
    let fy = y - 0.5;
    let x0 = floor(fx);
    let y0 = floor(fy);
    let ax = fx - x0;
    let ay = fy - y0;
    var acc = 0.0;
    var wsum = 0.0;
    for (var j = 0; j < 2; j = j + 1) {
        for (var i = 0; i < 2; i = i + 1) {
            let xi = i32(x0) + i;
            let yi = i32(y0) + j;
            var wgt = select(1.0 - ax, ax, i == 1) * select(1.0 - ay, ay, j == 1);
            if (xi >= 0 && yi >= 0 && xi < i32(sw) && yi < i32(sh)) {
                acc = acc + wgt * src[u32(yi) * sw + u32(xi)];
                wsum = wsum + wgt;
            }
        }
    }
    return vec2<f32>(acc, wsum);
}

@compute @workgroup_size(64)
fn warp(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    // Output size: step x flag. aux = [h00 .. h22 (row-major 3x3), src_w, src_h]: the output
    // pixel centre (u, v) samples the source at the dehomogenised H (u, v, 1).
    let ow = p.step;
    let oh = p.flag;
    let on = ow * oh;
    if (gid.x >= ow) { return; }
    let i = wid.y * ow + gid.x;
    let u = f32(gid.x) + 0.5;
    let v = f32(wid.y) + 0.5;
    let hz = aux[6] * u + aux[7] * v + aux[8];
    let sw = u32(aux[9]);
    let sh = u32(aux[10]);
    var val = 0.0;
    var valid = 0.0;
    if (hz > 0.0) {
        let sx = (aux[0] * u + aux[1] * v + aux[2]) / hz;
        let sy = (aux[3] * u + aux[4] * v + aux[5]) / hz;
        // Inside when the sample point lies within the source's pixel area.
        if (sx >= 0.0 && sy >= 0.0 && sx <= f32(sw) && sy <= f32(sh)) {
            let t = tap(sx, sy, sw, sh);
            if (t.y > 0.0) {
                val = t.x / t.y;
                valid = 1.0;
            }
        }
    }
    dst[i] = val;
    dst[on + i] = valid;
}
