//! aarch64 NEON kernels (the Jetson's path; NEON is part of the aarch64
//! baseline, so no detection is needed). f32 and int8 have NEON kernels
//! (f32 also on the packed 4-lane layout of `kernels::packed`); f16 weights
//! use the portable kernel here. Same bounds contract and the
//! same shape as `x86.rs`: four rows at a time with fixed registers, then
//! one row at a time; column tails in scalar code.

#![allow(unsafe_op_in_unsafe_fn)]

use super::matrix::MatRef;
use super::numeric::requantize;
use core::arch::aarch64::*;

#[inline(always)]
unsafe fn dot_tail_f32(r: *const f32, x: *const f32, from: usize, to: usize) -> f32 {
    let mut s = 0f32;
    for t in from..to {
        s += *r.add(t) * *x.add(t);
    }
    s
}

#[inline(always)]
unsafe fn dot_tail_i8(r: *const i8, x: *const i16, from: usize, to: usize) -> i32 {
    let mut s = 0i32;
    for t in from..to {
        s += *r.add(t) as i32 * *x.add(t) as i32;
    }
    s
}

/// f32 dense layer.
///
/// # Safety
/// The slices satisfy the bounds contract of `kernels::dense`.
pub unsafe fn dense_f32_neon(w: MatRef<'_, f32>, x: &[f32], bias: &[f32], y: &mut [f32]) {
    let (rows, cols, stride) = (w.rows, w.cols, w.stride);
    let wp = w.data.as_ptr();
    let xp = x.as_ptr();
    let yp = y.as_mut_ptr();
    let bp = bias.as_ptr();
    let body = cols / 8 * 8;
    let mut j = 0;
    while j + 4 <= rows {
        let r0 = wp.add(j * stride);
        let r1 = wp.add((j + 1) * stride);
        let r2 = wp.add((j + 2) * stride);
        let r3 = wp.add((j + 3) * stride);
        let z = vdupq_n_f32(0.0);
        let (mut a0, mut a1, mut a2, mut a3) = (z, z, z, z);
        let (mut b0, mut b1, mut b2, mut b3) = (z, z, z, z);
        let mut i = 0;
        while i < body {
            let x0 = vld1q_f32(xp.add(i));
            let x1 = vld1q_f32(xp.add(i + 4));
            a0 = vfmaq_f32(a0, vld1q_f32(r0.add(i)), x0);
            b0 = vfmaq_f32(b0, vld1q_f32(r0.add(i + 4)), x1);
            a1 = vfmaq_f32(a1, vld1q_f32(r1.add(i)), x0);
            b1 = vfmaq_f32(b1, vld1q_f32(r1.add(i + 4)), x1);
            a2 = vfmaq_f32(a2, vld1q_f32(r2.add(i)), x0);
            b2 = vfmaq_f32(b2, vld1q_f32(r2.add(i + 4)), x1);
            a3 = vfmaq_f32(a3, vld1q_f32(r3.add(i)), x0);
            b3 = vfmaq_f32(b3, vld1q_f32(r3.add(i + 4)), x1);
            i += 8;
        }
        let sums = [
            vaddvq_f32(vaddq_f32(a0, b0)) + dot_tail_f32(r0, xp, body, cols),
            vaddvq_f32(vaddq_f32(a1, b1)) + dot_tail_f32(r1, xp, body, cols),
            vaddvq_f32(vaddq_f32(a2, b2)) + dot_tail_f32(r2, xp, body, cols),
            vaddvq_f32(vaddq_f32(a3, b3)) + dot_tail_f32(r3, xp, body, cols),
        ];
        for (k, s) in sums.into_iter().enumerate() {
            *yp.add(j + k) = s + *bp.add(j + k);
        }
        j += 4;
    }
    while j < rows {
        let r = wp.add(j * stride);
        let (mut a, mut b) = (vdupq_n_f32(0.0), vdupq_n_f32(0.0));
        let mut i = 0;
        while i < body {
            a = vfmaq_f32(a, vld1q_f32(r.add(i)), vld1q_f32(xp.add(i)));
            b = vfmaq_f32(b, vld1q_f32(r.add(i + 4)), vld1q_f32(xp.add(i + 4)));
            i += 8;
        }
        let s = vaddvq_f32(vaddq_f32(a, b)) + dot_tail_f32(r, xp, body, cols);
        *yp.add(j) = s + *bp.add(j);
        j += 1;
    }
}

#[inline(always)]
unsafe fn mla8(acc: int32x4_t, r: *const i8, xv: int16x8_t) -> int32x4_t {
    let wv = vmovl_s8(vld1_s8(r));
    let acc = vmlal_s16(acc, vget_low_s16(wv), vget_low_s16(xv));
    vmlal_high_s16(acc, wv, xv)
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
    let yp = y.as_mut_ptr();
    let body = cols / 8 * 8;
    let mut j = 0;
    while j + 4 <= rows {
        let r = [
            wp.add(j * stride),
            wp.add((j + 1) * stride),
            wp.add((j + 2) * stride),
            wp.add((j + 3) * stride),
        ];
        let z = vdupq_n_s32(0);
        let (mut a0, mut a1, mut a2, mut a3) = (z, z, z, z);
        let mut i = 0;
        while i < body {
            let xv = vld1q_s16(xp.add(i));
            a0 = mla8(a0, r[0].add(i), xv);
            a1 = mla8(a1, r[1].add(i), xv);
            a2 = mla8(a2, r[2].add(i), xv);
            a3 = mla8(a3, r[3].add(i), xv);
            i += 8;
        }
        let sums = [
            vaddvq_s32(a0),
            vaddvq_s32(a1),
            vaddvq_s32(a2),
            vaddvq_s32(a3),
        ];
        for (k, s) in sums.into_iter().enumerate() {
            let acc = s + dot_tail_i8(r[k], xp, body, cols);
            *yp.add(j + k) = requantize(
                acc,
                *scales.get_unchecked(j + k),
                x_scale,
                *bias.get_unchecked(j + k),
            );
        }
        j += 4;
    }
    while j < rows {
        let r = wp.add(j * stride);
        let mut a = vdupq_n_s32(0);
        let mut i = 0;
        while i < body {
            a = mla8(a, r.add(i), vld1q_s16(xp.add(i)));
            i += 8;
        }
        let acc = vaddvq_s32(a) + dot_tail_i8(r, xp, body, cols);
        *yp.add(j) = requantize(
            acc,
            *scales.get_unchecked(j),
            x_scale,
            *bias.get_unchecked(j),
        );
        j += 1;
    }
}

/// `NB` blocks of 4 rows of the packed f32 layout (`kernels::packed`,
/// 4 lanes): two accumulators per block (even and odd columns), the input
/// broadcast by `vfmaq_n_f32`, no column tail.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // three arrays in lockstep
unsafe fn blocks_f32<const NB: usize>(
    base: *const f32,
    bs: usize,
    cols: usize,
    xp: *const f32,
) -> [float32x4_t; NB] {
    let mut a = [vdupq_n_f32(0.0); NB];
    let mut c = [vdupq_n_f32(0.0); NB];
    let mut i = 0;
    while i + 2 <= cols {
        let (x0, x1) = (*xp.add(i), *xp.add(i + 1));
        for k in 0..NB {
            let r = base.add(k * bs + i * 4);
            a[k] = vfmaq_n_f32(a[k], vld1q_f32(r), x0);
            c[k] = vfmaq_n_f32(c[k], vld1q_f32(r.add(4)), x1);
        }
        i += 2;
    }
    if i < cols {
        let x0 = *xp.add(i);
        for k in 0..NB {
            a[k] = vfmaq_n_f32(a[k], vld1q_f32(base.add(k * bs + i * 4)), x0);
        }
    }
    for k in 0..NB {
        a[k] = vaddq_f32(a[k], c[k]);
    }
    a
}

/// `y[j0..] = acc + bias[j0..]` for the block's valid rows (at most 4).
#[inline(always)]
unsafe fn store_rows_f32(acc: float32x4_t, b: *const f32, y: *mut f32, j0: usize, rows: usize) {
    let mut v = [0f32; 4];
    vst1q_f32(v.as_mut_ptr(), acc);
    for (r, &s) in v.iter().enumerate().take((rows - j0).min(4)) {
        *y.add(j0 + r) = s + *b.add(j0 + r);
    }
}

/// f32 dense layer on the packed layout with 4 lanes: four blocks (16
/// rows) at a time, then one.
///
/// # Safety
/// `data` holds `rows.div_ceil(4) * 4 * cols` values; `x` holds `cols`,
/// `bias` and `y` hold `rows` values.
pub unsafe fn dense_f32_packed_neon(
    data: &[f32],
    rows: usize,
    cols: usize,
    x: &[f32],
    bias: &[f32],
    y: &mut [f32],
) {
    let blocks = rows.div_ceil(4);
    let bs = cols * 4;
    let (wp, xp, bp, yp) = (data.as_ptr(), x.as_ptr(), bias.as_ptr(), y.as_mut_ptr());
    let mut b = 0;
    while b + 4 <= blocks {
        let acc = blocks_f32::<4>(wp.add(b * bs), bs, cols, xp);
        for (k, v) in acc.into_iter().enumerate() {
            store_rows_f32(v, bp, yp, (b + k) * 4, rows);
        }
        b += 4;
    }
    while b < blocks {
        let [v] = blocks_f32::<1>(wp.add(b * bs), bs, cols, xp);
        store_rows_f32(v, bp, yp, b * 4, rows);
        b += 1;
    }
}

/// FPCR bit FZ (flush single and double precision subnormals to zero, inputs
/// and results, scalar and Advanced SIMD).
pub const FPCR_FZ: u64 = 1 << 24;

/// The floating-point control register.
#[inline]
pub fn read_fpcr() -> u64 {
    let v: u64;
    // SAFETY: reading FPCR has no side effect.
    unsafe {
        core::arch::asm!("mrs {}, fpcr", out(reg) v, options(nomem, nostack, preserves_flags));
    }
    v
}

/// Writes the floating-point control register. Only `kernels::fpmode`
/// calls it, with a value read by [`read_fpcr`] and possibly FZ set,
/// restoring the caller's value afterwards.
#[inline]
pub fn write_fpcr(v: u64) {
    // SAFETY: a value read from FPCR with at most the FZ bit changed.
    unsafe {
        core::arch::asm!("msr fpcr, {}", in(reg) v, options(nomem, nostack, preserves_flags));
    }
}
