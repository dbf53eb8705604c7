// structural.wgsl's CFOG smoothing and normalisation, four adjacent columns per invocation:
// channel planes [C, H, pitch] whose rows have `pitch` elements, a multiple of 4 (the columns
// from w to pitch - 1 are padding: computed from border values, never read as data), bound as
// vec4 arrays. lavapipe runs storage loads and stores lane by lane; a vec4 access moves four
// values per lane, so these passes make a quarter of the accesses (or fewer) of the scalar ones.
//
//   blur_x4       blur_x_const over columns 4g .. 4g + 3, from the three vec4s around them
//                 (BLUR_R <= 4), border replicated
//   blur_y4       blur_y_run over the same four columns at once
//   orient_norm4  orient_norm_regs for four pixels at once
//
// Each output sums the same taps in the same order as the scalar kernel, and the normalisation
// is the same arithmetic per component, so the values are the scalar kernels' (the CPU
// reference's, src/cpu/structural.rs).

struct Params {
    w: u32,       // columns holding data
    h: u32,       // rows
    c: u32,       // channels (orientation bins for orient_norm4)
    radius: u32,  // blur radius
    step: u32,    // unused
    flag: u32,    // orient_norm4: 1 = smooth across orientation
    eps: f32,     // normalisation floor
    pitch: u32,   // elements per row (a multiple of 4, >= w)
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> dst: array<vec4<f32>>;

// The blur radius (<= 4: the window is the vec4 on either side) and the bins, as pipeline
// constants: the tap and bin loops unroll.
override BLUR_R: i32 = 1;
override BINS: u32 = 1u;

// Rows per workgroup of blur_x4 and orient_norm4 (structural.wgsl's ROWS) and outputs per
// invocation of blur_y4 (its RUN).
const ROWS: u32 = 4u;
const RUN: i32 = 8;
// Most bins orient_norm4 holds in registers (structural.wgsl's MAX_POOLED_BINS).
const MAX_BINS: u32 = 32u;

// Tap of window element `e` (column x0 - 4 + e) on output j (column x0 + j): d = e - 4 - j + R.
fn x_tap(acc: f32, e: i32, j: i32, v: f32) -> f32 {
    let d = e - 4 - j + BLUR_R;
    if (d >= 0 && d <= 2 * BLUR_R) { return acc + blur_weight(d) * v; }
    return acc;
}

// Window element `e` on all four outputs.
fn x_taps(a: vec4<f32>, e: i32, v: f32) -> vec4<f32> {
    return vec4<f32>(x_tap(a.x, e, 0, v), x_tap(a.y, e, 1, v), x_tap(a.z, e, 2, v), x_tap(a.w, e, 3, v));
}

// The value at column `col` with the border replicated: `first` left of column 0, `last` right
// of column w - 1 (the padding columns included).
fn border(v: f32, col: i32, w: i32, first: f32, last: f32) -> f32 {
    return select(select(v, last, col > w - 1), first, col < 0);
}

// Invocation (vec4 g of the row, rows ROWS wid.y .. + ROWS - 1) of plane wid.z.
@compute @workgroup_size(64)
fn blur_x4(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let g = i32(gid.x);
    let x0 = 4 * g;
    let w = i32(p.w);
    if (x0 >= w) { return; }
    let q = p.pitch / 4u;
    let last_v = (w - 1) / 4;
    for (var r = 0u; r < ROWS; r = r + 1u) {
        let y = wid.y * ROWS + r;
        if (y >= p.h) { break; }
        let rb = (wid.z * p.h + y) * q;
        // The border values (the same for every invocation of the row).
        let first = src[rb].x;
        let last = src[rb + u32(last_v)][(p.w - 1u) % 4u];
        // The vec4s left of, at and right of the four outputs (clamped into the row), their
        // components by name with literal window indices, so every tap folds to a constant.
        let zl = src[rb + u32(max(g - 1, 0))];
        let zm = src[rb + u32(g)];
        let zr = src[rb + u32(min(g + 1, last_v))];
        var a = vec4<f32>(0.0);
        a = x_taps(a, 0, border(zl.x, x0 - 4, w, first, last));
        a = x_taps(a, 1, border(zl.y, x0 - 3, w, first, last));
        a = x_taps(a, 2, border(zl.z, x0 - 2, w, first, last));
        a = x_taps(a, 3, border(zl.w, x0 - 1, w, first, last));
        a = x_taps(a, 4, border(zm.x, x0, w, first, last));
        a = x_taps(a, 5, border(zm.y, x0 + 1, w, first, last));
        a = x_taps(a, 6, border(zm.z, x0 + 2, w, first, last));
        a = x_taps(a, 7, border(zm.w, x0 + 3, w, first, last));
        a = x_taps(a, 8, border(zr.x, x0 + 4, w, first, last));
        a = x_taps(a, 9, border(zr.y, x0 + 5, w, first, last));
        a = x_taps(a, 10, border(zr.z, x0 + 6, w, first, last));
        a = x_taps(a, 11, border(zr.w, x0 + 7, w, first, last));
        dst[rb + u32(g)] = a;
    }
}

fn y_tap(acc: vec4<f32>, e: i32, j: i32, v: vec4<f32>) -> vec4<f32> {
    let d = e - j;
    if (d >= 0 && d <= 2 * BLUR_R) { return acc + blur_weight(d) * v; }
    return acc;
}

// Invocation (vec4 g, rows RUN wid.y .. + RUN - 1) of plane wid.z.
@compute @workgroup_size(64)
fn blur_y4(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let g = gid.x;
    if (4u * g >= p.w) { return; }
    let q = p.pitch / 4u;
    let plane = wid.z * p.h;
    let y0 = i32(wid.y) * RUN;
    var a0 = vec4<f32>(0.0); var a1 = vec4<f32>(0.0); var a2 = vec4<f32>(0.0); var a3 = vec4<f32>(0.0);
    var a4 = vec4<f32>(0.0); var a5 = vec4<f32>(0.0); var a6 = vec4<f32>(0.0); var a7 = vec4<f32>(0.0);
    for (var e = 0; e < RUN + 2 * BLUR_R; e = e + 1) {
        let yc = clamp(y0 - BLUR_R + e, 0, i32(p.h) - 1);
        let v = src[(plane + u32(yc)) * q + g];
        a0 = y_tap(a0, e, 0, v); a1 = y_tap(a1, e, 1, v); a2 = y_tap(a2, e, 2, v); a3 = y_tap(a3, e, 3, v);
        a4 = y_tap(a4, e, 4, v); a5 = y_tap(a5, e, 5, v); a6 = y_tap(a6, e, 6, v); a7 = y_tap(a7, e, 7, v);
    }
    let h = i32(p.h);
    let o = (plane + u32(y0)) * q + g;
    dst[o] = a0;
    if (y0 + 1 < h) { dst[o + q] = a1; }
    if (y0 + 2 < h) { dst[o + 2u * q] = a2; }
    if (y0 + 3 < h) { dst[o + 3u * q] = a3; }
    if (y0 + 4 < h) { dst[o + 4u * q] = a4; }
    if (y0 + 5 < h) { dst[o + 5u * q] = a5; }
    if (y0 + 6 < h) { dst[o + 6u * q] = a6; }
    if (y0 + 7 < h) { dst[o + 7u * q] = a7; }
}

// Invocation (vec4 g, rows ROWS wid.y .. + ROWS - 1): every bin of those four pixels.
@compute @workgroup_size(64)
fn orient_norm4(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let g = gid.x;
    if (4u * g >= p.w) { return; }
    let q = p.pitch / 4u;
    let plane = p.h * q;
    let nb = BINS;
    for (var r = 0u; r < ROWS; r = r + 1u) {
        let y = wid.y * ROWS + r;
        if (y >= p.h) { break; }
        let i = y * q + g;
        var b: array<vec4<f32>, MAX_BINS>;
        var v: array<vec4<f32>, MAX_BINS>;
        for (var k = 0u; k < nb; k = k + 1u) { b[k] = src[k * plane + i]; }
        var ss = vec4<f32>(0.0);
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
            dst[k * plane + i] = v[k] * inv;
        }
    }
}
