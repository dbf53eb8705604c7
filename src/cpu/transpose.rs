//! CPU reference of `shaders/transpose.wgsl`: NCHW ↔ token matrices with a channel offset.

/// Writes `x` `[b, c, hw]` into columns `c0..c0 + c` of `out` `[b, hw, ctot]`.
pub fn nchw_to_tokens(x: &[f32], b: usize, c: usize, hw: usize, out: &mut [f32], ctot: usize, c0: usize) {
    for bi in 0..b {
        for ch in 0..c {
            for s in 0..hw {
                out[(bi * hw + s) * ctot + c0 + ch] = x[(bi * c + ch) * hw + s];
            }
        }
    }
}

/// Columns `c0..c0 + c` of `t` `[b, hw, ctot]` as `[b, c, hw]`.
pub fn tokens_to_nchw(t: &[f32], b: usize, hw: usize, ctot: usize, c0: usize, c: usize) -> Vec<f32> {
    let mut out = vec![0f32; b * c * hw];
    for bi in 0..b {
        for ch in 0..c {
            for s in 0..hw {
                out[(bi * c + ch) * hw + s] = t[(bi * hw + s) * ctot + c0 + ch];
            }
        }
    }
    out
}
