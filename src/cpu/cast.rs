//! Reference of `shaders/cast.wgsl` and the f16 rounding of weights kept as
//! [`crate::gpu::DType::F16`].

/// Each value rounded to the nearest f16 (ties to even, as `half::f16::from_f32` and
/// `Tensor::from_f32_as_f16`) and back to f32: what a kernel reading an f16 weight sees.
pub fn round_f16(x: &[f32]) -> Vec<f32> {
    x.iter().map(|&v| half::f16::from_f32(v).to_f32()).collect()
}

/// `n` f16 values packed two per word (element 2i in the low half of word i) widened to f32.
pub fn f16_to_f32(words: &[u32], n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| {
            let w = words[i / 2];
            let bits = if i % 2 == 0 { w & 0xffff } else { w >> 16 } as u16;
            half::f16::from_bits(bits).to_f32()
        })
        .collect()
}
