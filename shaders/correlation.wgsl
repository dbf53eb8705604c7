// Dense correlation between feature maps (the all-pairs product S = A^T B is a matmul:
// gpu::correlation::corr_all).
//
//   best_along  for every row (or column) of S: argmax, max, the best value outside a
//               (2e+1)^2 grid neighbourhood of the argmax, and the softmax mass
//               sum_j exp((S - max) / tau)
//   corr_local  local correlation: for point n with positions p1 in map 1 and p2 in map 2
//               (feature-map pixel coordinates, centres at +0.5), out[n, (dy+r)(2r+1) + dx+r]
//               = sum_c F1(p1)_c F2(p2 + (dx, dy))_c, bilinear taps, zero outside.
//   corr_patch  template matching (through rgba32f textures, see below): the zero-normalised
//               cross-correlation (ZNCC) over a (2P+1)^2 template of taps spaced `patch_step` cells and all channels, between
//               F1 around p1 (bilinear, through the template frame: template_gather) and F2
//               around floor(p2) + (dx, dy) (cell centres), for every offset of the (2r+1)^2
//               window; taps outside map 2 are left out of both. corr_patch_rows.wgsl has the
//               same kernel unrolled for the matcher's template shapes.
//   template_ncc masked template matching over a window of placements: out[j, i] = ZNCC
//               over channels and the template taps whose mask is set, between the template
//               T [C, th, tw] (`a`) and the map [C, H, W] (`b`) with T's top-left cell at
//               (win_x0 + i, win_y0 + j); mask [th, tw] at binding 4.

struct Params {
    c: u32,       // channels
    na: u32,      // best_along: number of lines;  corr_local / corr_patch: points
    nb: u32,      // best_along: line length
    w1: u32,      // corr_local: map 1 width
    h1: u32,      // corr_local: map 1 height
    w2: u32,      // corr_local: map 2 width;     best_along: grid width of the line's image
    h2: u32,      // corr_local: map 2 height
    r: u32,       // corr_local: window radius;   best_along: exclusion radius e
    line_stride: u32, // best_along: offset between consecutive lines
    elem_stride: u32, // best_along: offset between consecutive elements of a line
    tau: f32,     // best_along: softmax temperature
    tpl_radius: u32, // corr_patch: template radius P (taps)
    tpl_step: u32, // corr_patch: spacing of template taps (cells)
    win_x0: u32,  // template_ncc: first evaluated placement (x, y) and the window size;
                  // template_gather / corr_patch: first point of this chunk
    win_y0: u32,
    win_w: u32,
    win_h: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

// The second pass of best_along over one line, element by element in order: the best value
// outside the (2e+1)^2 grid neighbourhood (bx, by) of the argmax, and the softmax mass. The
// grid position (jx, jy) of the element is stepped instead of divided per element (integer
// division runs lane by lane on SIMD CPU adapters).
struct Tail {
    second: f32,
    mass: f32,
    bx: i32,
    by: i32,
    jx: i32,
    jy: i32,
}

fn tail_start(arg: u32) -> Tail {
    let gw = max(p.w2, 1u);
    return Tail(-3.4e38, 0.0, i32(arg % gw), i32(arg / gw), 0, 0);
}

fn tail_step(t: Tail, v: f32, best: f32) -> Tail {
    let e = i32(p.r);
    var o = t;
    o.mass = t.mass + exp((v - best) / p.tau);
    if ((abs(t.jx - t.bx) > e || abs(t.jy - t.by) > e) && v > t.second) { o.second = v; }
    o.jx = t.jx + 1;
    if (o.jx == i32(max(p.w2, 1u))) { o.jx = 0; o.jy = t.jy + 1; }
    return o;
}

// Line `line` of the output: (argmax, max, second, mass).
fn write_best(line: u32, arg: u32, best: f32, second: f32, mass: f32) {
    out[line * 4u] = f32(arg);
    out[line * 4u + 1u] = best;
    out[line * 4u + 2u] = second;
    out[line * 4u + 3u] = mass;
}

// `a` is S (also bound as `b`, unused); out is [lines, 4].
@compute @workgroup_size(64)
fn best_along(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let line = gid.x + gid.y * nwg.x * 64u;
    if (line >= p.na) { return; }
    _ = b[0]; // keep binding 2 in the layout (the wrapper binds S there too)
    let base = line * p.line_stride;
    var best = -3.4e38;
    var arg = 0u;
    for (var j = 0u; j < p.nb; j = j + 1u) {
        let v = a[base + j * p.elem_stride];
        if (v > best) { best = v; arg = j; }
    }
    var t = tail_start(arg);
    for (var j = 0u; j < p.nb; j = j + 1u) {
        t = tail_step(t, a[base + j * p.elem_stride], best);
    }
    write_best(line, arg, best, t.second, t.mass);
}

// best_along on a matrix whose rows are whole vec4s (cols % 4 == 0), read four elements per
// load (storage loads are the cost on SIMD CPU adapters); same per-line order, so the same
// results as best_along. best_rows4: one invocation per row; best_cols4: one per 4 columns.
@group(0) @binding(9) var<storage, read> s4: array<vec4<f32>>;

@compute @workgroup_size(64)
fn best_rows4(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let line = gid.x + gid.y * nwg.x * 64u;
    if (line >= p.na) { return; }
    let q4 = p.nb / 4u;
    let base = line * q4;
    var best = -3.4e38;
    var arg = 0u;
    for (var q = 0u; q < q4; q = q + 1u) {
        let v4 = s4[base + q];
        for (var c = 0u; c < 4u; c = c + 1u) {
            if (v4[c] > best) { best = v4[c]; arg = 4u * q + c; }
        }
    }
    var t = tail_start(arg);
    for (var q = 0u; q < q4; q = q + 1u) {
        let v4 = s4[base + q];
        for (var c = 0u; c < 4u; c = c + 1u) {
            t = tail_step(t, v4[c], best);
        }
    }
    write_best(line, arg, best, t.second, t.mass);
}

// Columns 4g .. 4g+3 of S [nb rows, na columns] (na % 4 == 0), one per component.
@compute @workgroup_size(64)
fn best_cols4(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let g = gid.x + gid.y * nwg.x * 64u;
    let q4 = p.na / 4u;
    if (g >= q4) { return; }
    var best = vec4<f32>(-3.4e38);
    var arg = vec4<u32>(0u);
    for (var j = 0u; j < p.nb; j = j + 1u) {
        let v = s4[j * q4 + g];
        let gt = v > best;
        best = select(best, v, gt);
        arg = select(arg, vec4<u32>(j), gt);
    }
    let gw = max(p.w2, 1u);
    let bx = vec4<i32>(arg % vec4<u32>(gw));
    let by = vec4<i32>(arg / vec4<u32>(gw));
    let e = vec4<i32>(i32(p.r));
    var second = vec4<f32>(-3.4e38);
    var mass = vec4<f32>(0.0);
    var jx = 0;
    var jy = 0;
    for (var j = 0u; j < p.nb; j = j + 1u) {
        let v = s4[j * q4 + g];
        mass = mass + exp((v - best) / p.tau);
        let outside = (abs(vec4<i32>(jx) - bx) > e) | (abs(vec4<i32>(jy) - by) > e);
        second = select(second, v, outside & (v > second));
        jx = jx + 1;
        if (jx == i32(gw)) { jx = 0; jy = jy + 1; }
    }
    for (var c = 0u; c < 4u; c = c + 1u) {
        write_best(4u * g + c, arg[c], best[c], second[c], mass[c]);
    }
}

// Bilinear tap of channel c of a [C, h, w] map stored in `a` (map 1) or `b` (map 2).
fn tap1(c: u32, x: f32, y: f32) -> f32 {
    let fx = x - 0.5;
    let fy = y - 0.5;
    let x0 = i32(floor(fx));
    let y0 = i32(floor(fy));
    let ax = fx - floor(fx);
    let ay = fy - floor(fy);
    var acc = 0.0;
    for (var j = 0; j < 2; j = j + 1) {
        for (var i = 0; i < 2; i = i + 1) {
            let xi = x0 + i;
            let yi = y0 + j;
            if (xi >= 0 && yi >= 0 && xi < i32(p.w1) && yi < i32(p.h1)) {
                let wgt = select(1.0 - ax, ax, i == 1) * select(1.0 - ay, ay, j == 1);
                acc = acc + wgt * a[(c * p.h1 + u32(yi)) * p.w1 + u32(xi)];
            }
        }
    }
    return acc;
}

fn tap2(c: u32, x: f32, y: f32) -> f32 {
    let fx = x - 0.5;
    let fy = y - 0.5;
    let x0 = i32(floor(fx));
    let y0 = i32(floor(fy));
    let ax = fx - floor(fx);
    let ay = fy - floor(fy);
    var acc = 0.0;
    for (var j = 0; j < 2; j = j + 1) {
        for (var i = 0; i < 2; i = i + 1) {
            let xi = x0 + i;
            let yi = y0 + j;
            if (xi >= 0 && yi >= 0 && xi < i32(p.w2) && yi < i32(p.h2)) {
                let wgt = select(1.0 - ax, ax, i == 1) * select(1.0 - ay, ay, j == 1);
                acc = acc + wgt * b[(c * p.h2 + u32(yi)) * p.w2 + u32(xi)];
            }
        }
    }
    return acc;
}

// The points live after the two maps' bindings: binding 4, [N, 4] = (x1, y1, x2, y2).
@group(0) @binding(4) var<storage, read> pts: array<f32>;

@compute @workgroup_size(64)
fn corr_local(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = 2u * p.r + 1u;
    let kk = k * k;
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.na * kk) { return; }
    let n = i / kk;
    let o = i % kk;
    let dx = f32(i32(o % k) - i32(p.r));
    let dy = f32(i32(o / k) - i32(p.r));
    let x1 = pts[n * 4u];
    let y1 = pts[n * 4u + 1u];
    let x2 = pts[n * 4u + 2u] + dx;
    let y2 = pts[n * 4u + 3u] + dy;
    var acc = 0.0;
    for (var c = 0u; c < p.c; c = c + 1u) {
        acc = acc + tap1(c, x1, y1) * tap2(c, x2, y2);
    }
    out[i] = acc;
}

// Integer-cell read of map 2 (callers check bounds).
fn at2(c: u32, x: i32, y: i32) -> f32 {
    return b[(c * p.h2 + u32(y)) * p.w2 + u32(x)];
}

// ---- corr_patch through rgba32f textures: lavapipe runs storage-buffer loads lane by lane
// but vectorises texel fetches (docs/benchmarks.md, "Kernels (lavapipe)"), and this kernel is
// all loads. Channel c of a cell is component c % 4 of layer (or texel column) c / 4; the
// accumulation order over taps and channels is the storage-buffer formulation's.
@group(0) @binding(5) var map_store: texture_storage_2d_array<rgba32float, write>;
@group(0) @binding(6) var tpl_store: texture_storage_2d<rgba32float, write>;
@group(0) @binding(7) var map_tex: texture_2d_array<f32>;
@group(0) @binding(8) var tpl_tex: texture_2d<f32>;

// Map 2 (`b`, [C, h2, w2]) -> map_store texel (x, y) of layer l = channels 4l .. 4l+3, zero
// past C. Row wid.y, layer wid.z.
@compute @workgroup_size(64)
fn pack_map(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    if (gid.x >= p.w2) { return; }
    let plane = p.w2 * p.h2;
    let cell = wid.y * p.w2 + gid.x;
    var v = vec4<f32>(0.0);
    for (var j = 0u; j < 4u; j = j + 1u) {
        let c = wid.z * 4u + j;
        if (c < p.c) { v[j] = b[c * plane + cell]; }
    }
    textureStore(map_store, vec2<u32>(gid.x, wid.y), wid.z, v);
}

// The template frame (cpu::correlation::TemplateFrame): gmat[0..9] row-major maps
// template-frame cell coordinates to F1 cell coordinates (dehomogenised); gmat[9] rotates the
// orientation channels by that many bins within groups of gmat[10] channels (< 2: no rotation).
@group(0) @binding(10) var<storage, read> gmat: array<f32>;

// Channel c of the template at F1 position (x1, y1): F1's own channel, or with orientation
// groups of `bins` channels the circular linear interpolation at bin k + shift of c's group.
fn tpl_tap(c: u32, x1: f32, y1: f32, bins: u32, shift: f32) -> f32 {
    if (bins < 2u) { return tap1(c, x1, y1); }
    let g0 = c / bins * bins;
    let kf = f32(c - g0) + shift;
    let lo = floor(kf);
    let fa = kf - lo;
    let b = i32(bins);
    let k0 = u32(((i32(lo) % b) + b) % b);
    let k1 = (k0 + 1u) % bins;
    return (1.0 - fa) * tap1(g0 + k0, x1, y1) + fa * tap1(g0 + k1, x1, y1);
}

// Query templates: tpl_store texel (t L + l, n) = channels 4l .. 4l+3 of the template of point
// win_x0 + n of this chunk at tap t: F1 (in `a`) through the template frame at p1 + t step;
// L = ceil(C / 4). Gathered once per point instead of once per offset.
@compute @workgroup_size(64)
fn template_gather(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let kt = 2u * p.tpl_radius + 1u;
    let nt = kt * kt;
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.na * nt) { return; }
    let n = i / nt;
    let t = i % nt;
    let tx = f32(i32(t % kt) - i32(p.tpl_radius)) * f32(p.tpl_step);
    let ty = f32(i32(t / kt) - i32(p.tpl_radius)) * f32(p.tpl_step);
    let pn = p.win_x0 + n;
    let xt = pts[pn * 4u] + tx;
    let yt = pts[pn * 4u + 1u] + ty;
    let hw = gmat[6] * xt + gmat[7] * yt + gmat[8];
    let x1 = (gmat[0] * xt + gmat[1] * yt + gmat[2]) / hw;
    let y1 = (gmat[3] * xt + gmat[4] * yt + gmat[5]) / hw;
    let shift = gmat[9];
    let bins = u32(gmat[10]);
    let layers = (p.c + 3u) / 4u;
    for (var l = 0u; l < layers; l = l + 1u) {
        var v = vec4<f32>(0.0);
        for (var j = 0u; j < 4u; j = j + 1u) {
            let c = l * 4u + j;
            if (c < p.c) { v[j] = tpl_tap(c, x1, y1, bins, shift); }
        }
        textureStore(tpl_store, vec2<u32>(t * layers + l, n), v);
    }
}

// template_gather with map 1 read from an rgba32f texture array packed as map 2 is (layer l =
// channels 4l .. 4l+3; C <= 12): four bilinear corners per layer are texel fetches instead of
// 4 C lane-by-lane storage loads (docs/benchmarks.md), and the orientation rotation is a
// channel mixing matrix (template channel c = sum_k mixw.m[3 c + k / 4][k % 4] F1 channel k,
// the host's TemplateFrame weights). Same bilinear order as tap1; with the identity matrix the
// same values as template_gather.
@group(0) @binding(11) var src_tex: texture_2d_array<f32>;
struct Mix {
    m: array<vec4<f32>, 36>,
}
@group(0) @binding(12) var<uniform> mixw: Mix;

fn mixed(c: u32, s0: vec4<f32>, s1: vec4<f32>, s2: vec4<f32>) -> f32 {
    return dot(mixw.m[3u * c], s0) + dot(mixw.m[3u * c + 1u], s1) + dot(mixw.m[3u * c + 2u], s2);
}

@compute @workgroup_size(64)
fn template_gather_tex(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let kt = 2u * p.tpl_radius + 1u;
    let nt = kt * kt;
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.na * nt) { return; }
    let n = i / nt;
    let t = i % nt;
    let tx = f32(i32(t % kt) - i32(p.tpl_radius)) * f32(p.tpl_step);
    let ty = f32(i32(t / kt) - i32(p.tpl_radius)) * f32(p.tpl_step);
    let pn = p.win_x0 + n;
    let xt = pts[pn * 4u] + tx;
    let yt = pts[pn * 4u + 1u] + ty;
    let hw = gmat[6] * xt + gmat[7] * yt + gmat[8];
    let x1 = (gmat[0] * xt + gmat[1] * yt + gmat[2]) / hw;
    let y1 = (gmat[3] * xt + gmat[4] * yt + gmat[5]) / hw;
    let layers = (p.c + 3u) / 4u;
    let fx = x1 - 0.5;
    let fy = y1 - 0.5;
    let x0 = i32(floor(fx));
    let y0 = i32(floor(fy));
    let ax = fx - floor(fx);
    let ay = fy - floor(fy);
    var s0 = vec4<f32>(0.0);
    var s1 = vec4<f32>(0.0);
    var s2 = vec4<f32>(0.0);
    for (var j = 0; j < 2; j = j + 1) {
        for (var ii = 0; ii < 2; ii = ii + 1) {
            let xi = x0 + ii;
            let yi = y0 + j;
            if (xi >= 0 && yi >= 0 && xi < i32(p.w1) && yi < i32(p.h1)) {
                let wgt = select(1.0 - ax, ax, ii == 1) * select(1.0 - ay, ay, j == 1);
                s0 = s0 + wgt * textureLoad(src_tex, vec2<i32>(xi, yi), 0, 0);
                if (layers > 1u) { s1 = s1 + wgt * textureLoad(src_tex, vec2<i32>(xi, yi), 1, 0); }
                if (layers > 2u) { s2 = s2 + wgt * textureLoad(src_tex, vec2<i32>(xi, yi), 2, 0); }
            }
        }
    }
    let row = t * layers;
    textureStore(tpl_store, vec2<u32>(row, n), vec4<f32>(mixed(0u, s0, s1, s2), mixed(1u, s0, s1, s2), mixed(2u, s0, s1, s2), mixed(3u, s0, s1, s2)));
    if (layers > 1u) {
        textureStore(tpl_store, vec2<u32>(row + 1u, n), vec4<f32>(mixed(4u, s0, s1, s2), mixed(5u, s0, s1, s2), mixed(6u, s0, s1, s2), mixed(7u, s0, s1, s2)));
    }
    if (layers > 2u) {
        textureStore(tpl_store, vec2<u32>(row + 2u, n), vec4<f32>(mixed(8u, s0, s1, s2), mixed(9u, s0, s1, s2), mixed(10u, s0, s1, s2), mixed(11u, s0, s1, s2)));
    }
}

// One invocation per (point of this chunk, offset); out[(win_x0 + n) (2r+1)^2 + offset].
@compute @workgroup_size(64)
fn corr_patch(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = 2u * p.r + 1u;
    let kk = k * k;
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.na * kk) { return; }
    let n = i / kk;
    let o = i % kk;
    let pn = p.win_x0 + n;
    let dx = i32(o % k) - i32(p.r);
    let dy = i32(o / k) - i32(p.r);
    // Map-2 centre snapped to the containing cell (its centre is at +0.5).
    let cx = i32(floor(pts[pn * 4u + 2u])) + dx;
    let cy = i32(floor(pts[pn * 4u + 3u])) + dy;
    let pr = i32(p.tpl_radius);
    let st = i32(p.tpl_step);
    let kt = 2 * pr + 1;
    let layers = (p.c + 3u) / 4u;
    var sx = 0.0;
    var sy = 0.0;
    var sxx = 0.0;
    var syy = 0.0;
    var sxy = 0.0;
    var cnt = 0.0;
    for (var ty = -pr; ty <= pr; ty = ty + 1) {
        let yy = cy + ty * st;
        if (yy < 0 || yy >= i32(p.h2)) { continue; }
        for (var tx = -pr; tx <= pr; tx = tx + 1) {
            let xx = cx + tx * st;
            if (xx < 0 || xx >= i32(p.w2)) { continue; }
            let t = u32((ty + pr) * kt + tx + pr);
            for (var l = 0u; l < layers; l = l + 1u) {
                let u4 = textureLoad(tpl_tex, vec2<u32>(t * layers + l, n), 0);
                let v4 = textureLoad(map_tex, vec2<i32>(xx, yy), l, 0);
                // Components past C are zero in both textures, so adding them changes no sum.
                sx = sx + u4.x + u4.y + u4.z + u4.w;
                sy = sy + v4.x + v4.y + v4.z + v4.w;
                sxx = sxx + u4.x * u4.x + u4.y * u4.y + u4.z * u4.z + u4.w * u4.w;
                syy = syy + v4.x * v4.x + v4.y * v4.y + v4.z * v4.z + v4.w * v4.w;
                sxy = sxy + u4.x * v4.x + u4.y * v4.y + u4.z * v4.z + u4.w * v4.w;
            }
            cnt = cnt + f32(p.c);
        }
    }
    var z = 0.0;
    if (cnt > 0.0) {
        let vx = sxx - sx * sx / cnt;
        let vy = syy - sy * sy / cnt;
        let d = sqrt(max(vx * vy, 0.0));
        if (d > 1e-12) { z = (sxy - sx * sy / cnt) / d; }
    }
    out[pn * kk + o] = z;
}

// `a` = template [C, h1, w1], `b` = map [C, h2, w2], `pts` = template mask [h1, w1].
@compute @workgroup_size(64)
fn template_ncc(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.win_w * p.win_h) { return; }
    let ox = p.win_x0 + i % p.win_w;
    let oy = p.win_y0 + i / p.win_w;
    let plane1 = p.w1 * p.h1;
    let plane2 = p.w2 * p.h2;
    var sx = 0.0;
    var sy = 0.0;
    var sxx = 0.0;
    var syy = 0.0;
    var sxy = 0.0;
    var cnt = 0.0;
    for (var ty = 0u; ty < p.h1; ty = ty + 1u) {
        let yy = oy + ty;
        if (yy >= p.h2) { break; }
        for (var tx = 0u; tx < p.w1; tx = tx + 1u) {
            let xx = ox + tx;
            if (xx >= p.w2) { break; }
            let t = ty * p.w1 + tx;
            if (pts[t] < 0.5) { continue; }
            let m = yy * p.w2 + xx;
            for (var c = 0u; c < p.c; c = c + 1u) {
                let u = a[c * plane1 + t];
                let v = b[c * plane2 + m];
                sx = sx + u;
                sy = sy + v;
                sxx = sxx + u * u;
                syy = syy + v * v;
                sxy = sxy + u * v;
            }
            cnt = cnt + f32(p.c);
        }
    }
    var z = 0.0;
    if (cnt > 0.0) {
        let vx = sxx - sx * sx / cnt;
        let vy = syy - sy * sy / cnt;
        let d = sqrt(max(vx * vy, 0.0));
        if (d > 1e-12) { z = (sxy - sx * sy / cnt) / d; }
    }
    out[i] = z;
}
