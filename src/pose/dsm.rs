//! Lifting map pixels to 3D world points with a Digital Surface Model.
//!
//! World frame: UTM easting E, northing N (metres), height above the DSM datum (metres); ENU
//! axes. Map pixels: continuous coordinates of the north-up ortho-photo (x = column, y = row,
//! pixel centres at +0.5), `E = X0 + x·res`, `N = Y0 − y·res` with (X0, Y0) its top-left
//! corner (docs/architecture.md §5).

use crate::matching::Match;

/// A surface that gives the world point seen at a map pixel.
pub trait ElevationModel {
    /// World point `[E, N, height]` (metres) at the continuous ortho-photo pixel `map_px`,
    /// with the height interpolated bilinearly between DSM cell centres; `None` outside the
    /// DSM or where any of the four interpolated cells is no-data.
    fn world_at(&self, map_px: [f64; 2]) -> Option<[f64; 3]>;
}

/// A 2D–3D correspondence: a query pixel and the world point it sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    /// Query pixel (continuous, pixel centres at +0.5), in the intrinsics' image frame.
    pub query: [f64; 2],
    /// World point `[E, N, height]`, metres.
    pub world: [f64; 3],
}

/// The lifted correspondences and, for each, the index of its match.
#[derive(Clone, Debug, Default)]
pub struct Lifted {
    /// Correspondences whose map pixel had a valid height.
    pub correspondences: Vec<Correspondence>,
    /// `source[i]` is the index in the input matches of `correspondences[i]`.
    pub source: Vec<usize>,
}

/// Lift matches to 2D–3D correspondences. `query_scale` multiplies the query pixel
/// coordinates (the authors match on the query resized by 0.3 and divide by it before PnP, so
/// pass `1/0.3` there; 1.0 when the matches are at the intrinsics' resolution). `map_to_ortho`
/// maps a match's map-side pixel into the ortho-photo's pixel frame (crop offset, rotation
/// back to north-up). Matches with non-finite coordinates or no valid height are dropped.
pub fn lift_matches<D: ElevationModel + ?Sized>(matches: &[Match], query_scale: f64, map_to_ortho: impl Fn([f64; 2]) -> [f64; 2], dsm: &D) -> Lifted {
    let mut out = Lifted::default();
    for (i, m) in matches.iter().enumerate() {
        let q = [m.query[0] as f64 * query_scale, m.query[1] as f64 * query_scale];
        if !(q[0].is_finite() && q[1].is_finite()) {
            continue;
        }
        let px = map_to_ortho([m.map[0] as f64, m.map[1] as f64]);
        if !(px[0].is_finite() && px[1].is_finite()) {
            continue;
        }
        if let Some(w) = dsm.world_at(px) {
            if w.iter().all(|v| v.is_finite()) {
                out.correspondences.push(Correspondence { query: q, world: w });
                out.source.push(i);
            }
        }
    }
    out
}

/// A DSM raster held in memory: heights at cell centres, bilinear interpolation, NaN as
/// no-data. Used for synthetic scenes; the region loader provides the real DSM.
#[derive(Clone, Debug)]
pub struct SyntheticDsm {
    /// Easting of the ortho-photo's top-left corner, metres.
    pub x0: f64,
    /// Northing of the ortho-photo's top-left corner, metres.
    pub y0: f64,
    /// Ortho-photo resolution, metres per pixel.
    pub map_res: f64,
    /// DSM resolution, metres per cell (the DSM shares the top-left corner).
    pub dsm_res: f64,
    /// Cells per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Heights (metres), row-major, NaN = no-data.
    pub heights: Vec<f32>,
}

impl SyntheticDsm {
    /// A DSM sampled from `f(E, N) -> height` at the cell centres; `f` may return NaN for
    /// no-data.
    pub fn from_fn(x0: f64, y0: f64, map_res: f64, dsm_res: f64, width: usize, height: usize, f: impl Fn(f64, f64) -> f64) -> Self {
        let mut heights = Vec::with_capacity(width * height);
        for r in 0..height {
            for c in 0..width {
                let e = x0 + (c as f64 + 0.5) * dsm_res;
                let n = y0 - (r as f64 + 0.5) * dsm_res;
                heights.push(f(e, n) as f32);
            }
        }
        Self { x0, y0, map_res, dsm_res, width, height, heights }
    }

    /// Continuous ortho-photo pixel of a world position (E, N).
    pub fn map_px(&self, e: f64, n: f64) -> [f64; 2] {
        [(e - self.x0) / self.map_res, (self.y0 - n) / self.map_res]
    }
}

impl ElevationModel for SyntheticDsm {
    fn world_at(&self, map_px: [f64; 2]) -> Option<[f64; 3]> {
        let e = self.x0 + map_px[0] * self.map_res;
        let n = self.y0 - map_px[1] * self.map_res;
        // Continuous DSM cell coordinates, then shift by half a cell to interpolate between
        // cell centres.
        let u = (e - self.x0) / self.dsm_res - 0.5;
        let v = (self.y0 - n) / self.dsm_res - 0.5;
        if !(u.is_finite() && v.is_finite()) || u < 0.0 || v < 0.0 {
            return None;
        }
        let (c0, r0) = (u.floor() as usize, v.floor() as usize);
        if c0 + 1 >= self.width || r0 + 1 >= self.height {
            return None;
        }
        let (fu, fv) = (u - c0 as f64, v - r0 as f64);
        let h = |r: usize, c: usize| self.heights[r * self.width + c] as f64;
        let (h00, h01, h10, h11) = (h(r0, c0), h(r0, c0 + 1), h(r0 + 1, c0), h(r0 + 1, c0 + 1));
        let z = (1.0 - fv) * ((1.0 - fu) * h00 + fu * h01) + fv * ((1.0 - fu) * h10 + fu * h11);
        if !z.is_finite() {
            return None;
        }
        Some([e, n, z])
    }
}
