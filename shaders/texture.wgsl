// Local mean and standard deviation in a k x k box window (C-SATSF texture-variance map), with
// OpenCV cv2.blur / cv2.boxFilter(normalize=True) semantics: window [x - k/2, x - k/2 + k - 1]
// (anchor at k/2), border BORDER_REFLECT_101 (gfedcb|abcdefgh|gfedcba), mean = sum / k^2,
// std = sqrt(|E[x^2] - E[x]^2|) as the authors' code computes it.
//
// Two separable passes of running sums. Each invocation slides over a segment of SEG outputs,
// re-summing the window at the segment start, so rounding drift is bounded by SEG steps and
// the work is 2 reads per output plus k/SEG:
//   box_h: img [P, H, W] -> hs [P, H, W] of (sum x, sum x^2) over the horizontal window;
//   box_v: hs -> mean, std [P, H, W] summing hs over the vertical window.

struct Params {
    planes: u32,
    h: u32,
    w: u32,
    k: u32,
    lo: i32,   // window offset of the first tap: -(k / 2)
    segs: u32, // segments per line: ceil(len / SEG)
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> img: array<f32>;
@group(0) @binding(2) var<storage, read_write> hs: array<vec2<f32>>;
// box_v's bindings (no entry point uses both sets).
@group(0) @binding(1) var<storage, read> hs_in: array<vec2<f32>>;
@group(0) @binding(2) var<storage, read_write> mean_out: array<f32>;
@group(0) @binding(3) var<storage, read_write> std_out: array<f32>;

const WG: u32 = 256u;
const SEG: u32 = 32u;

// flat(gid, nwg), the index of a 1-D dispatch split over x and y: prelude_index.wgsl.

// OpenCV borderInterpolate(BORDER_REFLECT_101), repeated for windows wider than the line.
fn reflect101(i_in: i32, n: u32) -> u32 {
    let ni = i32(n);
    if (ni == 1) { return 0u; }
    var i = i_in;
    loop {
        if (i < 0) {
            i = -i;
        } else if (i >= ni) {
            i = 2 * ni - 2 - i;
        } else {
            break;
        }
    }
    return u32(i);
}

@compute @workgroup_size(256)
fn box_h(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= p.planes * p.h * p.segs) { return; }
    let line = i / p.segs; // plane * h + row
    let seg = i - line * p.segs;
    let base = line * p.w;
    let x0 = seg * SEG;
    let x1 = min(x0 + SEG, p.w);
    let ki = i32(p.k);
    var s = vec2<f32>(0.0, 0.0);
    for (var j = 0; j < ki; j = j + 1) {
        let v = img[base + reflect101(i32(x0) + p.lo + j, p.w)];
        s = s + vec2<f32>(v, v * v);
    }
    hs[base + x0] = s;
    for (var x = x0 + 1u; x < x1; x = x + 1u) {
        let vin = img[base + reflect101(i32(x) + p.lo + ki - 1, p.w)];
        let vout = img[base + reflect101(i32(x) + p.lo - 1, p.w)];
        s = s + vec2<f32>(vin - vout, vin * vin - vout * vout);
        hs[base + x] = s;
    }
}

@compute @workgroup_size(256)
fn box_v(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= p.planes * p.segs * p.w) { return; }
    // Column fastest, so neighbouring invocations read neighbouring addresses.
    let col = i % p.w;
    let ps = i / p.w;
    let plane = ps / p.segs;
    let seg = ps - plane * p.segs;
    let base = plane * p.h * p.w + col;
    let y0 = seg * SEG;
    let y1 = min(y0 + SEG, p.h);
    let ki = i32(p.k);
    let inv_area = 1.0 / f32(p.k * p.k);
    var s = vec2<f32>(0.0, 0.0);
    for (var j = 0; j < ki; j = j + 1) {
        s = s + hs_in[base + reflect101(i32(y0) + p.lo + j, p.h) * p.w];
    }
    for (var y = y0; y < y1; y = y + 1u) {
        if (y > y0) {
            s = s + hs_in[base + reflect101(i32(y) + p.lo + ki - 1, p.h) * p.w] - hs_in[base + reflect101(i32(y) + p.lo - 1, p.h) * p.w];
        }
        let m = s.x * inv_area;
        let o = base + y * p.w;
        mean_out[o] = m;
        std_out[o] = sqrt(abs(s.y * inv_area - m * m));
    }
}
