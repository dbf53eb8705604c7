use scc_loc::cpu::template::{template_ncc, ChannelMeans, TemplateDims};
use scc_loc::cpu::template_fft::template_ncc_fft as cpu_template_ncc_fft;
use scc_loc::gpu::template_fft::{template_ncc_fft, NccScoring, TemplateInput};

const SCORING: NccScoring = NccScoring { threshold: 0.5, min_share: 0.5, min_weight: 1.0, means: ChannelMeans::PerChannel };
use scc_loc::gpu::Tensor;
use scc_loc::util::rng::Rng;

use crate::common::{assert_close, ctx, rng};

/// A map-like feature: non-negative channels with a shared mean (as CFOG's), so the variance
/// is a fraction of the second moment as in retrieval.
fn features(r: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| r.uniform_f32(0.1, 0.6)).collect()
}

fn indicator(r: &mut Rng, n: usize, p: f64) -> Vec<f32> {
    (0..n).map(|_| if r.next_f64() < p { 1.0 } else { 0.0 }).collect()
}

/// Every template's FFT scores against the CPU reference and the direct kernel on a random
/// `c × h × w` map; template 1 is cut from the map at (20, 9) when it fits. Returns the
/// surfaces per means (per channel, joint).
fn check_against_direct(name: &str, (c, h, w): (usize, usize, usize), sizes: &[(usize, usize)]) -> Vec<Vec<Vec<f32>>> {
    let ctx = ctx();
    let mut r = rng(name);
    let map = features(&mut r, c * h * w);
    let valid = indicator(&mut r, h * w, 0.9);
    let mut templates = Vec::new();
    for (k, &(th, tw)) in sizes.iter().enumerate() {
        let mut t = features(&mut r, c * th * tw);
        if k == 1 && 9 + th <= h && 20 + tw <= w {
            for ch in 0..c {
                for y in 0..th {
                    for x in 0..tw {
                        t[ch * th * tw + y * tw + x] = map[ch * h * w + (9 + y) * w + 20 + x];
                    }
                }
            }
        }
        templates.push((th, tw, t, indicator(&mut r, th * tw, 0.85)));
    }
    let (min_share, min_weight) = (0.5f32, 1.0f32);
    let tensors: Vec<(Tensor, Tensor)> = templates
        .iter()
        .map(|(th, tw, t, m)| (Tensor::from_f32(ctx, "tmpl", &[c, *th, *tw], t).unwrap(), Tensor::from_f32(ctx, "mask", &[*th, *tw], m).unwrap()))
        .collect();
    let inputs: Vec<TemplateInput<'_>> = tensors.iter().map(|(t, m)| TemplateInput { template: t, mask: m }).collect();
    let tm = Tensor::from_f32(ctx, "map", &[c, h, w], &map).unwrap();
    let tv = Tensor::from_f32(ctx, "valid", &[h, w], &valid).unwrap();
    let mut by_means = Vec::new();
    for means in [ChannelMeans::PerChannel, ChannelMeans::Joint] {
        let scores = template_ncc_fft(ctx, &tm, &tv, &inputs, NccScoring { threshold: 0.5, min_share, min_weight, means }).unwrap();
        let (surfaces, cells) = scores.read(ctx).unwrap();
        for (k, (th, tw, t, m)) in templates.iter().enumerate() {
            let n_cells: f32 = m.iter().sum();
            assert_eq!(cells[k], n_cells, "template {k}: mask cells");
            let d = TemplateDims {
                map_w: w,
                map_h: h,
                t_w: *tw,
                t_h: *th,
                channels: c,
                cx: (tw / 2) as i64,
                cy: (th / 2) as i64,
                min_weight: (n_cells * min_share).max(min_weight),
                means,
            };
            let direct = template_ncc(&map, &valid, t, m, d);
            let reference = cpu_template_ncc_fft(&map, &valid, t, m, d);
            assert_close(&format!("cpu template_ncc_fft {th}x{tw} {means:?} vs direct"), &reference, &direct, 1e-6);
            assert_close(&format!("template_ncc_fft {th}x{tw} {means:?} vs cpu"), &surfaces[k], &reference, 1e-4);
            assert_close(&format!("template_ncc_fft {th}x{tw} {means:?} vs direct"), &surfaces[k], &direct, 1e-4);
            // Both agree on which cells have a score.
            let scored = |s: &[f32]| s.iter().map(|&v| v > -1.0).collect::<Vec<_>>();
            assert_eq!(scored(&surfaces[k]), scored(&direct), "template {k} {means:?}: scored cells");
        }
        by_means.push(surfaces);
    }
    by_means
}

#[test]
fn template_ncc_fft_matches_the_direct_kernel_for_several_templates() {
    // A 48 x 48 transform grid (2^4 · 3 per side) for the largest template box, 14 x 16; odd
    // and even template sides, one template cut from the map.
    let (c, h, w) = (9usize, 37usize, 40usize);
    let by_means = check_against_direct("template_ncc_fft", (c, h, w), &[(7, 10), (12, 9), (5, 5), (14, 16)]);
    // The two definitions are different scores (the joint one ignores each channel's mean).
    let differ = by_means[0].iter().flatten().zip(by_means[1].iter().flatten()).filter(|(a, b)| **a > -1.0 && (*a - *b).abs() > 1e-3).count();
    assert!(differ > 100, "per-channel and joint means agree at all but {differ} cells");
    let surfaces = &by_means[1];
    // The planted template peaks where it was cut (centre cell (20 + 9/2, 9 + 12/2)).
    let best = (0..h * w).max_by(|&a, &b| surfaces[1][a].total_cmp(&surfaces[1][b])).unwrap();
    assert_eq!((best % w, best / w), (24, 15));
}

#[test]
fn template_ncc_fft_matches_the_direct_kernel_on_odd_and_mirror_row_grids() {
    // A 9 x 9 grid (7 + 2 rows, 8 + 1 columns: every row but the first pairs with another, no
    // Nyquist row or column) and a 9 x 8 grid (5 + 2 columns rounded up to 8: a Nyquist
    // column), where the spectra kernel's frequency pairs (k, -k) fall differently.
    check_against_direct("template_ncc_fft odd", (3, 7, 8), &[(4, 3), (3, 2)]);
    check_against_direct("template_ncc_fft odd-even", (2, 7, 5), &[(4, 4), (3, 3)]);
}

#[test]
fn template_ncc_fft_scores_no_flat_overlap() {
    // A one-cell template has no per-channel variance over any overlap: the direct kernel
    // scores no cell, and the frequency-domain scores must not turn f32 round-off into scores.
    let ctx = ctx();
    let mut r = rng("template_ncc_fft flat");
    let (c, h, w) = (2usize, 7usize, 5usize);
    let map = Tensor::from_f32(ctx, "map", &[c, h, w], &features(&mut r, c * h * w)).unwrap();
    let valid = Tensor::from_f32(ctx, "valid", &[h, w], &vec![1.0; h * w]).unwrap();
    let t = Tensor::from_f32(ctx, "tmpl", &[c, 1, 1], &features(&mut r, c)).unwrap();
    let m = Tensor::from_f32(ctx, "mask", &[1, 1], &[1.0]).unwrap();
    let big = Tensor::from_f32(ctx, "tmpl4", &[c, 4, 4], &features(&mut r, c * 16)).unwrap();
    let m4 = Tensor::from_f32(ctx, "mask4", &[4, 4], &[1.0; 16]).unwrap();
    let inputs = [TemplateInput { template: &t, mask: &m }, TemplateInput { template: &big, mask: &m4 }];
    let (surfaces, _) = template_ncc_fft(ctx, &map, &valid, &inputs, SCORING).unwrap().read(ctx).unwrap();
    let scored = surfaces[0].iter().filter(|&&v| v > -1.0).count();
    assert_eq!(scored, 0, "a one-cell template scored {scored} cells: {:?}", surfaces[0]);
    // Away from the borders (full overlap) the 4 x 4 template has a score.
    assert!(surfaces[1][3 * w + 2] > -1.0, "the 4 x 4 template scores no central cell: {:?}", surfaces[1]);
}

#[test]
fn template_ncc_fft_rejects_bad_inputs() {
    let ctx = ctx();
    let m = Tensor::from_f32(ctx, "map", &[2, 4, 4], &[0.0; 32]).unwrap();
    let v = Tensor::from_f32(ctx, "valid", &[4, 4], &[1.0; 16]).unwrap();
    let t = Tensor::from_f32(ctx, "tmpl", &[3, 2, 2], &[0.0; 12]).unwrap();
    let k = Tensor::from_f32(ctx, "mask", &[2, 2], &[1.0; 4]).unwrap();
    let e = template_ncc_fft(ctx, &m, &v, &[TemplateInput { template: &t, mask: &k }], SCORING).err().expect("channel mismatch").to_string();
    assert!(e.contains("3 channels") && e.contains("2"), "{e}");
    assert!(template_ncc_fft(ctx, &m, &v, &[], SCORING).is_err());
    let t2 = Tensor::from_f32(ctx, "tmpl", &[2, 2, 2], &[0.0; 8]).unwrap();
    let e = template_ncc_fft(ctx, &m, &v, &[TemplateInput { template: &t2, mask: &k }], NccScoring { threshold: f32::NAN, ..SCORING })
        .err()
        .expect("NaN threshold")
        .to_string();
    assert!(e.contains("NaN"), "{e}");
}
