// Masked NCC of multi-channel templates over a multi-channel map through the frequency domain
// (the scores of template.wgsl; derivation in src/cpu/template_fft.rs). With the map's real
// planes V, V*sum_c a_c^2, V*a_c (C + 2) and the template's M, M*sum_c t_c^2, M*t_c, the
// direct kernel's sums are 2C + 4 cross-correlations:
//   n = M*V, saa = M*(V sum a^2), stt = (M sum t^2)*V, sat = sum_c (M t_c)*(V a_c),
//   sa_c = M*(V a_c), st_c = (M t_c)*V.
// Real planes travel in pairs as one complex plane (re: even plane, im: odd plane) on a
// zero-padded grid_h x grid_w grid; fft.wgsl transforms them.
//
//   pack_map       map [C, H, W] + validity [H, W] -> (C + 3) / 2 complex planes
//   pack_template  one template [C, th, tw] + mask [th, tw] -> (C + 3) / 2 complex planes of
//                  its hypothesis, placed in the common box at the grid origin so that the
//                  template's centre cell (tw/2, th/2) lands on the box centre (cx, cy); counts
//                  the mask's cells (atomic)
//   spectra        per hypothesis and pair of frequencies (k, -k): unpack both sides' pairs
//                  (Hermitian symmetry), the 2C + 4 products conj(T^)*A^ (sat summed over
//                  channels), packed in pairs -> C + 2 complex planes
//   ncc            per hypothesis and map cell: the 2C + 4 correlations (inverse-transformed
//                  spectra) at the cell minus the box centre -> the direct kernel's score
//
// With JOINT_MEANS = 1 (one mean over all channels, the flattened descriptor's NCC) only the
// channel sums sa = sum_c sa_c and st = sum_c st_c enter the score; they are sums of spectra
// products, so spectra writes 3 complex planes (n, saa | stt, sat | sa, st) whatever C.
//
// Masks and validity are indicators (value >= threshold); the overlap count n is rounded to
// the whole number it is.

struct Params {
    map_w: u32,      // map cells along x
    map_h: u32,      // map cells along y
    grid_w: u32,     // transform grid along x (an FFT length, 2^a 3^b)
    grid_h: u32,     // transform grid along y
    t_w: u32,        // pack_template: this template's width, cells
    t_h: u32,        // pack_template: this template's height
    box_w: u32,      // common template box, cells
    box_h: u32,
    cx: u32,         // box cell on the scored map cell (box_w / 2)
    cy: u32,         // (box_h / 2)
    channels: u32,   // C
    hyp: u32,        // pack_template: the hypothesis written (in this chunk); spectra / ncc: hypotheses in this chunk
    threshold: f32,  // indicator threshold of masks and validity
    min_share: f32,  // least overlap as a share of the template's mask cells
    min_weight: f32, // least overlap, cells (floor)
    first_hyp: u32,  // hypothesis index of this chunk's first (cells and scores are indexed by it)
    total_hyps: u32, // hypotheses of the whole call (the scores' length)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src0: array<f32>;
@group(0) @binding(2) var<storage, read> src1: array<f32>;
@group(0) @binding(3) var<storage, read_write> dst: array<f32>;
// pack_template only: mask cells per hypothesis.
@group(0) @binding(4) var<storage, read_write> cells: array<atomic<u32>>;

// Register arrays: up to 18 channels (two CFOG scales of 9 bins) plus the two extra planes.
const MAX_C: u32 = 18u;
const MAX_PLANES: u32 = 20u;
// The channels (= the uniform's `channels`) as a pipeline constant, so the channel loops have
// known trip counts and unroll, and the register arrays are indexed statically.
override CHANNELS: u32 = 1u;
// Variance floor: below it a side counts as flat (as template.wgsl).
const FLAT: f32 = 1e-8;
// Variance floor relative to the side's second moment (src/cpu/template.rs FLAT_RELATIVE: the
// frequency-domain scores' f32 round-off would otherwise score a flat overlap).
const FLAT_RELATIVE: f32 = 1e-4;
// 1: one mean over all channels (src/cpu/template.rs ChannelMeans::Joint); 0: per channel.
override JOINT_MEANS: u32 = 0u;

// Complex product planes per hypothesis.
fn product_planes() -> u32 {
    return select(min(CHANNELS, MAX_C) + 2u, 3u, JOINT_MEANS == 1u);
}

fn complex_planes() -> u32 {
    return (CHANNELS + 3u) / 2u;
}

// The C + 2 real planes of one side at one cell: indicator, indicator * sum of squares,
// indicator * channel c. Written as complex pairs at element `cell` of planes starting at `base`.
fn write_planes(r: ptr<function, array<f32, 20>>, base: u32, cell: u32) {
    let plane = p.grid_w * p.grid_h;
    for (var j = 0u; j < complex_planes(); j++) {
        let o = 2u * ((base + j) * plane + cell);
        dst[o] = (*r)[2u * j];
        dst[o + 1u] = (*r)[2u * j + 1u];
    }
}

// Map side: one invocation per grid cell (zeros outside the map).
@compute @workgroup_size(64)
fn pack_map(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= p.grid_w || y >= p.grid_h) { return; }
    var r: array<f32, 20>;
    for (var j = 0u; j < MAX_PLANES; j++) { r[j] = 0.0; }
    let nc = min(CHANNELS, MAX_C);
    if (x < p.map_w && y < p.map_h) {
        let m = y * p.map_w + x;
        let pm = p.map_w * p.map_h;
        let v = select(0.0, 1.0, src1[m] >= p.threshold);
        var ss = 0.0;
        for (var c = 0u; c < nc; c++) {
            let a = src0[c * pm + m];
            ss += a * a;
            r[2u + c] = v * a;
        }
        r[0] = v;
        r[1] = v * ss;
    }
    write_planes(&r, 0u, y * p.grid_w + x);
}

// Template side of hypothesis p.hyp: one invocation per box cell.
@compute @workgroup_size(64)
fn pack_template(@builtin(global_invocation_id) gid: vec3<u32>) {
    let bx = gid.x;
    let by = gid.y;
    if (bx >= p.box_w || by >= p.box_h) { return; }
    var r: array<f32, 20>;
    for (var j = 0u; j < MAX_PLANES; j++) { r[j] = 0.0; }
    let nc = min(CHANNELS, MAX_C);
    // Template cell (tx, ty) = box cell - offset, offset = box centre - template centre.
    let tx = i32(bx) - i32(p.cx) + i32(p.t_w / 2u);
    let ty = i32(by) - i32(p.cy) + i32(p.t_h / 2u);
    if (tx >= 0 && ty >= 0 && tx < i32(p.t_w) && ty < i32(p.t_h)) {
        let m = u32(ty) * p.t_w + u32(tx);
        let pt = p.t_w * p.t_h;
        let v = select(0.0, 1.0, src1[m] >= p.threshold);
        var ss = 0.0;
        for (var c = 0u; c < nc; c++) {
            let a = src0[c * pt + m];
            ss += a * a;
            r[2u + c] = v * a;
        }
        r[0] = v;
        r[1] = v * ss;
        if (v > 0.0) { atomicAdd(&cells[p.first_hyp + p.hyp], 1u); }
    }
    write_planes(&r, p.hyp * complex_planes(), by * p.grid_w + bx);
}

fn load(base: u32, cell: u32) -> vec2<f32> {
    let o = 2u * (base * p.grid_w * p.grid_h + cell);
    return vec2<f32>(src0[o], src0[o + 1u]);
}

fn load1(base: u32, cell: u32) -> vec2<f32> {
    let o = 2u * (base * p.grid_w * p.grid_h + cell);
    return vec2<f32>(src1[o], src1[o + 1u]);
}

// conj(t) * a.
fn cmul_conj(t: vec2<f32>, a: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(t.x * a.x + t.y * a.y, t.x * a.y - t.y * a.x);
}

// Spectra of the two real planes packed in z (value at k) and zm (value at -k):
// even = (z + conj(zm)) / 2, odd = (z - conj(zm)) / 2i.
fn unpack_even(z: vec2<f32>, zm: vec2<f32>) -> vec2<f32> {
    return 0.5 * vec2<f32>(z.x + zm.x, z.y - zm.y);
}

fn unpack_odd(z: vec2<f32>, zm: vec2<f32>) -> vec2<f32> {
    return 0.5 * vec2<f32>(z.y + zm.y, zm.x - z.x);
}

// One invocation per pair of frequencies k = (x, y) and -k of hypothesis z (y <= grid_h / 2;
// on the rows that are their own mirror, x <= grid_w / 2). src0: map spectra, src1: template
// spectra, dst: the C + 2 complex product planes per hypothesis. Every product is the spectrum
// of a real correlation, so its value at -k is the conjugate of its value at k: one unpacking
// and one set of products serves both frequencies.
@compute @workgroup_size(64)
fn spectra(@builtin(global_invocation_id) gid: vec3<u32>) {
    let kx = gid.x;
    let ky = gid.y;
    let h = gid.z;
    if (kx >= p.grid_w || ky > p.grid_h / 2u || h >= p.hyp) { return; }
    let mx = (p.grid_w - kx) % p.grid_w;
    let my = (p.grid_h - ky) % p.grid_h;
    // A row that is its own mirror holds both members of each pair: the lower x does the work.
    if (my == ky && mx < kx) { return; }
    let k = ky * p.grid_w + kx;
    let mk = my * p.grid_w + mx;
    // k = -k (a Nyquist or zero frequency): one store.
    let mirror = mk != k;
    let np = complex_planes();
    var a: array<vec2<f32>, 20>;
    var t: array<vec2<f32>, 20>;
    for (var j = 0u; j < np; j++) {
        let za = load(j, k);
        let zam = load(j, mk);
        a[2u * j] = unpack_even(za, zam);
        a[2u * j + 1u] = unpack_odd(za, zam);
        let zt = load1(h * np + j, k);
        let ztm = load1(h * np + j, mk);
        t[2u * j] = unpack_even(zt, ztm);
        t[2u * j + 1u] = unpack_odd(zt, ztm);
    }
    let nc = min(CHANNELS, MAX_C);
    var sat = vec2<f32>(0.0, 0.0);
    for (var c = 0u; c < nc; c++) {
        sat += cmul_conj(t[2u + c], a[2u + c]);
    }
    // Outputs in pairs g0 + i g1 (i g = (-g.y, g.x)), order n, saa, stt, sat, sa_c.., st_c..
    let out_base = h * product_planes();
    store_both(out_base, k, mk, mirror, cmul_conj(t[0], a[0]), cmul_conj(t[0], a[1]));
    store_both(out_base + 1u, k, mk, mirror, cmul_conj(t[1], a[0]), sat);
    if (JOINT_MEANS == 1u) {
        // sa = conj(M^) sum_c A_c^, st = conj(sum_c T_c^) V^.
        var sum_a = vec2<f32>(0.0, 0.0);
        var sum_t = vec2<f32>(0.0, 0.0);
        for (var c = 0u; c < nc; c++) {
            sum_a += a[2u + c];
            sum_t += t[2u + c];
        }
        store_both(out_base + 2u, k, mk, mirror, cmul_conj(t[0], sum_a), cmul_conj(sum_t, a[0]));
        return;
    }
    // 2C outputs sa_0..sa_{C-1}, st_0..st_{C-1}, two at a time.
    for (var j = 0u; j < nc; j++) {
        let i0 = 2u * j;
        let i1 = i0 + 1u;
        store_both(out_base + 2u + j, k, mk, mirror, corr_term(i0, nc, &t, &a), corr_term(i1, nc, &t, &a));
    }
}

// The pair g0 + i g1 at k and, when `mirror`, at -k (the conjugates of g0 and g1 there).
fn store_both(plane_index: u32, k: u32, mk: u32, mirror: bool, g0: vec2<f32>, g1: vec2<f32>) {
    store_pair(plane_index, k, g0, g1);
    if (mirror) {
        store_pair(plane_index, mk, vec2<f32>(g0.x, -g0.y), vec2<f32>(g1.x, -g1.y));
    }
}

// Output term q of the 2C per-channel outputs: sa_q = conj(M^) A_q^ for q < C, else
// st_{q-C} = conj(T_{q-C}^) V^.
fn corr_term(q: u32, nc: u32, t: ptr<function, array<vec2<f32>, 20>>, a: ptr<function, array<vec2<f32>, 20>>) -> vec2<f32> {
    if (q < nc) {
        return cmul_conj((*t)[0], (*a)[2u + q]);
    }
    return cmul_conj((*t)[2u + q - nc], (*a)[0]);
}

fn store_pair(plane_index: u32, k: u32, g0: vec2<f32>, g1: vec2<f32>) {
    let o = 2u * (plane_index * p.grid_w * p.grid_h + k);
    dst[o] = g0.x - g1.y;
    dst[o + 1u] = g0.y + g1.x;
}

// One invocation per map cell (x, y) of hypothesis z. src0: the inverse-transformed product
// planes (C + 2 complex per hypothesis of the chunk), src1: mask cells per hypothesis (u32
// bits), dst: scores [total_hyps, map_h, map_w] then the mask cells as f32 [total_hyps].
@compute @workgroup_size(64)
fn ncc(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    let h = gid.z;
    if (x >= p.map_w || y >= p.map_h || h >= p.hyp) { return; }
    let nc = min(CHANNELS, MAX_C);
    let pm = p.map_w * p.map_h;
    let hg = p.first_hyp + h;
    let n_cells = f32(bitcast<u32>(src1[hg]));
    if (x == 0u && y == 0u) { dst[p.total_hyps * pm + hg] = n_cells; }
    // The correlation of map cell x sits at x - centre (the template is at the grid origin).
    let gx = (x + p.grid_w - p.cx) % p.grid_w;
    let gy = (y + p.grid_h - p.cy) % p.grid_h;
    let cell = gy * p.grid_w + gx;
    let base = h * product_planes();
    let z0 = load(base, cell);
    let z1 = load(base + 1u, cell);
    let n = round(z0.x);
    let saa = z0.y;
    let stt = z1.x;
    let sat = z1.y;
    var score = -1.0;
    let min_w = max(n_cells * p.min_share, p.min_weight);
    if (n >= min_w && n > 0.0) {
        var ca = 0.0;
        var ct = 0.0;
        var cat = 0.0;
        // The divisor of the mean terms: the values the means run over.
        var nn = n;
        if (JOINT_MEANS == 1u) {
            let z2 = load(base + 2u, cell);
            ca = z2.x * z2.x;
            ct = z2.y * z2.y;
            cat = z2.x * z2.y;
            nn = n * f32(nc);
        } else {
            for (var c = 0u; c < nc; c++) {
                let sa = term(base, cell, c);
                let st = term(base, cell, nc + c);
                ca += sa * sa;
                ct += st * st;
                cat += sa * st;
            }
        }
        let va = saa - ca / nn;
        let vt = stt - ct / nn;
        let cov = sat - cat / nn;
        if (va > FLAT + FLAT_RELATIVE * saa && vt > FLAT + FLAT_RELATIVE * stt) {
            score = cov / sqrt(va * vt);
        }
    }
    dst[hg * pm + y * p.map_w + x] = score;
}

// Per-channel output q (order sa_0.., st_0..) at `cell`: real (even q) or imaginary part of
// complex plane base + 2 + q/2.
fn term(base: u32, cell: u32, q: u32) -> f32 {
    let z = load(base + 2u + q / 2u, cell);
    return select(z.y, z.x, q % 2u == 0u);
}
