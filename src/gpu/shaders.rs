//! The WGSL sources, one file per kernel family, compiled into the binary.

/// `(name, source)` of every shader in `shaders/`. The naga validation test walks this list
/// and the directory, so a file missing here fails CI.
pub const SHADERS: &[(&str, &str)] = &[
    ("template", include_str!("../../shaders/template.wgsl")),
    ("elementwise", include_str!("../../shaders/elementwise.wgsl")),
    ("binary", include_str!("../../shaders/binary.wgsl")),
    ("resample", include_str!("../../shaders/resample.wgsl")),
    ("pool", include_str!("../../shaders/pool.wgsl")),
    ("texture", include_str!("../../shaders/texture.wgsl")),
    ("matmul", include_str!("../../shaders/matmul.wgsl")),
    ("warp", include_str!("../../shaders/warp.wgsl")),
    ("norm", include_str!("../../shaders/norm.wgsl")),
    ("softmax", include_str!("../../shaders/softmax.wgsl")),
    ("attention", include_str!("../../shaders/attention.wgsl")),
    ("attention_sg", include_str!("../../shaders/attention_sg.wgsl")),
    ("im2col", include_str!("../../shaders/im2col.wgsl")),
    ("swiglu", include_str!("../../shaders/swiglu.wgsl")),
    ("matmul_sg", include_str!("../../shaders/matmul_sg.wgsl")),
    ("structural", include_str!("../../shaders/structural.wgsl")),
    ("correlation", include_str!("../../shaders/correlation.wgsl")),
    ("corr_patch_rows", include_str!("../../shaders/corr_patch_rows.wgsl")),
    ("conv", include_str!("../../shaders/conv.wgsl")),
    ("grid_sample", include_str!("../../shaders/grid_sample.wgsl")),
    ("cholesky", include_str!("../../shaders/cholesky.wgsl")),
    ("roma_refine", include_str!("../../shaders/roma_refine.wgsl")),
    ("transpose", include_str!("../../shaders/transpose.wgsl")),
    ("roma_coarse", include_str!("../../shaders/roma_coarse.wgsl")),
    ("kde", include_str!("../../shaders/kde.wgsl")),
    ("roma_post", include_str!("../../shaders/roma_post.wgsl")),
    ("cast", include_str!("../../shaders/cast.wgsl")),
];

/// Source of the shader called `name`, if registered.
pub fn shader_source(name: &str) -> Option<&'static str> {
    SHADERS.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
}

/// `(shader, WGSL struct, size of the Rust #[repr(C)] mirror)` for every uniform struct, checked
/// against naga's layout by `tests/shaders.rs`.
pub const UNIFORM_LAYOUTS: &[(&str, &str, usize)] = &[
    ("template", "Params", std::mem::size_of::<super::template::TemplateParams>()),
    ("elementwise", "Params", std::mem::size_of::<super::elementwise::UnaryParams>()),
    ("binary", "Params", std::mem::size_of::<super::elementwise::BinaryParams>()),
    ("resample", "Params", std::mem::size_of::<super::resample::ResampleParams>()),
    ("resample", "NormParams", std::mem::size_of::<super::resample::NormalizeParams>()),
    ("pool", "Params", std::mem::size_of::<super::pool::PoolParams>()),
    ("texture", "Params", std::mem::size_of::<super::texture::TextureParams>()),
    ("matmul", "Params", std::mem::size_of::<super::matmul::MatmulParams>()),
    ("warp", "Params", std::mem::size_of::<super::warp::WarpParams>()),
    ("norm", "Params", std::mem::size_of::<super::norm::NormParams>()),
    ("softmax", "Params", std::mem::size_of::<super::softmax::SoftmaxParams>()),
    ("attention", "Params", std::mem::size_of::<super::attention::AttentionParams>()),
    ("attention_sg", "Params", std::mem::size_of::<super::attention::AttentionParams>()),
    ("im2col", "Params", std::mem::size_of::<super::im2col::Im2colParams>()),
    ("swiglu", "Params", std::mem::size_of::<super::swiglu::SwigluParams>()),
    ("matmul_sg", "Params", std::mem::size_of::<super::matmul::SgParams>()),
    ("structural", "Params", std::mem::size_of::<super::structural::StructuralParams>()),
    ("correlation", "Params", std::mem::size_of::<super::correlation::CorrelationParams>()),
    ("corr_patch_rows", "Params", std::mem::size_of::<super::correlation::CorrelationParams>()),
    ("conv", "Params", std::mem::size_of::<super::conv::ConvParams>()),
    ("grid_sample", "Params", std::mem::size_of::<super::grid_sample::GridSampleParams>()),
    ("cholesky", "Params", std::mem::size_of::<super::cholesky::CholeskyParams>()),
    ("roma_refine", "Params", std::mem::size_of::<super::roma_refine::RefineParams>()),
    ("transpose", "Params", std::mem::size_of::<super::transpose::TransposeParams>()),
    ("roma_coarse", "Params", std::mem::size_of::<super::roma_coarse::RomaCoarseParams>()),
    ("kde", "Params", std::mem::size_of::<super::kde::KdeParams>()),
    ("roma_post", "Params", std::mem::size_of::<super::roma_post::RomaPostParams>()),
    ("cast", "Params", std::mem::size_of::<super::cast::CastParams>()),
];
