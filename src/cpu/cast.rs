//! Reference of `shaders/cast.wgsl` (the f16 rounding of a weight itself is
//! [`crate::cpu::matmul::round_f16`]).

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
