//! The WGSL sources, one file per kernel family, compiled into the binary.

/// `(name, source)` of every shader in `shaders/`. The naga validation test walks this list
/// and the directory, so a file missing here fails CI.
pub const SHADERS: &[(&str, &str)] = &[
    ("elementwise", include_str!("../../shaders/elementwise.wgsl")),
    ("binary", include_str!("../../shaders/binary.wgsl")),
    ("matmul", include_str!("../../shaders/matmul.wgsl")),
    ("matmul_sg", include_str!("../../shaders/matmul_sg.wgsl")),
];

/// Source of the shader called `name`, if registered.
pub fn shader_source(name: &str) -> Option<&'static str> {
    SHADERS.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
}

/// `(shader, WGSL struct, size of the Rust #[repr(C)] mirror)` for every uniform struct, checked
/// against naga's layout by `tests/shaders.rs`.
pub const UNIFORM_LAYOUTS: &[(&str, &str, usize)] = &[
    ("elementwise", "Params", std::mem::size_of::<super::elementwise::UnaryParams>()),
    ("binary", "Params", std::mem::size_of::<super::elementwise::BinaryParams>()),
    ("matmul", "Params", std::mem::size_of::<super::matmul::MatmulParams>()),
    ("matmul_sg", "Params", std::mem::size_of::<super::matmul::SgParams>()),
];
