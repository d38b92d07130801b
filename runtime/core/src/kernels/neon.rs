//! aarch64 NEON kernels (the Jetson's path; NEON is part of the aarch64
//! baseline, so no detection is needed). f32 and int8 have NEON kernels;
//! f16 weights use the portable kernel here. Same bounds contract and same
//! shape as `x86.rs`: four rows at a time, two accumulators per row.

#![allow(unsafe_op_in_unsafe_fn)]

use super::reference::requantize;
use super::MatRef;
use core::arch::aarch64::*;

/// f32 dense layer.
///
/// # Safety
/// The slices satisfy the bounds contract of `kernels::dense`.
pub unsafe fn dense_f32_neon(w: MatRef<'_, f32>, x: &[f32], bias: &[f32], y: &mut [f32]) {
    let (rows, cols, stride) = (w.rows, w.cols, w.stride);
    let wp = w.data.as_ptr();
    let xp = x.as_ptr();
    let body = cols / 8 * 8;
    let mut j = 0;
    while j < rows {
        let n = if j + 4 <= rows { 4 } else { 1 };
        let mut a = [vdupq_n_f32(0.0); 8];
        let mut i = 0;
        while i < body {
            let x0 = vld1q_f32(xp.add(i));
            let x1 = vld1q_f32(xp.add(i + 4));
            for k in 0..n {
                let r = wp.add((j + k) * stride + i);
                a[2 * k] = vfmaq_f32(a[2 * k], vld1q_f32(r), x0);
                a[2 * k + 1] = vfmaq_f32(a[2 * k + 1], vld1q_f32(r.add(4)), x1);
            }
            i += 8;
        }
        for k in 0..n {
            let r = wp.add((j + k) * stride);
            let mut s = vaddvq_f32(vaddq_f32(a[2 * k], a[2 * k + 1]));
            for t in body..cols {
                s += *r.add(t) * *xp.add(t);
            }
            *y.get_unchecked_mut(j + k) = s + *bias.get_unchecked(j + k);
        }
        j += n;
    }
}

/// int8 dense layer (see `kernels::quantize`).
///
/// # Safety
/// The slices satisfy the bounds contract of `kernels::dense`.
pub unsafe fn dense_i8_neon(
    w: MatRef<'_, i8>,
    scales: &[f32],
    xq: &[i16],
    x_scale: f32,
    bias: &[f32],
    y: &mut [f32],
) {
    let (rows, cols, stride) = (w.rows, w.cols, w.stride);
    let wp = w.data.as_ptr();
    let xp = xq.as_ptr();
    let body = cols / 8 * 8;
    let mut j = 0;
    while j < rows {
        let n = if j + 4 <= rows { 4 } else { 1 };
        let mut a = [vdupq_n_s32(0); 4];
        let mut i = 0;
        while i < body {
            let xv = vld1q_s16(xp.add(i));
            for k in 0..n {
                let wv = vmovl_s8(vld1_s8(wp.add((j + k) * stride + i)));
                a[k] = vmlal_s16(a[k], vget_low_s16(wv), vget_low_s16(xv));
                a[k] = vmlal_high_s16(a[k], wv, xv);
            }
            i += 8;
        }
        for k in 0..n {
            let r = wp.add((j + k) * stride);
            let mut s = vaddvq_s32(a[k]);
            for t in body..cols {
                s += *r.add(t) as i32 * *xp.add(t) as i32;
            }
            *y.get_unchecked_mut(j + k) = requantize(
                s,
                *scales.get_unchecked(j + k),
                x_scale,
                *bias.get_unchecked(j + k),
            );
        }
        j += n;
    }
}
