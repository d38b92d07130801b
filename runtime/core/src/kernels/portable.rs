//! Portable kernels: safe Rust with fixed-width accumulator arrays that the
//! compiler vectorizes for the build target's baseline (SSE2 on x86-64,
//! NEON on aarch64, scalar on Cortex-M). Always available; the fallback of
//! every SIMD path.

use super::reference::requantize;
use super::MatRef;
use half::f16;

const LANES: usize = 16;

/// f16 -> f32 by bit arithmetic, branch-free and vectorizable: the
/// exponent and mantissa move into f32 position and a multiply by 2^112
/// re-biases the exponent (which also normalizes subnormals); infinities
/// and NaNs are selected by mask. Exact for all 65,536 inputs (tested).
#[inline(always)]
pub fn widen_f16(h: f16) -> f32 {
    let bits = h.to_bits() as u32;
    let sign = (bits & 0x8000) << 16;
    let em = bits & 0x7FFF;
    let finite = f32::from_bits(em << 13) * f32::from_bits(0x7780_0000);
    let special = f32::from_bits((em << 13) | 0x7F80_0000);
    let m = ((em >= 0x7C00) as u32).wrapping_neg();
    f32::from_bits(((finite.to_bits() & !m) | (special.to_bits() & m)) | sign)
}

#[inline(always)]
fn reduce(acc: [f32; LANES]) -> f32 {
    let mut a = acc;
    let mut width = LANES / 2;
    while width > 0 {
        for l in 0..width {
            a[l] += a[l + width];
        }
        width /= 2;
    }
    a[0]
}

#[inline(always)]
fn dot_f32(w: &[f32], x: &[f32]) -> f32 {
    let n = w.len() / LANES * LANES;
    let mut acc = [0f32; LANES];
    for (a, b) in w[..n].chunks_exact(LANES).zip(x[..n].chunks_exact(LANES)) {
        for l in 0..LANES {
            acc[l] += a[l] * b[l];
        }
    }
    let mut s = reduce(acc);
    for (a, b) in w[n..].iter().zip(&x[n..]) {
        s += a * b;
    }
    s
}

#[inline(always)]
fn dot_f16(w: &[f16], x: &[f32]) -> f32 {
    let n = w.len() / LANES * LANES;
    let mut acc = [0f32; LANES];
    for (a, b) in w[..n].chunks_exact(LANES).zip(x[..n].chunks_exact(LANES)) {
        for l in 0..LANES {
            acc[l] += widen_f16(a[l]) * b[l];
        }
    }
    let mut s = reduce(acc);
    for (a, b) in w[n..].iter().zip(&x[n..]) {
        s += widen_f16(*a) * b;
    }
    s
}

#[inline(always)]
fn dot_i8(w: &[i8], x: &[i16]) -> i32 {
    let n = w.len() / LANES * LANES;
    let mut acc = [0i32; LANES];
    for (a, b) in w[..n].chunks_exact(LANES).zip(x[..n].chunks_exact(LANES)) {
        for l in 0..LANES {
            acc[l] += a[l] as i32 * b[l] as i32;
        }
    }
    let mut s: i32 = acc.iter().sum();
    for (a, b) in w[n..].iter().zip(&x[n..]) {
        s += *a as i32 * *b as i32;
    }
    s
}

/// f32 weights.
pub fn dense_f32(w: MatRef<'_, f32>, x: &[f32], bias: &[f32], y: &mut [f32]) {
    for j in 0..w.rows {
        y[j] = dot_f32(w.row(j), &x[..w.cols]) + bias[j];
    }
}

/// f16 weights.
pub fn dense_f16(w: MatRef<'_, f16>, x: &[f32], bias: &[f32], y: &mut [f32]) {
    for j in 0..w.rows {
        y[j] = dot_f16(w.row(j), &x[..w.cols]) + bias[j];
    }
}

/// int8 weights, quantized input.
pub fn dense_i8(
    w: MatRef<'_, i8>,
    scales: &[f32],
    xq: &[i16],
    x_scale: f32,
    bias: &[f32],
    y: &mut [f32],
) {
    for j in 0..w.rows {
        let acc = dot_i8(w.row(j), &xq[..w.cols]);
        y[j] = requantize(acc, scales[j], x_scale, bias[j]);
    }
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
}
