// 2-D convolutions over NCHW f32 tensors (stride 1, "same" zero padding k/2) and 2x2 max-pool,
// the CNN layers of RoMa: VGG19-BN 3x3 convs, 1x1 projections and refiner convs, depthwise 5x5
// refiner convs (BatchNorm already folded into weight and bias by weights-tools/convert_roma.py).
// Weights are f32 bit patterns or packed f16 pairs (W_F16, gpu::DType::F16: element 2i in the
// low half of word i), so no SHADER_F16 is needed; activations and accumulation are f32.
//
// Row bands (gpu::conv splits maps whose bindings exceed max_storage_buffer_binding_size):
// the bound input may be a band of rows of the image and the output a band of output rows;
// output row y of the band reads input band row y + row0 + ky - pad, and rows outside the bound
// input band are the zero padding (the host includes the halo rows that exist in the image).
//
// Bindings: maxpool2x2 uses x and out only; the convolutions add weight and bias after them, so
// every entry's bindings are 0..n in order (the host binds buffers sequentially).
//
// conv2d: one invocation per (batch, block of CO_BLOCK output channels, pixel), pixels fastest.
// The invocations of one workgroup share the output-channel block, so their weight loads have
// the same address (one scalar load and a broadcast on CPU adapters such as lavapipe), while
// input loads are consecutive pixels.

struct Params {
    batch: u32,
    cin: u32,      // input channels
    cout: u32,     // output channels (= cin for depthwise and max-pool)
    h: u32,        // input height
    w: u32,        // input width
    co_groups: u32, // ceil(cout / CO_BLOCK) (conv2d only)
    out_h: u32,    // output height (h for convs, floor(h/2) for max-pool)
    out_w: u32,    // output width
    row0: u32,     // input band row of output band row 0, before the -pad of the window (0 unsplit)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> xin: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;
// [cout, cin, K, K] or [c, 1, K, K]: f32 bits, or two f16 per word (W_F16).
@group(0) @binding(3) var<storage, read> weight: array<u32>;
@group(0) @binding(4) var<storage, read> bias: array<f32>;    // [cout]

// Kernel side (odd); padding is KSIZE / 2 on every side.
override KSIZE: u32 = 3u;
// Fused ReLU after the bias (the ReLU that follows a folded BatchNorm).
override RELU: bool = false;
// Weights stored as packed f16 (RoMa's f16 checkpoints kept at half the memory).
override W_F16: bool = false;

const WG: u32 = 64u;
const CO_BLOCK: u32 = 8u;

// flat(gid, nwg), the index of a 1-D dispatch split over x and y: prelude_index.wgsl.

// Weight element i as f32.
fn wload(i: u32) -> f32 {
    if (W_F16) {
        let pair = unpack2x16float(weight[i >> 1u]);
        return select(pair.x, pair.y, (i & 1u) == 1u);
    }
    return bitcast<f32>(weight[i]);
}

fn activate(v: f32) -> f32 {
    if (RELU) {
        return max(v, 0.0);
    }
    return v;
}

@compute @workgroup_size(64)
fn conv2d(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let hw = p.h * p.w;          // input (band) plane
    let ohw = p.out_h * p.w;     // output (band) plane
    if (i >= p.batch * p.co_groups * ohw) { return; }
    let pix = i % ohw;
    let rest = i / ohw;
    let cog = rest % p.co_groups;
    let b = rest / p.co_groups;
    let y = i32(pix / p.w + p.row0);
    let x = i32(pix % p.w);
    let pad = i32(KSIZE / 2u);
    let kk = KSIZE * KSIZE;
    let wstride = p.cin * kk; // weights between output channels
    var acc: array<f32, 8>;
    var wrow: array<u32, 8>;
    for (var j = 0u; j < CO_BLOCK; j++) {
        // Channels past cout are clamped (computed and discarded) so the inner loop has no
        // lane-dependent branch.
        let co = min(cog * CO_BLOCK + j, p.cout - 1u);
        acc[j] = bias[co];
        wrow[j] = co * wstride;
    }
    for (var ci = 0u; ci < p.cin; ci++) {
        let xbase = (b * p.cin + ci) * hw;
        let wbase = ci * kk;
        for (var ky = 0u; ky < KSIZE; ky++) {
            let iy = y + i32(ky) - pad;
            if (iy < 0 || iy >= i32(p.h)) { continue; }
            for (var kx = 0u; kx < KSIZE; kx++) {
                let ix = x + i32(kx) - pad;
                if (ix < 0 || ix >= i32(p.w)) { continue; }
                let v = xin[xbase + u32(iy) * p.w + u32(ix)];
                let wo = wbase + ky * KSIZE + kx;
                for (var j = 0u; j < CO_BLOCK; j++) {
                    acc[j] += v * wload(wrow[j] + wo);
                }
            }
        }
    }
    for (var j = 0u; j < CO_BLOCK; j++) {
        let co = cog * CO_BLOCK + j;
        if (co < p.cout) {
            out[(b * p.cout + co) * ohw + pix] = activate(acc[j]);
        }
    }
}

// Depthwise (groups = channels, one filter per channel): one invocation per output element.
@compute @workgroup_size(64)
fn conv_depthwise(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let hw = p.h * p.w;          // input (band) plane
    let ohw = p.out_h * p.w;     // output (band) plane
    if (i >= p.batch * p.cout * ohw) { return; }
    let pix = i % ohw;
    let plane = i / ohw;         // b * c + ch
    let ch = plane % p.cout;
    let y = i32(pix / p.w + p.row0);
    let x = i32(pix % p.w);
    let pad = i32(KSIZE / 2u);
    let xbase = plane * hw;
    let wbase = ch * KSIZE * KSIZE;
    var acc = bias[ch];
    for (var ky = 0u; ky < KSIZE; ky++) {
        let iy = y + i32(ky) - pad;
        if (iy < 0 || iy >= i32(p.h)) { continue; }
        for (var kx = 0u; kx < KSIZE; kx++) {
            let ix = x + i32(kx) - pad;
            if (ix < 0 || ix >= i32(p.w)) { continue; }
            acc += xin[xbase + u32(iy) * p.w + u32(ix)] * wload(wbase + ky * KSIZE + kx);
        }
    }
    out[i] = activate(acc);
}

// 2x2 max-pool, stride 2, no padding, floor output size (nn.MaxPool2d(2, 2) defaults).
@compute @workgroup_size(64)
fn maxpool2x2(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let ohw = p.out_h * p.out_w;
    if (i >= p.batch * p.cout * ohw) { return; }
    let pix = i % ohw;
    let plane = i / ohw;
    let oy = pix / p.out_w;
    let ox = pix % p.out_w;
    let base = plane * p.h * p.w + (2u * oy) * p.w + 2u * ox;
    let m0 = max(xin[base], xin[base + 1u]);
    let m1 = max(xin[base + p.w], xin[base + p.w + 1u]);
    out[i] = max(m0, m1);
}
