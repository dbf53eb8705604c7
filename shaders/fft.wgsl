// Batched complex FFT of power-of-two length N along the lines (rows or columns) of planes of
// interleaved complex f32 (vec2: re, im). One workgroup transforms one line of one plane in
// workgroup memory: load, log2 N Stockham radix-2 stages (self-sorting, ping-pong between the
// two halves of `buf`), store in place. Rows and columns differ only in the strides, so a 2-D
// transform is two dispatches.
//
// Convention (as src/cpu/fft.rs): forward X[k] = sum_n x[n] e^{-2 pi i k n / N}; inverse with
// the conjugate twiddles and a factor 1/N, so inverse(forward(x)) = x.
//
// Stage s (half-span q = 2^s) of the radix-2 Stockham recursion: butterfly i in [0, N/2) with
// k = i mod q reads a = x[i], b = x[i + N/2], twiddles b by e^{-2 pi i k / (2q)}
// (= twiddles[k N / (2q)]), and writes y[2i - k] = a + b, y[2i - k + q] = a - b.

struct Params {
    n: u32,            // points per line (power of two, <= MAX_N)
    log2n: u32,        // log2(n)
    point_stride: u32, // elements between consecutive points of a line (1: rows; plane width: columns)
    line_stride: u32,  // elements between consecutive lines (plane width: rows; 1: columns)
    plane_stride: u32, // elements per plane
    lines: u32,        // lines per plane; line indices wrap modulo it
    first_line: u32,   // line of workgroup x = 0 (workgroup x counts on from it, modulo `lines`)
    inverse: u32,      // 1: inverse transform
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> data: array<vec2<f32>>;  // [planes, ...] complex
@group(0) @binding(2) var<storage, read> twiddles: array<vec2<f32>>;    // e^{-2 pi i k / n}, k < n/2

// Invocations per workgroup; each runs N / (2 WG) butterflies per stage.
const WG: u32 = 64u;
// The line length and its log2 (= the uniform's n, log2n) as pipeline constants, so every loop
// has a known trip count and is unrolled (lavapipe runs memory accesses inside a loop lane by
// lane).
override N: u32 = 2u;
override LOG2N: u32 = 1u;
// Longest line: two N-point halves of vec2<f32> fill the 16 KiB of workgroup memory every
// adapter offers (2 * 1024 * 8 bytes).
const MAX_N: u32 = 1024u;

var<workgroup> buf: array<vec2<f32>, 2048>;

fn cmul(a: vec2<f32>, b: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x);
}

@compute @workgroup_size(64)
fn fft_lines(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let line = (p.first_line + wg.x) % p.lines;
    let base = wg.y * p.plane_stride + line * p.line_stride;
    let half = N >> 1u;
    for (var m = 0u; m < (N + WG - 1u) / WG; m++) {
        let e = lid + m * WG;
        if (e < N) { buf[e] = data[base + e * p.point_stride]; }
    }
    workgroupBarrier();
    // Conjugating the twiddle turns the forward stage into the inverse one.
    let sgn = select(1.0, -1.0, p.inverse == 1u);
    var src = 0u;
    var dst = MAX_N;
    for (var s = 0u; s < LOG2N; s++) {
        let q = 1u << s;
        let step = half >> s;
        for (var m = 0u; m < (half + WG - 1u) / WG; m++) {
            let i = lid + m * WG;
            if (i >= half) { break; }
            let k = i & (q - 1u);
            let t = twiddles[k * step];
            let a = buf[src + i];
            let b = cmul(buf[src + i + half], vec2<f32>(t.x, sgn * t.y));
            let j = (i << 1u) - k;
            buf[dst + j] = a + b;
            buf[dst + j + q] = a - b;
        }
        workgroupBarrier();
        let tmp = src;
        src = dst;
        dst = tmp;
    }
    let scale = select(1.0, 1.0 / f32(N), p.inverse == 1u);
    for (var m = 0u; m < (N + WG - 1u) / WG; m++) {
        let e = lid + m * WG;
        if (e < N) { data[base + e * p.point_stride] = buf[src + e] * scale; }
    }
}
