//! Parity of `resample.wgsl` with its CPU reference on fresh random inputs, and of both with
//! real PyTorch / PIL outputs (tests/fixtures/bicubic_torch.safetensors, made by
//! weights-tools/make_resample_fixture.py).

use scc_loc::cpu::resample as cref;
use scc_loc::gpu::{resample, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

/// f32 arithmetic against an f64 reference: a few ulps of values of order 1.
const BOUND: f32 = 1e-5;

fn poisoned(shape: &[usize]) -> Tensor {
    let t = Tensor::empty(ctx(), "out", shape, DType::F32).unwrap();
    t.fill_u32(ctx(), POISON);
    t
}

#[test]
fn bicubic_size_and_scale_paths_match_cpu() {
    let ctx = ctx();
    let mut r = rng("bicubic");
    let (b, c, h, w) = (2, 3, 13, 19);
    let x = r.vec_f32(b * c * h * w, -2.0, 2.0);
    let tx = Tensor::from_f32(ctx, "x", &[b, c, h, w], &x).unwrap();
    for (oh, ow) in [(29, 7), (13, 19), (5, 41)] {
        let out = poisoned(&[b, c, oh, ow]);
        resample::bicubic_into(ctx, &tx, oh, ow, None, &out).unwrap();
        let want = cref::bicubic(&x, b * c, h, w, oh, ow, cref::torch_ratio(h, oh, None), cref::torch_ratio(w, ow, None));
        assert_close(&format!("bicubic {h}x{w}->{oh}x{ow}"), &out.to_f32(ctx).unwrap(), &want, BOUND);
    }
    // DINOv2's scale-factor path with a random grid size and offset 0.1.
    let m = 7 + r.below(6);
    let (h0, w0) = (3 + r.below(20), 3 + r.below(20));
    let pos = r.vec_f32(4 * m * m, -1.0, 1.0);
    let tp = Tensor::from_f32(ctx, "pos", &[1, 4, m, m], &pos).unwrap();
    let s = ((h0 as f64 + 0.1) / m as f64, (w0 as f64 + 0.1) / m as f64);
    assert_eq!(resample::bicubic_output_size(m, m, s), (h0, w0));
    let out = poisoned(&[1, 4, h0, w0]);
    resample::bicubic_into(ctx, &tp, h0, w0, Some(s), &out).unwrap();
    let want = cref::bicubic(&pos, 4, m, m, h0, w0, cref::torch_ratio(m, h0, Some(s.0)), cref::torch_ratio(m, w0, Some(s.1)));
    assert_close(&format!("bicubic scale {m}->{h0}x{w0}"), &out.to_f32(ctx).unwrap(), &want, BOUND);
}

#[test]
fn bicubic_scale_mismatch_is_an_error() {
    let ctx = ctx();
    let t = Tensor::from_f32(ctx, "x", &[1, 1, 4, 4], &[0.0; 16]).unwrap();
    let e = resample::bicubic(ctx, &t, 5, 5, Some((1.0, 1.0))).unwrap_err().to_string();
    assert!(e.contains("gives 4x4") && e.contains("5x5"), "{e}");
    let e = resample::bicubic(ctx, &t, 0, 5, None).unwrap_err().to_string();
    assert!(e.contains("empty"), "{e}");
}

#[test]
fn bilinear_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("bilinear");
    let (p, h, w) = (3, 37, 23);
    let x = r.vec_f32(p * h * w, 0.0, 1.0);
    let tx = Tensor::from_f32(ctx, "x", &[p, h, w], &x).unwrap();
    for (oh, ow) in [(11, 50), (37, 23), (100, 9)] {
        let out = poisoned(&[p, oh, ow]);
        resample::bilinear_into(ctx, &tx, oh, ow, &out).unwrap();
        assert_close(&format!("bilinear {h}x{w}->{oh}x{ow}"), &out.to_f32(ctx).unwrap(), &cref::bilinear(&x, p, h, w, oh, ow), BOUND);
    }
}

#[test]
fn antialias_bicubic_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("resize_aa_bicubic");
    let (p, h, w) = (3, 101, 77);
    let x = r.vec_f32(p * h * w, 0.0, 1.0);
    let tx = Tensor::from_f32(ctx, "x", &[1, p, h, w], &x).unwrap();
    for (oh, ow) in [(33, 40), (17, 9), (150, 31), (101, 77)] {
        let out = poisoned(&[1, p, oh, ow]);
        resample::resize_antialias_bicubic_into(ctx, &tx, oh, ow, &out).unwrap();
        let want = cref::resize_antialias_bicubic(&x, p, h, w, oh, ow);
        assert_close(&format!("resize_aa_bicubic {h}x{w}->{oh}x{ow}"), &out.to_f32(ctx).unwrap(), &want, BOUND);
    }
}

#[test]
fn normalize_channels_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("normalize_channels");
    let (b, c, h, w) = (2, 3, 9, 31);
    let x = r.vec_f32(b * c * h * w, -0.2, 1.2);
    let tx = Tensor::from_f32(ctx, "x", &[b, c, h, w], &x).unwrap();
    let mean = [0.485, 0.456, 0.406];
    let std = [0.229, 0.224, 0.225];
    let got = resample::normalize_channels(ctx, &tx, &mean, &std, 0.0, 1.0).unwrap().to_f32(ctx).unwrap();
    assert_close("normalize_channels", &got, &cref::normalize(&x, h * w, &mean, &std, 0.0, 1.0), 1e-6);
    let e = resample::normalize_channels(ctx, &tx, &mean[..2], &std[..2], 0.0, 1.0).unwrap_err().to_string();
    assert!(e.contains("2 means"), "{e}");
}

struct Fixture {
    bytes: Vec<u8>,
}

impl Fixture {
    fn load() -> Self {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bicubic_torch.safetensors");
        Self { bytes: std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())) }
    }
    fn get(&self, name: &str) -> (Vec<usize>, Vec<f32>) {
        let st = safetensors::SafeTensors::deserialize(&self.bytes).unwrap();
        let t = st.tensor(name).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
        (t.shape().to_vec(), bytemuck::pod_collect_to_vec(t.data()))
    }
}

/// Against PyTorch/PIL (both f32, other summation orders): measured up to 1.6e-6 here.
const TORCH_BOUND: f32 = 5e-6;

/// GPU and CPU reference against PyTorch and PIL.
#[test]
fn resample_matches_pytorch_and_pil_fixture() {
    let ctx = ctx();
    let f = Fixture::load();
    let up = |name: &str| {
        let (s, d) = f.get(name);
        (Tensor::from_f32(ctx, name, &s, &d).unwrap(), s, d)
    };

    // DINOv2 positional-embedding path: scale_factor = ((9 + 0.1)/16, (23 + 0.1)/16).
    let (tp, s, d) = up("pos_in");
    let (os, want) = f.get("pos_out");
    let (m, h0, w0) = (s[2], os[2], os[3]);
    let sf = ((h0 as f64 + 0.1) / m as f64, (w0 as f64 + 0.1) / m as f64);
    let got = resample::bicubic(ctx, &tp, h0, w0, Some(sf)).unwrap().to_f32(ctx).unwrap();
    assert_close("bicubic scale_factor vs torch (gpu)", &got, &want, TORCH_BOUND);
    let cpu = cref::bicubic(&d, s[1], m, m, h0, w0, cref::torch_ratio(m, h0, Some(sf.0)), cref::torch_ratio(m, w0, Some(sf.1)));
    assert_close("bicubic scale_factor vs torch (cpu)", &cpu, &want, TORCH_BOUND);
    // The in/out ratio would be measurably wrong here: the fixture tells the paths apart.
    let wrong = cref::bicubic(&d, s[1], m, m, h0, w0, cref::torch_ratio(m, h0, None), cref::torch_ratio(m, w0, None));
    assert!(scc_loc::gpu::selfcheck::rel_err(&wrong, &want) > 1e-3, "fixture does not distinguish scale_factor from size");

    let (tx, s, d) = up("size_in");
    let (os, want) = f.get("size_out");
    let got = resample::bicubic(ctx, &tx, os[2], os[3], None).unwrap().to_f32(ctx).unwrap();
    assert_close("bicubic size vs torch (gpu)", &got, &want, TORCH_BOUND);
    let planes = s[0] * s[1];
    let cpu = cref::bicubic(&d, planes, s[2], s[3], os[2], os[3], cref::torch_ratio(s[2], os[2], None), cref::torch_ratio(s[3], os[3], None));
    assert_close("bicubic size vs torch (cpu)", &cpu, &want, TORCH_BOUND);

    let (os, want) = f.get("bilinear_out");
    let got = resample::bilinear(ctx, &tx, os[2], os[3]).unwrap().to_f32(ctx).unwrap();
    assert_close("bilinear vs torch (gpu)", &got, &want, TORCH_BOUND);
    assert_close("bilinear vs torch (cpu)", &cref::bilinear(&d, planes, s[2], s[3], os[2], os[3]), &want, TORCH_BOUND);

    // PIL mode "F" resize: PIL accumulates in double and stores float.
    let (ti, s, d) = up("pil_in");
    let (os, want) = f.get("pil_down");
    let got = resample::resize_antialias_bicubic(ctx, &ti, os[1], os[2]).unwrap().to_f32(ctx).unwrap();
    assert_close("resize_aa_bicubic down vs PIL (gpu)", &got, &want, 5e-6);
    assert_close("resize_aa_bicubic down vs PIL (cpu)", &cref::resize_antialias_bicubic(&d, s[0], s[1], s[2], os[1], os[2]), &want, 5e-6);

    let crop: Vec<f32> =
        (0..s[0]).flat_map(|c| (0..13).flat_map(move |y| (0..9).map(move |x| (c, y, x)))).map(|(c, y, x)| d[(c * s[1] + y) * s[2] + x]).collect();
    let tc = Tensor::from_f32(ctx, "crop", &[s[0], 13, 9], &crop).unwrap();
    let (os, want) = f.get("pil_up");
    let got = resample::resize_antialias_bicubic(ctx, &tc, os[1], os[2]).unwrap().to_f32(ctx).unwrap();
    assert_close("resize_aa_bicubic up vs PIL (gpu)", &got, &want, 5e-6);
    assert_close("resize_aa_bicubic up vs PIL (cpu)", &cref::resize_antialias_bicubic(&crop, s[0], 13, 9, os[1], os[2]), &want, 5e-6);
}

/// Degenerate sizes: one-pixel inputs and outputs, where every tap clamps to the border.
#[test]
fn one_pixel_edges_match_cpu() {
    let ctx = ctx();
    let mut r = rng("resample edges");
    for (h, w, oh, ow) in [(1usize, 5usize, 3usize, 4usize), (4, 1, 1, 7), (1, 1, 2, 3), (6, 9, 1, 1)] {
        let x = r.vec_f32(2 * h * w, -1.0, 1.0);
        let tx = Tensor::from_f32(ctx, "x", &[2, h, w], &x).unwrap();
        let tag = format!("{h}x{w}->{oh}x{ow}");
        let out = poisoned(&[2, oh, ow]);
        resample::bicubic_into(ctx, &tx, oh, ow, None, &out).unwrap();
        let want = cref::bicubic(&x, 2, h, w, oh, ow, cref::torch_ratio(h, oh, None), cref::torch_ratio(w, ow, None));
        assert_close(&format!("bicubic {tag}"), &out.to_f32(ctx).unwrap(), &want, BOUND);
        let out = poisoned(&[2, oh, ow]);
        resample::bilinear_into(ctx, &tx, oh, ow, &out).unwrap();
        assert_close(&format!("bilinear {tag}"), &out.to_f32(ctx).unwrap(), &cref::bilinear(&x, 2, h, w, oh, ow), BOUND);
        let out = poisoned(&[2, oh, ow]);
        resample::resize_antialias_bicubic_into(ctx, &tx, oh, ow, &out).unwrap();
        assert_close(&format!("resize_aa_bicubic {tag}"), &out.to_f32(ctx).unwrap(), &cref::resize_antialias_bicubic(&x, 2, h, w, oh, ow), BOUND);
    }
}
