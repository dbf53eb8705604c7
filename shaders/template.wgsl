// Masked normalised cross-correlation of a multi-channel template over a multi-channel map.
// out[y][x] = NCC of the template centred at map cell (x, y) (template cell (cx, cy) on map cell
// (x, y)), over the template cells whose mask is non-zero and whose map cell is valid (inside
// the map with validity > 0). Channels are pooled into one NCC (the zero-mean dot product over
// all channels and cells, normalised by both standard deviations). Positions where the
// effective weight falls below min_weight, or either side is flat, get -1.

struct Params {
    map_w: u32,
    map_h: u32,
    t_w: u32,
    t_h: u32,
    channels: u32,
    cx: i32,
    cy: i32,
    min_weight: f32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> map_feat: array<f32>;   // [C, map_h, map_w]
@group(0) @binding(2) var<storage, read> map_valid: array<f32>;  // [map_h, map_w]
@group(0) @binding(3) var<storage, read> tmpl: array<f32>;       // [C, t_h, t_w]
@group(0) @binding(4) var<storage, read> tmpl_mask: array<f32>;  // [t_h, t_w]
@group(0) @binding(5) var<storage, read_write> out: array<f32>;  // [map_h, map_w]

// Channel accumulators live in registers; 18 covers two CFOG scales of 9 bins.
const MAX_C: u32 = 18u;
// Variance floor: below it a side counts as flat (no structure to correlate).
const FLAT: f32 = 1e-8;
// Variance floor relative to the side's second moment (src/cpu/template.rs FLAT_RELATIVE: the
// frequency-domain scores' f32 round-off would otherwise score a flat overlap).
const FLAT_RELATIVE: f32 = 1e-4;

@compute @workgroup_size(8, 8)
fn ncc(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= p.map_w || y >= p.map_h) { return; }
    var sa: array<f32, 18>;
    var st: array<f32, 18>;
    for (var c = 0u; c < MAX_C; c++) { sa[c] = 0.0; st[c] = 0.0; }
    var n = 0.0;
    var saa = 0.0;
    var stt = 0.0;
    var sat = 0.0;
    let plane_m = p.map_w * p.map_h;
    let plane_t = p.t_w * p.t_h;
    let nc = min(p.channels, MAX_C);
    for (var ty = 0u; ty < p.t_h; ty++) {
        let my = i32(y) + i32(ty) - p.cy;
        if (my < 0 || my >= i32(p.map_h)) { continue; }
        for (var tx = 0u; tx < p.t_w; tx++) {
            let mx = i32(x) + i32(tx) - p.cx;
            if (mx < 0 || mx >= i32(p.map_w)) { continue; }
            let ti = ty * p.t_w + tx;
            let mi = u32(my) * p.map_w + u32(mx);
            let w = tmpl_mask[ti] * map_valid[mi];
            if (w <= 0.0) { continue; }
            n += w;
            for (var c = 0u; c < nc; c++) {
                let a = map_feat[c * plane_m + mi];
                let t = tmpl[c * plane_t + ti];
                sa[c] += w * a;
                st[c] += w * t;
                saa += w * a * a;
                stt += w * t * t;
                sat += w * a * t;
            }
        }
    }
    var score = -1.0;
    if (n >= p.min_weight && n > 0.0) {
        var ca = 0.0;
        var ct = 0.0;
        var cat = 0.0;
        for (var c = 0u; c < nc; c++) {
            ca += sa[c] * sa[c];
            ct += st[c] * st[c];
            cat += sa[c] * st[c];
        }
        let va = saa - ca / n;
        let vt = stt - ct / n;
        let cov = sat - cat / n;
        if (va > FLAT + FLAT_RELATIVE * saa && vt > FLAT + FLAT_RELATIVE * stt) {
            score = cov / sqrt(va * vt);
        }
    }
    out[y * p.map_w + x] = score;
}
