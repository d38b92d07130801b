//! Scalar numeric building blocks shared by every kernel path: f16 -> f32
//! widening and the int8 epilogue. Kept apart from the reference and the
//! fast kernels so neither imports the other's internals.

use half::f16;

/// f16 -> f32 by integer arithmetic, branch-free and vectorizable: a
/// normal value moves its exponent and mantissa into f32 position and
/// re-biases the exponent by an integer add; a subnormal is its mantissa
/// (an integer below 1024, exact in f32) times 2^-24; infinities and NaNs
/// are selected by mask. No operation reads or produces an f32 subnormal,
/// so it is exact in the flush-to-zero mode of the tick
/// ([`super::fpmode`]) as well. Exact for all 65,536 inputs (tested).
#[inline(always)]
pub fn widen_f16(h: f16) -> f32 {
    let bits = h.to_bits() as u32;
    let sign = (bits & 0x8000) << 16;
    let em = bits & 0x7FFF;
    let normal = (em << 13).wrapping_add(112 << 23);
    let sub = (em as f32 * f32::from_bits(0x3380_0000)).to_bits();
    let special = (em << 13) | 0x7F80_0000;
    let is_sub = ((em < 0x0400) as u32).wrapping_neg();
    let is_special = ((em >= 0x7C00) as u32).wrapping_neg();
    let finite = (sub & is_sub) | (normal & !is_sub);
    f32::from_bits(((finite & !is_special) | (special & is_special)) | sign)
}

/// The identity widening of f32 weights (lets one kernel macro serve both
/// float types).
#[inline(always)]
pub fn widen_f32(v: f32) -> f32 {
    v
}

/// The int8 epilogue, shared by every int8 kernel so all of them round the
/// same way: `(acc as f32) * (s_w * s_x) + b`.
#[inline(always)]
pub fn requantize(acc: i32, w_scale: f32, x_scale: f32, bias: f32) -> f32 {
    acc as f32 * (w_scale * x_scale) + bias
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn widen_f16_is_exact_for_every_value() {
        for bits in 0..=u16::MAX {
            let h = f16::from_bits(bits);
            let (want, got) = (h.to_f32(), widen_f16(h));
            if want.is_nan() {
                assert!(got.is_nan(), "{bits:#06x}");
            } else {
                assert_eq!(got.to_bits(), want.to_bits(), "{bits:#06x}");
            }
        }
    }

    #[test]
    fn widen_f16_is_exact_with_subnormals_flushed() {
        let _fp = super::super::fpmode::FlushSubnormals::enter();
        for bits in 0..0x7C00u16 {
            let h = core::hint::black_box(f16::from_bits(bits));
            assert_eq!(widen_f16(h).to_bits(), h.to_f32().to_bits(), "{bits:#06x}");
        }
    }
}
