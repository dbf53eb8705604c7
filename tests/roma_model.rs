//! End-to-end parity of the MINIMA-RoMa matcher (src/matching/roma/model.rs) with romatch's
//! `RegressionMatcher.match` (LSXI7/RoMa_minima): tests/fixtures/roma_model.safetensors is the
//! reference matcher at reduced widths with a small DINOv2, random weights and BatchNorm
//! statistics, coarse 56×112 and fine 64×96, run on two 8-bit images of different sizes
//! (weights-tools/make_roma_model_fixture.py), with its per-stage outputs.

#[path = "common/mod.rs"]
mod common;

use scc_loc::gpu::{GpuContext, Tensor};
use scc_loc::imaging::ImageF32;
use scc_loc::matching::roma::model::{normalize_batch, prepare_image, RomaConfig, RomaError, RomaMatcher, RomaStages};
use scc_loc::matching::roma::weights::{self, WeightStorage};
use scc_loc::matching::roma::GlobalMatcher;
use scc_loc::model::dinov2::{DinoV2, DinoV2Config, LoadOptions, RandomWeights};
use scc_loc::model::weights::MemTensors;

use common::{ctx, rel_err};

const FIXTURE: &[u8] = include_bytes!("fixtures/roma_model.safetensors");
/// The fixture's configuration (make_roma_model_fixture.py COARSE, FINE).
const CFG: RomaConfig = RomaConfig { coarse: [56, 112], fine: Some([64, 96]), symmetric: true, attenuate_cert: true };
/// Heads of the fixture's DINOv2 (VIT["num_heads"]; not recoverable from shapes).
const DINO_HEADS: usize = 2;

// Bounds: max |got − want| / max(1, max |want|), per stage, from the reference's own 8-bit
// inputs. f32 on both sides with different summation orders; the chain is DINOv2 (2 blocks) →
// GP (Cholesky solve of a 32×32 cosine-kernel system) → transformer decoder → softmax/argmax
// anchor decode → 9 refiners (each grid_sample + local correlation + depthwise/1×1 convs), with
// bilinear resizes in between; errors grow down the chain.
/// DINOv2 tokens and VGG features (measured ≤ 9e-7 on lavapipe).
const FEAT_BOUND: f32 = 1e-5;
/// Flow and certainty logits of every decoder scale, both passes (measured ≤ 1.3e-6).
const SCALE_BOUND: f32 = 1e-5;
/// Final warp and certainty probabilities (measured 6e-7 and 2.7e-6).
const OUT_BOUND: f32 = 2e-5;
/// From the 8-bit images, with our PIL-style resize in the loop. The fixture's Pillow (13.0)
/// resamples some size pairs vertical pass first (A 120×101 → 112×56 here; we always go
/// horizontal first, Pillow's classic order), so ~6 % of the input pixels are one 8-bit level
/// off and the outputs move by that (measured 4.1e-3 on the warp); the stage test above is the
/// f32 parity statement. Warp coordinates:
const E2E_BOUND: f32 = 1e-2;
/// Certainty probabilities end to end (measured 1.6e-2).
const E2E_CERT_BOUND: f32 = 5e-2;
/// Input pixels (of 2·3·56·112 + 2·3·64·96 = 74 496) allowed one 8-bit level off PIL (measured
/// 4813, all in image A's coarse resize, the vertical-first case; 0 in the horizontal-first ones).
const MAX_PREP_LEVEL_DIFFS: usize = 6000;
/// End-to-end cells (of 12 288) whose inside/outside-the-image decision may flip because their
/// warp sits within E2E_BOUND of the edge (measured 7).
const MAX_EDGE_FLIPS: usize = 20;
/// f16 RoMa weights against the f32 path, final warp: each weight is off by ≤ 2⁻¹¹ relative,
/// carried through VGG, GP, decoder and 9 refiners (measured 5.3e-4 rounding an f32 file at
/// upload, 4.8e-4 from an f16 file; no anchor-argmax flip, which would move a cell by ~0.2).
const F16_WARP_BOUND: f32 = 2e-3;
/// The same for the certainty probabilities (measured 2.7e-3 and 2.4e-3).
const F16_CERT_BOUND: f32 = 1e-2;
/// Cells whose out-of-image decision may flip between f16 and f32 weights, as end to end
/// (measured 0).
const MAX_F16_EDGE_FLIPS: usize = 20;

fn read(st: &safetensors::SafeTensors<'_>, name: &str) -> (Vec<usize>, Vec<f32>) {
    weights::read_f32(st, name).unwrap_or_else(|e| panic!("fixture tensor {name}: {e}"))
}

fn read_u8(st: &safetensors::SafeTensors<'_>, name: &str) -> (Vec<usize>, Vec<u8>) {
    let t = st.tensor(name).unwrap_or_else(|e| panic!("fixture tensor {name}: {e}"));
    assert_eq!(t.dtype(), safetensors::Dtype::U8, "{name}");
    (t.shape().to_vec(), t.data().to_vec())
}

fn dino(ctx: &GpuContext, st: &safetensors::SafeTensors<'_>) -> DinoV2 {
    let mut mem = MemTensors::default();
    for (name, _) in st.tensors() {
        if let Some(n) = name.strip_prefix("dinov2.") {
            let (shape, v) = read(st, &name);
            mem.insert(n, &shape, v);
        }
    }
    DinoV2::load(ctx, &mem, &LoadOptions { num_heads: Some(DINO_HEADS), ..Default::default() }).unwrap()
}

fn matcher(ctx: &GpuContext) -> RomaMatcher {
    RomaMatcher::from_bytes(ctx, FIXTURE, std::path::Path::new("tests/fixtures/roma_model.safetensors"), CFG).unwrap()
}

fn image(st: &safetensors::SafeTensors<'_>, name: &str) -> ImageF32 {
    let (shape, v) = read_u8(st, name);
    ImageF32::new(shape[2], shape[1], 3, v.iter().map(|&b| b as f32 / 255.0).collect()).unwrap()
}

/// The reference's 8-bit network input, ImageNet-normalised by our kernel.
fn prepared(ctx: &GpuContext, st: &safetensors::SafeTensors<'_>, name: &str) -> Tensor {
    let (shape, v) = read_u8(st, name);
    let t = Tensor::from_f32(ctx, name, &shape, &v.iter().map(|&b| b as f32 / 255.0).collect::<Vec<_>>()).unwrap();
    normalize_batch(ctx, &t).unwrap()
}

fn check(stage: &str, got: &[f32], got_shape: &[usize], st: &safetensors::SafeTensors<'_>, bound: f32) -> f32 {
    let (shape, want) = read(st, stage);
    assert_eq!(got_shape, shape.as_slice(), "{stage} shape");
    let e = rel_err(got, &want);
    eprintln!("{stage}: relative error {e:.3e} (bound {bound:.0e})");
    assert!(e <= bound, "{stage}: relative error {e:.3e} exceeds {bound:.0e}");
    e
}

/// Anchor-argmax flips of the global matcher: cells whose decoded stride-16 flow is more than
/// 0.05 (a quarter of an anchor spacing at res 10) away from the reference's.
fn gm_flips(ctx: &GpuContext, m: &RomaMatcher, stages: &RomaStages, st: &safetensors::SafeTensors<'_>) -> usize {
    let (shape, f16) = &stages["coarse.feat.16"];
    let x = Tensor::from_f32(ctx, "feat16", shape, f16).unwrap();
    let proj = m.decoder().projection(16).unwrap();
    let fa = proj.forward(ctx, &x).unwrap();
    // Symmetric: B's features are [B; A].
    let (_, v) = (fa.shape().to_vec(), fa.to_f32(ctx).unwrap());
    let half = v.len() / 2;
    let swapped: Vec<f32> = v[half..].iter().chain(&v[..half]).copied().collect();
    let fb = Tensor::from_f32(ctx, "fb", fa.shape(), &swapped).unwrap();
    let (flow, _) = m.global_matcher().global_match(ctx, &fa, &fb).unwrap();
    let got = flow.to_f32(ctx).unwrap();
    let (_, want) = read(st, "coarse.gm.flow");
    let hw = want.len() / 4;
    (0..2 * hw)
        .filter(|&i| {
            let (b, p) = (i / hw, i % hw);
            let (x, y) = (b * 2 * hw + p, (b * 2 + 1) * hw + p);
            (got[x] - want[x]).abs().max((got[y] - want[y]).abs()) > 0.05
        })
        .count()
}

#[test]
fn roma_matcher_stages_match_reference() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let dino = dino(ctx, &st);
    let m = matcher(ctx);
    assert_eq!(m.dino_width(), 16);
    let coarse = prepared(ctx, &st, "prep.coarse");
    let fine = prepared(ctx, &st, "prep.fine");
    let (warp, stages) = m.match_prepared(ctx, &dino, &coarse, Some(&fine), true).unwrap();
    let stages = stages.unwrap();
    let flips = gm_flips(ctx, &m, &stages, &st);
    eprintln!("global matcher anchor-argmax flips: {flips} of 64 cells");
    assert_eq!(flips, 0, "near-tie argmax flips change every later stage at those cells; the fixture has none at f32");
    let mut n = 0;
    for (name, (shape, v)) in &stages {
        if name.starts_with("coarse.feat.") && st.tensor(name).is_err() {
            continue; // strides 1 and 2 are not stored (size)
        }
        if name == "fine.1.flow" || name == "fine.1.certainty" {
            continue; // compared through out.warp / out.certainty
        }
        let bound = if name.starts_with("coarse.feat.") { FEAT_BOUND } else { SCALE_BOUND };
        check(name, v, shape, &st, bound);
        n += 1;
    }
    assert_eq!(n, 3 + 10 + 6, "stages compared");
    assert_eq!((warp.h, warp.w, warp.symmetric), (64, 96, true));
    check("out.warp", &warp.warp, &[64, 192, 4], &st, OUT_BOUND);
    check("out.certainty", &warp.certainty, &[64, 192], &st, OUT_BOUND);
    let zeros = warp.certainty.iter().filter(|&&c| c == 0.0).count();
    let (_, want) = read(&st, "out.certainty");
    let want_zeros = want.iter().filter(|&&c| c == 0.0).count();
    eprintln!("cells with the warp outside [-1, 1]: {zeros} (reference {want_zeros}) of {}", want.len());
    assert_eq!(zeros, want_zeros, "out-of-image cells");
}

#[test]
fn roma_matcher_from_8bit_images_matches_reference() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let dino = dino(ctx, &st);
    let m = matcher(ctx);
    let (a, b) = (image(&st, "image.a"), image(&st, "image.b"));
    // Our PIL-style resize against PIL's 8-bit output.
    let mut diffs = 0;
    for (name, [h, w]) in [("prep.coarse", CFG.coarse), ("prep.fine", CFG.fine.unwrap())] {
        let (_, want) = read_u8(&st, name);
        let n = 3 * h * w;
        for (i, img) in [&a, &b].into_iter().enumerate() {
            let got = prepare_image(ctx, img, h, w).unwrap().to_f32(ctx).unwrap();
            let before = diffs;
            for (g, &w8) in got.iter().zip(&want[i * n..(i + 1) * n]) {
                let level = (g * 255.0).round();
                let d = (level - w8 as f32).abs();
                assert!(d <= 1.0, "{name} image {i}: level {level} vs PIL {w8}");
                diffs += (d > 0.0) as usize;
            }
            eprintln!("{name} image {i}: {} pixels one level off PIL", diffs - before);
        }
    }
    eprintln!("input pixels one 8-bit level off PIL: {diffs} of 74496");
    assert!(diffs <= MAX_PREP_LEVEL_DIFFS, "{diffs} pixels off PIL's resize");
    let warp = m.match_images(ctx, &dino, &a, &b).unwrap();
    check("out.warp", &warp.warp, &[64, 192, 4], &st, E2E_BOUND);
    // A cell whose warp lies at the image edge can be inside [-1, 1] on one side and outside on
    // the other (certainty 0 there): count those, check they are at the edge, compare the rest.
    let (_, want_warp) = read(&st, "out.warp");
    let (_, want_cert) = read(&st, "out.certainty");
    let mut got_cert = warp.certainty.clone();
    let mut edge_flips = 0;
    for i in 0..got_cert.len() {
        if (got_cert[i] == 0.0) != (want_cert[i] == 0.0) {
            // The warped half of the cell: B's coordinates in columns 0..w, A's in w..2w.
            let off = if i % 192 < 96 { 2 } else { 0 };
            let edge = (0..2).map(|k| want_warp[i * 4 + off + k].abs().max(warp.warp[i * 4 + off + k].abs())).fold(0.0f32, f32::max);
            assert!(edge > 1.0 - E2E_BOUND, "cell {i}: certainty {} vs {} away from the image edge ({edge})", got_cert[i], want_cert[i]);
            edge_flips += 1;
            got_cert[i] = want_cert[i];
        }
    }
    eprintln!("out-of-image decisions flipped at the image edge: {edge_flips} of {}", got_cert.len());
    assert!(edge_flips <= MAX_EDGE_FLIPS, "{edge_flips} edge flips");
    check("out.certainty", &got_cert, &[64, 192], &st, E2E_CERT_BOUND);
    for stage in ["preprocess", "dinov2", "vgg_coarse", "decoder_coarse", "vgg_fine", "decoder_fine", "finalize", "total"] {
        assert!(warp.stage_time_s.contains_key(stage), "stage time {stage}");
    }
    eprintln!("stage times (s): {:?}; peak device bytes {}", warp.stage_time_s, warp.peak_device_bytes);
    assert!(warp.peak_device_bytes > 0);
}

#[test]
fn roma_matcher_rejects_bad_config_and_wrong_dino_width() {
    let ctx = ctx();
    let e = RomaMatcher::from_bytes(ctx, FIXTURE, std::path::Path::new("x.safetensors"), RomaConfig { coarse: [56, 70], ..CFG }).err().unwrap();
    assert!(matches!(e, RomaError::Config { field: "coarse", .. }), "{e}");
    let e = RomaMatcher::from_bytes(ctx, FIXTURE, std::path::Path::new("x.safetensors"), RomaConfig { fine: Some([64, 90]), ..CFG }).err().unwrap();
    assert!(matches!(e, RomaError::Config { field: "fine", .. }), "{e}");
    let e = RomaMatcher::load(ctx, std::path::Path::new("/nonexistent/roma.safetensors"), CFG).err().unwrap();
    assert!(e.to_string().contains("/nonexistent/roma.safetensors"), "{e}");
    let e = RomaMatcher::from_bytes(ctx, b"not safetensors", std::path::Path::new("bad.safetensors"), CFG).err().unwrap();
    assert!(matches!(e, RomaError::Weights { .. }) && e.to_string().contains("bad.safetensors"), "{e}");

    let m = matcher(ctx);
    let cfg = DinoV2Config { embed_dim: 32, depth: 1, num_heads: 2, ..DinoV2Config::vit_s14(false) };
    let cfg = DinoV2Config { ffn: scc_loc::model::dinov2::Ffn::Mlp { hidden: 128 }, pos_grid: 4, ..cfg };
    let wide = DinoV2::load(ctx, &RandomWeights::new(&cfg, 3), &LoadOptions { config: Some(cfg), ..Default::default() }).unwrap();
    let img = ImageF32::new(20, 10, 1, vec![0.5; 200]).unwrap();
    match m.match_images(ctx, &wide, &img, &img) {
        Err(RomaError::DinoWidth { expected, found, .. }) => assert_eq!((expected, found), (16, 32)),
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("a 32-wide DINOv2 was accepted for 16-channel proj16"),
    }
}

/// `symmetric = false` (romatch `forward`, batch [A] against [B]) gives the A→B half of the
/// symmetric result: the batch elements never interact.
#[test]
fn non_symmetric_is_the_left_half() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let dino = dino(ctx, &st);
    let cfg = RomaConfig { symmetric: false, ..CFG };
    let m = RomaMatcher::from_bytes(ctx, FIXTURE, std::path::Path::new("fixture"), cfg).unwrap();
    let (warp, _) = m.match_prepared(ctx, &dino, &prepared(ctx, &st, "prep.coarse"), Some(&prepared(ctx, &st, "prep.fine")), false).unwrap();
    assert_eq!((warp.h, warp.w, warp.symmetric, warp.warp.len()), (64, 96, false, 64 * 96 * 4));
    let (_, want_warp) = read(&st, "out.warp");
    let (_, want_cert) = read(&st, "out.certainty");
    let left = |v: &[f32], c: usize| -> Vec<f32> { (0..64).flat_map(|r| v[r * 192 * c..(r * 192 + 96) * c].to_vec()).collect() };
    let e = rel_err(&warp.warp, &left(&want_warp, 4)).max(rel_err(&warp.certainty, &left(&want_cert, 1)));
    eprintln!("non-symmetric vs the symmetric left half: {e:.3e}");
    assert!(e <= OUT_BOUND, "{e}");
}
/// The RoMa matcher inside the localizer (`matching.matcher = roma`): one demo query with the
/// fixture's tiny random model, so the matches are meaningless; what is checked is the plumbing
/// (crop and query through `match_images`, the threshold-balanced sample, the pixel frames the
/// later stages read).
#[test]
fn localizer_runs_the_roma_matcher() {
    use scc_loc::pipeline::{Localizer, LocalizerConfig, MatcherKind, PipelineError, QueryInput};
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene");
    let region = scc_loc::geo::region::Region::load(&root, "demo").unwrap();
    let q = scc_loc::geo::query::load_queries(&root, "test", "demo").unwrap().remove(0).unwrap();
    let image = scc_loc::imaging::load_image(&q.image_path).unwrap();
    let mut cfg = LocalizerConfig::default();
    cfg.retrieval.top_n = 1;
    cfg.matching.num_matches = 300;
    cfg.matching.roma_coarse = CFG.coarse;
    cfg.matching.roma_fine = CFG.fine;
    let roma = RomaMatcher::from_bytes(ctx, FIXTURE, std::path::Path::new("fixture"), Localizer::roma_config(&cfg.matching)).unwrap();
    // Without the matcher the config is refused up front.
    let mut needs = cfg.clone();
    needs.matching.matcher = MatcherKind::Roma;
    assert!(matches!(Localizer::new(ctx, needs, None), Err(PipelineError::NoRoma { .. })));
    let loc = Localizer::new(ctx, cfg, Some(dino(ctx, &st))).unwrap().with_roma(roma).unwrap();
    assert_eq!(loc.config.matching.matcher, MatcherKind::Roma);
    let (e, n) = (q.meta.lat, q.meta.lon);
    let (te, tn) = scc_loc::geo::utm::wgs84_to_utm(e, n, region.crs.utm_zone().unwrap());
    let l = loc.localize(&region, &QueryInput { name: q.meta.name.clone(), image, meta: q.meta.clone(), prior: (te, tn) }, false);
    assert_eq!(l.candidates.len(), 1, "{:?}", l.error);
    let c = &l.candidates[0];
    assert!(c.failure.as_deref().is_none_or(|f| !f.starts_with("matching")), "{:?}", c.failure);
    assert_eq!(c.raw_matches, 300, "sampled matches");
    assert!(l.stage_time_s.contains_key("matching"));
}

/// The fixture's tensors with every f32 tensor stored as f16 (what `convert_roma.py --f16`
/// writes: weights and biases rounded to f16 after the float64 BatchNorm folding).
fn fixture_as_f16() -> Vec<u8> {
    let st = weights::parse(FIXTURE).unwrap();
    let mut data: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, t) in st.tensors() {
        if t.dtype() == safetensors::Dtype::F32 {
            let (shape, v) = read(&st, &name);
            data.push((name, safetensors::Dtype::F16, shape, v.iter().flat_map(|&x| half::f16::from_f32(x).to_le_bytes()).collect()));
        } else {
            data.push((name, t.dtype(), t.shape().to_vec(), t.data().to_vec()));
        }
    }
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> =
        data.iter().map(|(n, d, s, b)| (n.clone(), safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap())).collect();
    safetensors::serialize(views, &None).unwrap()
}

/// Device bytes the matcher's weights take (loaded on `own`, a context no other test
/// allocates on), and its warp and certainty on the fixture's prepared inputs.
fn run_with(
    ctx: &GpuContext,
    own: &GpuContext,
    bytes: &[u8],
    storage: WeightStorage,
    dino: &DinoV2,
    st: &safetensors::SafeTensors<'_>,
) -> (u64, Vec<f32>, Vec<f32>) {
    let load = |c: &GpuContext| RomaMatcher::from_bytes_with(c, bytes, std::path::Path::new("fixture"), CFG, storage).unwrap();
    let live0 = own.alloc().live_bytes();
    let m = load(own);
    let weight_bytes = own.alloc().live_bytes() - live0;
    drop(m);
    let (warp, _) = load(ctx).match_prepared(ctx, dino, &prepared(ctx, st, "prep.coarse"), Some(&prepared(ctx, st, "prep.fine")), false).unwrap();
    (weight_bytes, warp.warp, warp.certainty)
}

/// f16 weight storage (the conv and linear weights packed f16 on the device, biases f32): the
/// fixture's f32 file rounded at upload (`WeightStorage::F16`), and an f16 file kept as stored
/// (the default), against the f32 path. The DINOv2 backbone stays f32, so the difference is the
/// RoMa weights' rounding (relative 2⁻¹¹ per weight) carried through the whole chain, plus the
/// f16 pyramids that f16 weights turn on (their share alone: `f16_pyramids_match_the_f32_path`).
#[test]
fn f16_weights_match_the_f32_path() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let dino = dino(ctx, &st);
    let own = GpuContext::new(&scc_loc::gpu::GpuOptions::default()).unwrap();
    let (b32, w32, c32) = run_with(ctx, &own, FIXTURE, WeightStorage::F32, &dino, &st);
    let f16_file = fixture_as_f16();
    for (what, bytes, storage) in [("f32 file, F16 storage", FIXTURE, WeightStorage::F16), ("f16 file, as stored", &f16_file[..], WeightStorage::AsStored)] {
        let (b16, w16, c16) = run_with(ctx, &own, bytes, storage, &dino, &st);
        eprintln!("{what}: weight bytes {b16} vs f32 {b32}");
        // Conv and linear weights are nearly all of the bytes: f16 halves them (biases and
        // LayerNorms stay f32, and an odd-sized tensor pads one f16).
        assert!((b16 as f64) < 0.56 * b32 as f64, "{what}: {b16} device bytes of weights vs {b32} at f32");
        // Cells whose in/out-of-image decision differs (warp at the image edge) are counted and
        // excluded from the certainty comparison.
        let mut flips = 0;
        let mut c = c16.clone();
        for i in 0..c.len() {
            if (c[i] == 0.0) != (c32[i] == 0.0) {
                flips += 1;
                c[i] = c32[i];
            }
        }
        let (ew, ec) = (rel_err(&w16, &w32), rel_err(&c, &c32));
        eprintln!("{what}: warp {ew:.3e}, certainty {ec:.3e}, edge flips {flips} of {}", c.len());
        assert!(ew <= F16_WARP_BOUND, "{what}: warp {ew:.3e} exceeds {F16_WARP_BOUND:.0e}");
        assert!(ec <= F16_CERT_BOUND, "{what}: certainty {ec:.3e} exceeds {F16_CERT_BOUND:.0e}");
        assert!(flips <= MAX_F16_EDGE_FLIPS, "{what}: {flips} edge flips");
    }
}

/// The whole matcher with a forced small binding limit (as the fine pass meets lavapipe's
/// 128 MiB at 864²): the VGG convs and pools run in row bands and the refiners in batch chunks
/// of one image. The result must be bit-identical to the unsplit run.
#[test]
fn forced_binding_limit_gives_identical_results() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let dino = dino(ctx, &st);
    let (coarse, fine) = (prepared(ctx, &st, "prep.coarse"), prepared(ctx, &st, "prep.fine"));
    let (whole, _) = matcher(ctx).match_prepared(ctx, &dino, &coarse, Some(&fine), false).unwrap();
    // Below the fine pass's stride-1 VGG maps (2 × C × 64 × 96 × 4 B) and a refiner's
    // concatenated input, above a one-row band of any layer.
    let limit = 24 * 1024;
    let (split, _) = matcher(ctx).with_max_binding_bytes(Some(limit)).match_prepared(ctx, &dino, &coarse, Some(&fine), false).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert!(bits(&split.warp) == bits(&whole.warp), "warp differs under a {limit} B binding limit");
    assert!(bits(&split.certainty) == bits(&whole.certainty), "certainty differs under a {limit} B binding limit");
    // The limit does reach the convs: below a one-row band they refuse, naming it.
    let e = matcher(ctx).with_max_binding_bytes(Some(64)).match_prepared(ctx, &dino, &coarse, Some(&fine), false).err().unwrap().to_string();
    assert!(e.contains("one-row band") && e.contains("max_storage_buffer_binding_size"), "{e}");
}

/// The matcher runs the VGG one image at a time, projects each level as soon as it is
/// produced (the raw pyramid is never held) and runs the refiners one image at a time on
/// (A, B) and (B, A). That must give bit-for-bit what the batch path gives: VGG19-BN on the batch `[A; B]`, raw pyramid into `Decoder::forward_symmetric`, which
/// projects inside. The batch path here is fed the matcher's recorded inputs, and its VGG is
/// checked against the recorded per-image levels too.
#[test]
fn per_image_projected_pyramid_is_bit_identical_to_the_batch_path() {
    use scc_loc::matching::roma::decoder::DecoderInit;
    use scc_loc::matching::roma::encoder::VggEncoder;
    use scc_loc::matching::roma::Pyramid;
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let dino = dino(ctx, &st);
    let m = matcher(ctx);
    let (coarse, fine) = (prepared(ctx, &st, "prep.coarse"), prepared(ctx, &st, "prep.fine"));
    let (warp, stages) = m.match_prepared(ctx, &dino, &coarse, Some(&fine), true).unwrap();
    let stages = stages.unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let vgg = VggEncoder::from_safetensors(ctx, &weights::parse(FIXTURE).unwrap()).unwrap();
    let batch_pyramid = |x: &Tensor| {
        let mut p = Pyramid::default();
        for (s, t) in vgg.forward(ctx, x).unwrap().levels {
            p.levels.insert(s, t);
        }
        p
    };
    // Coarse: the batch VGG equals the recorded per-image levels; the decoder on the raw batch
    // pyramid equals the recorded scales.
    let mut pc = batch_pyramid(&coarse);
    for (s, t) in &pc.levels {
        let (shape, v) = &stages[&format!("coarse.feat.{s}")];
        assert_eq!(t.shape(), shape.as_slice(), "coarse.feat.{s} shape");
        assert!(bits(&t.to_f32(ctx).unwrap()) == bits(v), "coarse VGG stride {s}: per image differs from the batch");
    }
    let (shape, v16) = &stages["coarse.feat.16"];
    pc.levels.insert(16, Tensor::from_f32(ctx, "feat16", shape, v16).unwrap());
    let out = m.decoder().forward_symmetric(ctx, &pc, DecoderInit::Global(m.global_matcher()), 1.0).unwrap();
    drop(pc);
    let same = |pass: &str, out: &std::collections::BTreeMap<usize, scc_loc::matching::roma::decoder::ScaleOutput>| {
        assert!(!out.is_empty());
        for (s, o) in out {
            for (what, t) in [("flow", &o.flow), ("certainty", &o.certainty)] {
                let (_, want) = &stages[&format!("{pass}.{s}.{what}")];
                assert!(bits(&t.to_f32(ctx).unwrap()) == bits(want), "{pass} stride {s} {what}: projected per image differs from the batch path");
            }
        }
    };
    same("coarse", &out);
    // Fine, from the same coarse stride-1 result.
    let pf = batch_pyramid(&fine);
    let c1 = &out[&1];
    let fine_out = m.decoder().forward_symmetric(ctx, &pf, DecoderInit::Upsample { flow: &c1.flow, certainty: &c1.certainty }, CFG.scale_factor()).unwrap();
    same("fine", &fine_out);
    // The VGG stages streamed in row bands (the default streams only maps past 32 MiB, which
    // the fixture's are not): 2-row bands (any limit below two rows) and bands of a few rows.
    // Without `record`, same bits as the recorded run.
    for band in [None, Some(1), Some(16 << 10)] {
        let (got, _) = matcher(ctx).with_stream_band_bytes(band).match_prepared(ctx, &dino, &coarse, Some(&fine), false).unwrap();
        assert!(bits(&got.warp) == bits(&warp.warp), "warp differs with VGG stream bands {band:?}");
        assert!(bits(&got.certainty) == bits(&warp.certainty), "certainty differs with VGG stream bands {band:?}");
    }
}

/// f16 storage of the projected pyramids (`with_f16_pyramids`, on by default with f16
/// weights): every projected VGG feature rounded to f16 (≤ 2⁻¹¹ relative) as PyTorch's fp16
/// autocast stores conv outputs, carried through the 9 refiners of both passes. Stated against
/// the f32 path with f16 weights (the pyramid's own share) and against the all-f32 path (the
/// whole f16 mode); the refiner row bands run at their default and at one kept row per band,
/// with the same bits.
#[test]
fn f16_pyramids_match_the_f32_path() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let dino = dino(ctx, &st);
    let (coarse, fine) = (prepared(ctx, &st, "prep.coarse"), prepared(ctx, &st, "prep.fine"));
    let load = |storage| RomaMatcher::from_bytes_with(ctx, FIXTURE, std::path::Path::new("fixture"), CFG, storage).unwrap();
    let run = |m: RomaMatcher| m.match_prepared(ctx, &dino, &coarse, Some(&fine), false).unwrap().0;
    assert!(!load(WeightStorage::F32).f16_pyramids() && load(WeightStorage::F16).f16_pyramids(), "f16 pyramids follow the weights by default");
    let all32 = run(load(WeightStorage::F32));
    let w16 = run(load(WeightStorage::F16).with_f16_pyramids(false));
    let both = run(load(WeightStorage::F16));
    let banded = run(load(WeightStorage::F16).with_refiner_band_bytes(Some(1)));
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert!(bits(&banded.warp) == bits(&both.warp) && bits(&banded.certainty) == bits(&both.certainty), "f16 pyramids: refiner bands change the result");
    for (what, want, warp_bound, cert_bound) in [
        ("against f16 weights, f32 pyramids", &w16, F16_PYR_WARP_BOUND, F16_PYR_CERT_BOUND),
        ("against the f32 path", &all32, F16_WARP_BOUND + F16_PYR_WARP_BOUND, F16_CERT_BOUND + F16_PYR_CERT_BOUND),
    ] {
        let mut flips = 0;
        let mut c = both.certainty.clone();
        for (i, ci) in c.iter_mut().enumerate() {
            if (*ci == 0.0) != (want.certainty[i] == 0.0) {
                flips += 1;
                *ci = want.certainty[i];
            }
        }
        let (ew, ec) = (rel_err(&both.warp, &want.warp), rel_err(&c, &want.certainty));
        eprintln!("f16 pyramids {what}: warp {ew:.3e}, certainty {ec:.3e}, edge flips {flips} of {}", c.len());
        assert!(ew > 0.0, "f16 pyramids changed nothing ({what})");
        assert!(ew <= warp_bound, "f16 pyramids {what}: warp {ew:.3e} exceeds {warp_bound:.0e}");
        assert!(ec <= cert_bound, "f16 pyramids {what}: certainty {ec:.3e} exceeds {cert_bound:.0e}");
        assert!(flips <= MAX_F16_EDGE_FLIPS, "f16 pyramids {what}: {flips} edge flips");
    }
}

/// f16 pyramids against f32 pyramids (both with f16 weights), final warp: each projected
/// feature off by ≤ 2⁻¹¹ relative, through 5 + 4 refiners (measured 1.1e-5 on lavapipe; the
/// weights' rounding, 5.3e-4, dominates the f16 mode).
const F16_PYR_WARP_BOUND: f32 = 1e-4;
/// The same for the certainty probabilities (measured 2.7e-4).
const F16_PYR_CERT_BOUND: f32 = 2e-3;
