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
    /// Which means the NCC subtracts.
    pub means: ChannelMeans,
}

/// Which means a multi-channel NCC subtracts before correlating.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChannelMeans {
    /// Each channel's own mean over the overlap (the NCC of the C channel images, pooled).
    #[default]
    PerChannel,
    /// One mean over every channel and cell of the overlap: the NCC of the flattened
    /// descriptor, as HOPC/CFOG template matching scores it (Ye et al.). In the frequency
    /// domain it needs 6 correlations whatever C, against 2C + 4 per channel.
    Joint,
}

/// Variance floor under which a side counts as flat (as the shaders), absolute.
const FLAT: f64 = 1e-8;
/// Variance floor relative to the side's second moment (as the shaders): the frequency-domain
/// scores ([`crate::gpu::template_fft`]) carry f32 round-off of about 1e-6 of the correlations'
/// magnitude, so a flat overlap (e.g. a single cell, whose per-channel variance is 0) would
/// otherwise get a score of pure round-off; 1e-4 is a coefficient of variation of 1 %, far
/// below any textured descriptor's.
pub const FLAT_RELATIVE: f64 = 1e-4;

/// The sums over one position's overlap (weights `w`) an NCC is computed from.
#[derive(Clone, Copy, Debug)]
pub struct OverlapSums<'a> {
    /// Σ w.
    pub n: f64,
    /// Σ w Σ_c a_c² (map side).
    pub saa: f64,
    /// Σ w Σ_c t_c² (template side).
    pub stt: f64,
    /// Σ w Σ_c a_c t_c.
    pub sat: f64,
    /// Σ w a_c per channel (for [`ChannelMeans::Joint`] only their sum is used, so one entry
    /// holding the sum over channels will do).
    pub sa: &'a [f64],
    /// Σ w t_c per channel (as `sa`).
    pub st: &'a [f64],
}

impl OverlapSums<'_> {
    /// The NCC of `channels`-channel descriptors with the `means` subtracted; `None` when a
    /// side is flat.
    pub fn ncc(&self, channels: usize, means: ChannelMeans) -> Option<f64> {
        let n = self.n;
        let (va, vt, cov) = match means {
            ChannelMeans::PerChannel => {
                let ca: f64 = self.sa.iter().map(|v| v * v).sum();
                let ct: f64 = self.st.iter().map(|v| v * v).sum();
                let cat: f64 = self.sa.iter().zip(self.st).map(|(a, t)| a * t).sum();
                (self.saa - ca / n, self.stt - ct / n, self.sat - cat / n)
            }
            ChannelMeans::Joint => {
                // The flattened descriptor has C values per overlap cell.
                let nn = n * channels as f64;
                let (a, t): (f64, f64) = (self.sa.iter().sum(), self.st.iter().sum());
                (self.saa - a * a / nn, self.stt - t * t / nn, self.sat - a * t / nn)
            }
        };
        let floor = |second_moment: f64| FLAT + FLAT_RELATIVE * second_moment;
        (va > floor(self.saa) && vt > floor(self.stt)).then(|| cov / (va * vt).sqrt())
    }
}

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
                if let Some(v) = (OverlapSums { n, saa, stt, sat, sa: &sa, st: &st }).ncc(d.channels, d.means) {
                    out[y * d.map_w + x] = v as f32;
                }
            }
        }
    }
    out
}
