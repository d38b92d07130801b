//! SiLU and ELU on AVX2, four vectors (32 lanes) at a time, stage by
//! stage: bit-identical to [`activation::apply`] (the same IEEE operations
//! on every lane, in the same order), only scheduled differently.
//!
//! Why: the exponential of [`activation::exp_fast`] is a chain of about 25
//! dependent operations. Written one vector at a time, as the compiler
//! vectorizes [`activation::apply`], the core keeps only a few such chains
//! in flight and waits on their latency. Here four chains are interleaved
//! in program order, so the core finds four independent operations at
//! every step; an empty `asm!` between stages ([`stage_barrier`]) keeps
//! LLVM's scheduler from regrouping them chain by chain, which it does
//! otherwise. Four chains measured faster than two or eight (which spill
//! registers) in a scratch comparison before this module was written. On
//! an AMD EPYC (Zen 1), `cargo run --release -p dreamflow-bench --example
//! activation_loop` (256 lanes, alternating rounds): SiLU 1.43x, ELU 1.87x
//! the plain twin compiled for AVX2 (`docs/inference-core.md`). Tanh (the
//! actor's last three outputs), ReLU and the identity keep
//! [`activation::apply`].

#![allow(unsafe_op_in_unsafe_fn)]

use super::activation;
use crate::weight_file::layout::Activation;
use core::arch::x86_64::*;

/// Vectors of 8 lanes per interleaved group.
const GROUP: usize = 4;

/// Applies `act` to `v` in place: SiLU and ELU in interleaved groups of
/// [`GROUP`] vectors, the remaining lanes and every other activation with
/// [`activation::apply`]. Bit-identical to [`activation::apply`] for
/// every input, NaN and infinities included (`tests`).
///
/// # Safety
/// The CPU supports AVX2, FMA and F16C.
#[target_feature(enable = "avx2,fma,f16c")]
pub unsafe fn apply(act: Activation, v: &mut [f32]) {
    let (groups, rest) = v.as_chunks_mut::<{ 8 * GROUP }>();
    match act {
        Activation::Silu => {
            for g in groups {
                silu_group(g)
            }
        }
        Activation::Elu => {
            for g in groups {
                elu_group(g)
            }
        }
        _ => return activation::apply(act, v),
    }
    activation::apply(act, rest)
}

/// `v` in all 8 lanes.
#[inline(always)]
unsafe fn splat(v: f32) -> __m256 {
    _mm256_set1_ps(v)
}

// The stages below are plain loops over arrays of vectors, not
// `array::map` or `array::from_fn`: those are not inlined into a
// `target_feature` function and turn every stage into a call.

/// Keeps the group's stages in program order. Left alone, LLVM's scheduler
/// regroups the operations chain by chain (to save registers), which undoes
/// the interleaving: an empty `asm!` that takes and returns each vector in
/// its register, with side effects (so the blocks keep their order), pins
/// every vector's stage `s` before any vector's stage `s + 2`. It emits no
/// instruction and changes no value.
#[inline]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn stage_barrier(v: &mut [__m256; GROUP]) {
    for lanes in v.iter_mut() {
        core::arch::asm!(
            "/* {0} */",
            inout(ymm_reg) * lanes,
            options(nomem, nostack, preserves_flags)
        );
    }
}

/// The group's lanes as [`GROUP`] vectors.
#[inline(always)]
unsafe fn load(g: &[f32; 8 * GROUP]) -> [__m256; GROUP] {
    let mut v = [_mm256_setzero_ps(); GROUP];
    for (k, lanes) in v.iter_mut().enumerate() {
        *lanes = _mm256_loadu_ps(g.as_ptr().add(8 * k));
    }
    v
}

/// [`GROUP`] vectors back into the group's lanes.
#[inline(always)]
unsafe fn store(g: &mut [f32; 8 * GROUP], v: &[__m256; GROUP]) {
    for (k, lanes) in v.iter().enumerate() {
        _mm256_storeu_ps(g.as_mut_ptr().add(8 * k), *lanes);
    }
}

/// `x / (1 + exp_fast(-x))` after `x = max(x, -88)`, as
/// [`activation::silu_fast`], with the negation folded into the signs
/// (see [`exp_group`]).
#[inline]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn silu_group(g: &mut [f32; 8 * GROUP]) {
    let mut x = load(g);
    let mut u = x;
    for k in 0..GROUP {
        // `_mm256_max_ps(x, c)` returns `c` for a NaN `x`, as `f32::max`.
        x[k] = _mm256_max_ps(x[k], splat(-88.0));
        // exp_fast's argument is `t = max(-x, -87) = -u` (and `t <= 88`,
        // so its upper clamp is a no-op).
        u[k] = _mm256_min_ps(x[k], splat(87.0));
    }
    exp_group::<true>(&mut u);
    for k in 0..GROUP {
        u[k] = _mm256_div_ps(x[k], _mm256_add_ps(splat(1.0), u[k]));
    }
    store(g, &u);
}

/// `x` where `x > 0`, else `exp_fast(min(x, 0)) - 1`, as
/// [`activation::elu_fast`].
#[inline]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn elu_group(g: &mut [f32; 8 * GROUP]) {
    let x = load(g);
    let mut e = x;
    for k in 0..GROUP {
        // `_mm256_min_ps(x, 0)` returns 0 for a NaN `x`, as `f32::min`;
        // the result is <= 0, so exp_fast's upper clamp is a no-op.
        e[k] = _mm256_max_ps(_mm256_min_ps(x[k], _mm256_setzero_ps()), splat(-87.0));
    }
    exp_group::<false>(&mut e);
    for k in 0..GROUP {
        let positive = _mm256_cmp_ps::<_CMP_GT_OQ>(x[k], _mm256_setzero_ps());
        e[k] = _mm256_blendv_ps(_mm256_sub_ps(e[k], splat(1.0)), x[k], positive);
    }
    store(g, &e);
}

/// [`activation::exp_fast`] in place on [`GROUP`] vectors already
/// clamped to its range, each stage on all of them before the next; where
/// `NEGATED`, of `-v` (SiLU's `exp(-x)`). Bit-identical to it:
/// - `x - n ln2_hi` is one fused multiply-add: `n ln2_hi` is exact in f32
///   for every `|n| <= 127` (`ln2_hi` has 15 significant bits), so the
///   fused and the separate operations round the same sum;
/// - with `t = -v`, `t log2(e) = v (-log2(e))` exactly (so `n` and the
///   scale are the same bits), the reduced argument is `r = -s` with `s =
///   (v + n ln2_hi) + n ln2_lo`, and each Horner step `c + r p` is computed
///   as `c - s p`: every value changes sign exactly, none its rounding.
#[inline(always)]
unsafe fn exp_group<const NEGATED: bool>(v: &mut [__m256; GROUP]) {
    use activation::{LN2_HI, LN2_LO, LOG2E, ROUND_MAGIC};
    let log2e = if NEGATED { -LOG2E } else { LOG2E };
    let mut shifted = *v;
    for k in 0..GROUP {
        shifted[k] = _mm256_add_ps(_mm256_mul_ps(v[k], splat(log2e)), splat(ROUND_MAGIC));
    }
    stage_barrier(&mut shifted);
    let mut r = *v;
    let mut scale = *v;
    for k in 0..GROUP {
        let n = _mm256_sub_ps(shifted[k], splat(ROUND_MAGIC));
        // r = (t - n ln2_hi) - n ln2_lo, or s = -r where NEGATED.
        r[k] = if NEGATED {
            _mm256_add_ps(
                _mm256_fmadd_ps(n, splat(LN2_HI), v[k]),
                _mm256_mul_ps(n, splat(LN2_LO)),
            )
        } else {
            _mm256_sub_ps(
                _mm256_fnmadd_ps(n, splat(LN2_HI), v[k]),
                _mm256_mul_ps(n, splat(LN2_LO)),
            )
        };
        // 2^n from the low mantissa bits of `shifted`: `(n + 127) << 23`.
        let biased = _mm256_add_epi32(
            _mm256_castps_si256(shifted[k]),
            _mm256_set1_epi32(127i32.wrapping_sub(0x4B40_0000)),
        );
        scale[k] = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(biased));
    }
    stage_barrier(&mut r);
    let mut p = r;
    for k in 0..GROUP {
        p[k] = horner_step::<NEGATED>(1.0 / 120.0, r[k], splat(1.0 / 720.0));
    }
    stage_barrier(&mut p);
    for c in [1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
        for k in 0..GROUP {
            p[k] = horner_step::<NEGATED>(c, r[k], p[k]);
        }
        stage_barrier(&mut p);
    }
    for k in 0..GROUP {
        v[k] = _mm256_mul_ps(p[k], scale[k]);
    }
}

/// One Horner step of [`exp_group`]: `c + r p`, or `c - s p` where
/// `NEGATED` (`r` holds `s = -r` then).
#[inline(always)]
unsafe fn horner_step<const NEGATED: bool>(c: f32, r: __m256, p: __m256) -> __m256 {
    if NEGATED {
        _mm256_sub_ps(splat(c), _mm256_mul_ps(r, p))
    } else {
        _mm256_add_ps(splat(c), _mm256_mul_ps(r, p))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::activation_checks as checks;
    use crate::kernels::KernelPath;

    /// Whether this CPU runs the AVX2 path (skips, or fails where CI
    /// requires the path, as the kernel suites do).
    fn supported() -> bool {
        crate::kernels::tests::supported_or_skip(KernelPath::Avx2)
    }

    /// The plain twin compiled for the same instruction set.
    #[target_feature(enable = "avx2,fma,f16c")]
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
