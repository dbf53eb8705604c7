//! Image loading (files the test writes itself, and one real MMIM PNG read in place) and the
//! query / tile preprocessing against the CPU references and the authors' PIL pipeline.

mod common;

use scc_loc::cpu::resample as cref;
use scc_loc::imaging::{self, ImageF32, ImagingError, IMAGENET_MEAN, IMAGENET_STD};

use common::{assert_close, ctx, rng};

/// A fresh directory for this test's files.
fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("sccloc-imaging-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn loads_8_and_16_bit_grey_rgb_rgba() {
    let mut r = rng("imaging load");
    let dir = scratch("load");
    let (w, h) = (13u32, 7u32);
    let n = (w * h) as usize;
    let g8: Vec<u8> = (0..n).map(|_| r.below(256) as u8).collect();
    let g16: Vec<u16> = (0..n).map(|_| r.below(65536) as u16).collect();
    let rgb8: Vec<u8> = (0..3 * n).map(|_| r.below(256) as u8).collect();
    let rgba8: Vec<u8> = (0..4 * n).map(|_| r.below(256) as u8).collect();
    let rgb16: Vec<u16> = (0..3 * n).map(|_| r.below(65536) as u16).collect();

    let p = dir.join("g8.png");
    image::GrayImage::from_raw(w, h, g8.clone()).unwrap().save(&p).unwrap();
    let im = imaging::load_image(&p).unwrap();
    assert_eq!((im.width, im.height, im.channels), (13, 7, 1));
    assert_eq!(im.data, g8.iter().map(|&v| v as f32 / 255.0).collect::<Vec<_>>());

    let p = dir.join("g16.png");
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, g16.clone()).unwrap().save(&p).unwrap();
    let im = imaging::load_image(&p).unwrap();
    assert_eq!(im.channels, 1);
    assert_eq!(im.data, g16.iter().map(|&v| v as f32 / 65535.0).collect::<Vec<_>>());

    // Interleaved RGB(A) becomes planar RGB, alpha dropped.
    let planar = |px: &[f32], ch: usize| -> Vec<f32> { (0..3).flat_map(|c| (0..n).map(move |i| px[i * ch + c])).collect() };
    let p = dir.join("rgb8.png");
    image::RgbImage::from_raw(w, h, rgb8.clone()).unwrap().save(&p).unwrap();
    let im = imaging::load_image(&p).unwrap();
    assert_eq!(im.channels, 3);
    assert_eq!(im.data, planar(&rgb8.iter().map(|&v| v as f32 / 255.0).collect::<Vec<_>>(), 3));

    let p = dir.join("rgba8.png");
    image::RgbaImage::from_raw(w, h, rgba8.clone()).unwrap().save(&p).unwrap();
    let im = imaging::load_image(&p).unwrap();
    assert_eq!(im.channels, 3);
    assert_eq!(im.data, planar(&rgba8.iter().map(|&v| v as f32 / 255.0).collect::<Vec<_>>(), 4));

    let p = dir.join("rgb16.tif");
    image::ImageBuffer::<image::Rgb<u16>, _>::from_raw(w, h, rgb16.clone()).unwrap().save(&p).unwrap();
    let im = imaging::load_image(&p).unwrap();
    assert_eq!(im.data, planar(&rgb16.iter().map(|&v| v as f32 / 65535.0).collect::<Vec<_>>(), 3));

    // A grey thermal-style JPEG (lossy: a smooth ramp survives within a few levels).
    let ramp: Vec<u8> = (0..64 * 48).map(|i| ((i % 64) * 4) as u8).collect();
    let p = dir.join("thermal.JPG");
    image::GrayImage::from_raw(64, 48, ramp.clone()).unwrap().save_with_format(&p, image::ImageFormat::Jpeg).unwrap();
    let im = imaging::load_image(&p).unwrap();
    assert_eq!((im.width, im.height, im.channels), (64, 48, 1));
    let worst = im.data.iter().zip(&ramp).map(|(a, &b)| (a - b as f32 / 255.0).abs()).fold(0.0f32, f32::max);
    assert!(worst < 8.0 / 255.0, "JPEG ramp off by {worst}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn missing_and_corrupt_files_name_the_path() {
    let dir = scratch("errors");
    let missing = dir.join("nope.png");
    match imaging::load_image(&missing) {
        Err(e @ ImagingError::Open { .. }) => assert!(e.to_string().contains("nope.png"), "{e}"),
        other => panic!("expected Open error, got {other:?}"),
    }
    let corrupt = dir.join("corrupt.png");
    std::fs::write(&corrupt, b"\x89PNG\r\n\x1a\nthis is not a png").unwrap();
    match imaging::load_image(&corrupt) {
        Err(e @ ImagingError::Decode { .. }) => assert!(e.to_string().contains("corrupt.png"), "{e}"),
        other => panic!("expected Decode error, got {other:?}"),
    }
    let garbage = dir.join("garbage.jpg");
    std::fs::write(&garbage, [0u8, 1, 2, 3, 4, 5]).unwrap();
    let e = imaging::load_image(&garbage).unwrap_err();
    assert!(e.to_string().contains("garbage.jpg"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn grey_rgb_conversion_crop_and_shape_errors() {
    let rgb = ImageF32::new(2, 1, 3, vec![1.0, 0.0, 0.0, 1.0, 0.0, 0.0]).unwrap();
    let g = rgb.to_grey();
    assert_eq!(g.channels, 1);
    assert!((g.data[0] - 0.299).abs() < 1e-7 && (g.data[1] - 0.587).abs() < 1e-7);
    let back = g.to_rgb();
    assert_eq!(back.channels, 3);
    assert_eq!(back.plane(2), g.plane(0));
    let e = ImageF32::new(2, 2, 3, vec![0.0; 5]).unwrap_err().to_string();
    assert!(e.contains("12 values") && e.contains('5'), "{e}");
    let wide = ImageF32::new(5, 3, 1, (0..15).map(|v| v as f32).collect()).unwrap();
    let sq = wide.center_square_crop();
    assert_eq!((sq.width, sq.height), (3, 3));
    assert_eq!(sq.data, vec![1.0, 2.0, 3.0, 6.0, 7.0, 8.0, 11.0, 12.0, 13.0]);
    assert!(wide.crop(3, 0, 3, 1).is_err());
    let st = ImageF32::new(3, 1, 1, vec![0.30, 0.32, 0.34]).unwrap().stretch_minmax();
    assert!((st.data[0]).abs() < 1e-6 && (st.data[1] - 0.5).abs() < 1e-5 && (st.data[2] - 1.0).abs() < 1e-6, "{:?}", st.data);
    assert!(ImageF32::new(2, 1, 1, vec![0.4, 0.4]).unwrap().stretch_minmax().data.iter().all(|&v| v == 0.0));
}

fn cpu_normalize(x: &[f32], hw: usize, lo: f32, hi: f32) -> Vec<f32> {
    cref::normalize(x, hw, &IMAGENET_MEAN, &IMAGENET_STD, lo, hi)
}

#[test]
fn prepare_query_and_tiles_match_cpu_composition() {
    let ctx = ctx();
    let mut r = rng("prepare");
    let (w, h) = (61, 45);
    let rgb = ImageF32::new(w, h, 3, r.vec_f32(3 * w * h, 0.0, 1.0)).unwrap();
    let grey = ImageF32::new(w, h, 1, r.vec_f32(w * h, 0.0, 1.0)).unwrap();

    let (oh, ow) = (28, 42);
    let got = imaging::prepare_query(ctx, &rgb, oh, ow).unwrap();
    assert_eq!(got.shape(), &[1, 3, oh, ow]);
    let want = cpu_normalize(&cref::resize_antialias_bicubic(&rgb.data, 3, h, w, oh, ow), oh * ow, 0.0, 1.0);
    assert_close("prepare_query rgb", &got.to_f32(ctx).unwrap(), &want, 1e-5);

    let got = imaging::prepare_query(ctx, &grey, oh, ow).unwrap();
    let want = cpu_normalize(&cref::resize_antialias_bicubic(&grey.to_rgb().data, 3, h, w, oh, ow), oh * ow, 0.0, 1.0);
    assert_close("prepare_query grey", &got.to_f32(ctx).unwrap(), &want, 1e-5);

    // Tiles of different sizes, one already at the target size.
    let t2 = ImageF32::new(ow, oh, 3, r.vec_f32(3 * ow * oh, 0.0, 1.0)).unwrap();
    let got = imaging::prepare_tiles(ctx, &[&rgb, &grey, &t2], oh, ow).unwrap();
    assert_eq!(got.shape(), &[3, 3, oh, ow]);
    let mut want = cpu_normalize(&cref::bilinear(&rgb.data, 3, h, w, oh, ow), oh * ow, f32::NEG_INFINITY, f32::INFINITY);
    want.extend(cpu_normalize(&cref::bilinear(&grey.to_rgb().data, 3, h, w, oh, ow), oh * ow, f32::NEG_INFINITY, f32::INFINITY));
    want.extend(cpu_normalize(&t2.data, oh * ow, f32::NEG_INFINITY, f32::INFINITY));
    assert_close("prepare_tiles", &got.to_f32(ctx).unwrap(), &want, 1e-5);

    let single = imaging::prepare_tile(ctx, &rgb, oh, ow).unwrap().to_f32(ctx).unwrap();
    assert_close("prepare_tile", &single, &want[..3 * oh * ow], 1e-5);

    let e = imaging::prepare_query(ctx, &rgb, 0, 5).unwrap_err().to_string();
    assert!(e.contains("0x5"), "{e}");
}

/// A real RGB PNG from the MMIM data, read in place: decoded values, and the query path
/// against the authors' (PIL 8-bit resize + ToTensor + Normalize, fixture made by
/// weights-tools/make_resample_fixture.py).
#[test]
fn real_mmim_png_loads_and_matches_the_pil_query_pipeline() {
    let path = common::mmim_pair("VIS_IR/VIS_IR_1").join("fixed.png");
    let im = imaging::load_image(&path).unwrap();
    assert_eq!((im.width, im.height, im.channels), (338, 253, 3));
    // First pixel and channel means, as PIL/numpy read them.
    let first = [im.plane(0)[0], im.plane(1)[0], im.plane(2)[0]];
    assert_eq!(first, [46.0 / 255.0, 44.0 / 255.0, 58.0 / 255.0]);
    let means: Vec<f64> = (0..3).map(|c| im.plane(c).iter().map(|&v| v as f64).sum::<f64>() / (338.0 * 253.0)).collect();
    for (m, want) in means.iter().zip([135.53547957, 126.95375026, 144.23665131]) {
        assert!((m * 255.0 - want).abs() < 1e-4, "channel mean {} vs {want}", m * 255.0);
    }

    let fx = std::fs::read(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/prepare_query_pil.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&fx).unwrap();
    let q = st.tensor("query").unwrap();
    let want: Vec<f32> = bytemuck::pod_collect_to_vec(q.data());
    let (oh, ow) = (q.shape()[2], q.shape()[3]);
    let got = imaging::prepare_query(ctx(), &im, oh, ow).unwrap().to_f32(ctx()).unwrap();
    // PIL rounds each pass to 8 bits: at most ~1 level (1/255) after two passes, divided by
    // the smallest std 0.224.
    let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    let mean_abs = got.iter().zip(&want).map(|(a, b)| (a - b).abs() as f64).sum::<f64>() / got.len() as f64;
    eprintln!("prepare_query vs PIL 8-bit: max {worst:.4e}, mean {mean_abs:.4e}");
    assert!(worst <= 1.01 / 255.0 / 0.224, "max deviation {worst}");
    assert!(mean_abs < 0.5 / 255.0 / 0.224, "mean deviation {mean_abs}");
}
