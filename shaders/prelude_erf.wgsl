// Prelude: appended by gpu::shaders to the shaders that name it (see SHADERS there).
//
// erf by Abramowitz & Stegun 7.1.26 (|error| <= 1.5e-7): GELU's absolute error is then
// <= 0.5 |x| 1.5e-7, which keeps GELU (elementwise.wgsl, and the epilogue fused into
// matmul.wgsl and matmul_sg.wgsl) within f32 rounding of PyTorch's exact (erf) GELU at the
// magnitudes a ViT sees.
fn erf_approx(x: f32) -> f32 {
    let s = sign(x);
    let z = abs(x);
    let t = 1.0 / (1.0 + 0.3275911 * z);
    let y = 1.0 - (((((1.061405429 * t - 1.453152027) * t) + 1.421413741) * t - 0.284496736) * t + 0.254829592) * t * exp(-z * z);
    return s * y;
}
