//! The WGSL sources, one file per kernel family, compiled into the binary. Helpers that several
//! shaders share live once in `shaders/prelude_*.wgsl` and are appended to the shaders that name
//! them (WGSL declarations may come in any order; appending keeps each file's line numbers in
//! compiler messages).

/// One registered shader module.
#[derive(Clone, Copy, Debug)]
pub struct Shader {
    /// File stem in `shaders/`, the name kernels ask for (e.g. `"matmul"`).
    pub name: &'static str,
    /// Stems of the `shaders/prelude_*.wgsl` files appended to it, in order.
    pub preludes: &'static [&'static str],
    /// The module as compiled: `shaders/<name>.wgsl`, then its preludes.
    pub source: &'static str,
}

/// `shader!("name", "prelude", ...)`: the [`Shader`] of `shaders/name.wgsl` with the named
/// preludes appended.
macro_rules! shader {
    ($name:literal $(, $prelude:literal)*) => {
        Shader {
            name: $name,
            preludes: &[$($prelude),*],
            source: concat!(
                include_str!(concat!("../../../shaders/", $name, ".wgsl")),
                $(include_str!(concat!("../../../shaders/", $prelude, ".wgsl")),)*
            ),
        }
    };
}

/// Every shader in `shaders/` but the preludes. The naga test walks this list and the directory
/// (a file missing here fails CI) and validates every module as compiled.
pub const SHADERS: &[Shader] = &[
    shader!("template"),
    shader!("fft"),
    shader!("template_fft"),
    shader!("elementwise", "prelude_index", "prelude_erf"),
    shader!("binary"),
    shader!("resample", "prelude_index"),
    shader!("pool", "prelude_index"),
    shader!("texture", "prelude_index"),
    shader!("matmul", "prelude_erf"),
    shader!("warp"),
    shader!("norm"),
    shader!("softmax"),
    shader!("attention"),
    shader!("attention_sg"),
    shader!("im2col"),
    shader!("swiglu"),
    shader!("matmul_sg", "prelude_erf"),
    shader!("structural", "prelude_blur"),
    shader!("structural_vec4", "prelude_blur"),
    shader!("correlation"),
    shader!("corr_patch_rows"),
    shader!("conv", "prelude_index"),
    shader!("grid_sample", "prelude_index"),
    shader!("cholesky", "prelude_index"),
    shader!("roma_refine", "prelude_index"),
    shader!("transpose", "prelude_index"),
    shader!("roma_coarse", "prelude_index"),
    shader!("kde"),
    shader!("roma_post", "prelude_index"),
    shader!("cast"),
];

/// Source of the shader called `name` (with its preludes), if registered.
pub fn shader_source(name: &str) -> Option<&'static str> {
    SHADERS.iter().find(|s| s.name == name).map(|s| s.source)
}

/// `(shader, WGSL struct, size of the Rust #[repr(C)] mirror)` for every uniform struct, checked
/// against naga's layout by `tests/shaders.rs`.
pub const UNIFORM_LAYOUTS: &[(&str, &str, usize)] = &[
    ("template", "Params", std::mem::size_of::<crate::gpu::template::TemplateParams>()),
    ("fft", "Params", std::mem::size_of::<crate::gpu::fft::FftParams>()),
    ("template_fft", "Params", std::mem::size_of::<crate::gpu::template_fft::TemplateFftParams>()),
    ("elementwise", "Params", std::mem::size_of::<crate::gpu::elementwise::UnaryParams>()),
    ("binary", "Params", std::mem::size_of::<crate::gpu::elementwise::BinaryParams>()),
    ("resample", "Params", std::mem::size_of::<crate::gpu::resample::ResampleParams>()),
    ("resample", "NormParams", std::mem::size_of::<crate::gpu::resample::NormalizeParams>()),
    ("pool", "Params", std::mem::size_of::<crate::gpu::pool::PoolParams>()),
    ("texture", "Params", std::mem::size_of::<crate::gpu::texture::TextureParams>()),
    ("matmul", "Params", std::mem::size_of::<crate::gpu::matmul::MatmulParams>()),
    ("warp", "Params", std::mem::size_of::<crate::gpu::warp::WarpParams>()),
    ("norm", "Params", std::mem::size_of::<crate::gpu::norm::NormParams>()),
    ("softmax", "Params", std::mem::size_of::<crate::gpu::softmax::SoftmaxParams>()),
    ("attention", "Params", std::mem::size_of::<crate::gpu::attention::AttentionParams>()),
    ("attention_sg", "Params", std::mem::size_of::<crate::gpu::attention::AttentionParams>()),
    ("im2col", "Params", std::mem::size_of::<crate::gpu::im2col::Im2colParams>()),
    ("swiglu", "Params", std::mem::size_of::<crate::gpu::swiglu::SwigluParams>()),
    ("matmul_sg", "Params", std::mem::size_of::<crate::gpu::matmul::SgParams>()),
    ("structural", "Params", std::mem::size_of::<crate::gpu::structural::StructuralParams>()),
    ("structural_vec4", "Params", std::mem::size_of::<crate::gpu::structural::StructuralParams>()),
    ("correlation", "Params", std::mem::size_of::<crate::gpu::correlation::CorrelationParams>()),
    ("corr_patch_rows", "Params", std::mem::size_of::<crate::gpu::correlation::CorrelationParams>()),
    ("conv", "Params", std::mem::size_of::<crate::gpu::conv::ConvParams>()),
    ("grid_sample", "Params", std::mem::size_of::<crate::gpu::grid_sample::GridSampleParams>()),
    ("cholesky", "Params", std::mem::size_of::<crate::gpu::cholesky::CholeskyParams>()),
    ("roma_refine", "Params", std::mem::size_of::<crate::gpu::roma_refine::RefineParams>()),
    ("transpose", "Params", std::mem::size_of::<crate::gpu::transpose::TransposeParams>()),
    ("roma_coarse", "Params", std::mem::size_of::<crate::gpu::roma_coarse::RomaCoarseParams>()),
    ("kde", "Params", std::mem::size_of::<crate::gpu::kde::KdeParams>()),
    ("roma_post", "Params", std::mem::size_of::<crate::gpu::roma_post::RomaPostParams>()),
    ("cast", "Params", std::mem::size_of::<crate::gpu::cast::CastParams>()),
];
