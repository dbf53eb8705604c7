//! Synthetic retrieval queries from a cross-modal pair with a known homography (the mmim
//! database of Jiang et al. 2021): the fixed image plays the search area, and the query is a
//! crop of the moving image (the other modality) resampled into the fixed frame, rotated and
//! scaled by a telemetry error, as a prior-rotated camera frame would arrive.

use crate::cpu::structural::warp;
use crate::imaging::GrayImage;
use crate::util::rng::Rng;

/// Telemetry errors of a synthetic query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PriorErrors {
    /// Heading error bound, degrees (uniform in ±).
    pub heading_deg: f32,
    /// Pitch error bound, degrees (uniform in ±), acting on the GSD at `nominal_pitch_deg`.
    pub pitch_deg: f32,
    /// Nominal gimbal pitch, degrees (−90 nadir).
    pub nominal_pitch_deg: f32,
    /// Relative height error bound (uniform in ±).
    pub height: f32,
}

impl Default for PriorErrors {
    fn default() -> Self {
        // The "normal" errors; a −60° gimbal makes the pitch error matter for the GSD.
        Self { heading_deg: 10.0, pitch_deg: 3.0, nominal_pitch_deg: -60.0, height: 0.05 }
    }
}

/// One synthetic query.
#[derive(Clone, Debug)]
pub struct SyntheticQuery {
    /// The query, `size × size` pixels, in the map's orientation and (prior) GSD.
    pub image: GrayImage,
    /// Search-area pixel under the query centre (truth).
    pub truth: [f32; 2],
    /// Heading error applied, degrees clockwise.
    pub heading_error_deg: f32,
    /// Scale error applied (true GSD / prior GSD).
    pub scale_error: f32,
}

/// Makes a query of `size × size` pixels: `moving` resampled into the fixed frame through
/// `h_moving_to_fixed` (row-major, pixel centres at +0.5), rotated by a heading error and
/// scaled by the GSD error (height and pitch) about a random centre whose whole footprint has
/// moving-image data. `None` when no such centre is found in 200 tries.
pub fn make_query(
    moving: &GrayImage,
    fixed_size: [usize; 2],
    h_moving_to_fixed: &[[f64; 3]; 3],
    size: usize,
    e: &PriorErrors,
    rng: &mut Rng,
) -> Option<SyntheticQuery> {
    let inv = inv3(h_moving_to_fixed)?;
    let hf: [f32; 9] = std::array::from_fn(|i| inv[i / 3][i % 3] as f32);
    let (vals, mask) = warp(&moving.data, moving.w, moving.h, &hf, fixed_size[0], fixed_size[1]);
    let in_fixed = GrayImage { w: fixed_size[0], h: fixed_size[1], data: vals };
    let valid = |x: f32, y: f32| {
        let (xi, yi) = (x.floor() as i64, y.floor() as i64);
        xi >= 0 && yi >= 0 && (xi as usize) < fixed_size[0] && (yi as usize) < fixed_size[1] && mask[yi as usize * fixed_size[0] + xi as usize] > 0.0
    };
    for _ in 0..200 {
        let th = rng.uniform_f32(-e.heading_deg, e.heading_deg);
        let dp = rng.uniform_f32(-e.pitch_deg, e.pitch_deg);
        let dh = rng.uniform_f32(-e.height, e.height);
        // GSD ∝ height / sin(−pitch): the prior's GSD is off by this factor.
        let p0 = (-e.nominal_pitch_deg).to_radians().sin();
        let p1 = (-(e.nominal_pitch_deg + dp)).to_radians().sin();
        let scale = (1.0 + dh) * p0 / p1;
        let half = size as f32 * 0.5;
        let reach = half * scale * std::f32::consts::SQRT_2 + 2.0;
        let cx = rng.uniform_f32(reach, fixed_size[0] as f32 - reach);
        let cy = rng.uniform_f32(reach, fixed_size[1] as f32 - reach);
        if !(cx.is_finite() && cy.is_finite()) || reach * 2.0 >= fixed_size[0].min(fixed_size[1]) as f32 {
            return None;
        }
        let (sn, cs) = th.to_radians().sin_cos();
        // Query pixel u samples the fixed frame at c + scale·R(θ)(u − half).
        let map = |u: f32, v: f32| {
            let (a, b) = (u - half, v - half);
            [cx + scale * (cs * a - sn * b), cy + scale * (sn * a + cs * b)]
        };
        let corners = [(0.0, 0.0), (size as f32, 0.0), (0.0, size as f32), (size as f32, size as f32), (half, half)];
        if !corners.iter().all(|&(u, v)| {
            let q = map(u, v);
            valid(q[0], q[1])
        }) {
            continue;
        }
        let mut data = vec![0.0f32; size * size];
        for j in 0..size {
            for i in 0..size {
                let q = map(i as f32 + 0.5, j as f32 + 0.5);
                data[j * size + i] = in_fixed.bilinear(q[0], q[1]);
            }
        }
        return Some(SyntheticQuery { image: GrayImage { w: size, h: size, data }, truth: [cx, cy], heading_error_deg: th, scale_error: scale });
    }
    None
}

fn inv3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let a = nalgebra::Matrix3::from_fn(|i, j| m[i][j]).try_inverse()?;
    Some(std::array::from_fn(|i| std::array::from_fn(|j| a[(i, j)])))
}
