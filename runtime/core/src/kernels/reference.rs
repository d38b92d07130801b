//! Reference kernels: the plain scalar loops every fast kernel is tested
//! against. Written for the reader, not for speed; they define the math:
//! `y[j] = sum_i W[j][i] * x[i] + b[j]` with `W[j][i] = w[j * stride + i]`.

#![allow(clippy::needless_range_loop)]

use super::matrix::MatRef;
pub use super::numeric::requantize;
use half::f16;

/// f32 weights.
pub fn dense_f32(w: MatRef<'_, f32>, x: &[f32], bias: &[f32], y: &mut [f32]) {
    for j in 0..w.rows {
        let mut acc = 0f32;
        for i in 0..w.cols {
            acc += w.data[j * w.stride + i] * x[i];
        }
        y[j] = acc + bias[j];
    }
}

/// f16 weights, each widened to f32 before the multiply.
pub fn dense_f16(w: MatRef<'_, f16>, x: &[f32], bias: &[f32], y: &mut [f32]) {
    for j in 0..w.rows {
        let mut acc = 0f32;
        for i in 0..w.cols {
            acc += w.data[j * w.stride + i].to_f32() * x[i];
        }
        y[j] = acc + bias[j];
    }
}

/// int8 weights with per-row scales, input already quantized to `xq` with
/// scale `x_scale` (see [`super::quantize`]). Exact i32 accumulation.
pub fn dense_i8(
    w: MatRef<'_, i8>,
    scales: &[f32],
    xq: &[i16],
    x_scale: f32,
    bias: &[f32],
    y: &mut [f32],
) {
    for j in 0..w.rows {
        let mut acc = 0i32;
        for i in 0..w.cols {
            acc += w.data[j * w.stride + i] as i32 * xq[i] as i32;
        }
        y[j] = requantize(acc, scales[j], x_scale, bias[j]);
    }
}
