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

/// f32 values rounded to f16 (round to nearest even) and packed two per word, element 2i in
/// the low half of word i (an odd count pads the last word with +0): what `f32_to_f16` writes.
pub fn f32_to_f16(x: &[f32]) -> Vec<u32> {
    x.chunks(2)
        .map(|p| {
            let lo = half::f16::from_f32(p[0]).to_bits() as u32;
            let hi = p.get(1).map(|&v| half::f16::from_f32(v).to_bits() as u32).unwrap_or(0);
            lo | (hi << 16)
        })
        .collect()
}
