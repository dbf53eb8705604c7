//! CPU reference of `shaders/template.wgsl`: masked NCC of a multi-channel template centred at
//! every map cell.

/// Shapes and settings of one template correlation.
#[derive(Clone, Copy, Debug)]
pub struct TemplateDims {
    /// Map width, cells.
    pub map_w: usize,
    /// Map height, cells.
    pub map_h: usize,
    /// Template width, cells.
    pub t_w: usize,
    /// Template height, cells.
    pub t_h: usize,
    /// Channels of both.
    pub channels: usize,
    /// Template cell placed on the scored map cell (x).
    pub cx: i64,
    /// Template cell placed on the scored map cell (y).
    pub cy: i64,
    /// Least effective weight (Σ mask·validity) for a score; below it the score is −1.
    pub min_weight: f32,
}

/// Variance floor under which a side counts as flat (as the shader).
const FLAT: f64 = 1e-8;

/// NCC map `[map_h, map_w]`; see the shader for the definition. Accumulates in f64.
pub fn template_ncc(map: &[f32], valid: &[f32], tmpl: &[f32], mask: &[f32], d: TemplateDims) -> Vec<f32> {
    let (pm, pt) = (d.map_w * d.map_h, d.t_w * d.t_h);
    let mut out = vec![-1.0f32; pm];
    for y in 0..d.map_h {
        for x in 0..d.map_w {
            let (mut n, mut saa, mut stt, mut sat) = (0.0f64, 0.0, 0.0, 0.0);
            let mut sa = vec![0.0f64; d.channels];
            let mut st = vec![0.0f64; d.channels];
            for ty in 0..d.t_h {
                let my = y as i64 + ty as i64 - d.cy;
                if my < 0 || my >= d.map_h as i64 {
                    continue;
                }
                for tx in 0..d.t_w {
                    let mx = x as i64 + tx as i64 - d.cx;
                    if mx < 0 || mx >= d.map_w as i64 {
                        continue;
                    }
                    let (ti, mi) = (ty * d.t_w + tx, my as usize * d.map_w + mx as usize);
                    let w = (mask[ti] * valid[mi]) as f64;
                    if w <= 0.0 {
                        continue;
                    }
                    n += w;
                    for c in 0..d.channels {
                        let (a, t) = (map[c * pm + mi] as f64, tmpl[c * pt + ti] as f64);
                        sa[c] += w * a;
                        st[c] += w * t;
                        saa += w * a * a;
                        stt += w * t * t;
                        sat += w * a * t;
                    }
                }
            }
            if n >= d.min_weight as f64 && n > 0.0 {
                let ca: f64 = sa.iter().map(|v| v * v).sum();
                let ct: f64 = st.iter().map(|v| v * v).sum();
                let cat: f64 = sa.iter().zip(&st).map(|(a, t)| a * t).sum();
                let (va, vt, cov) = (saa - ca / n, stt - ct / n, sat - cat / n);
                if va > FLAT && vt > FLAT {
                    out[y * d.map_w + x] = (cov / (va * vt).sqrt()) as f32;
                }
            }
        }
    }
    out
}
