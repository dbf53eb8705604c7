//! DINOv2 backbone: parity with the fixtures made from the official architecture
//! (tests/fixtures/README.md), loading errors, and full-size random-weight models within the
//! adapter limits.

#[path = "common/mod.rs"]
mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use scc_loc::gpu::Tensor;
use scc_loc::model::dinov2::{DinoV2, DinoV2Config, Ffn, ForwardOptions, LoadOptions, RandomWeights, WeightStorage};
use scc_loc::model::weights::{SafetensorsFile, StoredDType, TensorSource, WeightError};

use common::{assert_close, ctx};

/// The fixture's weights only: `input` and `out.*` hidden.
struct WeightsOnly<'a>(&'a SafetensorsFile);

impl TensorSource for WeightsOnly<'_> {
    fn names(&self) -> Vec<String> {
        self.0.names().into_iter().filter(|n| n != "input" && !n.starts_with("out.")).collect()
    }
    fn shape(&self, name: &str) -> Option<Vec<usize>> {
        self.0.shape(name)
    }
    fn dtype(&self, name: &str) -> Option<StoredDType> {
        self.0.dtype(name)
    }
    fn read_f32(&self, name: &str) -> Result<Vec<f32>, WeightError> {
        self.0.read_f32(name)
    }
}

fn fixtures() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("dinov2_") && n.ends_with(".safetensors")))
        .collect();
    v.sort();
    assert!(v.len() >= 6, "expected the six DINOv2 fixtures in {dir:?}, found {v:?}");
    v
}

fn meta(f: &SafetensorsFile) -> serde_json::Value {
    serde_json::from_str(&f.metadata()["config"]).unwrap()
}

fn input(ctx: &scc_loc::gpu::GpuContext, f: &SafetensorsFile) -> Tensor {
    Tensor::from_f32(ctx, "input", &f.shape("input").unwrap(), &f.read_f32("input").unwrap()).unwrap()
}

/// f32 bound: the fixtures' own f32-vs-f64 gap is below 1e-6 (metadata
/// `max_rel_err_official_f32_vs_f64`); the port differs from PyTorch in summation order only,
/// through depth ≤ 3 blocks; measured ≤ 1.1e-6, so 1e-5 relative (to max(1, max |ref|)).
const F32_BOUND: f32 = 1e-5;

#[test]
fn parity_with_every_fixture() {
    let ctx = ctx();
    for path in fixtures() {
        let name = path.file_stem().unwrap().to_str().unwrap().to_string();
        let f = SafetensorsFile::open(&path).unwrap();
        let m = meta(&f);
        let src = WeightsOnly(&f);
        // The head count is not inferable at head_dim 16 (the published models use 64), so
        // it comes from the fixture's metadata; everything else is inferred and checked.
        let heads = m["num_heads"].as_u64().unwrap() as usize;
        let cfg = DinoV2Config::infer(&src, Some(heads)).unwrap();
        assert_eq!(cfg.embed_dim, m["embed_dim"].as_u64().unwrap() as usize, "{name}");
        assert_eq!(cfg.depth, m["depth"].as_u64().unwrap() as usize, "{name}");
        assert_eq!(cfg.num_registers, m["num_register_tokens"].as_u64().unwrap() as usize, "{name}");
        assert_eq!(cfg.pos_grid, m["pos_embed_grid"].as_u64().unwrap() as usize, "{name}");
        let hidden = m["ffn_hidden"].as_u64().unwrap() as usize;
        match m["ffn_layer"].as_str().unwrap() {
            "mlp" => assert_eq!(cfg.ffn, Ffn::Mlp { hidden }, "{name}"),
            _ => assert_eq!(cfg.ffn, Ffn::SwiGlu { hidden }, "{name}"),
        }
        let model = DinoV2::load(ctx, &src, &LoadOptions { num_heads: Some(heads), ..Default::default() }).unwrap();
        let x = input(ctx, &f);
        let all: Vec<usize> = (0..cfg.depth).collect();
        let out = model.forward(ctx, &x, &ForwardOptions { intermediate_blocks: all.clone() }).unwrap();
        let want = |k: &str| f.read_f32(k).unwrap();
        let grid = m["grid_hw"].as_array().unwrap();
        assert_eq!(out.grid, (grid[0].as_u64().unwrap() as usize, grid[1].as_u64().unwrap() as usize));
        // The positional embedding as added (row 0 = cls's) pins the interpolation down.
        let pos = model.patch_pos_embed(ctx, x.shape()[2], x.shape()[3]).unwrap().to_f32(ctx).unwrap();
        let d = cfg.embed_dim;
        assert_close(&format!("{name} pos_embed"), &pos, &want("out.pos_embed")[d..], 1e-5);
        for (i, t) in &out.blocks {
            assert_close(&format!("{name} blocks.{i}"), &t.to_f32(ctx).unwrap(), &want(&format!("out.blocks.{i}")), F32_BOUND);
        }
        assert_close(&format!("{name} x_norm_clstoken"), &out.x_norm_clstoken.to_f32(ctx).unwrap(), &want("out.x_norm_clstoken"), F32_BOUND);
        assert_close(&format!("{name} x_norm_patchtokens"), &out.x_norm_patchtokens.to_f32(ctx).unwrap(), &want("out.x_norm_patchtokens"), F32_BOUND);
        if let Some(reg) = &out.x_norm_regtokens {
            assert_close(&format!("{name} x_norm_regtokens"), &reg.to_f32(ctx).unwrap(), &want("out.x_norm_regtokens"), F32_BOUND);
        } else {
            assert!(f.shape("out.x_norm_regtokens").is_none());
        }
        let desc = model.descriptors(ctx, &out).unwrap();
        // Unit vectors: rel_err is the absolute error here, as the fixture README advises
        // (some GeM components sit at the 1e-6 clamp).
        assert_close(&format!("{name} gem"), &desc.gem.to_f32(ctx).unwrap(), &want("out.gem"), F32_BOUND);
        assert_close(&format!("{name} cls_l2"), &desc.cls_l2.to_f32(ctx).unwrap(), &want("out.cls_l2"), F32_BOUND);

        // f16 storage of the matmul weights: the descriptor within 1e-2 (issue 3 target).
        let m16 = DinoV2::load(ctx, &src, &LoadOptions { num_heads: Some(heads), storage: WeightStorage::F16, ..Default::default() }).unwrap();
        let o16 = m16.forward(ctx, &x, &ForwardOptions::default()).unwrap();
        let d16 = m16.descriptors(ctx, &o16).unwrap();
        assert_close(&format!("{name} gem (f16 weights)"), &d16.gem.to_f32(ctx).unwrap(), &want("out.gem"), 1e-2);
        assert_close(&format!("{name} cls_l2 (f16 weights)"), &d16.cls_l2.to_f32(ctx).unwrap(), &want("out.cls_l2"), 1e-2);
    }
}

#[test]
fn batch_items_are_independent_and_chunking_changes_nothing() {
    // The batched fixture run one image at a time must give the same rows.
    let ctx = ctx();
    let path = fixtures().into_iter().find(|p| p.to_str().unwrap().contains("dinov2_c_")).unwrap();
    let f = SafetensorsFile::open(&path).unwrap();
    let heads = meta(&f)["num_heads"].as_u64().unwrap() as usize;
    let model = DinoV2::load(ctx, &WeightsOnly(&f), &LoadOptions { num_heads: Some(heads), ..Default::default() }).unwrap();
    let shape = f.shape("input").unwrap();
    assert!(shape[0] >= 2);
    let all = f.read_f32("input").unwrap();
    let per = all.len() / shape[0];
    let want = f.read_f32("out.x_norm_patchtokens").unwrap();
    let per_out = want.len() / shape[0];
    for b in 0..shape[0] {
        let x = Tensor::from_f32(ctx, "x", &[1, shape[1], shape[2], shape[3]], &all[b * per..(b + 1) * per]).unwrap();
        let out = model.forward(ctx, &x, &ForwardOptions::default()).unwrap();
        assert_close(&format!("item {b} alone"), &out.x_norm_patchtokens.to_f32(ctx).unwrap(), &want[b * per_out..(b + 1) * per_out], F32_BOUND);
    }
}

/// Every tensor of a fixture's weights, to rewrite as a (bad) safetensors file.
fn weights_of(f: &SafetensorsFile) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let src = WeightsOnly(f);
    src.names()
        .into_iter()
        .map(|n| {
            let s = src.shape(&n).unwrap();
            let v = src.read_f32(&n).unwrap();
            (n, (s, v))
        })
        .collect()
}

fn write(path: &Path, tensors: &HashMap<String, (Vec<usize>, Vec<f32>)>) {
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> =
        tensors.iter().map(|(n, (s, v))| (n.clone(), bytemuck::cast_slice::<f32, u8>(v).to_vec(), s.clone())).collect();
    let views: Vec<(String, safetensors::tensor::TensorView)> =
        bytes.iter().map(|(n, b, s)| (n.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b).unwrap())).collect();
    safetensors::serialize_to_file(views, &None, path).unwrap();
}

fn load_err(path: &Path) -> String {
    let ctx = ctx();
    let f = SafetensorsFile::open(path).unwrap();
    match DinoV2::load(ctx, &f, &LoadOptions { num_heads: Some(2), ..Default::default() }) {
        Ok(_) => panic!("{path:?} loaded"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn loading_errors_name_the_tensor_and_both_shapes() {
    let path = fixtures().into_iter().find(|p| p.to_str().unwrap().contains("dinov2_b_")).unwrap();
    let f = SafetensorsFile::open(&path).unwrap();
    let good = weights_of(&f);
    let dir = std::env::temp_dir().join(format!("sccloc-dinov2-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();

    // The clean rewrite loads (so the failures below are the edits' doing).
    let ok = dir.join("ok.safetensors");
    write(&ok, &good);
    DinoV2::load(ctx(), &SafetensorsFile::open(&ok).unwrap(), &LoadOptions { num_heads: Some(2), ..Default::default() }).unwrap();

    let mut missing = good.clone();
    missing.remove("blocks.1.norm2.bias");
    let p = dir.join("missing.safetensors");
    write(&p, &missing);
    let e = load_err(&p);
    assert!(e.contains("blocks.1.norm2.bias") && e.contains("missing") && e.contains("[32]"), "{e}");

    let mut extra = good.clone();
    extra.insert("blocks.0.attn.q_norm.weight".into(), (vec![16], vec![1.0; 16]));
    let p = dir.join("extra.safetensors");
    write(&p, &extra);
    let e = load_err(&p);
    assert!(e.contains("blocks.0.attn.q_norm.weight") && e.contains("[16]") && e.contains("not part of the model"), "{e}");

    let mut shape = good.clone();
    shape.insert("blocks.1.mlp.fc1.weight".into(), (vec![127, 32], vec![0.0; 127 * 32]));
    let p = dir.join("shape.safetensors");
    write(&p, &shape);
    let e = load_err(&p);
    assert!(e.contains("blocks.1.mlp.fc1.weight") && e.contains("[127, 32]") && e.contains("[128, 32]"), "{e}");

    // mask_token is accepted and ignored; without it the model still loads.
    let mut no_mask = good.clone();
    no_mask.remove("mask_token");
    let p = dir.join("nomask.safetensors");
    write(&p, &no_mask);
    DinoV2::load(ctx(), &SafetensorsFile::open(&p).unwrap(), &LoadOptions { num_heads: Some(2), ..Default::default() }).unwrap();

    // A given configuration that disagrees with the tensors is a shape error too.
    let e = match DinoV2::load(ctx(), &SafetensorsFile::open(&ok).unwrap(), &LoadOptions { config: Some(DinoV2Config::vit_s14(true)), ..Default::default() }) {
        Ok(_) => panic!("ViT-S config loaded a D=32 file"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("[384, 3, 14, 14]") && e.contains("[32, 3, 14, 14]"), "{e}");
    std::fs::remove_dir_all(&dir).ok();

    // Inputs the model cannot take.
    let model = DinoV2::load(ctx(), &WeightsOnly(&f), &LoadOptions { num_heads: Some(2), ..Default::default() }).unwrap();
    let x = Tensor::from_f32(ctx(), "x", &[1, 3, 30, 28], &vec![0.0; 3 * 30 * 28]).unwrap();
    let e = model.forward(ctx(), &x, &ForwardOptions::default()).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains("[1, 3, 30, 28]") && e.contains("multiples"), "{e}");
}

#[test]
fn published_configs_are_inferred_from_tensors() {
    for (cfg, heads) in
        [(DinoV2Config::vit_s14(false), 6), (DinoV2Config::vit_b14(true), 12), (DinoV2Config::vit_l14(false), 16), (DinoV2Config::vit_g14(true), 24)]
    {
        let src = RandomWeights::new(&cfg, 1);
        let got = DinoV2Config::infer(&src, None).unwrap();
        assert_eq!(got, cfg);
        assert_eq!(got.num_heads, heads);
    }
    assert_eq!(DinoV2Config::vit_g14(false).ffn, Ffn::SwiGlu { hidden: 4096 });
}

fn run_full_size(cfg: DinoV2Config, sides: &[usize], storage: WeightStorage) {
    let ctx = ctx();
    let t0 = std::time::Instant::now();
    let model = DinoV2::load(ctx, &RandomWeights::new(&cfg, 7), &LoadOptions { config: Some(cfg), storage, ..Default::default() }).unwrap();
    let mut r = common::rng("full_size");
    for &s in sides {
        let x = Tensor::from_f32(ctx, "x", &[1, 3, s, s], &r.vec_f32(3 * s * s, -2.0, 2.0)).unwrap();
        let out = model.forward(ctx, &x, &ForwardOptions { intermediate_blocks: vec![cfg.depth / 2] }).unwrap();
        ctx.wait("x").unwrap();
        eprintln!("{}-wide model at {s}²: {:?} since the load began", cfg.embed_dim, t0.elapsed());
        let g = s / 14;
        assert_eq!(out.x_norm_patchtokens.shape(), &[1, g * g, cfg.embed_dim]);
        assert_eq!(out.blocks[0].1.shape(), &[1, cfg.tokens(g, g), cfg.embed_dim]);
        let desc = model.descriptors(ctx, &out).unwrap();
        for (what, t) in [("patch tokens", &out.x_norm_patchtokens), ("cls", &out.x_norm_clstoken), ("gem", &desc.gem)] {
            let v = t.to_f32(ctx).unwrap();
            assert!(v.iter().all(|x| x.is_finite()), "{what} at {s}² is not finite");
            assert!(v.iter().any(|&x| x != 0.0), "{what} at {s}² is all zero");
        }
        let norm: f32 = desc.gem.to_f32(ctx).unwrap().iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-4, "gem norm {norm}");
    }
}

#[test]
fn vit_s14_full_size_at_224_and_336() {
    run_full_size(DinoV2Config::vit_s14(true), &[224, 336], WeightStorage::F32);
}

#[test]
fn vit_l14_full_size_at_224() {
    run_full_size(DinoV2Config::vit_l14(false), &[224], WeightStorage::F16);
}

#[test]
fn embed_command_writes_cls_patch_tokens_and_gem() {
    let path = fixtures().into_iter().find(|p| p.to_str().unwrap().contains("dinov2_b_")).unwrap();
    let f = SafetensorsFile::open(&path).unwrap();
    let dir = std::env::temp_dir().join(format!("sccloc-embed-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let weights = dir.join("w.safetensors");
    write(&weights, &weights_of(&f));
    // A random 8-bit RGB image of 42x70 (multiples of 14: used as it is).
    let mut r = common::rng("embed");
    let (h, w) = (42u32, 70u32);
    let px: Vec<u8> = (0..h * w * 3).map(|_| r.below(256) as u8).collect();
    let img_path = dir.join("img.png");
    image::RgbImage::from_raw(w, h, px.clone()).unwrap().save(&img_path).unwrap();
    let out_path = dir.join("out.safetensors");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_sccloc"))
        .args(["embed", "--heads", "2", "--weights"])
        .arg(&weights)
        .arg("--image")
        .arg(&img_path)
        .arg("--out")
        .arg(&out_path)
        .status()
        .unwrap();
    assert!(st.success());
    let got = SafetensorsFile::open(&out_path).unwrap();
    assert_eq!(got.shape("cls").unwrap(), vec![32]);
    assert_eq!(got.shape("patch_tokens").unwrap(), vec![15, 32]);
    assert_eq!(got.shape("gem").unwrap(), vec![32]);
    // The same image through the library: ToTensor (/255) and ImageNet normalisation by hand.
    let ctx = ctx();
    let mean = [0.485f32, 0.456, 0.406];
    let std = [0.229f32, 0.224, 0.225];
    let n = (h * w) as usize;
    let mut x = vec![0.0f32; 3 * n];
    for i in 0..n {
        for c in 0..3 {
            x[c * n + i] = (px[i * 3 + c] as f32 / 255.0 - mean[c]) / std[c];
        }
    }
    let model = DinoV2::load(ctx, &WeightsOnly(&f), &LoadOptions { num_heads: Some(2), ..Default::default() }).unwrap();
    let out = model.forward(ctx, &Tensor::from_f32(ctx, "x", &[1, 3, h as usize, w as usize], &x).unwrap(), &ForwardOptions::default()).unwrap();
    let desc = model.descriptors(ctx, &out).unwrap();
    assert_close("embed cls", &got.read_f32("cls").unwrap(), &out.x_norm_clstoken.to_f32(ctx).unwrap(), 1e-5);
    assert_close("embed patch_tokens", &got.read_f32("patch_tokens").unwrap(), &out.x_norm_patchtokens.to_f32(ctx).unwrap(), 1e-5);
    assert_close("embed gem", &got.read_f32("gem").unwrap(), &desc.gem.to_f32(ctx).unwrap(), 1e-5);
    std::fs::remove_dir_all(&dir).ok();
}
