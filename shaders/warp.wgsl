// Projective resample (crop + rotate + scale, or a plane's perspective, in one map): every output
// pixel centre q = (u+0.5, v+0.5, 1) is sent through the 3x3 matrix M to a continuous source
// position (x, y) = (M0·q, M1·q) / (M2·q) (an affine map has M2 = (0, 0, 1); positions with
// M2·q <= 0 lie behind the source plane and read zero), sampled bilinearly
// between source pixel centres (pixel (c, r) covers [c, c+1) x [r, r+1)); taps outside the
// source count as zero (OpenCV warpAffine with BORDER_CONSTANT 0).
// warp_f32: `channels` planar f32 planes (stored as u32 bits). warp_rgba8: packed RGBA8 words,
// each byte resampled and rounded half up.

struct Params {
    in_w: u32,
    in_h: u32,
    out_w: u32,
    out_h: u32,
    channels: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
    row0: vec4<f32>, // a00, a01, a02, unused
    row1: vec4<f32>, // a10, a11, a12, unused
    row2: vec4<f32>, // a20, a21, a22, unused ((0, 0, 1) for an affine map)
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> dst: array<u32>;

struct Taps {
    idx: vec4<i32>, // source pixel indices of the 4 taps (-1 = outside)
    w: vec4<f32>,   // bilinear weights
}

fn taps(ox: u32, oy: u32) -> Taps {
    let q = vec2<f32>(f32(ox) + 0.5, f32(oy) + 0.5);
    let wq = p.row2.x * q.x + p.row2.y * q.y + p.row2.z;
    var t: Taps;
    if (!(wq > 0.0)) {
        t.w = vec4<f32>(0.0);
        t.idx = vec4<i32>(-1);
        return t;
    }
    let x = (p.row0.x * q.x + p.row0.y * q.y + p.row0.z) / wq;
    let y = (p.row1.x * q.x + p.row1.y * q.y + p.row1.z) / wq;
    let u = x - 0.5;
    let v = y - 0.5;
    let fc = floor(u);
    let fr = floor(v);
    let fu = u - fc;
    let fv = v - fr;
    t.w = vec4<f32>((1.0 - fu) * (1.0 - fv), fu * (1.0 - fv), (1.0 - fu) * fv, fu * fv);
    // Far outside: every tap is outside (also guards the i32 conversion).
    if (!(abs(fc) < 1.0e8 && abs(fr) < 1.0e8)) {
        t.idx = vec4<i32>(-1);
        return t;
    }
    let c = i32(fc);
    let r = i32(fr);
    let w = i32(p.in_w);
    let h = i32(p.in_h);
    let cs = vec4<i32>(c, c + 1, c, c + 1);
    let rs = vec4<i32>(r, r, r + 1, r + 1);
    for (var k = 0; k < 4; k++) {
        let inside = cs[k] >= 0 && cs[k] < w && rs[k] >= 0 && rs[k] < h;
        t.idx[k] = select(-1, rs[k] * w + cs[k], inside);
    }
    return t;
}

@compute @workgroup_size(16, 16)
fn warp_f32(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= p.out_w || gid.y >= p.out_h) { return; }
    let t = taps(gid.x, gid.y);
    let plane_in = p.in_w * p.in_h;
    let plane_out = p.out_w * p.out_h;
    let o = gid.y * p.out_w + gid.x;
    for (var ch = 0u; ch < p.channels; ch++) {
        var acc = 0.0;
        for (var k = 0; k < 4; k++) {
            if (t.idx[k] >= 0) {
                acc += t.w[k] * bitcast<f32>(src[ch * plane_in + u32(t.idx[k])]);
            }
        }
        dst[ch * plane_out + o] = bitcast<u32>(acc);
    }
}

@compute @workgroup_size(16, 16)
fn warp_rgba8(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= p.out_w || gid.y >= p.out_h) { return; }
    let t = taps(gid.x, gid.y);
    var acc = vec4<f32>(0.0);
    for (var k = 0; k < 4; k++) {
        if (t.idx[k] >= 0) {
            acc += t.w[k] * unpack4x8unorm(src[u32(t.idx[k])]) * 255.0;
        }
    }
    let b = vec4<u32>(floor(clamp(acc, vec4<f32>(0.0), vec4<f32>(255.0)) + 0.5));
    dst[gid.y * p.out_w + gid.x] = b.x | (b.y << 8u) | (b.z << 16u) | (b.w << 24u);
}
