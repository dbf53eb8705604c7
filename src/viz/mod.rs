//! Pictures for people: an RGB canvas with lines, circles, rectangles, heatmap overlays and a
//! tiny bitmap font, written as PNG. Used by `--viz` outputs (retrieval heatmaps, SGVA re-crops,
//! matches before/after each C-SATSF stage, the final estimate on the map).

mod font;

use std::path::Path;

use thiserror::Error;

/// An 8-bit RGB colour.
pub type Rgb = [u8; 3];

/// Colours used across the pictures.
pub mod colors {
    use super::Rgb;
    /// Ground truth.
    pub const TRUTH: Rgb = [0, 255, 127];
    /// Prediction.
    pub const PREDICTION: Rgb = [230, 40, 60];
    /// Inlier / kept match.
    pub const KEPT: Rgb = [40, 220, 60];
    /// Rejected match.
    pub const REJECTED: Rgb = [220, 60, 40];
    /// Tiles, boxes.
    pub const BOX: Rgb = [255, 220, 0];
    /// Secondary boxes (re-crops).
    pub const BOX2: Rgb = [0, 200, 255];
    /// Labels.
    pub const TEXT: Rgb = [255, 255, 255];
}

/// Writing a picture failed.
#[derive(Debug, Error)]
pub enum VizError {
    /// The PNG could not be written.
    #[error("cannot write picture {path}: {message}")]
    Write {
        /// Output path.
        path: String,
        /// The cause.
        message: String,
    },
}

/// An RGB canvas, row-major, origin at the top-left, pixel centres at +0.5.
#[derive(Clone, Debug)]
pub struct Canvas {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// RGB bytes, `3 * width * height`.
    pub data: Vec<u8>,
}

impl Canvas {
    /// A canvas filled with `c`.
    pub fn new(width: u32, height: u32, c: Rgb) -> Self {
        let mut data = Vec::with_capacity((width * height * 3) as usize);
        for _ in 0..width * height {
            data.extend_from_slice(&c);
        }
        Self { width, height, data }
    }

    /// A canvas from a grey image in [0, 1] (values clamped).
    pub fn from_grey(width: u32, height: u32, grey: &[f32]) -> Self {
        let mut data = Vec::with_capacity(grey.len() * 3);
        for &g in grey {
            let v = (g.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            data.extend_from_slice(&[v, v, v]);
        }
        data.resize((width * height * 3) as usize, 0);
        Self { width, height, data }
    }

    /// A canvas from planar RGB or grey f32 data in [0, 1] (`channels` 1 or 3, planes of
    /// `width*height`).
    pub fn from_planar(width: u32, height: u32, channels: usize, planes: &[f32]) -> Self {
        let n = (width * height) as usize;
        if channels < 3 || planes.len() < 3 * n {
            return Self::from_grey(width, height, &planes[..n.min(planes.len())]);
        }
        let mut data = Vec::with_capacity(n * 3);
        for i in 0..n {
            for c in 0..3 {
                data.push((planes[c * n + i].clamp(0.0, 1.0) * 255.0 + 0.5) as u8);
            }
        }
        Self { width, height, data }
    }

    /// Sets one pixel (ignored outside the canvas).
    pub fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            let i = ((y as u32 * self.width + x as u32) * 3) as usize;
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Blends `c` over one pixel with opacity `a` in [0, 1].
    pub fn blend(&mut self, x: i64, y: i64, c: Rgb, a: f32) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            let i = ((y as u32 * self.width + x as u32) * 3) as usize;
            for (d, &ck) in self.data[i..i + 3].iter_mut().zip(c.iter()) {
                let v = *d as f32 * (1.0 - a) + ck as f32 * a;
                *d = v.round().clamp(0.0, 255.0) as u8;
            }
        }
    }

    /// A line between two continuous points, `thickness` pixels wide.
    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], c: Rgb, thickness: u32) {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let steps = dx.abs().max(dy.abs()).ceil().max(1.0) as usize;
        let r = thickness as i64 / 2;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let x = (a[0] + t * dx).floor() as i64;
            let y = (a[1] + t * dy).floor() as i64;
            for oy in -r..=r {
                for ox in -r..=r {
                    self.put(x + ox, y + oy, c);
                }
            }
        }
    }

    /// Circle outline (or filled) of radius `radius` pixels around a continuous point.
    pub fn circle(&mut self, centre: [f64; 2], radius: f64, c: Rgb, filled: bool) {
        let r = radius.ceil() as i64 + 1;
        let (cx, cy) = (centre[0], centre[1]);
        for y in (cy.floor() as i64 - r)..=(cy.floor() as i64 + r) {
            for x in (cx.floor() as i64 - r)..=(cx.floor() as i64 + r) {
                let d = ((x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2)).sqrt();
                if (filled && d <= radius) || (!filled && (d - radius).abs() <= 0.75) {
                    self.put(x, y, c);
                }
            }
        }
    }

    /// Closed polygon outline through continuous points.
    pub fn polygon(&mut self, pts: &[[f64; 2]], c: Rgb, thickness: u32) {
        for i in 0..pts.len() {
            self.line(pts[i], pts[(i + 1) % pts.len()], c, thickness);
        }
    }

    /// Axis-aligned rectangle outline given its centre and size (pixels).
    pub fn rect_centered(&mut self, cx: f64, cy: f64, w: f64, h: f64, c: Rgb, thickness: u32) {
        let (x0, y0, x1, y1) = (cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0);
        self.polygon(&[[x0, y0], [x1, y0], [x1, y1], [x0, y1]], c, thickness);
    }

    /// A cross marker.
    pub fn cross(&mut self, p: [f64; 2], size: f64, c: Rgb, thickness: u32) {
        self.line([p[0] - size, p[1]], [p[0] + size, p[1]], c, thickness);
        self.line([p[0], p[1] - size], [p[0], p[1] + size], c, thickness);
    }

    /// Overlays a heatmap `values` (`hw × hh`, row-major) stretched over the whole canvas,
    /// min–max normalised, turbo-coloured, with opacity `alpha`. Non-finite values are skipped.
    pub fn overlay_heatmap(&mut self, values: &[f32], hw: usize, hh: usize, alpha: f32) {
        if hw == 0 || hh == 0 || values.len() < hw * hh {
            return;
        }
        let (lo, hi) = values.iter().filter(|v| v.is_finite()).fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| (l.min(v), h.max(v)));
        let range = if hi > lo { hi - lo } else { 1.0 };
        for y in 0..self.height {
            let hy = ((y as f64 + 0.5) * hh as f64 / self.height as f64) as usize;
            for x in 0..self.width {
                let hx = ((x as f64 + 0.5) * hw as f64 / self.width as f64) as usize;
                let v = values[hy.min(hh - 1) * hw + hx.min(hw - 1)];
                if v.is_finite() {
                    self.blend(x as i64, y as i64, turbo((v - lo) / range), alpha);
                }
            }
        }
    }

    /// Draws `text` (ASCII) with its top-left corner at (x, y), `scale` pixels per font dot,
    /// on a dark box so it stays readable over imagery.
    pub fn text(&mut self, x: i64, y: i64, text: &str, c: Rgb, scale: u32) {
        let s = scale.max(1) as i64;
        let w = text.len() as i64 * (font::WIDTH as i64 + 1) * s + s;
        let h = (font::HEIGHT as i64 + 2) * s;
        for yy in y..y + h {
            for xx in x..x + w {
                self.blend(xx, yy, [0, 0, 0], 0.55);
            }
        }
        for (k, ch) in text.chars().enumerate() {
            let glyph = font::glyph(ch);
            let ox = x + s + k as i64 * (font::WIDTH as i64 + 1) * s;
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..font::WIDTH {
                    if bits & (1 << (font::WIDTH - 1 - col)) != 0 {
                        for dy in 0..s {
                            for dx in 0..s {
                                self.put(ox + col as i64 * s + dx, y + s + row as i64 * s + dy, c);
                            }
                        }
                    }
                }
            }
        }
    }

    /// Two canvases side by side (`self` left), top-aligned, black padding.
    pub fn hconcat(&self, right: &Canvas) -> Canvas {
        let w = self.width + right.width;
        let h = self.height.max(right.height);
        let mut out = Canvas::new(w, h, [0, 0, 0]);
        for (src, ox) in [(self, 0u32), (right, self.width)] {
            for y in 0..src.height {
                let s = (y * src.width * 3) as usize;
                let d = ((y * w + ox) * 3) as usize;
                out.data[d..d + (src.width * 3) as usize].copy_from_slice(&src.data[s..s + (src.width * 3) as usize]);
            }
        }
        out
    }

    /// Nearest-neighbour rescale so the longer side is at most `max_side` pixels (for large maps).
    pub fn fit(&self, max_side: u32) -> (Canvas, f64) {
        let long = self.width.max(self.height);
        if long <= max_side || long == 0 {
            return (self.clone(), 1.0);
        }
        let s = max_side as f64 / long as f64;
        let (w, h) = (((self.width as f64 * s).round() as u32).max(1), ((self.height as f64 * s).round() as u32).max(1));
        let mut out = Canvas::new(w, h, [0, 0, 0]);
        for y in 0..h {
            let sy = (((y as f64 + 0.5) / s) as u32).min(self.height - 1);
            for x in 0..w {
                let sx = (((x as f64 + 0.5) / s) as u32).min(self.width - 1);
                let si = ((sy * self.width + sx) * 3) as usize;
                let di = ((y * w + x) * 3) as usize;
                out.data[di..di + 3].copy_from_slice(&self.data[si..si + 3]);
            }
        }
        (out, s)
    }

    /// Writes the canvas as PNG, whole or not at all ([`crate::util::fs::write_atomic`]).
    pub fn save_png(&self, path: &Path) -> Result<(), VizError> {
        let mut png = Vec::new();
        image::write_buffer_with_format(
            &mut std::io::Cursor::new(&mut png),
            &self.data,
            self.width,
            self.height,
            image::ExtendedColorType::Rgb8,
            image::ImageFormat::Png,
        )
        .map_err(|e| VizError::Write { path: path.display().to_string(), message: e.to_string() })?;
        crate::util::fs::write_atomic(path, &png).map_err(|e| VizError::Write { path: path.display().to_string(), message: e.source.to_string() })
    }
}

/// Turbo colour map (Google's polynomial approximation) for t in [0, 1].
pub fn turbo(t: f32) -> Rgb {
    let t = t.clamp(0.0, 1.0) as f64;
    let r = 0.13572138 + t * (4.61539260 + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
    let g = 0.09140261 + t * (2.19418839 + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
    let b = 0.10667330 + t * (12.64194608 + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
    let q = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    [q(r), q(g), q(b)]
}

/// Side-by-side picture of matches between two images: `left` (query) and `right` (map crop),
/// a line per match coloured by `kept[i]`.
pub fn draw_matches(left: &Canvas, right: &Canvas, pairs: &[([f32; 2], [f32; 2])], kept: &[bool], title: &str) -> Canvas {
    let mut out = left.hconcat(right);
    let ox = left.width as f64;
    for (i, (a, b)) in pairs.iter().enumerate() {
        let c = if kept.get(i).copied().unwrap_or(true) { colors::KEPT } else { colors::REJECTED };
        out.line([a[0] as f64, a[1] as f64], [b[0] as f64 + ox, b[1] as f64], c, 1);
        out.circle([a[0] as f64, a[1] as f64], 2.0, c, true);
        out.circle([b[0] as f64 + ox, b[1] as f64], 2.0, c, true);
    }
    if !title.is_empty() {
        out.text(4, 4, title, colors::TEXT, 2);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drawing_stays_in_bounds_and_colours_pixels() {
        let mut c = Canvas::new(20, 10, [0, 0, 0]);
        c.line([-5.0, -5.0], [30.0, 30.0], [255, 0, 0], 3);
        c.circle([10.0, 5.0], 3.0, [0, 255, 0], true);
        c.text(0, 0, "Acc@5 99%", colors::TEXT, 1);
        c.overlay_heatmap(&[0.0, 1.0, f32::NAN, 0.5], 2, 2, 0.5);
        assert_eq!(c.data.len(), 20 * 10 * 3);
        let i = ((5 * 20 + 10) * 3) as usize;
        assert!(c.data[i + 1] > 100, "circle centre should be greenish");
        let (small, s) = Canvas::new(1000, 500, [1, 2, 3]).fit(100);
        assert_eq!((small.width, small.height), (100, 50));
        assert!((s - 0.1).abs() < 1e-12);
    }

    #[test]
    fn turbo_endpoints() {
        assert_eq!(turbo(0.0), [35, 23, 27]);
        let hi = turbo(1.0);
        assert!(hi[0] > 100 && hi[2] < 50);
    }
}
