// Batched complex FFT of length N = 2^a 3^b along the lines (rows or columns) of planes of
// interleaved complex f32 (vec2: re, im). A workgroup transforms WG / T lines of one plane, T
// invocations per line, through up to four Stockham stages of radix 2, 3, 4, 8, 12 or 16 (the plan in
// R0..R3, pipeline constants): the first stage reads the line from the buffer, the last writes
// it back in place, the stages between go through workgroup memory (two halves, ping-pong).
// Few wide stages rather than log2 N radix-2 ones: every memory access costs lane by lane on a
// CPU adapter (lavapipe), and the butterflies of a radix-8 stage run in registers.
//
// Convention (as src/cpu/fft.rs): forward X[k] = sum_n x[n] e^{-2 pi i k n / N}; the inverse
// conjugates on the way in and out (conj(FFT(conj(x)))) and scales by 1/N, so
// inverse(forward(x)) = x.
//
// Stage of radix R over span q (the product of the earlier radices): butterfly i in [0, N/R)
// with k = i mod q reads u_r = x[i + r N/R], twiddles u_r by e^{-2 pi i r k / (q R)}
// (= w_1^r, w_1 = twiddles[k N / (q R)]), takes the R-point DFT v_s = sum_r u_r e^{-2 pi i r s / R} and
// writes y[(i - k) R + k + s q] = v_s.

struct Params {
    n: u32,            // points per line (= N)
    point_stride: u32, // elements between consecutive points of a line (1: rows; plane width: columns)
    line_stride: u32,  // elements between consecutive lines (plane width: rows; 1: columns)
    plane_stride: u32, // elements per plane
    lines: u32,        // lines per plane; line indices wrap modulo it
    first_line: u32,   // line of the dispatch's first (line indices count on from it, modulo `lines`)
    count: u32,        // lines transformed per plane
    inverse: u32,      // 1: inverse transform
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    _pad3: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> data: array<vec2<f32>>;  // [planes, ...] complex
@group(0) @binding(2) var<storage, read> twiddles: array<vec2<f32>>;    // e^{-2 pi i m / n}, m < n

// Invocations per workgroup.
const WG: u32 = 64u;
// Workgroup memory: two halves of HALF complex values; a workgroup's lines times N fit one half
// (WG / T lines of N points: N <= 1024 and T a power of two of at least N / 16 (the plan in
// src/gpu/fft.rs), so (WG / T) N <= 1024; 2 * 1024 * 8 bytes = the 16 KiB every adapter offers).
const HALF: u32 = 1024u;
// The line length, the stage radices (1: no stage) and the invocations per line, as pipeline
// constants: loop trip counts and the radix branches are then known when the shader compiles.
override N: u32 = 2u;
override R0: u32 = 2u;
override R1: u32 = 1u;
override R2: u32 = 1u;
override R3: u32 = 1u;
override T: u32 = 1u;

var<workgroup> buf: array<vec2<f32>, 2048>;

// 1/sqrt(2), the eighth-turn twiddle's components.
const H: f32 = 0.70710678118654752;
// sqrt(3)/2, the third-turn twiddle's imaginary part (e^{-2 pi i / 3} = -1/2 - i sqrt(3)/2).
const S3: f32 = 0.86602540378443865;
// cos(pi/8), sin(pi/8): the sixteenth-turn twiddle's components.
const C16: f32 = 0.92387953251128676;
const S16: f32 = 0.38268343236508977;

fn cmul(a: vec2<f32>, b: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x);
}

// -i z
fn mul_neg_i(z: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(z.y, -z.x);
}

struct Four {
    v0: vec2<f32>,
    v1: vec2<f32>,
    v2: vec2<f32>,
    v3: vec2<f32>,
}

fn dft4(x0: vec2<f32>, x1: vec2<f32>, x2: vec2<f32>, x3: vec2<f32>) -> Four {
    let a = x0 + x2;
    let b = x0 - x2;
    let c = x1 + x3;
    let d = mul_neg_i(x1 - x3);
    return Four(a + c, b + d, a - c, b - d);
}

struct Three {
    v0: vec2<f32>,
    v1: vec2<f32>,
    v2: vec2<f32>,
}

// v_1,2 = a - (b + c)/2 -/+ i sqrt(3)/2 (b - c).
fn dft3(a: vec2<f32>, b: vec2<f32>, c: vec2<f32>) -> Three {
    let mid = a - 0.5 * (b + c);
    let rot = S3 * mul_neg_i(b - c);
    return Three(a + b + c, mid + rot, mid - rot);
}

fn stages() -> u32 {
    return select(select(select(4u, 3u, R3 == 1u), 2u, R2 == 1u), 1u, R1 == 1u);
}

// Element e of the workgroup's line `lw` before stage s: stage 0 reads the buffer (conjugated
// for the inverse), later stages the workgroup memory half s - 1 mod 2.
fn load(s: u32, gbase: u32, lw: u32, e: u32) -> vec2<f32> {
    if (s == 0u) {
        let z = data[gbase + e * p.point_stride];
        return select(z, vec2<f32>(z.x, -z.y), p.inverse == 1u);
    }
    return buf[((s - 1u) % 2u) * HALF + lw * N + e];
}

// Element e after stage s: the last stage writes the buffer (conjugated and scaled for the
// inverse), earlier ones workgroup memory half s mod 2.
fn store(s: u32, gbase: u32, lw: u32, e: u32, z: vec2<f32>) {
    if (s + 1u == stages()) {
        var v = z;
        if (p.inverse == 1u) { v = vec2<f32>(z.x, -z.y) / f32(N); }
        data[gbase + e * p.point_stride] = v;
        return;
    }
    buf[(s % 2u) * HALF + lw * N + e] = z;
}

// Stores the four values of f at e, e + step, e + 2 step, e + 3 step (after stage s).
fn store_four(s: u32, gbase: u32, lw: u32, e: u32, step: u32, f: Four) {
    store(s, gbase, lw, e, f.v0);
    store(s, gbase, lw, e + step, f.v1);
    store(s, gbase, lw, e + 2u * step, f.v2);
    store(s, gbase, lw, e + 3u * step, f.v3);
}

// Loads input r of butterfly i (r N / R points on), twiddled by w_r = w_1^r (w_1 = twiddles[tk]).
fn twiddled(s: u32, gbase: u32, lw: u32, e: u32, w: vec2<f32>) -> vec2<f32> {
    return cmul(load(s, gbase, lw, e), w);
}

// Stage s of radix r over span q, called with constants (the calls below), so that after
// inlining the butterfly loop has a known trip count (memory accesses inside a loop of unknown
// trip count run lane by lane on lavapipe) and the radix branch folds.
fn stage(s: u32, r: u32, q: u32, live: bool, gbase: u32, lw: u32, t: u32) {
    let m = N / r;
    let tw_step = N / (q * r);
    for (var b = 0u; b < (m + T - 1u) / T; b++) {
        let i = t + b * T;
        if (live && i < m) {
            // q is a constant here: the modulo strength-reduces.
            let k = i % q;
            let o = (i - k) * r + k;
            // w_r = e^{-2 pi i r k / (q R)}: one table load for w_1, the others by products in
            // registers (a storage load costs lane by lane on lavapipe, a product does not);
            // the first stage (q = 1, k = 0) needs none.
            var w1 = vec2<f32>(1.0, 0.0);
            if (q > 1u) { w1 = twiddles[k * tw_step]; }
            let w2 = cmul(w1, w1);
            let w3 = cmul(w2, w1);
            let w4 = cmul(w2, w2);
            let w5 = cmul(w4, w1);
            let w6 = cmul(w3, w3);
            let w7 = cmul(w4, w3);
            // Radices 12 and 16 only (unused powers fold away).
            let w8 = cmul(w4, w4);
            let w9 = cmul(w8, w1);
            let w10 = cmul(w8, w2);
            let w11 = cmul(w8, w3);
            if (r == 16u) {
                // 4 x 4 (Cooley-Tukey in registers): u_{n1 + 4 n2}, inner 4-point DFTs over n2
                // (index k2), twiddles e^{-2 pi i n1 k2 / 16}, outer over n1 (k1): v_{4 k1 + k2}.
                let w12 = cmul(w8, w4);
                let w13 = cmul(w8, w5);
                let w14 = cmul(w8, w6);
                let w15 = cmul(w8, w7);
                let a0 = dft4(load(s, gbase, lw, i), twiddled(s, gbase, lw, i + 4u * m, w4), twiddled(s, gbase, lw, i + 8u * m, w8), twiddled(s, gbase, lw, i + 12u * m, w12));
                let a1 = dft4(twiddled(s, gbase, lw, i + m, w1), twiddled(s, gbase, lw, i + 5u * m, w5), twiddled(s, gbase, lw, i + 9u * m, w9), twiddled(s, gbase, lw, i + 13u * m, w13));
                let a2 = dft4(twiddled(s, gbase, lw, i + 2u * m, w2), twiddled(s, gbase, lw, i + 6u * m, w6), twiddled(s, gbase, lw, i + 10u * m, w10), twiddled(s, gbase, lw, i + 14u * m, w14));
                let a3 = dft4(twiddled(s, gbase, lw, i + 3u * m, w3), twiddled(s, gbase, lw, i + 7u * m, w7), twiddled(s, gbase, lw, i + 11u * m, w11), twiddled(s, gbase, lw, i + 15u * m, w15));
                // e^{-2 pi i j / 16} for j = n1 k2: 1 (C16, -S16), 2 (H, -H), 3 (S16, -C16),
                // 4 -i, 6 (-H, -H), 9 (-C16, S16).
                let t1 = vec2<f32>(C16, -S16);
                let t2 = vec2<f32>(H, -H);
                let t3 = vec2<f32>(S16, -C16);
                let t6 = vec2<f32>(-H, -H);
                let t9 = vec2<f32>(-C16, S16);
                let b0 = dft4(a0.v0, a1.v0, a2.v0, a3.v0);
                let b1 = dft4(a0.v1, cmul(a1.v1, t1), cmul(a2.v1, t2), cmul(a3.v1, t3));
                let b2 = dft4(a0.v2, cmul(a1.v2, t2), mul_neg_i(a2.v2), cmul(a3.v2, t6));
                let b3 = dft4(a0.v3, cmul(a1.v3, t3), cmul(a2.v3, t6), cmul(a3.v3, t9));
                // v_{4 k1 + k2} = b_{k2}.v_{k1}.
                store_four(s, gbase, lw, o, 4u * q, b0);
                store_four(s, gbase, lw, o + q, 4u * q, b1);
                store_four(s, gbase, lw, o + 2u * q, 4u * q, b2);
                store_four(s, gbase, lw, o + 3u * q, 4u * q, b3);
            } else if (r == 12u) {
                // 4 x 3: u_{n1 + 4 n2} (n1 < 4, n2 < 3), inner 3-point DFTs over n2 (k2),
                // twiddles e^{-2 pi i n1 k2 / 12}, outer 4-point over n1 (k1): v_{3 k1 + k2}.
                let a0 = dft3(load(s, gbase, lw, i), twiddled(s, gbase, lw, i + 4u * m, w4), twiddled(s, gbase, lw, i + 8u * m, w8));
                let a1 = dft3(twiddled(s, gbase, lw, i + m, w1), twiddled(s, gbase, lw, i + 5u * m, w5), twiddled(s, gbase, lw, i + 9u * m, w9));
                let a2 = dft3(twiddled(s, gbase, lw, i + 2u * m, w2), twiddled(s, gbase, lw, i + 6u * m, w6), twiddled(s, gbase, lw, i + 10u * m, w10));
                let a3 = dft3(twiddled(s, gbase, lw, i + 3u * m, w3), twiddled(s, gbase, lw, i + 7u * m, w7), twiddled(s, gbase, lw, i + 11u * m, w11));
                // e^{-2 pi i j / 12} for j = n1 k2: 1 (S3, -1/2), 2 (1/2, -S3), 3 -i, 4 (-1/2, -S3),
                // 6 -1.
                let t1 = vec2<f32>(S3, -0.5);
                let t2 = vec2<f32>(0.5, -S3);
                let t4 = vec2<f32>(-0.5, -S3);
                let b0 = dft4(a0.v0, a1.v0, a2.v0, a3.v0);
                let b1 = dft4(a0.v1, cmul(a1.v1, t1), cmul(a2.v1, t2), mul_neg_i(a3.v1));
                let b2 = dft4(a0.v2, cmul(a1.v2, t2), cmul(a2.v2, t4), -a3.v2);
                // v_{3 k1 + k2} = b_{k2}.v_{k1}.
                store_four(s, gbase, lw, o, 3u * q, b0);
                store_four(s, gbase, lw, o + q, 3u * q, b1);
                store_four(s, gbase, lw, o + 2u * q, 3u * q, b2);
            } else if (r == 8u) {
                let e = dft4(load(s, gbase, lw, i), twiddled(s, gbase, lw, i + 2u * m, w2), twiddled(s, gbase, lw, i + 4u * m, w4), twiddled(s, gbase, lw, i + 6u * m, w6));
                let d = dft4(twiddled(s, gbase, lw, i + m, w1), twiddled(s, gbase, lw, i + 3u * m, w3), twiddled(s, gbase, lw, i + 5u * m, w5), twiddled(s, gbase, lw, i + 7u * m, w7));
                // d_k e^{-2 pi i k / 8}: k = 1: (1 - i)/sqrt2, 2: -i, 3: -(1 + i)/sqrt2.
                let d1 = H * vec2<f32>(d.v1.x + d.v1.y, d.v1.y - d.v1.x);
                let d2 = mul_neg_i(d.v2);
                let d3 = H * vec2<f32>(d.v3.y - d.v3.x, -d.v3.x - d.v3.y);
                store(s, gbase, lw, o, e.v0 + d.v0);
                store(s, gbase, lw, o + q, e.v1 + d1);
                store(s, gbase, lw, o + 2u * q, e.v2 + d2);
                store(s, gbase, lw, o + 3u * q, e.v3 + d3);
                store(s, gbase, lw, o + 4u * q, e.v0 - d.v0);
                store(s, gbase, lw, o + 5u * q, e.v1 - d1);
                store(s, gbase, lw, o + 6u * q, e.v2 - d2);
                store(s, gbase, lw, o + 7u * q, e.v3 - d3);
            } else if (r == 4u) {
                let v = dft4(load(s, gbase, lw, i), twiddled(s, gbase, lw, i + m, w1), twiddled(s, gbase, lw, i + 2u * m, w2), twiddled(s, gbase, lw, i + 3u * m, w3));
                store_four(s, gbase, lw, o, q, v);
            } else if (r == 3u) {
                let v = dft3(load(s, gbase, lw, i), twiddled(s, gbase, lw, i + m, w1), twiddled(s, gbase, lw, i + 2u * m, w2));
                store(s, gbase, lw, o, v.v0);
                store(s, gbase, lw, o + q, v.v1);
                store(s, gbase, lw, o + 2u * q, v.v2);
            } else {
                let a = load(s, gbase, lw, i);
                let c = twiddled(s, gbase, lw, i + m, w1);
                store(s, gbase, lw, o, a + c);
                store(s, gbase, lw, o + q, a - c);
            }
        }
    }
}

@compute @workgroup_size(64)
fn fft_lines(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let lines_per_group = WG / T;
    let lw = lid / T;
    let t = lid % T;
    let j = wg.x * lines_per_group + lw;
    let live = j < p.count;
    let line = (p.first_line + j) % p.lines;
    let gbase = wg.y * p.plane_stride + line * p.line_stride;
    stage(0u, R0, 1u, live, gbase, lw, t);
    workgroupBarrier();
    if (R1 > 1u) {
        stage(1u, R1, R0, live, gbase, lw, t);
        workgroupBarrier();
    }
    if (R2 > 1u) {
        stage(2u, R2, R0 * R1, live, gbase, lw, t);
        workgroupBarrier();
    }
    if (R3 > 1u) {
        stage(3u, R3, R0 * R1 * R2, live, gbase, lw, t);
    }
}
