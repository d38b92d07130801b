//! SiLU, ELU and ReLU over a layer's outputs on NEON, 4 lanes at a time in
//! registers, for the packed NEON kernels (`kernels::neon`) and
//! `kernels::activate`; bit-identical to [`activation::apply`] compiled for
//! aarch64 (checked in `tests` against it: every 251st bit pattern in the
//! tick's mode by default, all of them with `DREAMFLOW_FULL_SWEEP`).
//!
//! Why: the NEON kernels used to store each block's sums to the stack, add
//! the bias and count non-finite values one row at a time, then run
//! [`activation::apply`] over the block: in the f32 kernel that was about
//! 468,000 of the tick's 1.75 million instructions (counted under qemu:
//! `docs/benchmarks.md`). Now the epilogues run in registers and this
//! module applies the activation over each layer in one pass, its
//! constants built once (about 117,000 together). SiLU takes 25
//! arithmetic instructions a vector and ELU 26 (29 and 30 with the loop's
//! load, store and branch), with the same IEEE results as the plain
//! twin's operations (the arguments are those of `activation_avx512`):
//! - the rounding of `x log2(e)` to an integer `n` is one `frintn` (round
//!   to nearest, ties to even) instead of adding and subtracting
//!   [`activation::ROUND_MAGIC`], and its integer one `fcvtns` of the same
//!   product: the same integer (the zero may carry the other sign, which
//!   changes no later value);
//! - `x - n ln2_hi` is one fused multiply-add (`fmla`/`fmls`): `n ln2_hi`
//!   is exact in f32 for every `|n| <= 127` (`ln2_hi` has 15 significant
//!   bits), so the fused and the separate operations round the same sum;
//! - SiLU's negation of `x` is folded into the signs: with `t = -x`,
//!   `round(t log2(e)) = -round(x log2(e))` and the reduced argument and
//!   every Horner step change sign exactly, so `c + r p` is computed as
//!   `c - s p` with `s = -r`;
//! - clamps the earlier clamp already implies are dropped (SiLU's `x >=
//!   -88` gives `-x <= 88`, ELU's `min(x, 0)` gives `<= 0 <= 88`).
//!
//! The polynomial keeps its separate multiplies and adds (`fmul` then
//! `fadd`/`fsub`, never `fmla`): fusing them would change the rounding,
//! hence every result and the bit-exact replay of recorded flights. Tanh
//! (the actor's last outputs) keeps [`activation::apply`].

#![allow(unsafe_op_in_unsafe_fn)]

use super::activation::{self, LN2_HI, LN2_LO, LOG2E};
use crate::weight_file::layout::Activation;
use core::arch::aarch64::*;

/// `act` applied to `v` in place, 4 lanes at a time in registers, the last
/// 1 to 3 lanes through a zero-padded copy; bit-identical to
/// [`activation::apply`]. SiLU and ELU run the code below with their
/// constants built once per call ([`Consts`]); ReLU is one `fmaxnm` per
/// vector; tanh (the actor's three outputs) is [`activation::apply`].
///
/// # Safety
/// None beyond NEON, which every aarch64 CPU has; `unsafe` for the
/// intrinsics.
pub unsafe fn apply(act: Activation, v: &mut [f32]) {
    match act {
        Activation::Identity => {}
        // `f32::max` is `fmaxnm` on aarch64: 0 for a NaN.
        Activation::Relu => each_vector(v, |x| vmaxnmq_f32(x, vdupq_n_f32(0.0))),
        Activation::Silu => {
            let k = Consts::new();
            each_vector(v, |x| silu(&k, x))
        }
        Activation::Elu => {
            let k = Consts::new();
            each_vector(v, |x| elu(&k, x))
        }
        Activation::Tanh => activation::apply(act, v),
    }
}

/// `f` on each vector of 4 lanes of `v`, then on the last 1 to 3 lanes
/// zero-padded.
#[inline(always)]
unsafe fn each_vector(v: &mut [f32], f: impl Fn(float32x4_t) -> float32x4_t) {
    let (vectors, rest) = v.as_chunks_mut::<4>();
    for lanes in vectors {
        vst1q_f32(lanes.as_mut_ptr(), f(vld1q_f32(lanes.as_ptr())));
    }
    let n = rest.len();
    if n > 0 {
        let mut buf = [0f32; 4];
        buf[..n].copy_from_slice(rest);
        vst1q_f32(buf.as_mut_ptr(), f(vld1q_f32(buf.as_ptr())));
        rest.copy_from_slice(&buf[..n]);
    }
}

/// The constants of SiLU and ELU in vector registers, built once per
/// [`apply`]. Each goes through an empty `asm!` so the compiler cannot
/// rebuild it at its uses: left to itself it rematerialized every SiLU
/// constant (`mov`, `movk`, `dup`) inside the loop, about 26 instructions
/// a vector more (the pass: 81,476 instructions a tick against 47,518,
/// counted under qemu).
struct Consts {
    /// `[1/720, 1/120, 1/24, 1/6, 1/2, 1, 1]`, the polynomial's
    /// coefficients from the innermost Horner step out.
    poly: [float32x4_t; 7],
    log2e: float32x4_t,
    neg_log2e: float32x4_t,
    ln2_hi: float32x4_t,
    ln2_lo: float32x4_t,
    /// -88, 87, -87 and 0: the clamps.
    m88: float32x4_t,
    p87: float32x4_t,
    m87: float32x4_t,
    zero: float32x4_t,
    /// 127 in each lane, the exponent bias.
    bias: int32x4_t,
}

impl Consts {
    #[inline(always)]
    unsafe fn new() -> Self {
        let f = |c: f32| opaque(vdupq_n_f32(c));
        let poly = [
            1.0 / 720.0,
            1.0 / 120.0,
            1.0 / 24.0,
            1.0 / 6.0,
            0.5,
            1.0,
            1.0,
        ]
        .map(f);
        let bias = vreinterpretq_s32_f32(opaque(vreinterpretq_f32_s32(vdupq_n_s32(127))));
        Self {
            poly,
            log2e: f(LOG2E),
            neg_log2e: f(-LOG2E),
            ln2_hi: f(LN2_HI),
            ln2_lo: f(LN2_LO),
            m88: f(-88.0),
            p87: f(87.0),
            m87: f(-87.0),
            zero: f(0.0),
            bias,
        }
    }
}

/// `v`, opaque to the optimizer (see [`Consts`]); no instruction.
#[inline(always)]
unsafe fn opaque(mut v: float32x4_t) -> float32x4_t {
    core::arch::asm!("/* {0:v} */", inout(vreg) v, options(pure, nomem, nostack, preserves_flags));
    v
}

/// `2^n` for the integer `n` in each lane of `ni` (`-127 <= n <= 127`):
/// the exponent bits, as [`activation::exp_fast`] builds them.
#[inline(always)]
unsafe fn pow2(k: &Consts, ni: int32x4_t) -> float32x4_t {
    vreinterpretq_f32_s32(vshlq_n_s32::<23>(vaddq_s32(ni, k.bias)))
}

/// [`activation::silu_fast`]: `x / (1 + exp_fast(-x))` after `x =
/// max(x, -88)`.
#[inline(always)]
unsafe fn silu(k: &Consts, x: float32x4_t) -> float32x4_t {
    // `fmaxnm` returns -88 for a quiet NaN `x`, as `f32::max` (which is
    // `fmaxnm` too: a signalling NaN gives a quiet NaN in both, and
    // `fminnm` below then gives 87 in both).
    let x = vmaxnmq_f32(x, k.m88);
    // exp_fast's argument is `t = max(-x, -87) = -u` (and `t <= 88`).
    let u = vminnmq_f32(x, k.p87);
    // `t log2 e = u (-log2 e)` exactly; n is its nearest integer.
    let tl = vmulq_f32(u, k.neg_log2e);
    let n = vrndnq_f32(tl);
    // r = (t - n ln2_hi) - n ln2_lo = -s.
    let s = vaddq_f32(vfmaq_f32(u, n, k.ln2_hi), vmulq_f32(n, k.ln2_lo));
    let e = vmulq_f32(horner::<true>(k, s), pow2(k, vcvtnq_s32_f32(tl)));
    vdivq_f32(x, vaddq_f32(k.poly[6], e))
}

/// [`activation::elu_fast`]: `x` where `x > 0`, else `exp_fast(min(x, 0))
/// - 1`.
#[inline(always)]
unsafe fn elu(k: &Consts, x: float32x4_t) -> float32x4_t {
    // `fminnm` returns 0 for a quiet NaN `x`, as `f32::min` (which is
    // `fminnm` too; a signalling NaN gives a quiet NaN in both, which the
    // `fmaxnm` makes -87 in both): `t` lies in [-87, 0], so exp_fast's
    // upper clamp is a no-op.
    let t = vmaxnmq_f32(vminnmq_f32(x, k.zero), k.m87);
    let tl = vmulq_f32(t, k.log2e);
    let n = vrndnq_f32(tl);
    let r = vsubq_f32(vfmsq_f32(t, n, k.ln2_hi), vmulq_f32(n, k.ln2_lo));
    let e = vmulq_f32(horner::<false>(k, r), pow2(k, vcvtnq_s32_f32(tl)));
    // `x > 0` is false for a NaN: there `e - 1`, as the plain select.
    vbslq_f32(vcgtq_f32(x, k.zero), x, vsubq_f32(e, k.poly[6]))
}

/// The exponential's degree-6 polynomial in its reduced argument `r`,
/// Horner's scheme with separate multiplies and adds: `p = c + r p` per
/// step; where `NEGATED`, given `s = -r`, each step as `c - s p` (the
/// same values exactly).
#[inline(always)]
unsafe fn horner<const NEGATED: bool>(k: &Consts, r: float32x4_t) -> float32x4_t {
    let step = |c: float32x4_t, p: float32x4_t| {
        if NEGATED {
            vsubq_f32(c, vmulq_f32(r, p))
        } else {
            vaddq_f32(c, vmulq_f32(r, p))
        }
    };
    let mut p = k.poly[0];
    for &c in &k.poly[1..] {
        p = step(c, p);
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::activation_checks as checks;

    /// The plain twin, compiled for aarch64 (NEON is baseline).
    unsafe fn plain(act: Activation, v: &mut [f32]) {
        activation::apply(act, v)
    }

    /// Under qemu-user, where CI runs these tests, a value takes about half
    /// a microsecond (both activations, both functions): the sweeps of the
    /// x86 modules (every input in the tick's mode, every subnormal and
    /// every 61st pattern in IEEE mode) would take over an hour; every 7th
    /// pattern in the tick's mode with the IEEE sweeps in full took 534 s
    /// and passed (2026-12-20, `docs/inference-core.md`). So by default
    /// these sample them: every 251st bit pattern in the tick's mode (all
    /// exponents and signs, 17 million values), every 13th subnormal and
    /// every 1,021st pattern in IEEE mode. The x86 sweeps prove the
    /// algebra on every input; what these must catch is an instruction
    /// that rounds, clamps or flushes differently, which the edge values
    /// below pin down. With `DREAMFLOW_FULL_SWEEP` set (on an aarch64
    /// machine) they run the x86 modules' full sweeps.
    fn full_sweep() -> bool {
        std::env::var_os("DREAMFLOW_FULL_SWEEP").is_some()
    }

    #[test]
    fn bit_identical_on_inputs_in_the_ticks_mode() {
        let step = if full_sweep() { 1 } else { 251 };
        // SAFETY: NEON is baseline on aarch64.
        unsafe { checks::check_inputs_in_the_ticks_mode(step, apply, plain) };
    }

    #[test]
    fn bit_identical_on_subnormals_and_a_sweep_in_ieee_mode() {
        let (subnormal_step, sweep_step) = if full_sweep() { (1, 61) } else { (13, 1021) };
        // SAFETY: as above.
        unsafe {
            checks::check_subnormals_and_a_sweep_in_ieee_mode(
                subnormal_step,
                sweep_step,
                apply,
                plain,
            )
        };
    }

    #[test]
    fn bit_identical_on_edge_values_and_ragged_lengths() {
        // SAFETY: as above.
        unsafe { checks::check_edge_values(apply, plain) };
    }

    checks::random_lanes_property!(true, apply, plain);
}
