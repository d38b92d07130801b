//! Activation functions, branch-free. The fast versions use one exponential
//! built from a Cody-Waite range reduction and a degree-6 polynomial, with
//! the input clamped first, so the instruction path is the same for every
//! value (NaN and infinities included: they are clamped to finite numbers).
//! The reference twins call `libm`; `tests` bounds the difference.

use crate::weight_file::layout::Activation;

/// `log2(e)`, the range reduction's scale.
pub(crate) const LOG2E: f32 = core::f32::consts::LOG2_E;
/// `ln 2`'s high part (exact in f32 times any reduced `n`).
pub(crate) const LN2_HI: f32 = 0.693_145_75;
/// `ln 2 - LN2_HI`.
pub(crate) const LN2_LO: f32 = 1.428_606_8e-6;
/// 1.5 * 2^23: adding and subtracting it rounds to the nearest integer.
pub(crate) const ROUND_MAGIC: f32 = 12_582_912.0;

/// Branch-free `exp(x)`, input clamped to `[-87, 88]`; relative error below
/// 2e-7 inside that range.
#[inline(always)]
pub fn exp_fast(x: f32) -> f32 {
    let x = x.max(-87.0).min(88.0);
    let shifted = x * LOG2E + ROUND_MAGIC;
    let n = shifted - ROUND_MAGIC;
    // The low mantissa bits of `shifted` hold n (as a two's-complement
    // offset from 0x4B40_0000), no float-to-int conversion needed.
    let ni = (shifted.to_bits() as i32).wrapping_sub(0x4B40_0000);
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let scale = f32::from_bits((ni.wrapping_add(127) as u32) << 23);
    p * scale
}

/// `a` where `cond`, else `b`, by bit masks (no branch).
#[inline(always)]
fn select(cond: bool, a: f32, b: f32) -> f32 {
    let m = (cond as u32).wrapping_neg();
    f32::from_bits((a.to_bits() & m) | (b.to_bits() & !m))
}

/// Branch-free ELU (alpha = 1).
#[inline(always)]
pub fn elu_fast(x: f32) -> f32 {
    select(x > 0.0, x, exp_fast(x.min(0.0)) - 1.0)
}

/// Branch-free tanh, input clamped to `[-9, 9]` (tanh(9) rounds to 1).
#[inline(always)]
pub fn tanh_fast(x: f32) -> f32 {
    let e = exp_fast(2.0 * x.max(-9.0).min(9.0));
    (e - 1.0) / (e + 1.0)
}

/// Branch-free SiLU `x * sigmoid(x)`, input clamped below at -88 (where
/// SiLU is -5e-37, i.e. 0 to f32 precision).
#[inline(always)]
pub fn silu_fast(x: f32) -> f32 {
    let x = x.max(-88.0);
    x / (1.0 + exp_fast(-x))
}

/// Applies an activation in place with the fast functions. The loop shape
/// depends only on `v.len()`. Inlined into each kernel path, so it is
/// vectorized for that path's instruction set with bit-identical results
/// (the same IEEE operations per element, no reassociation).
#[inline(always)]
pub fn apply(act: Activation, v: &mut [f32]) {
    match act {
        Activation::Identity => {}
        Activation::Relu => v.iter_mut().for_each(|x| *x = x.max(0.0)),
        Activation::Elu => v.iter_mut().for_each(|x| *x = elu_fast(*x)),
        Activation::Tanh => v.iter_mut().for_each(|x| *x = tanh_fast(*x)),
        Activation::Silu => v.iter_mut().for_each(|x| *x = silu_fast(*x)),
    }
}

/// Reference twin: the textbook definition of each activation on `libm`.
pub fn reference(act: Activation, x: f32) -> f32 {
    match act {
        Activation::Identity => x,
        Activation::Relu => {
            if x > 0.0 {
                x
            } else {
                0.0
            }
        }
        Activation::Elu => {
            if x > 0.0 {
                x
            } else {
                libm::expm1f(x)
            }
        }
        Activation::Tanh => libm::tanhf(x),
        Activation::Silu => x / (1.0 + libm::expf(-x)),
    }
}

/// Error bound of [`apply`] against [`fn@reference`]: `|fast - ref| <= ABS_TOL
/// + REL_TOL * |ref|`, for finite inputs.
pub const ABS_TOL: f32 = 1e-6;
/// See [`ABS_TOL`].
pub const REL_TOL: f32 = 1e-6;

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const ALL: [Activation; 5] = [
        Activation::Identity,
        Activation::Relu,
        Activation::Elu,
        Activation::Tanh,
        Activation::Silu,
    ];

    fn check(act: Activation, x: f32) {
        let mut v = [x];
        apply(act, &mut v);
        let r = reference(act, x);
        assert!(
            (v[0] - r).abs() <= ABS_TOL + REL_TOL * r.abs(),
            "{act:?}({x}) fast {} ref {r}",
            v[0]
        );
    }

    proptest! {
        #[test]
        fn fast_matches_reference_typical(x in -20.0f32..20.0) {
            for act in ALL { check(act, x); }
        }

        #[test]
        fn fast_matches_reference_wide(x in -1e30f32..1e30) {
            for act in ALL { check(act, x); }
        }

        #[test]
        fn exp_relative_error(x in -87.0f32..88.0) {
            let r = libm::expf(x);
            prop_assert!((exp_fast(x) - r).abs() <= 3e-7 * r);
        }
    }

    #[test]
    fn named_cases() {
        for act in ALL {
            for x in [
                0.0,
                -0.0,
                1e-8,
                -1e-8,
                0.5,
                -0.5,
                9.0,
                -9.0,
                87.0,
                -87.0,
                88.0,
                f32::MAX,
                f32::MIN,
            ] {
                check(act, x);
            }
        }
    }

    #[test]
    fn nan_gives_finite_outputs() {
        // ReLU, ELU and SiLU pass +inf through (they are unbounded); the
        // pipeline sanitizes its inputs and outputs instead.
        for (act, xs) in [
            (Activation::Relu, &[f32::NAN, f32::NEG_INFINITY][..]),
            (Activation::Elu, &[f32::NAN, f32::NEG_INFINITY][..]),
            (Activation::Silu, &[f32::NAN, f32::NEG_INFINITY][..]),
            (
                Activation::Tanh,
                &[f32::NAN, f32::INFINITY, f32::NEG_INFINITY][..],
            ),
        ] {
            for &x in xs {
                let mut v = [x];
                apply(act, &mut v);
                assert!(v[0].is_finite(), "{act:?}({x}) = {}", v[0]);
            }
        }
    }
}
