//! The checks the SIMD activation modules (`activation_avx2`,
//! `activation_avx512`, `activation_neon`) run against the plain twin, `activation::apply`
//! compiled for the same instruction set: bit for bit, on every input in
//! the tick's mode, on subnormals and a sweep in the default mode, on edge
//! values at every length, and on random lanes. Each module's tests check
//! that the CPU runs its path, then call these.

use super::fpmode::FlushSubnormals;
use crate::weight_file::layout::Activation;
use std::{vec, vec::Vec};

/// An activation kernel under test: `act` applied to the lanes in place.
pub(super) type ActivationKernel = unsafe fn(Activation, &mut [f32]);

/// Every activation.
pub(super) const ACTIVATIONS: [Activation; 5] = [
    Activation::Identity,
    Activation::Relu,
    Activation::Elu,
    Activation::Tanh,
    Activation::Silu,
];

/// Runs both on `v` and returns the first lane whose bits differ, as
/// (index, input, fast, plain).
///
/// # Safety
/// The CPU runs both kernels.
pub(super) unsafe fn first_difference(
    fast: ActivationKernel,
    plain: ActivationKernel,
    act: Activation,
    v: &[f32],
) -> Option<(usize, f32, f32, f32)> {
    let mut a = v.to_vec();
    let mut b = v.to_vec();
    fast(act, &mut a);
    plain(act, &mut b);
    (0..v.len())
        .find(|&i| a[i].to_bits() != b[i].to_bits())
        .map(|i| (i, v[i], a[i], b[i]))
}

/// Checks `fast` against `plain` bit for bit, for SiLU and ELU, on every
/// bit pattern `start, start + step, ...` below 2^32 (`step` 1: all of
/// them, NaNs, infinities and subnormals included), in chunks of 4,096
/// lanes with the buffers reused (an allocation per chunk made the full
/// sweep page-fault bound). Panics at the first differing lane. The chunks
/// are whole vectors, so only a sweep whose last chunk is partial (`step`
/// 61: 3,156 lanes) reaches the kernels' ragged tails;
/// [`check_edge_values`] covers those lengths.
///
/// # Safety
/// The CPU runs both kernels.
pub(super) unsafe fn sweep_bit_patterns(
    start: u64,
    step: u64,
    fast: ActivationKernel,
    plain: ActivationKernel,
) {
    const CHUNK: usize = 4096;
    let (mut input, mut a, mut b) = (vec![0f32; CHUNK], vec![0f32; CHUNK], vec![0f32; CHUNK]);
    let mut next = start;
    while next < 1 << 32 {
        let mut len = 0;
        while len < CHUNK && next < 1 << 32 {
            input[len] = f32::from_bits(next as u32);
            len += 1;
            next += step;
        }
        for act in [Activation::Silu, Activation::Elu] {
            a[..len].copy_from_slice(&input[..len]);
            b[..len].copy_from_slice(&input[..len]);
            fast(act, &mut a[..len]);
            plain(act, &mut b[..len]);
            if let Some(i) = (0..len).find(|&i| a[i].to_bits() != b[i].to_bits()) {
                panic!(
                    "{act:?}({:e} = {:#010x}): {:e} fast, {:e} plain",
                    input[i],
                    input[i].to_bits(),
                    a[i],
                    b[i]
                );
            }
        }
    }
}

/// Every `step`-th bit pattern in the tick's mode (subnormals flushed);
/// `step` 1: all 2^32 of them.
///
/// # Safety
/// The CPU runs both kernels.
pub(super) unsafe fn check_inputs_in_the_ticks_mode(
    step: u64,
    fast: ActivationKernel,
    plain: ActivationKernel,
) {
    let _mode = FlushSubnormals::enter();
    sweep_bit_patterns(0, step, fast, plain);
}

/// The default (IEEE) mode: every `subnormal_step`-th subnormal bit
/// pattern of both signs (step 1: all 2^24), then every `sweep_step`-th
/// pattern.
///
/// # Safety
/// The CPU runs both kernels.
pub(super) unsafe fn check_subnormals_and_a_sweep_in_ieee_mode(
    subnormal_step: u32,
    sweep_step: u64,
    fast: ActivationKernel,
    plain: ActivationKernel,
) {
    for sign in [0u32, 1 << 31] {
        let v: Vec<f32> = (0..1u32 << 23)
            .step_by(subnormal_step as usize)
            .map(|m| f32::from_bits(sign | m))
            .collect();
        for act in [Activation::Silu, Activation::Elu] {
            assert_eq!(first_difference(fast, plain, act, &v), None, "{act:?}");
        }
    }
    sweep_bit_patterns(7, sweep_step, fast, plain);
}

/// Every activation on the edge values at every length up to theirs
/// (each vector tail), then on them with every 2^20-th bit pattern and 37
/// values in the activations' range appended.
///
/// # Safety
/// The CPU runs both kernels.
pub(super) unsafe fn check_edge_values(fast: ActivationKernel, plain: ActivationKernel) {
    let mut v = vec![
        f32::NAN,
        -f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        0.0,
        -0.0,
        1e-40,
        -1e-40,
        f32::MIN_POSITIVE,
        f32::MAX,
        f32::MIN,
        87.0,
        -87.0,
        87.5,
        -87.5,
        88.0,
        -88.0,
        88.5,
        -88.5,
        9.0,
        -9.0,
        1e-30,
        0.346_573_6,
        -0.346_573_6,
    ];
    for len in 0..=v.len() {
        for act in ACTIVATIONS {
            assert_eq!(
                first_difference(fast, plain, act, &v[..len]),
                None,
                "{act:?}, {len} lanes"
            );
        }
    }
    v.extend((0..4096u32).map(|i| f32::from_bits(i << 20)));
    v.extend((0..37).map(|i| i as f32 * 0.37 - 7.0));
    for act in ACTIVATIONS {
        assert_eq!(
            first_difference(fast, plain, act, &v),
            None,
            "{act:?} of {} lanes",
            v.len()
        );
    }
}

/// Lanes for the random-lane property tests: half raw bit patterns, half
/// values in the activations' range (`bits` scaled into `±scale / 2`).
pub(super) fn random_lanes(bits: &[u32], scale: f32) -> Vec<f32> {
    bits.iter()
        .enumerate()
        .map(|(i, &b)| {
            if i % 2 == 0 {
                f32::from_bits(b)
            } else {
                (b as f32 / u32::MAX as f32 - 0.5) * scale
            }
        })
        .collect()
}

/// The random-lane property test of an activation module, named
/// `bit_identical_on_random_lanes`: `$fast` against `$plain` bit for bit
/// on [`random_lanes`], for every activation, where `$supported` (an
/// expression: whether this CPU runs the module's path).
macro_rules! random_lanes_property {
    ($supported:expr, $fast:expr, $plain:expr) => {
        proptest::proptest! {
            #[test]
            fn bit_identical_on_random_lanes(
                bits in proptest::collection::vec(proptest::prelude::any::<u32>(), 0..200),
                scale in -100.0f32..100.0,
                act in 0usize..5,
            ) {
                let v = $crate::kernels::activation_checks::random_lanes(&bits, scale);
                if $supported {
                    let act = $crate::kernels::activation_checks::ACTIVATIONS[act];
                    // SAFETY: `$supported` checked that the CPU runs both.
                    let d = unsafe {
                        $crate::kernels::activation_checks::first_difference($fast, $plain, act, &v)
                    };
                    proptest::prop_assert_eq!(d, None);
                }
            }
        }
    };
}
pub(super) use random_lanes_property;
