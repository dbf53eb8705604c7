//! CPU reference of `shaders/template_fft.wgsl`: the masked NCC of [`super::template`],
//! computed in the frequency domain (f64), term by term as the shaders do.
//!
//! The direct score at map cell x (template cell `c` on x, overlap weight
//! `w(t) = M(t)·V(x + t − c)`, `M` the template mask, `V` the map validity) needs, per
//! position, the sums
//!
//! | term | sum over the overlap | cross-correlation |
//! | --- | --- | --- |
//! | `n` | Σ w | `M ⋆ V` |
//! | `saa` | Σ w Σ_c a_c² | `M ⋆ (V Σ_c A_c²)` |
//! | `stt` | Σ w Σ_c t_c² | `(M Σ_c T_c²) ⋆ V` |
//! | `sat` | Σ w Σ_c a_c t_c | `Σ_c (M T_c) ⋆ (V A_c)` |
//! | `sa_c` | Σ w a_c | `M ⋆ (V A_c)` |
//! | `st_c` | Σ w t_c | `(M T_c) ⋆ V` |
//!
//! with `(g ⋆ f)(x) = Σ_t g(t) f(x + t − c)`: 2C + 4 correlations of the map's C + 2 planes
//! (`V`, `V Σ A²`, `V A_c`) with the template's C + 2 planes (`M`, `M Σ T²`, `M T_c`). Each is
//! one product of spectra (`conj(Ĝ)·F̂`) on a zero-padded `P_h × P_w` grid, large enough
//! that the circular correlation equals the linear one ([`fft_grid`]). The score is then the
//! direct kernel's: `va = saa − Σ sa_c²/n`, `vt = stt − Σ st_c²/n`,
//! `cov = sat − Σ sa_c st_c/n`, NCC `cov/√(va·vt)`. With one mean over all channels
//! ([`ChannelMeans::Joint`]) only the channel sums `sa = Σ_c sa_c` and `st = Σ_c st_c` enter
//! (`va = saa − sa²/(C n)`, …): sums of spectra products, so 6 correlations whatever C.
//!
//! Masks and validity are indicators here (a value above [`INDICATOR_HALF`] counts as 1, else
//! 0), so `n` is a whole count and is rounded to it: the `n ≥ min_weight` decision is then
//! exactly the direct kernel's, whatever the transform's rounding.

use super::fft::{fft2, fft_length, C64};
use super::template::{ChannelMeans, OverlapSums, TemplateDims};

/// An indicator (mask or validity) value counts as 1 above this, else 0.
pub const INDICATOR_HALF: f32 = 0.5;

/// Side of the transform grid along one axis for a map of `map` cells and a template of `t`
/// cells whose cell `c` sits on the scored map cell: the circular correlation over
/// `P ≥ map + max(c, t − 1 − c)` cells wraps no template cell onto a map cell it does not
/// overlap linearly (and `P ≥ t` holds the template), rounded up to a transform length
/// ([`fft_length`]: `2^a · 3^b`).
pub fn fft_grid(map: usize, t: usize, c: usize) -> usize {
    fft_length((map + c.max(t.saturating_sub(1 + c))).max(t))
}

/// Real planes of the map side, each `[map_h, map_w]`: `V`, `V Σ_c A_c²`, then `V A_c` per
/// channel (C + 2 planes; `V` the validity indicator).
pub fn map_planes(map: &[f32], valid: &[f32], d: &TemplateDims) -> Vec<Vec<f64>> {
    let pm = d.map_w * d.map_h;
    let v: Vec<f64> = valid.iter().map(|&x| if x > INDICATOR_HALF { 1.0 } else { 0.0 }).collect();
    let mut out = vec![v.clone(), (0..pm).map(|i| v[i] * (0..d.channels).map(|c| (map[c * pm + i] as f64).powi(2)).sum::<f64>()).collect()];
    for c in 0..d.channels {
        out.push((0..pm).map(|i| v[i] * map[c * pm + i] as f64).collect());
    }
    out
}

/// Real planes of the template side, each `[t_h, t_w]`: `M`, `M Σ_c T_c²`, then `M T_c`
/// (C + 2 planes; `M` the mask indicator).
pub fn template_planes(tmpl: &[f32], mask: &[f32], d: &TemplateDims) -> Vec<Vec<f64>> {
    map_planes(tmpl, mask, &TemplateDims { map_w: d.t_w, map_h: d.t_h, ..*d })
}

/// The 2C + 4 correlations at every map cell, each `[map_h, map_w]`, in the order
/// `n, saa, stt, sat, sa_0.., st_0..` (module table), by products of f64 spectra.
pub fn correlations(map: &[f32], valid: &[f32], tmpl: &[f32], mask: &[f32], d: &TemplateDims) -> Vec<Vec<f64>> {
    let (cx, cy) = (d.cx.max(0) as usize, d.cy.max(0) as usize);
    let (pw, ph) = (fft_grid(d.map_w, d.t_w, cx), fft_grid(d.map_h, d.t_h, cy));
    let spectrum = |plane: &[f64], w: usize, h: usize| -> Vec<C64> {
        let mut z = vec![[0.0; 2]; pw * ph];
        for y in 0..h {
            for x in 0..w {
                z[y * pw + x] = [plane[y * w + x], 0.0];
            }
        }
        fft2(&mut z, ph, pw, false);
        z
    };
    let a: Vec<Vec<C64>> = map_planes(map, valid, d).iter().map(|p| spectrum(p, d.map_w, d.map_h)).collect();
    let t: Vec<Vec<C64>> = template_planes(tmpl, mask, d).iter().map(|p| spectrum(p, d.t_w, d.t_h)).collect();
    // conj(Ĝ)·F̂ summed over the listed (template, map) plane pairs, back to the map cells:
    // the template sits at the grid's origin, so the correlation of cell x is at x − c.
    let corr = |pairs: &[(usize, usize)]| -> Vec<f64> {
        let mut z = vec![[0.0; 2]; pw * ph];
        for &(ti, ai) in pairs {
            for (k, v) in z.iter_mut().enumerate() {
                let ([gr, gi], [fr, fi]) = (t[ti][k], a[ai][k]);
                v[0] += gr * fr + gi * fi;
                v[1] += gr * fi - gi * fr;
            }
        }
        fft2(&mut z, ph, pw, true);
        let mut out = vec![0.0; d.map_w * d.map_h];
        for y in 0..d.map_h {
            for x in 0..d.map_w {
                let (gx, gy) = ((x + pw - cx) % pw, (y + ph - cy) % ph);
                out[y * d.map_w + x] = z[gy * pw + gx][0];
            }
        }
        out
    };
    let c = d.channels;
    let mut out = vec![corr(&[(0, 0)]), corr(&[(0, 1)]), corr(&[(1, 0)]), corr(&(0..c).map(|k| (2 + k, 2 + k)).collect::<Vec<_>>())];
    match d.means {
        ChannelMeans::PerChannel => {
            out.extend((0..c).map(|k| corr(&[(0, 2 + k)])));
            out.extend((0..c).map(|k| corr(&[(2 + k, 0)])));
        }
        // Σ_c sa_c and Σ_c st_c: sums of products of spectra, one inverse transform each.
        ChannelMeans::Joint => {
            out.push(corr(&(0..c).map(|k| (0, 2 + k)).collect::<Vec<_>>()));
            out.push(corr(&(0..c).map(|k| (2 + k, 0)).collect::<Vec<_>>()));
        }
    }
    out
}

/// The NCC of one position from its correlation values (order of [`correlations`]: 2C + 4
/// per channel, 6 joint), `n` rounded to the whole count; −1 below `min_weight` or when a side
/// is flat.
pub fn score(r: &[f64], channels: usize, min_weight: f32, means: ChannelMeans) -> f32 {
    let n = r[0].round();
    if !(n >= min_weight as f64 && n > 0.0) {
        return -1.0;
    }
    let (sa, st) = match means {
        ChannelMeans::PerChannel => (&r[4..4 + channels], &r[4 + channels..4 + 2 * channels]),
        ChannelMeans::Joint => (&r[4..5], &r[5..6]),
    };
    (OverlapSums { n, saa: r[1], stt: r[2], sat: r[3], sa, st }).ncc(channels, means).map_or(-1.0, |v| v as f32)
}

/// Masked NCC map `[map_h, map_w]` through the frequency domain: the direct
/// [`super::template::template_ncc`]'s scores for indicator masks (module docs). `cx`, `cy`
/// must lie inside the template.
pub fn template_ncc_fft(map: &[f32], valid: &[f32], tmpl: &[f32], mask: &[f32], d: TemplateDims) -> Vec<f32> {
    let r = correlations(map, valid, tmpl, mask, &d);
    (0..d.map_w * d.map_h)
        .map(|i| {
            let v: Vec<f64> = r.iter().map(|p| p[i]).collect();
            score(&v, d.channels, d.min_weight, d.means)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::template::template_ncc;
    use crate::util::rng::Rng;

    #[test]
    fn grid_holds_the_linear_correlation() {
        assert_eq!(fft_grid(78, 30, 15), 96);
        assert_eq!(fft_grid(88, 30, 15), 128);
        assert_eq!(fft_grid(100, 30, 15), 128);
        assert_eq!(fft_grid(114, 30, 15), 144);
        assert_eq!(fft_grid(3, 20, 10), 24);
    }

    #[test]
    fn frequency_domain_ncc_equals_the_direct_sum() {
        let mut r = Rng::new(0x7466_6674);
        let mut unscored = 0;
        let cases = [(9usize, 23usize, 31usize, 9usize, 12usize), (3, 8, 8, 11, 5), (1, 17, 6, 4, 4)];
        for (&(c, h, w, th, tw), means) in cases.iter().flat_map(|k| [(k, ChannelMeans::PerChannel), (k, ChannelMeans::Joint)]) {
            let map = r.vec_f32(c * h * w, 0.0, 1.0);
            let valid: Vec<f32> = (0..h * w).map(|_| if r.next_f64() < 0.85 { 1.0 } else { 0.0 }).collect();
            let tmpl = r.vec_f32(c * th * tw, 0.0, 1.0);
            let mask: Vec<f32> = (0..th * tw).map(|_| if r.next_f64() < 0.8 { 1.0 } else { 0.0 }).collect();
            let d = TemplateDims { map_w: w, map_h: h, t_w: tw, t_h: th, channels: c, cx: (tw / 2) as i64, cy: (th / 2) as i64, min_weight: 6.0, means };
            let want = template_ncc(&map, &valid, &tmpl, &mask, d);
            let got = template_ncc_fft(&map, &valid, &tmpl, &mask, d);
            for (i, (g, e)) in got.iter().zip(&want).enumerate() {
                assert!((g - e).abs() < 1e-5, "{c}x{h}x{w} / {th}x{tw} {means:?}: cell {i}: fft {g} direct {e}");
            }
            assert!(want.iter().any(|&v| v > -1.0), "{c}x{h}x{w} / {th}x{tw}: no cell scored");
            unscored += want.iter().filter(|&&v| v == -1.0).count();
        }
        assert!(unscored > 0, "no cell below the least overlap");
    }
}
