//! CPU reference of `shaders/correlation.wgsl`: all-pairs and local correlation between
//! feature maps `[C, H, W]` (flattened over positions: `[C, N]`).

/// `S[i, j] = Σ_c a[c, i] · b[c, j]`, row-major `[na, nb]`.
pub fn corr_all(a: &[f32], b: &[f32], c: usize, na: usize, nb: usize) -> Vec<f32> {
    let mut s = vec![0.0f32; na * nb];
    for ch in 0..c {
        let ra = &a[ch * na..(ch + 1) * na];
        let rb = &b[ch * nb..(ch + 1) * nb];
        for i in 0..na {
            let av = ra[i];
            let row = &mut s[i * nb..(i + 1) * nb];
            for j in 0..nb {
                row[j] += av * rb[j];
            }
        }
    }
    s
}

/// Best match of one line of a score matrix (a row, or a column read with a stride).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Best {
    /// Index of the maximum along the line.
    pub arg: usize,
    /// The maximum.
    pub best: f32,
    /// Largest value outside the (2e+1)² grid neighbourhood of the maximum (−3.4e38 if none).
    pub second: f32,
    /// Softmax mass `Σ_j exp((s_j − best) / τ)` (≥ 1); `1 / mass` is the softmax probability
    /// of the maximum.
    pub mass: f32,
}

/// [`Best`] of `lines` lines of `s`: line `l`, element `j` at `s[l·line_stride + j·elem_stride]`,
/// `len` elements; the line's elements form a grid of width `grid_w` (for the exclusion).
#[allow(clippy::too_many_arguments)]
pub fn best_along(s: &[f32], lines: usize, len: usize, line_stride: usize, elem_stride: usize, grid_w: usize, excl: usize, tau: f32) -> Vec<Best> {
    let gw = grid_w.max(1) as i64;
    (0..lines)
        .map(|l| {
            let v = |j: usize| s[l * line_stride + j * elem_stride];
            let (mut best, mut arg) = (-3.4e38f32, 0usize);
            for j in 0..len {
                if v(j) > best {
                    best = v(j);
                    arg = j;
                }
            }
            let (bx, by) = (arg as i64 % gw, arg as i64 / gw);
            let mut second = -3.4e38f32;
            let mut mass = 0.0f32;
            for j in 0..len {
                mass += ((v(j) - best) / tau).exp();
                let (jx, jy) = (j as i64 % gw, j as i64 / gw);
                if ((jx - bx).abs() > excl as i64 || (jy - by).abs() > excl as i64) && v(j) > second {
                    second = v(j);
                }
            }
            Best { arg, best, second, mass }
        })
        .collect()
}

/// Bilinear tap of channel `c` of a `[C, h, w]` map at continuous (x, y) (centres at +0.5),
/// taps outside the map count as zero.
pub fn tap(f: &[f32], h: usize, w: usize, c: usize, x: f32, y: f32) -> f32 {
    let (fx, fy) = (x - 0.5, y - 0.5);
    let (x0, y0) = (fx.floor() as i64, fy.floor() as i64);
    let (ax, ay) = (fx - fx.floor(), fy - fy.floor());
    let mut acc = 0.0;
    for j in 0..2i64 {
        for i in 0..2i64 {
            let (xi, yi) = (x0 + i, y0 + j);
            if xi >= 0 && yi >= 0 && xi < w as i64 && yi < h as i64 {
                let wgt = if i == 1 { ax } else { 1.0 - ax } * if j == 1 { ay } else { 1.0 - ay };
                acc += wgt * f[(c * h + yi as usize) * w + xi as usize];
            }
        }
    }
    acc
}

/// Local correlation: for point n with `pts[n] = (x1, y1, x2, y2)` (feature-map pixels),
/// `out[n·k² + (dy+r)·k + dx+r] = Σ_c F1(x1, y1)_c · F2(x2+dx, y2+dy)_c`, k = 2r+1.
#[allow(clippy::too_many_arguments)]
pub fn corr_local(f1: &[f32], h1: usize, w1: usize, f2: &[f32], h2: usize, w2: usize, c: usize, pts: &[[f32; 4]], r: usize) -> Vec<f32> {
    let k = 2 * r + 1;
    let mut out = vec![0.0f32; pts.len() * k * k];
    for (n, p) in pts.iter().enumerate() {
        let q: Vec<f32> = (0..c).map(|ch| tap(f1, h1, w1, ch, p[0], p[1])).collect();
        for o in 0..k * k {
            let dx = (o % k) as f32 - r as f32;
            let dy = (o / k) as f32 - r as f32;
            out[n * k * k + o] = (0..c).map(|ch| q[ch] * tap(f2, h2, w2, ch, p[2] + dx, p[3] + dy)).sum();
        }
    }
    out
}

/// Running sums of a zero-normalised cross-correlation between paired samples (f64).
#[derive(Default)]
struct Zncc {
    sx: f64,
    sy: f64,
    sxx: f64,
    syy: f64,
    sxy: f64,
    n: f64,
}

impl Zncc {
    fn add(&mut self, u: f64, v: f64) {
        self.sx += u;
        self.sy += v;
        self.sxx += u * u;
        self.syy += v * v;
        self.sxy += u * v;
        self.n += 1.0;
    }

    /// The ZNCC, or `None` without samples or when either side is constant (|σ_u σ_v| ≤ 1e-12).
    fn value(&self) -> Option<f64> {
        if self.n <= 0.0 {
            return None;
        }
        let d = ((self.sxx - self.sx * self.sx / self.n) * (self.syy - self.sy * self.sy / self.n)).max(0.0).sqrt();
        (d > 1e-12).then(|| (self.sxy - self.sx * self.sy / self.n) / d)
    }
}

/// Where `corr_patch` samples its templates in map 1: template tap (x, y) (template-frame cell
/// coordinates, centres at +0.5) is read at `homography` · (x, y, 1) (map-1 cell coordinates,
/// dehomogenised, bilinear), and with `bins` ≥ 2 the channels are orientation bins (groups of
/// `bins` consecutive channels over 0–180°) rotated by `bin_shift` bins: template channel k of
/// a group is map 1's bin k + `bin_shift` of that group, linearly interpolated, circularly.
/// [`TemplateFrame::IDENTITY`] reads map 1 as it is (the plain template match).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TemplateFrame {
    /// Row-major 3×3: template-frame cell coordinates → map-1 cell coordinates.
    pub homography: [f32; 9],
    /// Orientation bins per channel group (0 or 1: channels are not rotated).
    pub bins: usize,
    /// Rotation of the orientation channels, bins.
    pub bin_shift: f32,
}

impl TemplateFrame {
    /// Map 1's own frame, channels as they are.
    pub const IDENTITY: Self = Self { homography: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], bins: 0, bin_shift: 0.0 };

    /// Map-1 cell coordinates of template-frame point (x, y), computed as the shader does (f32).
    pub fn apply(&self, x: f32, y: f32) -> (f32, f32) {
        let g = &self.homography;
        let w = g[6] * x + g[7] * y + g[8];
        ((g[0] * x + g[1] * y + g[2]) / w, (g[3] * x + g[4] * y + g[5]) / w)
    }

    /// Template channel `c` at map-1 position (x, y) of a `[C, h, w]` map (see the type's docs).
    pub fn tap(&self, f: &[f32], h: usize, w: usize, c: usize, x: f32, y: f32) -> f32 {
        if self.bins < 2 {
            return tap(f, h, w, c, x, y);
        }
        let b = self.bins;
        let g0 = c / b * b;
        let kf = (c - g0) as f32 + self.bin_shift;
        let lo = kf.floor();
        let a = kf - lo;
        let k0 = (lo as i64).rem_euclid(b as i64) as usize;
        let k1 = (k0 + 1) % b;
        (1.0 - a) * tap(f, h, w, g0 + k0, x, y) + a * tap(f, h, w, g0 + k1, x, y)
    }
}

/// [`corr_patch`] with templates sampled through `frame` (see [`TemplateFrame`]): the taps of
/// point n are `frame` applied to `(x1, y1) + t·step`; the map side is unchanged.
#[allow(clippy::too_many_arguments)]
pub fn corr_patch_framed(
    f1: &[f32],
    h1: usize,
    w1: usize,
    f2: &[f32],
    h2: usize,
    w2: usize,
    c: usize,
    pts: &[[f32; 4]],
    r: usize,
    patch: usize,
    step: usize,
    frame: &TemplateFrame,
) -> Vec<f32> {
    let k = 2 * r + 1;
    let mut out = vec![0.0f32; pts.len() * k * k];
    let (pr, st) = (patch as i64, step as i64);
    for (n, p) in pts.iter().enumerate() {
        // The template, gathered once per point: [tap][channel].
        let kt = (2 * patch + 1) * (2 * patch + 1);
        let mut tpl = vec![0.0f64; kt * c];
        for ty in -pr..=pr {
            for tx in -pr..=pr {
                let t = ((ty + pr) * (2 * pr + 1) + tx + pr) as usize;
                let (x, y) = frame.apply(p[0] + (tx * st) as f32, p[1] + (ty * st) as f32);
                for ch in 0..c {
                    tpl[t * c + ch] = frame.tap(f1, h1, w1, ch, x, y) as f64;
                }
            }
        }
        zncc_offsets(&tpl, c, f2, h2, w2, p, r, patch, step, &mut out[n * k * k..(n + 1) * k * k]);
    }
    out
}

/// The ZNCC of one point's gathered template `tpl` (`[tap][channel]`, taps row-major over
/// `(2P+1)²`) against F2 at every offset of the `(2r+1)²` window around cell `(⌊x2⌋, ⌊y2⌋)` of
/// `p`, into `out` (offsets row-major; taps outside F2 dropped; left 0 where either side is
/// constant). Shared by [`corr_patch`] and [`corr_patch_framed`], which differ only in how the
/// template is sampled.
#[allow(clippy::too_many_arguments)]
fn zncc_offsets(tpl: &[f64], c: usize, f2: &[f32], h2: usize, w2: usize, p: &[f32; 4], r: usize, patch: usize, step: usize, out: &mut [f32]) {
    let k = 2 * r + 1;
    let (pr, st) = (patch as i64, step as i64);
    for (o, slot) in out.iter_mut().enumerate().take(k * k) {
        let dx = (o % k) as i64 - r as i64;
        let dy = (o / k) as i64 - r as i64;
        let (cx, cy) = (p[2].floor() as i64 + dx, p[3].floor() as i64 + dy);
        let mut z = Zncc::default();
        for ty in -pr..=pr {
            let yy = cy + ty * st;
            if yy < 0 || yy >= h2 as i64 {
                continue;
            }
            for tx in -pr..=pr {
                let xx = cx + tx * st;
                if xx < 0 || xx >= w2 as i64 {
                    continue;
                }
                let t = ((ty + pr) * (2 * pr + 1) + tx + pr) as usize;
                for ch in 0..c {
                    z.add(tpl[t * c + ch], f2[(ch * h2 + yy as usize) * w2 + xx as usize] as f64);
                }
            }
        }
        if let Some(v) = z.value() {
            *slot = v as f32;
        }
    }
}

/// Template matching by ZNCC (see `gpu::correlation::corr_patch`): for point n and offset
/// (dx, dy), the zero-normalised cross-correlation over channels and the (2P+1)² taps
/// `(tx, ty)·step` of F1 at `(x1, y1) + t` (bilinear) and F2 at cell
/// `(⌊x2⌋ + dx, ⌊y2⌋ + dy) + t`, taps outside F2 dropped; 0 when either side is constant.
#[allow(clippy::too_many_arguments)]
pub fn corr_patch(
    f1: &[f32],
    h1: usize,
    w1: usize,
    f2: &[f32],
    h2: usize,
    w2: usize,
    c: usize,
    pts: &[[f32; 4]],
    r: usize,
    patch: usize,
    step: usize,
) -> Vec<f32> {
    let k = 2 * r + 1;
    let mut out = vec![0.0f32; pts.len() * k * k];
    let (pr, st) = (patch as i64, step as i64);
    for (n, p) in pts.iter().enumerate() {
        // The template at the point's taps (bilinear in F1): [tap][channel].
        let mut tpl = Vec::with_capacity((2 * patch + 1) * (2 * patch + 1) * c);
        for ty in -pr..=pr {
            for tx in -pr..=pr {
                for ch in 0..c {
                    tpl.push(tap(f1, h1, w1, ch, p[0] + (tx * st) as f32, p[1] + (ty * st) as f32) as f64);
                }
            }
        }
        zncc_offsets(&tpl, c, f2, h2, w2, p, r, patch, step, &mut out[n * k * k..(n + 1) * k * k]);
    }
    out
}

/// Masked template ZNCC (see `gpu::correlation::template_ncc`): `out[j·ww + i]` for the
/// placement with the template's top-left cell at `(x0 + i, y0 + j)` of the map.
#[allow(clippy::too_many_arguments)]
pub fn template_ncc(t: &[f32], mask: &[f32], th: usize, tw: usize, map: &[f32], h: usize, w: usize, c: usize, origin: [usize; 2], win: [usize; 2]) -> Vec<f32> {
    let mut out = vec![0.0f32; win[0] * win[1]];
    for j in 0..win[1] {
        for i in 0..win[0] {
            let (ox, oy) = (origin[0] + i, origin[1] + j);
            let mut z = Zncc::default();
            for ty in 0..th {
                for tx in 0..tw {
                    let (xx, yy) = (ox + tx, oy + ty);
                    if xx >= w || yy >= h || mask[ty * tw + tx] < 0.5 {
                        continue;
                    }
                    for ch in 0..c {
                        let u = t[ch * th * tw + ty * tw + tx] as f64;
                        let v = map[ch * h * w + yy * w + xx] as f64;
                        z.add(u, v);
                    }
                }
            }
            if let Some(v) = z.value() {
                out[j * win[0] + i] = v as f32;
            }
        }
    }
    out
}
