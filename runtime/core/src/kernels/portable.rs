//! Portable kernels: safe Rust with fixed-width accumulator arrays that the
//! compiler vectorizes for the build target's baseline (SSE2 on x86-64,
//! NEON on aarch64, scalar on Cortex-M). Always available; the fallback of
//! every SIMD path.

use super::matrix::MatRef;
use super::numeric::requantize;
pub use super::numeric::widen_f16;
use half::f16;

const LANES: usize = 16;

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
