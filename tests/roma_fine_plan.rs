//! The binding-limit plan of RoMa's fine pass at the reference's 864² with the full widths of
//! roma_models.py (`RomaWidths::full`), computed without a device: under lavapipe's 128 MiB
//! `max_storage_buffer_binding_size`, every VGG19-BN conv and max-pool, every 1×1 projection
//! and every refiner layer must either fit one binding or have a row-band plan whose bands fit
//! (`gpu::conv::conv_plan`, the function the kernels themselves follow). The stride-1 VGG maps
//! (64 × 864² × 4 B = 191 MB per image) must need bands, or the test would not test anything.

use scc_loc::gpu::conv::{conv_plan, max_pool2x2_plan, ConvPlan};
use scc_loc::matching::roma::encoder::STREAM_BAND_BYTES;
use scc_loc::matching::roma::random::RomaWidths;
use scc_loc::matching::roma::refiner::REFINER_BAND_BYTES;

/// lavapipe's `max_storage_buffer_binding_size` (Mesa 22.3, `sccloc info`).
const LAVAPIPE_BINDING: u64 = 128 << 20;
/// The reference's fine size (model_zoo `upsample_res = 864`).
const FINE: usize = 864;
/// Symmetric matching: A→B and B→A in one batch.
const BATCH: usize = 2;
/// VGG19-BN convs per stage (strides 1, 2, 4, 8), as `encoder::VGG_STAGES`.
const STAGE_CONVS: [usize; 4] = [2, 2, 4, 4];

fn mb(b: usize) -> f64 {
    b as f64 / 1e6
}

/// Checks a plan: it exists, and a layer whose input or output exceeds the limit is banded
/// with bands that fit. Returns whether it is banded.
fn check(what: &str, plan: Option<ConvPlan>, in_bytes: usize, out_bytes: usize) -> bool {
    let plan = plan.unwrap_or_else(|| panic!("{what}: no band fits {LAVAPIPE_BINDING} B"));
    let big = in_bytes as u64 > LAVAPIPE_BINDING || out_bytes as u64 > LAVAPIPE_BINDING;
    match plan {
        ConvPlan::Whole => {
            assert!(!big, "{what}: {:.1} / {:.1} MB planned as one binding", mb(in_bytes), mb(out_bytes));
            eprintln!("{what}: in {:.1} MB, out {:.1} MB, one binding", mb(in_bytes), mb(out_bytes));
            false
        }
        ConvPlan::Bands { images, rows, input_bytes, output_bytes } => {
            assert!(big, "{what}: banded although it fits");
            assert!(input_bytes <= LAVAPIPE_BINDING && output_bytes <= LAVAPIPE_BINDING, "{what}: bands {input_bytes} / {output_bytes} B");
            eprintln!(
                "{what}: in {:.1} MB, out {:.1} MB, bands of {rows} rows × {images} image(s) ({:.1} / {:.1} MB)",
                mb(in_bytes),
                mb(out_bytes),
                input_bytes as f64 / 1e6,
                output_bytes as f64 / 1e6
            );
            true
        }
    }
}

#[test]
fn fine_pass_at_864_fits_lavapipe_bindings() {
    let w = RomaWidths::full();
    let f = 4; // f32 activations
    let mut banded = Vec::new();
    // VGG19-BN on [A; B] at 864².
    let (mut cin, mut side, mut layer) = (3usize, FINE, 0usize);
    let mut pyramid = 0usize;
    for (stage, &n) in STAGE_CONVS.iter().enumerate() {
        if stage > 0 {
            let what = format!("vgg maxpool before stride {}", 1 << stage);
            let (i, o) = (BATCH * cin * side * side * f, BATCH * cin * (side / 2) * (side / 2) * f);
            if check(&what, max_pool2x2_plan([BATCH, cin, side, side], LAVAPIPE_BINDING), i, o) {
                banded.push(what);
            }
            side /= 2;
        }
        for _ in 0..n {
            let cout = w.vgg_channels[layer];
            let what = format!("vgg conv {layer} {cin}->{cout} at {side}²");
            let (i, o) = (BATCH * cin * side * side * f, BATCH * cout * side * side * f);
            if check(&what, conv_plan([BATCH, cin, side, side], cout, 3, false, LAVAPIPE_BINDING), i, o) {
                banded.push(what);
            }
            cin = cout;
            layer += 1;
        }
        pyramid += BATCH * cin * side * side * f;
    }
    eprintln!("fine VGG pyramid of [A; B] (strides 1, 2, 4, 8): {:.1} MB", mb(pyramid));
    assert!(banded.iter().any(|s| s.starts_with("vgg conv 1 64->64 at 864")), "the stride-1 conv must need bands: {banded:?}");
    // The decoder's fine scales 8, 4, 2, 1: projection of each image batch, then the refiner,
    // whose batch is split into chunks of one image when the concatenated input needs it.
    for &(s, pin, pout) in w.proj.iter().filter(|p| p.0 <= 8) {
        let side = FINE / s;
        let what = format!("proj {s} {pin}->{pout}");
        check(&what, conv_plan([BATCH, pin, side, side], pout, 1, false, LAVAPIPE_BINDING), BATCH * pin * side * side * f, BATCH * pout * side * side * f);
        let rf = w.refiners.iter().find(|r| r.scale == s).unwrap();
        let c = w.refiner_channels(rf);
        let item = c * side * side * f;
        let chunk = ((LAVAPIPE_BINDING / item as u64) as usize).clamp(1, BATCH);
        assert!(item as u64 <= LAVAPIPE_BINDING, "refiner {s}: one image's input {c}×{side}² is {:.1} MB", mb(item));
        let shape = [chunk, c, side, side];
        check(&format!("refiner {s} depthwise 5x5 ({chunk} image(s))"), conv_plan(shape, c, 5, true, LAVAPIPE_BINDING), chunk * item, chunk * item);
        check(&format!("refiner {s} 1x1 {c}->{c}"), conv_plan(shape, c, 1, false, LAVAPIPE_BINDING), chunk * item, chunk * item);
    }
}

/// Device memory of the matcher's weights with `--weights-f16` (RoMa 222.7 MB + DINOv2
/// ViT-L/14 617.9 MB), measured by `sccloc bench roma --weights-f16` (docs/benchmarks.md, "f16
/// weight storage"); it does not depend on the resolution.
const F16_WEIGHTS_BYTES: usize = 840_600_000;
/// The paper's peak for one match (SCC-Loc, 1174.7 MB).
const PAPER_PEAK_BYTES: usize = 1_174_700_000;
/// The reference's coarse size (`coarse_res = 560`).
const COARSE: usize = 560;
/// lavapipe's `max_texture_dimension_2d`: the CPU adapter's 1×1 convs run as `matmul_sg` while
/// the padded column count fits it (src/matching/roma/refiner.rs `pointwise_into`).
const LAVAPIPE_TEXTURE: usize = 16384;
/// matmul_sg's row and column tile (src/gpu/matmul.rs `SG_ROWS`, `SG_COLS`).
const SG_TILE: usize = 32;

/// `(name, peak bytes, live set at the peak)` of a phase of [`Mem`].
type Phase = (String, usize, Vec<(String, usize)>);

/// A live-set model of the device allocations, in the order the code makes and drops them.
#[derive(Default)]
struct Mem {
    live: std::collections::BTreeMap<usize, (String, usize)>,
    next: usize,
    cur: usize,
    peak: usize,
    /// `(phase, peak bytes, live set at that peak)` of the phases ended by [`Mem::phase`].
    phases: Vec<Phase>,
    phase_peak: usize,
    phase_live: Vec<(String, usize)>,
}

impl Mem {
    fn alloc(&mut self, name: impl Into<String>, bytes: usize) -> usize {
        self.next += 1;
        self.live.insert(self.next, (name.into(), bytes));
        self.cur += bytes;
        if self.cur > self.phase_peak {
            self.phase_peak = self.cur;
            self.phase_live = self.live.values().cloned().collect();
        }
        self.peak = self.peak.max(self.cur);
        self.next
    }
    /// Ends a phase: its peak is recorded and the next phase's starts from what is live.
    fn phase(&mut self, name: &str) {
        self.phases.push((name.to_string(), self.phase_peak, std::mem::take(&mut self.phase_live)));
        self.phase_peak = self.cur;
        self.phase_live = self.live.values().cloned().collect();
    }
    fn free(&mut self, id: usize) {
        let (_, b) = self.live.remove(&id).expect("freed twice");
        self.cur -= b;
    }
}

/// Which kernels the code picks: lavapipe (128 MiB bindings, 1×1 convs as matmul_sg with its
/// packed textures while the columns fit a texture, else the banded direct conv) or a GPU whose
/// bindings hold every map (1×1 convs as matmul_tiled, no textures, no bands).
#[derive(Clone, Copy)]
struct Adapter {
    binding: u64,
    cpu: bool,
}

const F: usize = 4; // f32 activations

/// Band scratch of a conv / pool layer, allocated and freed around it.
fn scratch(m: &mut Mem, what: &str, plan: Option<ConvPlan>) {
    if let Some(ConvPlan::Bands { input_bytes, output_bytes, .. }) = plan {
        let (a, b) = (m.alloc(format!("{what} input band"), input_bytes as usize), m.alloc(format!("{what} output band"), output_bytes as usize));
        m.free(a);
        m.free(b);
    }
}

/// `pointwise_into_as` of `[n, cin, rows × cols]` to `cout` channels into an output the caller
/// holds (f16 weights: widened to f32 for the matmul, then copied per item when n > 1).
/// `whole_hw`: the cells of the whole map, which choose the path (a band's 1×1 convs take the
/// whole map's, `Projection::forward_band` and the refiner's `Paths`).
#[allow(clippy::too_many_arguments)]
fn pointwise(m: &mut Mem, ad: Adapter, what: &str, n: usize, cin: usize, cout: usize, (rows, cols): (usize, usize), whole_hw: usize) {
    let hw = rows * cols;
    let padded = hw.div_ceil(SG_TILE) * SG_TILE;
    let whole_cols = whole_hw.div_ceil(SG_TILE) * SG_TILE;
    let binds = (n * cin.max(cout) * whole_hw * F) as u64 <= ad.binding;
    if (ad.cpu && whole_cols > LAVAPIPE_TEXTURE) || !binds {
        scratch(m, what, conv_plan([n, cin, rows, cols], cout, 1, false, ad.binding));
        return;
    }
    let mut tmp = vec![m.alloc(format!("{what} weight f32"), cout * cin * F)];
    if n > 1 {
        tmp.push(m.alloc(format!("{what} weight per item"), n * cout * cin * F));
    }
    if ad.cpu {
        let kp = cin.div_ceil(4) * 4;
        tmp.push(m.alloc(format!("{what} matmul_sg a texture"), kp * n * cout.div_ceil(SG_TILE) * SG_TILE * F));
        tmp.push(m.alloc(format!("{what} matmul_sg b texture"), kp * n * padded * F));
    }
    for t in tmp {
        m.free(t);
    }
}

/// How the matcher runs: the adapter, f16 storage of the projected levels
/// (`RomaMatcher::with_f16_pyramids`, on with f16 weights) and the refiners' row-band budget
/// (`refiner::REFINER_BAND_BYTES`; `u64::MAX`: whole maps).
#[derive(Clone, Copy)]
struct Run {
    ad: Adapter,
    f16_pyramids: bool,
    band_bytes: u64,
    /// VGG stream-band budget (`encoder::STREAM_BAND_BYTES`).
    stream_bytes: u64,
}

/// Bytes of a projected level `[1, c, side, side]` as stored (f16 when the mode is on and the
/// width even, `encoder::VggEncoder::forward_projected`).
fn level_bytes(run: Run, c: usize, side: usize) -> usize {
    c * side * side * if run.f16_pyramids && side.is_multiple_of(2) { 2 } else { F }
}

/// `refiner::refiner_band_rows`: rows per band of a map of `h` rows.
fn band_rows(h: usize, halo: usize, row_bytes: u64, band_bytes: u64) -> usize {
    if row_bytes.saturating_mul(h as u64) <= band_bytes {
        return h;
    }
    let most = ((band_bytes / row_bytes.max(1)) as usize).saturating_sub(2 * halo).max(1);
    if most + 2 * halo >= h {
        return h;
    }
    h.div_ceil(h.div_ceil(most))
}

/// Projected levels of one image: stride → (allocation, channels, stored f16).
type Levels = std::collections::BTreeMap<usize, (usize, usize, bool)>;

/// VGG19-BN on the two images of the prepared `[2, 3, size²]` batch `input`, one image at a
/// time (encoder.rs `forward_projected` as model.rs `projected_pyramids` calls it): each level
/// projected at once (f16 in f16 mode when the width is even), stages past `run.stream_bytes`
/// streamed in row bands; `input` released once image B is sliced out of it.
fn vgg_pyramids(m: &mut Mem, run: Run, size: usize, input: usize) -> [Levels; 2] {
    let (ad, w) = (run.ad, RomaWidths::full());
    let mut pyr = [Levels::new(), Levels::new()];
    for (i, levels) in pyr.iter_mut().enumerate() {
        let img = m.alloc(format!("image {i} slice"), 3 * size * size * F);
        if i == 1 {
            m.free(input);
        }
        let (mut x, mut cin, mut side, mut layer, mut pooled) = (img, 3usize, size, 0usize, false);
        for (stage, &n) in STAGE_CONVS.iter().enumerate() {
            if stage > 0 && !pooled {
                let out = m.alloc(format!("image {i} maxpool out"), cin * (side / 2) * (side / 2) * F);
                scratch(m, "maxpool", max_pool2x2_plan([1, cin, side, side], ad.binding));
                m.free(x);
                x = out;
                side /= 2;
            }
            let couts = &w.vgg_channels[layer..layer + n];
            let cout = couts[n - 1];
            let s = 1 << stage;
            let pout = w.proj.iter().find(|p| p.0 == s).unwrap().2;
            if (cout * side * side * F) as u64 > run.stream_bytes && side >= 4 {
                // Streamed stage (encoder.rs `stream_stage`): bands of the input through the
                // convs; the band's projection and pool rows kept, full maps never built.
                let cmax = couts.iter().copied().max().unwrap().max(cin);
                let halo = n.div_ceil(2) * 2;
                let most = ((run.stream_bytes / (cmax * side * F) as u64) as usize).saturating_sub(2 * halo).max(2) / 2 * 2;
                let rows = (side.div_ceil(side.div_ceil(most)).div_ceil(2) * 2).max(2);
                let p = m.alloc(format!("image {i} proj {s}"), level_bytes(run, pout, side));
                let next = (stage + 1 < STAGE_CONVS.len()).then(|| m.alloc(format!("image {i} maxpool out"), cout * (side / 2) * (side / 2) * F));
                let mut r0 = 0;
                while r0 < side {
                    let r1 = (r0 + rows).min(side);
                    let hb = (r1 + halo).min(side) - r0.saturating_sub(halo);
                    let mut y = m.alloc(format!("stream input band [1, {cin}, {hb}, {side}]"), cin * hb * side * F);
                    let mut ci = cin;
                    for (j, &co) in couts.iter().enumerate() {
                        let out = m.alloc(format!("stream conv {} band [1, {co}, {hb}, {side}]", layer + j), co * hb * side * F);
                        scratch(m, "stream conv", conv_plan([1, ci, hb, side], co, 3, false, ad.binding));
                        m.free(y);
                        y = out;
                        ci = co;
                    }
                    let pb = m.alloc("stream proj band", pout * hb * side * F);
                    pointwise(m, ad, &format!("proj {s} band"), 1, cout, pout, (hb, side), side * side);
                    m.free(pb);
                    if next.is_some() {
                        let pl = m.alloc("stream pool band", cout * (hb / 2) * (side / 2) * F);
                        m.free(pl);
                    }
                    m.free(y);
                    r0 = r1;
                }
                if let Some(next) = next {
                    if x != img {
                        m.free(x);
                    }
                    x = next;
                    side /= 2;
                }
                pooled = true;
                levels.insert(s, (p, pout, run.f16_pyramids && side.is_multiple_of(2)));
            } else {
                for &co in couts {
                    let out = m.alloc(format!("image {i} vgg conv {layer} out [1, {co}, {side}²]"), co * side * side * F);
                    scratch(m, &format!("vgg conv {layer}"), conv_plan([1, cin, side, side], co, 3, false, ad.binding));
                    if x != img {
                        m.free(x);
                    }
                    x = out;
                    cin = co;
                    layer += 1;
                }
                let p32 = m.alloc(format!("image {i} proj {s} f32"), pout * side * side * F);
                pointwise(m, ad, &format!("proj {s}"), 1, cin, pout, (side, side), side * side);
                let p = if run.f16_pyramids && side.is_multiple_of(2) {
                    let p = m.alloc(format!("image {i} proj {s}"), level_bytes(run, pout, side));
                    m.free(p32);
                    p
                } else {
                    p32
                };
                levels.insert(s, (p, pout, run.f16_pyramids && side.is_multiple_of(2)));
                pooled = false;
                continue;
            }
            cin = cout;
            layer += n;
        }
        if x != img {
            m.free(x);
        }
        m.free(img);
    }
    pyr
}

/// The decoder's refiners at `scales` (side of each scale's map: `side_of`), one image at a
/// time on (A, B) and (B, A) of the two projected pyramids (decoder.rs `run`, `PerImage`), each
/// in row bands past `run.band_bytes` (refiner.rs `forward_chunk`: y widened whole when f16, x
/// and the flow sliced per band with an 18-row halo); `fc` the batch's flow and certainty at
/// the first scale. Every scale's output is kept (the decoder returns them).
fn refiners(m: &mut Mem, run: Run, side_of: &dyn Fn(usize) -> usize, scales: &[usize], mut pyr: [Levels; 2], fc: usize) {
    let (ad, w) = (run.ad, RomaWidths::full());
    let hw = |s: usize| side_of(s) * side_of(s);
    let mut fc = fc;
    for (k, &s) in scales.iter().enumerate() {
        let ((fa, feat, f16), (fb, _, _)) = (pyr[0].remove(&s).unwrap(), pyr[1].remove(&s).unwrap());
        let side = side_of(s);
        let rf = w.refiners.iter().find(|r| r.scale == s).unwrap();
        let c = w.refiner_channels(rf);
        let (e, taps) = (rf.disp_emb_dim, rf.local_corr_radius.map(|r| (2 * r + 1) * (2 * r + 1)));
        let delta = m.alloc(format!("refiner {s} delta"), 2 * 3 * hw(s) * F);
        // One image at a time, (A, B) then (B, A), reading the pyramids in place.
        for _ in 0..2 {
            let fs = m.alloc("flow slice", 2 * hw(s) * F);
            let yf = f16.then(|| m.alloc(format!("refiner {s} y widened [1, {feat}, {side}²]"), feat * hw(s) * F));
            let rows = band_rows(side, (rf.hidden_blocks + 1) * 2, (c * side * F) as u64, run.band_bytes);
            let out = (rows < side).then(|| m.alloc("refiner out", 3 * hw(s) * F));
            let mut result = None;
            let mut r0 = 0;
            while r0 < side {
                let r1 = (r0 + rows).min(side);
                let whole = rows >= side;
                let halo = (rf.hidden_blocks + 1) * 2;
                let (i0, i1) = (r0.saturating_sub(halo), (r1 + halo).min(side));
                let hb = i1 - i0;
                let cells = hb * side;
                // x rows as f32 (the level itself when whole and f32), the flow rows.
                let xb = (!whole || yf.is_some()).then(|| m.alloc(format!("refiner {s} x band [1, {feat}, {hb}, {side}]"), feat * cells * F));
                let fb = (!whole).then(|| m.alloc("flow band", 2 * cells * F));
                let x_hat = m.alloc(format!("refiner {s} x_hat"), feat * cells * F);
                let disp = m.alloc("displacement", 2 * cells * F);
                let emb = m.alloc("disp emb", e * cells * F);
                pointwise(m, ad, "disp_emb", 1, 2, e, (hb, side), hw(s));
                m.free(disp);
                let corr = taps.map(|t| m.alloc("local corr", t * cells * F));
                let d = m.alloc(format!("refiner {s} input d [1, {c}, {hb}, {side}]"), c * cells * F);
                for t in [xb, fb, Some(x_hat), Some(emb), corr].into_iter().flatten() {
                    m.free(t);
                }
                let t = m.alloc(format!("refiner {s} hidden t [1, {c}, {hb}, {side}]"), c * cells * F);
                scratch(m, "depthwise", conv_plan([1, c, hb, side], c, 5, true, ad.binding));
                pointwise(m, ad, &format!("refiner {s} 1x1"), 1, c, c, (hb, side), hw(s));
                m.free(t);
                let o = m.alloc("out_conv", 3 * cells * F);
                pointwise(m, ad, "out_conv", 1, c, 3, (hb, side), hw(s));
                m.free(d);
                if whole {
                    result = Some(o);
                } else {
                    m.free(o);
                }
                r0 = r1;
            }
            // The refiner's result (written into delta, then released), y widened, the slice.
            for t in [result, out, yf].into_iter().flatten() {
                m.free(t);
            }
            m.free(fs);
        }
        m.free(fa);
        m.free(fb);
        // refine_update into new tensors (kept: the decoder returns every scale), then the
        // resize; this scale's delta and input flow are released at the end of the iteration.
        m.alloc(format!("stride {s} flow + certainty"), 2 * 3 * hw(s) * F);
        let next = scales.get(k + 1).map(|&n| m.alloc("flow + certainty resized", 2 * 3 * hw(n) * F));
        m.free(delta);
        m.free(fc);
        if let Some(n) = next {
            fc = n;
        }
    }
}

/// One symmetric match's fine pass at `fine`² after a `coarse`² coarse pass, full widths, as
/// src/matching/roma/{model,encoder,decoder,refiner}.rs allocate it in `match_images`: the
/// coarse pass's input released after its VGG and its outputs kept at stride 16 only (the
/// stride-1 one resized to the fine stride-8 grid first);
/// VGG19-BN one image at a time with each level projected at once (raw level dropped; stages
/// past `STREAM_BAND_BYTES` streamed in row bands; levels narrowed to f16 in f16 mode, a
/// streamed stage band by band), the fine input released once image B is sliced out of it;
/// then the decoder's refiners 8..1 one image at a time on (A, B) and (B, A) of the two
/// projected pyramids, each in row bands past `run.band_bytes` (y widened whole when f16, x
/// and the flow sliced per band with an 18-row halo). Returns the model (weights not in it).
fn fine_pass(run: Run, coarse: usize, fine: usize) -> Mem {
    let mut m = Mem::default();
    // Held through the fine pass: the coarse outputs at strides 1 and 16 (flow and certainty
    // of the batch, 2·(2 + 1)·h·w values each).
    // (The "16" level is DINOv2's token grid, coarse / 14 per side.) The stride-1 one is
    // resized to the fine stride-8 grid and released before the fine VGG.
    m.alloc("coarse outputs (stride 16)", 2 * 3 * (coarse / 14) * (coarse / 14) * F);
    let c1 = m.alloc("coarse outputs (stride 1)", 2 * 3 * coarse * coarse * F);
    m.alloc("coarse stride 1 resized to fine stride 8", 2 * 3 * (fine / 8) * (fine / 8) * F);
    m.free(c1);
    // DinoV2's interpolated position embedding for the coarse grid, cached in the backbone
    // after its first forward (not in the weights' bytes).
    m.alloc("DINOv2 pos_embed cache", (coarse / 14) * (coarse / 14) * 1024 * F);
    let input = m.alloc("fine input [2, 3, 864²]", 2 * 3 * fine * fine * F);
    let pyr = vgg_pyramids(&mut m, run, fine, input);
    m.phase("fine VGG + projections");
    // Decoder, scales 8, 4, 2, 1; flow and certainty of the batch resized to each scale.
    let fc = m.alloc("flow + certainty in", 2 * 3 * (fine / 8) * (fine / 8) * F);
    refiners(&mut m, run, &|s| fine / s, &[8, 4, 2, 1], pyr, fc);
    m.phase("fine decoder (refiners 8..1)");
    m
}

/// matmul.rs `matmul` of `a` `[batch, rows, k]` by `b` (`[n, k]` with trans_b, or batched
/// `[batch, ..]`) into a new `[batch, rows, n]`: on lavapipe matmul_sg packs both operands into
/// f32 textures for the call (a: k × batch·rows, b: k × n per batched item; a 2-D `b`
/// flattens a's batch into rows, `geometry`). Returns the output.
#[allow(clippy::too_many_arguments)]
fn matmul(m: &mut Mem, ad: Adapter, what: &str, batch: usize, rows: usize, k: usize, n: usize, b_batched: bool) -> usize {
    let out = m.alloc(format!("{what} out [{batch}, {rows}, {n}]"), batch * rows * n * F);
    if ad.cpu {
        let kp = k.div_ceil(4) * 4;
        let pad = |x: usize| x.div_ceil(SG_TILE) * SG_TILE;
        let (a_rows, b_items) = if b_batched { (batch * pad(rows), batch) } else { (pad(batch * rows), 1) };
        let ta = m.alloc(format!("{what} matmul_sg a texture"), kp * a_rows * F);
        let tb = m.alloc(format!("{what} matmul_sg b texture"), kp * b_items * pad(n) * F);
        m.free(ta);
        m.free(tb);
    }
    out
}

/// DINOv2 ViT-L/14 width, MLP hidden width and blocks (dinov2.rs `vit_l14`).
const VIT_DIM: usize = 1024;
const VIT_HIDDEN: usize = 4096;
const VIT_DEPTH: usize = 24;
const VIT_HEADS: usize = 16;
/// DINOv2's patch side.
const PATCH: usize = 14;
/// RoMa's transformer decoder (roma_models.py): 5 blocks of 1024 (gp_dim + feat_dim) with
/// 8 heads and MLP ratio 4, to 64² anchor classes + 1 certainty logit.
const DEC_HEADS: usize = 8;

/// One DINOv2 block on `x` `[2, t, D]` (dinov2.rs `block`: LayerNorm, qkv, attention, proj,
/// LayerScale residual, LayerNorm, fc1 + GELU, fc2, residual); returns the new tokens (the
/// caller frees `x`).
/// DINOv2's `residual`: the layer-scaled branch (freed) and the new stream (kept).
fn residual(m: &mut Mem, what: &str, tok: usize) -> usize {
    let sc = m.alloc("layerscale", tok);
    let out = m.alloc(what, tok);
    m.free(sc);
    out
}

/// One ViT block on the token stream (the caller frees its input).
fn vit_block(m: &mut Mem, ad: Adapter, t: usize) -> usize {
    let (b, d) = (2, VIT_DIM);
    let tok = b * t * d * F;
    let h = m.alloc("vit norm1", tok);
    let qkv = matmul(m, ad, "vit qkv", b, t, d, 3 * d, false);
    m.free(h);
    let a = m.alloc("vit attention out", tok);
    let ml = m.alloc("attention m,l", b * t * VIT_HEADS * 2 * F);
    m.free(ml);
    m.free(qkv);
    let o = matmul(m, ad, "vit proj", b, t, d, d, false);
    m.free(a);
    let x1 = residual(m, "vit x + attn", tok);
    m.free(o);
    let h = m.alloc("vit norm2", tok);
    let hid = matmul(m, ad, "vit fc1", b, t, d, VIT_HIDDEN, false);
    m.free(h);
    let f = matmul(m, ad, "vit fc2", b, t, VIT_HIDDEN, d, false);
    m.free(hid);
    let out = residual(m, "vit x + mlp", tok);
    m.free(f);
    m.free(x1);
    out
}

/// The coarse pass of one symmetric match at `coarse`² (fine pass at `fine`² after it), full
/// widths, f16 weights, as `match_images` runs it: both prepared inputs held; DINOv2 ViT-L/14
/// on `[A; B]` (dinov2.rs `forward`, one chunk), its patch tokens to NCHW; the VGG pyramids
/// (coarse input released after image B's slice) with the tokens held until they are projected
/// per image after the VGG; the decoder at 16: the `[A; B]` / `[B; A]` stride-16 stacks, the GP
/// (coarse.rs `gp_forward`: kernels, per-image Cholesky solve, posterior mean) and the
/// transformer decoder (`decoder_logits`), then the refiners 16..1. Preprocessing (both
/// inputs built from the 8-bit images) is not in it. Returns the model (weights not in it).
fn coarse_pass(run: Run, coarse: usize, fine: usize) -> Mem {
    let ad = run.ad;
    let w = RomaWidths::full();
    let mut m = Mem::default();
    let input = m.alloc("coarse input [2, 3, 560²]", 2 * 3 * coarse * coarse * F);
    m.alloc("fine input [2, 3, 864²]", 2 * 3 * fine * fine * F);
    // DINOv2.
    let g = coarse / PATCH;
    let (n, t, d) = (g * g, g * g + 1, VIT_DIM);
    m.alloc("DINOv2 pos_embed cache", n * d * F);
    let out_patch = m.alloc("x_norm_patchtokens", 2 * n * d * F);
    let cols = m.alloc("im2col", 2 * n * 3 * PATCH * PATCH * F);
    let emb = matmul(&mut m, ad, "patch_embed", 2, n, 3 * PATCH * PATCH, d, false);
    m.free(cols);
    // `emb = add(&patches, &pos)`, then the patch embedding is released.
    let emb2 = m.alloc("patch_embed + pos", 2 * n * d * F);
    m.free(emb);
    let mut xt = m.alloc("tokens", 2 * t * d * F);
    m.free(emb2);
    for _ in 0..VIT_DEPTH {
        let next = vit_block(&mut m, ad, t);
        m.free(xt);
        xt = next;
    }
    let xn = m.alloc("vit final norm", 2 * t * d * F);
    m.free(xt);
    m.free(xn);
    let tokens = m.alloc("DINOv2 tokens NCHW [2, 1024, 40²]", 2 * d * n * F);
    m.free(out_patch);
    m.phase("DINOv2");
    // VGG, then the stride-16 level of each image (f32).
    let mut pyr = vgg_pyramids(&mut m, run, coarse, input);
    let p16 = w.proj[0].2;
    let slices = [m.alloc("tokens of A", d * n * F), m.alloc("tokens of B", d * n * F)];
    m.free(tokens);
    for (i, sl) in slices.into_iter().enumerate() {
        let p = m.alloc(format!("image {i} proj 16"), p16 * n * F);
        pointwise(&mut m, ad, "proj 16", 1, d, p16, (g, g), n);
        pyr[i].insert(16, (p, p16, false));
        let _ = sl;
    }
    for sl in slices {
        m.free(sl);
    }
    m.phase("coarse VGG + projections");
    // Global matcher on the stride-16 stacks [A; B] and [B; A].
    let (gp_dim, dim) = (w.gp_dim, w.decoder_dim());
    let stacks = [m.alloc("stride-16 stack [A; B]", 2 * p16 * n * F), m.alloc("stride-16 stack [B; A]", 2 * p16 * n * F)];
    let x = m.alloc("gp x tokens", 2 * n * p16 * F);
    let y = m.alloc("gp y tokens", 2 * n * p16 * F);
    let k_yy = matmul(&mut m, ad, "gp K_yy", 2, n, p16, n, true);
    let k_xy = matmul(&mut m, ad, "gp K_xy", 2, n, p16, n, true);
    m.free(x);
    m.free(y);
    let basis = m.alloc("gp basis", n * gp_dim * F);
    let l = m.alloc("gp cholesky", n * n * F);
    let sol = m.alloc("gp solve", n * gp_dim * F);
    let coef = m.alloc("gp coef", 2 * n * gp_dim * F);
    for t in [k_yy, l, sol, basis] {
        m.free(t);
    }
    let mu = matmul(&mut m, ad, "gp mean", 2, n, n, gp_dim, true);
    let gp = m.alloc("gp out NCHW", 2 * gp_dim * n * F);
    m.free(mu);
    m.free(coef);
    m.free(k_xy);
    let mut x = m.alloc("decoder tokens", 2 * n * dim * F);
    for _ in 0..w.decoder_blocks {
        let hn = m.alloc("decoder norm1", 2 * n * dim * F);
        let qkv = matmul(&mut m, ad, "decoder qkv", 2, n, dim, 3 * dim, false);
        m.free(hn);
        let a = m.alloc("decoder attention out", 2 * n * dim * F);
        let ml = m.alloc("attention m,l", 2 * n * DEC_HEADS * 2 * F);
        m.free(ml);
        m.free(qkv);
        let o = matmul(&mut m, ad, "decoder proj", 2, n, dim, dim, false);
        m.free(a);
        let x1 = m.alloc("decoder x + attn", 2 * n * dim * F);
        m.free(x);
        m.free(o);
        let hn = m.alloc("decoder norm2", 2 * n * dim * F);
        let hid = matmul(&mut m, ad, "decoder fc1", 2, n, dim, w.decoder_mlp_hidden, false);
        m.free(hn);
        let f = matmul(&mut m, ad, "decoder fc2", 2, n, w.decoder_mlp_hidden, dim, false);
        m.free(hid);
        x = m.alloc("decoder x + mlp", 2 * n * dim * F);
        m.free(x1);
        m.free(f);
    }
    let classes = w.cls_to_coord_res * w.cls_to_coord_res;
    let logits = matmul(&mut m, ad, "decoder to_out", 2, n, dim, classes + 1, false);
    m.free(x);
    m.free(gp);
    let fc = m.alloc("stride-16 flow + certainty", 2 * 3 * n * F);
    m.free(logits);
    for st in stacks {
        m.free(st);
    }
    m.phase("coarse global matcher (GP + transformer)");
    refiners(&mut m, run, &|s| if s == 16 { g } else { coarse / s }, &[16, 8, 4, 2, 1], pyr, fc);
    m.phase("coarse refiners 16..1");
    m
}

/// The refiner band budget of the measured check at 56 / 256 (docs/benchmarks.md,
/// `sccloc bench roma --refiner-band-bytes`): the stride-4 refiner (9.3 MB map, 64 rows) runs
/// in 3 bands of at most 58 rows and the stride-2 one in 2, so the peak is a band's (stride 8,
/// 32 rows, cannot band with an 18-row halo).
const SMALL_BAND_BYTES: u64 = 8_650_752;

/// Activations the peak may hold so that, with the f16 weights, one match stays below the
/// paper's 1174.7 MB.
const ACTIVATIONS_BUDGET: usize = PAPER_PEAK_BYTES - F16_WEIGHTS_BYTES;

/// The computed peak of one symmetric match at the reference's 560 / 864 with full widths and
/// f16 weights, as the matcher runs by default with them (f16 projected pyramids, refiner row
/// bands of `REFINER_BAND_BYTES`): the fine pass dominates; the coarse pass (DINOv2, VGG, GP,
/// transformer decoder, refiners 16..1; `coarse_pass`) is computed too and asserted below it. Printed for docs/benchmarks.md; the bounds pin the model to what the code does
/// now (a change that grows the fine pass's live set fails here), and assert the paper's
/// target: activations below 1174.7 − 840.6 MB. The f32-pyramid and unbanded variants are
/// printed for comparison.
#[test]
fn computed_peak_of_one_symmetric_match_at_560_864() {
    let lavapipe = Adapter { binding: LAVAPIPE_BINDING, cpu: true };
    let gpu = Adapter { binding: 4 << 30, cpu: false };
    let default = |ad| Run { ad, f16_pyramids: true, band_bytes: REFINER_BAND_BYTES, stream_bytes: STREAM_BAND_BYTES };
    for (name, ad, bound) in
        [("lavapipe (128 MiB bindings, matmul_sg)", lavapipe, 300_000_000usize), ("GPU (bindings ≥ every map, matmul_tiled)", gpu, 280_000_000)]
    {
        let m = fine_pass(default(ad), COARSE, FINE);
        assert_eq!(m.cur, m.live.values().map(|v| v.1).sum::<usize>());
        eprintln!(
            "{name}: fine-pass activations peak {:.1} MB; with f16 weights {:.1} MB (paper {:.1} MB)",
            mb(m.peak),
            mb(m.peak + F16_WEIGHTS_BYTES),
            mb(PAPER_PEAK_BYTES)
        );
        for (phase, b, live) in &m.phases {
            eprintln!("  {phase}: peak {:.1} MB of activations; live then:", mb(*b));
            for (what, b) in live {
                eprintln!("    {:7.1} MB  {what}", mb(*b));
            }
        }
        assert!(m.peak <= bound && bound < ACTIVATIONS_BUDGET, "{name}: computed activations {:.1} MB above {:.1} MB", mb(m.peak), mb(bound));
        for (what, run) in [
            ("f32 pyramids", Run { f16_pyramids: false, ..default(ad) }),
            ("no refiner bands", Run { band_bytes: u64::MAX, ..default(ad) }),
            ("neither", Run { f16_pyramids: false, band_bytes: u64::MAX, ..default(ad) }),
        ] {
            let m = fine_pass(run, COARSE, FINE);
            eprintln!(
                "  {name}, {what}: fine-pass activations peak {:.1} MB ({})",
                mb(m.peak),
                m.phases.iter().map(|(p, b, _)| format!("{p} {:.1}", mb(*b))).collect::<Vec<_>>().join(", ")
            );
        }
    }
    // The coarse pass, for the whole match's peak.
    for (name, ad) in [("lavapipe", lavapipe), ("GPU", gpu)] {
        let c = coarse_pass(default(ad), COARSE, FINE);
        let f = fine_pass(default(ad), COARSE, FINE);
        eprintln!(
            "{name}: coarse-pass activations peak {:.1} MB ({}); fine pass {:.1} MB",
            mb(c.peak),
            c.phases.iter().map(|(p, b, _)| format!("{p} {:.1}", mb(*b))).collect::<Vec<_>>().join(", "),
            mb(f.peak)
        );
        for (phase, b, live) in &c.phases {
            eprintln!("  {phase}: peak {:.1} MB of activations; live then:", mb(*b));
            for (what, b) in live.iter().filter(|l| l.1 >= 1_000_000) {
                eprintln!("    {:7.1} MB  {what}", mb(*b));
            }
        }
        assert!(c.peak < f.peak, "{name}: the coarse pass ({:.1} MB) is above the fine pass ({:.1} MB)", mb(c.peak), mb(f.peak));
    }
    // The trade-off of the band budget: peak against the refiners' extra work (halo rows
    // computed twice), weighted by each scale's 1×1-conv multiply-adds (c² per cell and block).
    let w = RomaWidths::full();
    for mib in [16u64, 24, 32, 40, 48, 56, 64, 96] {
        let band = mib << 20;
        let (mut work, mut base) = (0f64, 0f64);
        for s in [8usize, 4, 2, 1] {
            let rf = w.refiners.iter().find(|r| r.scale == s).unwrap();
            let (c, side, halo) = (w.refiner_channels(rf), FINE / s, (rf.hidden_blocks + 1) * 2);
            let rows = band_rows(side, halo, (c * side * F) as u64, band);
            let computed: usize = (0..side).step_by(rows).map(|r0| ((r0 + rows).min(side) + halo).min(side) - r0.saturating_sub(halo)).sum();
            let macs = (c * c * side * side) as f64;
            work += macs * computed as f64 / side as f64;
            base += macs;
        }
        let peaks: Vec<String> =
            [lavapipe, gpu].iter().map(|&ad| format!("{:.1}", mb(fine_pass(Run { band_bytes: band, ..default(ad) }, COARSE, FINE).peak))).collect();
        eprintln!(
            "refiner bands of {mib} MiB: fine-pass activations peak {} MB (lavapipe, GPU); refiner 1x1 work {:.2}x unbanded",
            peaks.join(" / "),
            work / base
        );
    }
    // The sizes `sccloc bench roma` measures on lavapipe (docs/benchmarks.md), for comparison
    // with the measured peak minus the weights (at 112 / 128 the coarse pass is the peak).
    // With a small band budget the refiners band at 256² too (`--refiner-band-bytes`), which
    // checks the model's band accounting against a measurement.
    for (c, f, band, stream) in
        [(112, 128, REFINER_BAND_BYTES, STREAM_BAND_BYTES), (56, 256, REFINER_BAND_BYTES, STREAM_BAND_BYTES), (56, 256, SMALL_BAND_BYTES, STREAM_BAND_BYTES)]
    {
        let m = fine_pass(Run { band_bytes: band, stream_bytes: stream, ..default(lavapipe) }, c, f);
        let cm = coarse_pass(Run { band_bytes: band, stream_bytes: stream, ..default(lavapipe) }, c, f);
        eprintln!("lavapipe, coarse {c} / fine {f}, refiner bands of {band} B, VGG stream bands of {stream} B: fine-pass activations peak {:.1} MB ({}); coarse pass {:.1} MB ({})", mb(m.peak), m.phases.iter().map(|(p, b, _)| format!("{p} {:.1}", mb(*b))).collect::<Vec<_>>().join(", "), mb(cm.peak), cm.phases.iter().map(|(p, b, _)| format!("{p} {:.1}", mb(*b))).collect::<Vec<_>>().join(", "));
        if band == SMALL_BAND_BYTES {
            for (phase, b, live) in &m.phases {
                eprintln!("  {phase}: peak {:.1} MB of activations; live then:", mb(*b));
                for (what, b) in live {
                    eprintln!("    {:7.1} MB  {what}", mb(*b));
                }
            }
        }
    }
}
