//! Dynamic activation quantization for int8 layers.
//!
//! int8 layers store weights `q[j][i]` with one symmetric scale per output
//! row (`w = q * s_w[j]`, zero point 0, as in the TFLite int8 spec for
//! weights). Their input vector is quantized on every call, per vector and
//! symmetrically, to 15-bit integers: `s_x = max|x| / 16383`, `xq = round(x /
//! s_x)`. The dot product is then exact in i32 (`|q| <= 127`, `|xq| <=
//! 16383`, at most [`crate::capacity::MAX_INT8_INPUT`] terms: `< 2^31`), and
//! `y[j] = (acc as f32) * (s_w[j] * s_x) + b[j]`.
//!
//! Cost of the activation rounding: each `xq` is off by at most [`STEP_ERROR`] (about half a step),
//! so `|y - y_exact| <= STEP_ERROR * s_x * s_w[j] * sum_i |q[j][i]|` (about 3e-5 of
//! `max|x| * sum|w|`). Weight rounding is the exporter's error and is
//! reported by it. All int8 kernels share this one quantizer, so their
//! results are bit-identical to the reference.

/// Largest error of one quantized value, in steps of `s_x`: half a step,
/// plus the f32 rounding of `x / s_x` (at most `Q_MAX * 2^-23` steps).
pub const STEP_ERROR: f32 = 0.5 + Q_MAX * f32::EPSILON;
/// Largest quantized magnitude.
pub const Q_MAX: f32 = 16383.0;
/// 1.5 * 2^23: adding and subtracting it rounds to the nearest integer.
pub const ROUND_MAGIC: f32 = 12_582_912.0;
/// Smallest range quantized: keeps `1 / s_x` finite for an all-zero input.
pub const MIN_RANGE: f32 = 1e-30;

/// Quantizes `x` into `out[..x.len()]`; returns `s_x`. Branch-free: a zero
/// vector gets a tiny scale and all-zero codes. Inputs must be finite (the
/// pipeline sanitizes them); a non-finite input yields a non-finite scale,
/// which the final output check catches.
#[inline(always)]
pub fn quantize(x: &[f32], out: &mut [i16]) -> f32 {
    let scale = scale(x);
    let inv = 1.0 / scale;
    for (o, &v) in out.iter_mut().zip(x) {
        // Round to nearest even by the magic-number add; the low mantissa
        // bits then hold the integer (|r| <= 16383), no float-to-int cast.
        let shifted = (v * inv).max(-Q_MAX).min(Q_MAX) + ROUND_MAGIC;
        *o = (shifted.to_bits() as i32).wrapping_sub(ROUND_MAGIC.to_bits() as i32) as i16;
    }
    scale
}

/// The scale `s_x` [`quantize`] uses for `x`: `max(max|x|, MIN_RANGE) /
/// Q_MAX`. Fused kernels (`x86::quantize_split_avx512`) call it so they
/// quantize with the same scale; the codes are then `round(clamp(x * (1 /
/// s_x), -Q_MAX, Q_MAX))`, rounded by adding and subtracting
/// [`ROUND_MAGIC`].
#[inline(always)]
pub fn scale(x: &[f32]) -> f32 {
    // max |x| as an integer max over the magnitude bits: for non-negative
    // floats the bit patterns sort like the values, and an integer max
    // vectorizes without NaN rules (a NaN input gives a NaN scale).
    let mut max_bits = 0u32;
    for &v in x {
        max_bits = max_bits.max(v.to_bits() & 0x7FFF_FFFF);
    }
    f32::from_bits(max_bits).max(MIN_RANGE) / Q_MAX
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::vec;

    proptest! {
        #[test]
        fn round_trip_within_half_step(x in proptest::collection::vec(-100.0f32..100.0, 1..300)) {
            let mut q = vec![0i16; x.len()];
            let s = quantize(&x, &mut q);
            for (&v, &c) in x.iter().zip(&q) {
                prop_assert!(c.unsigned_abs() as f32 <= Q_MAX);
                prop_assert!((c as f32 * s - v).abs() <= STEP_ERROR * s);
            }
        }
    }

    #[test]
    fn zero_vector() {
        let mut q = [7i16; 4];
        let s = quantize(&[0.0; 4], &mut q);
        assert!(s > 0.0 && s.is_finite());
        assert_eq!(q, [0; 4]);
    }
}
