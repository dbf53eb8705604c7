use scc_loc::cpu::template::{template_ncc, ChannelMeans, TemplateDims};
use scc_loc::gpu::{template, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

#[test]
fn template_ncc_matches_cpu_and_finds_the_planted_template() {
    let ctx = ctx();
    let mut r = rng("template_ncc");
    let (c, h, w, th, tw) = (9, 29, 37, 7, 10);
    let map = r.vec_f32(c * h * w, 0.0, 1.0);
    let mut valid: Vec<f32> = (0..h * w).map(|_| if r.next_f64() < 0.9 { 1.0 } else { 0.0 }).collect();
    // Plant the template (cut from the map) with its centre at (20, 13); keep that window valid.
    let (px, py) = (20usize, 13usize);
    let mut tmpl = vec![0.0f32; c * th * tw];
    for ch in 0..c {
        for ty in 0..th {
            for tx in 0..tw {
                let (mx, my) = (px + tx - tw / 2, py + ty - th / 2);
                tmpl[ch * th * tw + ty * tw + tx] = map[ch * h * w + my * w + mx];
                valid[my * w + mx] = 1.0;
            }
        }
    }
    let mask: Vec<f32> = (0..th * tw).map(|i| if i % 11 == 3 { 0.0 } else { 1.0 }).collect();
    let d = TemplateDims {
        map_w: w,
        map_h: h,
        t_w: tw,
        t_h: th,
        channels: c,
        cx: (tw / 2) as i64,
        cy: (th / 2) as i64,
        min_weight: 20.0,
        means: ChannelMeans::PerChannel,
    };
    let want = template_ncc(&map, &valid, &tmpl, &mask, d);
    let tm = Tensor::from_f32(ctx, "map", &[c, h, w], &map).unwrap();
    let tv = Tensor::from_f32(ctx, "valid", &[h, w], &valid).unwrap();
    let tt = Tensor::from_f32(ctx, "tmpl", &[c, th, tw], &tmpl).unwrap();
    let tk = Tensor::from_f32(ctx, "mask", &[th, tw], &mask).unwrap();
    let out = Tensor::empty(ctx, "out", &[h, w], DType::F32).unwrap();
    out.fill_u32(ctx, POISON);
    template::template_ncc_into(ctx, &tm, &tv, &tt, &tk, 20.0, &out).unwrap();
    let got = out.to_f32(ctx).unwrap();
    assert_close("template_ncc", &got, &want, 2e-5);
    let best = (0..h * w).max_by(|&a, &b| want[a].total_cmp(&want[b])).unwrap();
    assert_eq!((best % w, best / w), (px, py));
    assert!((want[best] - 1.0).abs() < 1e-6);
    // Cells whose overlap is too small are -1 (corner: only a quarter of the template overlaps).
    assert_eq!(got[0], -1.0);
}

#[test]
fn template_ncc_rejects_mismatched_channels() {
    let ctx = ctx();
    let m = Tensor::from_f32(ctx, "map", &[2, 4, 4], &[0.0; 32]).unwrap();
    let v = Tensor::from_f32(ctx, "valid", &[4, 4], &[1.0; 16]).unwrap();
    let t = Tensor::from_f32(ctx, "tmpl", &[3, 2, 2], &[0.0; 12]).unwrap();
    let k = Tensor::from_f32(ctx, "mask", &[2, 2], &[1.0; 4]).unwrap();
    assert!(template::template_ncc(ctx, &m, &v, &t, &k, 1.0).is_err());
}
