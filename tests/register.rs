//! Weight-free registration: a synthetic warp with contrast inversion and noise, and a real
//! cross-modal pair (VIS_IR_1 of the Jiang et al. 2021 database, data/mmim) within 5 px.

#[path = "common/mod.rs"]
mod common;

use scc_loc::cpu::structural::warp;
use scc_loc::imaging::GrayImage;
use scc_loc::matching::mmim;
use scc_loc::matching::structural::register::{register, register_with_prior, GuidedStart, RegisterParams};
use scc_loc::matching::AlignmentPrior;
use scc_loc::util::rng::Rng;

/// A piecewise-flat scene with edges at all orientations: random filled discs and rotated
/// rectangles on a smooth gradient, so structure (not texture statistics) has to match.
fn scene(w: usize, h: usize, r: &mut Rng) -> Vec<f32> {
    let mut img: Vec<f32> = (0..w * h).map(|i| 0.3 + 0.2 * ((i % w) as f32 / w as f32)).collect();
    for _ in 0..60 {
        let (cx, cy) = (r.uniform_f32(0.0, w as f32), r.uniform_f32(0.0, h as f32));
        let v = r.uniform_f32(0.0, 1.0);
        if r.below(2) == 0 {
            let rad = r.uniform_f32(5.0, 30.0);
            for y in 0..h {
                for x in 0..w {
                    if (x as f32 - cx).hypot(y as f32 - cy) < rad {
                        img[y * w + x] = v;
                    }
                }
            }
        } else {
            let (a, b, t) = (r.uniform_f32(5.0, 40.0), r.uniform_f32(3.0, 15.0), r.uniform_f32(0.0, std::f32::consts::PI));
            let (s, c) = t.sin_cos();
            for y in 0..h {
                for x in 0..w {
                    let (dx, dy) = (x as f32 - cx, y as f32 - cy);
                    if (c * dx + s * dy).abs() < a && (-s * dx + c * dy).abs() < b {
                        img[y * w + x] = v;
                    }
                }
            }
        }
    }
    img
}

/// The fixed image and a moving one that samples it at `hm`·x (moving → fixed), with inverted
/// contrast, 0.5 outside, plus Gaussian noise of σ `noise`.
fn inverted_pair(fixed: Vec<f32>, w: usize, h: usize, hm: &[[f64; 3]; 3], noise: f64, r: &mut Rng) -> (GrayImage, GrayImage) {
    let hf: [f32; 9] = std::array::from_fn(|i| hm[i / 3][i % 3] as f32);
    let (vals, mask) = warp(&fixed, w, h, &hf, w, h);
    let moving: Vec<f32> = vals.iter().zip(&mask).map(|(&v, &m)| if m > 0.0 { 1.0 - v } else { 0.5 } + (noise * r.normal()) as f32).collect();
    (GrayImage { w, h, data: fixed }, GrayImage { w, h, data: moving })
}

#[test]
fn synthetic_warp_with_contrast_inversion_and_noise_is_recovered() {
    let ctx = common::ctx();
    let mut r = common::rng("register synthetic");
    let (w, h) = (320usize, 256usize);
    let fixed = scene(w, h, &mut r);
    // Moving → fixed: rotation ~8°, scale ~1.1, shift, mild perspective (pixel centres at +0.5).
    let t = r.uniform(-0.15, 0.15);
    let s = r.uniform(0.95, 1.1);
    let hm = [
        [s * t.cos(), -s * t.sin(), r.uniform(-15.0, 15.0) + 30.0 * t],
        [s * t.sin(), s * t.cos(), r.uniform(-15.0, 15.0) - 20.0 * t],
        [r.uniform(-1e-4, 1e-4), r.uniform(-1e-4, 1e-4), 1.0],
    ];
    // The moving image samples the fixed one at H·x_m.
    // Contrast inversion plus Gaussian noise (σ = 0.05 on a [0, 1] range).
    let (fi, mi) = inverted_pair(fixed, w, h, &hm, 0.05, &mut r);
    let reg = register(ctx, &fi, &mi, &RegisterParams::default()).expect("registration");
    let worst = worst_transfer(&hm, &reg.homography, w, h);
    eprintln!("synthetic: {} inliers of {} matches, worst transfer error {worst:.3} px", reg.num_inliers, reg.matches.len());
    assert!(reg.num_inliers >= 50, "only {} inliers", reg.num_inliers);
    assert!(worst < 1.0, "homography off by up to {worst:.3} px");
}

#[test]
fn real_visible_infrared_pair_registers_within_5px() {
    let ctx = common::ctx();
    let pair = mmim::read_pair(&common::mmim_pair("VIS_IR/VIS_IR_1"), "VIS_IR").unwrap();
    let f = GrayImage::load(&pair.fixed).unwrap();
    let m = GrayImage::load(&pair.moving).unwrap();
    let reg = register(ctx, &f, &m, &RegisterParams::default()).unwrap();
    let rmse = mmim::landmark_rmse(&pair.gt, &mmim::to_gt_convention(&reg.homography));
    eprintln!("VIS_IR_1: landmark RMSE {rmse:.2} px, {} inliers of {} matches", reg.num_inliers, reg.matches.len());
    assert!(rmse <= 5.0, "VIS_IR_1 landmark RMSE {rmse:.2} px > 5 px");
}

#[test]
fn templates_read_through_a_rotation_turn_their_orientation_channels() {
    use scc_loc::gpu::Tensor;
    use scc_loc::matching::structural::dense::{refine_through, DenseParams, PackedRefine, QueryFrame};
    use scc_loc::matching::structural::features::{structural_input, StructuralParams};
    use scc_loc::matching::Match;
    let ctx = common::ctx();
    let mut r = common::rng("register orientation");
    let (w, h) = (224usize, 224usize);
    let img = GrayImage { w, h, data: scene(w, h, &mut r) }.standardized();
    // The map: the image rotated by 15° about its centre (three quarters of a 20° bin);
    // `g` maps map pixels to image pixels (the warp's sampling matrix).
    let (sn, cs) = 15f64.to_radians().sin_cos();
    let c = (w as f64 / 2.0, h as f64 / 2.0);
    let g = nalgebra::Matrix3::new(cs, -sn, c.0 - cs * c.0 + sn * c.1, sn, cs, c.1 - sn * c.0 - cs * c.1, 0.0, 0.0, 1.0);
    let gf: [f32; 9] = std::array::from_fn(|i| g[(i / 3, i % 3)] as f32);
    let (rot, _) = warp(&img.data, w, h, &gf, w, h);
    let p = StructuralParams::default();
    let fi = structural_input(ctx, &Tensor::from_f32(ctx, "image", &[h, w], &img.data).unwrap(), &p).unwrap();
    let fr = structural_input(ctx, &Tensor::from_f32(ctx, "rotated", &[h, w], &rot).unwrap(), &p).unwrap();
    let (own, packed) = (PackedRefine::new(ctx, &fi).unwrap(), PackedRefine::new(ctx, &fr).unwrap());
    let grid: Vec<Match> = (0..5)
        .flat_map(|j| (0..5).map(move |i| [72.0 + 20.0 * i as f32, 72.0 + 20.0 * j as f32]))
        .map(|x| Match { query: x, map: x, confidence: 0.0 })
        .collect();
    let run = |bins: usize| {
        let mut m = grid.clone();
        let z = refine_through(ctx, &own, &packed, &QueryFrame { to_query: g, bins }, &mut m, 2.0, usize::MAX, &DenseParams::default()).unwrap();
        let err = m.iter().zip(&grid).map(|(a, b)| (a.map[0] - b.map[0]).hypot(a.map[1] - b.map[1])).fold(0.0f32, f32::max);
        (z.iter().sum::<f32>() / z.len() as f32, err)
    };
    let ((turned, e_turned), (plain, e_plain)) = (run(p.bins), run(0));
    eprintln!("mean peak ZNCC: channels turned {turned:.3} (worst shift {e_turned:.2} px), as they are {plain:.3} ({e_plain:.2} px)");
    assert!(turned > plain + 0.05, "turning the orientation channels should raise the ZNCC: {turned:.3} vs {plain:.3}");
    assert!(e_turned < 1.0, "templates through the rotation land {e_turned:.2} px off");
}

/// Worst transfer error (pixels) of `est` against `truth` over a grid of the moving image.
fn worst_transfer(truth: &[[f64; 3]; 3], est: &[[f64; 3]; 3], w: usize, h: usize) -> f64 {
    let mut worst = 0.0f64;
    for y in (16..h - 16).step_by(24) {
        for x in (16..w - 16).step_by(24) {
            let p = [x as f64 + 0.5, y as f64 + 0.5];
            let (a, b) = (mmim::apply(truth, p), mmim::apply(est, p));
            worst = worst.max((a[0] - b[0]).hypot(a[1] - b[1]));
        }
    }
    worst
}

#[test]
fn an_alignment_prior_seeds_the_guided_stage_and_loses_to_a_better_global_start() {
    let ctx = common::ctx();
    let mut r = common::rng("register prior");
    let (w, h) = (320usize, 256usize);
    let fixed = scene(w, h, &mut r);
    // Moving → fixed: a shift of tens of pixels and a small rotation, contrast inverted.
    let t = r.uniform(-0.03, 0.03);
    let (tx, ty) = (r.uniform(-25.0, 25.0), r.uniform(-25.0, 25.0));
    let hm = [[t.cos(), -t.sin(), tx], [t.sin(), t.cos(), ty], [0.0, 0.0, 1.0]];
    let (fi, mi) = inverted_pair(fixed, w, h, &hm, 0.03, &mut r);

    // A global stage that cannot produce a match (confidence floor above 1): only the prior
    // can start the guided stage. The prior's shift is off by a few pixels.
    let mut blind = RegisterParams::default();
    blind.hypotheses.clear();
    blind.dense.min_confidence = 2.0;
    assert!(register(ctx, &fi, &mi, &blind).is_err(), "a blind global stage must fail without a prior");
    let (ex, ey) = (r.uniform(-6.0, 6.0), r.uniform(-6.0, 6.0));
    let prior = AlignmentPrior { homography: [[1.0, 0.0, tx + ex], [0.0, 1.0, ty + ey], [0.0, 0.0, 1.0]], uncertainty_px: 16.0 };
    let reg = register_with_prior(ctx, &fi, &mi, &blind, Some(&prior)).expect("registration from the prior");
    let worst = worst_transfer(&hm, &reg.homography, w, h);
    eprintln!("prior start: {:?}, {} inliers, worst transfer error {worst:.3} px", reg.start, reg.num_inliers);
    assert_eq!(reg.start, GuidedStart::Prior);
    assert!(reg.num_inliers >= 50, "only {} inliers", reg.num_inliers);
    assert!(worst < 1.0, "homography off by up to {worst:.3} px");

    // A wrong prior (60 px off) does not displace a good global start.
    let wrong = AlignmentPrior { homography: [[1.0, 0.0, tx + 60.0], [0.0, 1.0, ty - 60.0], [0.0, 0.0, 1.0]], uncertainty_px: 16.0 };
    let reg = register_with_prior(ctx, &fi, &mi, &RegisterParams::default(), Some(&wrong)).expect("registration");
    let worst = worst_transfer(&hm, &reg.homography, w, h);
    eprintln!("wrong prior: start {:?}, {} inliers, worst {worst:.3} px", reg.start, reg.num_inliers);
    assert!(matches!(reg.start, GuidedStart::Global(_)), "start {:?}", reg.start);
    assert!(worst < 1.0, "homography off by up to {worst:.3} px");
}
