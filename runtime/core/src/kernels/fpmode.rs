//! Subnormal-independent timing: the tick runs with subnormal numbers
//! flushed to zero by the FPU, so a subnormal in the map, the observation or
//! inside a network costs no microcode assist (on x86-64 an operation on a
//! subnormal is dozens of times slower; an f32 tick on subnormal inputs was
//! about 7 times slower with the default mode).
//!
//! [`FlushSubnormals::enter`] saves the floating-point control register, sets
//! the flush modes and restores the saved value when dropped, so the caller's
//! mode is untouched: x86-64 MXCSR FTZ + DAZ (SSE and AVX, every kernel path
//! including the reference and portable loops, which compile to SSE);
//! aarch64 FPCR.FZ. Other targets (Cortex-M4F: its FPU handles subnormals in
//! hardware, with no data-dependent timing) leave the mode alone.
//!
//! What it changes: a value below 2^-126 in magnitude is read as (signed)
//! zero and a result that would be one is written as zero, on every path
//! alike, so paths still agree with the reference run in the same mode. The
//! kernels themselves follow whatever mode is in effect: the property suite
//! (`kernels/tests.rs`) calls them in the default IEEE mode, where they
//! compute subnormals exactly like the reference loops. Compile-time
//! constants are folded by the compiler in IEEE mode; none of the tick's
//! values is a compile-time subnormal.

/// Flush-to-zero mode for as long as the value lives.
#[must_use = "the mode is restored when the guard is dropped"]
pub struct FlushSubnormals {
    #[allow(dead_code)]
    saved: u64,
}

impl FlushSubnormals {
    /// Saves the control register and turns the flush modes on.
    #[inline]
    pub fn enter() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            let saved = super::x86::read_mxcsr();
            super::x86::write_mxcsr(saved | super::x86::MXCSR_FTZ_DAZ);
            Self {
                saved: saved as u64,
            }
        }
        #[cfg(target_arch = "aarch64")]
        {
            let saved = super::neon::read_fpcr();
            super::neon::write_fpcr(saved | super::neon::FPCR_FZ);
            Self { saved }
        }
        #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
        {
            Self { saved: 0 }
        }
    }
}

impl Drop for FlushSubnormals {
    #[inline]
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        super::x86::write_mxcsr(self.saved as u32);
        #[cfg(target_arch = "aarch64")]
        super::neon::write_fpcr(self.saved);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::hint::black_box;

    #[test]
    fn flushes_inside_and_restores_after() {
        let tiny = black_box(f32::MIN_POSITIVE / 4.0);
        assert!(
            black_box(tiny * 1.0) != 0.0,
            "default mode keeps subnormals"
        );
        {
            let _g = FlushSubnormals::enter();
            let r = black_box(black_box(tiny) * black_box(1.0f32));
            if cfg!(any(target_arch = "x86_64", target_arch = "aarch64")) {
                assert_eq!(r, 0.0, "flushed inside the guard");
            }
        }
        assert!(black_box(tiny * 1.0) != 0.0, "mode restored");
    }
}
