//! SiLU and ELU on one 16-lane AVX-512 vector in registers, in fewer
//! operations than [`activation::apply`] compiles to and bit-identical to
//! it for every input (all 2^32 bit patterns are checked in `tests`).
//!
//! Why: the 16-lane kernels apply the activation in each block's epilogue,
//! and on the AMD EPYC (Zen 4) the activations cost 3 to 4 us of a tick
//! (`docs/inference-core.md`). [`activation::silu_fast`] and
//! [`activation::elu_fast`] compile to 28 vector operations each on
//! AVX-512 (ELU to 27 where the compiler folds its select into a masked
//! store; 24 of them the exponential's); here they take 22 each, with the
//! same IEEE results:
//! - the rounding of `x log2(e)` to an integer `n` is one `vrndscaleps`
//!   (round to nearest even) instead of adding and subtracting
//!   [`activation::ROUND_MAGIC`]: the same integer (its zero may carry the
//!   other sign, which changes no later value);
//! - `x - n ln2_hi` is one fused multiply-add: `n ln2_hi` is exact in f32
//!   for every `|n| <= 127` (`ln2_hi` has 15 significant bits), so the
//!   fused and the separate operations round the same sum;
//! - `p 2^n` is one `vscalefps` instead of building `2^n` from the integer
//!   bits (subtract, add, shift) and multiplying: the same exact product,
//!   since every result here is a normal number (`exp(-87)` is);
//! - SiLU's negation of `x` is folded into the signs: with `t = -x`,
//!   `round(t log2(e)) = -round(x log2(e))` and the reduced argument and
//!   every Horner step change sign exactly, so `c + r p` is computed as
//!   `c - s p` with `s = -r`;
//! - clamps the earlier clamp already implies are dropped (SiLU's `x >=
//!   -88` gives `-x <= 88`, ELU's `min(x, 0)` gives `<= 0 <= 88`), and
//!   ELU's select is a masked subtraction.
//!
//! The polynomial keeps its separate multiplies and adds: fusing them
//! would change the rounding, hence every result and the bit-exact replay
//! of recorded flights. Tanh (the actor's last outputs), ReLU and the
//! identity keep [`activation::apply`].

#![allow(unsafe_op_in_unsafe_fn)]

use super::activation::{self, LN2_HI, LN2_LO, LOG2E};
use crate::weight_file::layout::Activation;
use core::arch::x86_64::*;

/// `vrndscaleps` immediate: round to the nearest integer, ties to even,
/// no precision exception.
const ROUND_NEAREST: i32 = _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC;

/// `act` applied to the 16 lanes of `v`; bit-identical to
/// [`activation::apply`] on them.
///
/// Inlined into its callers (which enable AVX-512 F): a call would pass
/// the vector through memory.
///
/// # Safety
/// The CPU supports AVX-512 F, and the caller enables it (every caller is
/// an AVX-512 kernel or [`apply`]).
#[inline(always)]
pub unsafe fn apply_lanes(act: Activation, v: __m512) -> __m512 {
    match act {
        Activation::Identity => v,
        Activation::Silu => silu(v),
        Activation::Elu => elu(v),
        _ => {
            let mut lanes: [f32; 16] = core::mem::transmute(v);
            activation::apply(act, &mut lanes);
            core::mem::transmute::<[f32; 16], __m512>(lanes)
        }
    }
}

/// `act` applied to `v` in place, 16 lanes at a time with
/// [`apply_lanes`] and the last partial vector through masked loads and
/// stores; bit-identical to [`activation::apply`].
///
/// # Safety
/// The CPU supports AVX-512 F and BW (and the AVX2, FMA and F16C every
/// AVX-512 path has).
#[target_feature(enable = "avx512f,avx512bw,avx2,fma,f16c")]
pub unsafe fn apply(act: Activation, v: &mut [f32]) {
    if !matches!(act, Activation::Silu | Activation::Elu) {
        return activation::apply(act, v);
    }
    let (vectors, rest) = v.as_chunks_mut::<16>();
    for lanes in vectors {
        let x = _mm512_loadu_ps(lanes.as_ptr());
        _mm512_storeu_ps(lanes.as_mut_ptr(), apply_lanes(act, x));
    }
    if !rest.is_empty() {
        let m = (u32::MAX >> (32 - rest.len())) as __mmask16;
        let x = _mm512_maskz_loadu_ps(m, rest.as_ptr());
        _mm512_mask_storeu_ps(rest.as_mut_ptr(), m, apply_lanes(act, x));
    }
}

/// `v` in all 16 lanes.
#[inline(always)]
unsafe fn splat(v: f32) -> __m512 {
    _mm512_set1_ps(v)
}

/// [`activation::silu_fast`]: `x / (1 + exp_fast(-x))` after `x =
/// max(x, -88)`.
#[inline(always)]
unsafe fn silu(x: __m512) -> __m512 {
    // `_mm512_max_ps(x, c)` returns `c` for a NaN `x`, as `f32::max`.
    let x = _mm512_max_ps(x, splat(-88.0));
    // exp_fast's argument is `t = max(-x, -87) = -u` (and `t <= 88`).
    let u = _mm512_min_ps(x, splat(87.0));
    // n = round(t log2 e), since `t log2 e = u (-log2 e)` exactly.
    let n = _mm512_roundscale_ps::<ROUND_NEAREST>(_mm512_mul_ps(u, splat(-LOG2E)));
    // r = (t - n ln2_hi) - n ln2_lo = -s.
    let s = _mm512_add_ps(
        _mm512_fmadd_ps(n, splat(LN2_HI), u),
        _mm512_mul_ps(n, splat(LN2_LO)),
    );
    let e = _mm512_scalef_ps(horner::<true>(s), n);
    _mm512_div_ps(x, _mm512_add_ps(splat(1.0), e))
}

/// [`activation::elu_fast`]: `x` where `x > 0`, else `exp_fast(min(x, 0))
/// - 1`.
#[inline(always)]
unsafe fn elu(x: __m512) -> __m512 {
    // `_mm512_min_ps(x, 0)` returns 0 for a NaN `x`, as `f32::min`; the
    // result is <= 0, so exp_fast's upper clamp is a no-op.
    let t = _mm512_max_ps(_mm512_min_ps(x, _mm512_setzero_ps()), splat(-87.0));
    let n = _mm512_roundscale_ps::<ROUND_NEAREST>(_mm512_mul_ps(t, splat(LOG2E)));
    let r = _mm512_sub_ps(
        _mm512_fnmadd_ps(n, splat(LN2_HI), t),
        _mm512_mul_ps(n, splat(LN2_LO)),
    );
    let e = _mm512_scalef_ps(horner::<false>(r), n);
    // Not `x > 0` (NaN included): `e - 1`; elsewhere `x`.
    let not_positive = _mm512_cmp_ps_mask::<_CMP_NGT_UQ>(x, _mm512_setzero_ps());
    _mm512_mask_sub_ps(x, not_positive, e, splat(1.0))
}

/// The exponential's degree-6 polynomial in its reduced argument `r`,
/// Horner's scheme with separate multiplies and adds: `p = c + r p` per
/// step; where `NEGATED`, given `s = -r`, each step as `c - s p` (the
/// same values exactly).
#[inline(always)]
unsafe fn horner<const NEGATED: bool>(r: __m512) -> __m512 {
    let step = |c: f32, p: __m512| {
        if NEGATED {
            _mm512_sub_ps(splat(c), _mm512_mul_ps(r, p))
        } else {
            _mm512_add_ps(splat(c), _mm512_mul_ps(r, p))
        }
    };
    let mut p = step(1.0 / 120.0, splat(1.0 / 720.0));
    for c in [1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
        p = step(c, p);
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::activation_checks as checks;
    use crate::kernels::KernelPath;

    /// Whether this CPU runs the AVX-512 path (skips, or fails where CI
    /// requires the path, as the kernel suites do).
    fn supported() -> bool {
        crate::kernels::tests::supported_or_skip(KernelPath::Avx512)
    }

    /// The plain twin compiled for the same instruction set.
    #[target_feature(enable = "avx512f,avx512bw,avx2,fma,f16c")]
    unsafe fn plain(act: Activation, v: &mut [f32]) {
        activation::apply(act, v)
    }

    #[test]
    fn bit_identical_on_every_input_in_the_ticks_mode() {
        if supported() {
            // SAFETY: `supported()` checked the path's instruction set.
            unsafe { checks::check_inputs_in_the_ticks_mode(1, apply, plain) };
        }
    }

    #[test]
    fn bit_identical_on_subnormals_and_a_sweep_in_ieee_mode() {
        if supported() {
            // SAFETY: as above.
            unsafe { checks::check_subnormals_and_a_sweep_in_ieee_mode(1, 61, apply, plain) };
        }
    }

    #[test]
    fn bit_identical_on_edge_values_and_ragged_lengths() {
        if supported() {
            // SAFETY: as above.
            unsafe { checks::check_edge_values(apply, plain) };
        }
    }

    checks::random_lanes_property!(supported(), apply, plain);
}
