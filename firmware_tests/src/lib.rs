//! # dreamflow-firmware-tests
//!
//! Tests that prove real-time properties by counting deterministic things,
//! never by timing: heap allocations per tick ([`CountingAlloc`]) and
//! instructions per tick under callgrind ([`input_class`] and the
//! `tick_count` binary). Timing lives in `tools/bench`. [`pty`] holds the
//! pseudo-terminal pairs of the serial-link tests.

pub mod pty;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

/// A global allocator that counts allocations and reallocations made by the
/// current thread (deallocations are free and not counted), so tests
/// running in parallel do not disturb each other.
pub struct CountingAlloc;

// SAFETY: forwards every call to the system allocator unchanged.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Allocations made by this thread so far.
pub fn allocations() -> u64 {
    ALLOCS.with(|c| c.get())
}

/// Input classes of the instruction-count test: the tick must execute the
/// same instructions for each.
pub const INPUT_CLASSES: [&str; 7] = [
    "ordinary",
    "zero",
    "extreme",
    "nan",
    "inf",
    "subnormal",
    "subnormal_mix",
];

/// The raw height map and observation of an input class (`None` for an
/// unknown class name).
pub fn input_class(name: &str, cells: usize, obs_dim: usize) -> Option<(Vec<f32>, Vec<f32>)> {
    use dreamflow_testkit::fixture::InputGen;
    Some(match name {
        "ordinary" => {
            let mut g = InputGen::new(3);
            (g.height_map(cells, 0.2), g.obs(obs_dim))
        }
        "zero" => (vec![0.0; cells], vec![0.0; obs_dim]),
        "extreme" => (
            (0..cells)
                .map(|i| if i % 2 == 0 { f32::MAX } else { -1e30 })
                .collect(),
            (0..obs_dim)
                .map(|i| if i % 2 == 0 { f32::MIN } else { 1e30 })
                .collect(),
        ),
        "nan" => (vec![f32::NAN; cells], vec![f32::NAN; obs_dim]),
        "inf" => (
            (0..cells)
                .map(|i| {
                    if i % 2 == 0 {
                        f32::INFINITY
                    } else {
                        f32::NEG_INFINITY
                    }
                })
                .collect(),
            vec![f32::INFINITY; obs_dim],
        ),
        // Every value subnormal (both signs, several magnitudes).
        "subnormal" => {
            let sub = |i: usize| {
                let v = f32::from_bits(1 + (i as u32).wrapping_mul(2_654_435_761) % 0x007F_FFFF);
                if i.is_multiple_of(2) {
                    v
                } else {
                    -v
                }
            };
            (
                (0..cells).map(sub).collect(),
                (0..obs_dim).map(sub).collect(),
            )
        }
        // Ordinary inputs with every other value replaced by a subnormal.
        "subnormal_mix" => {
            let mut g = InputGen::new(3);
            let (mut map, mut obs) = (g.height_map(cells, 0.2), g.obs(obs_dim));
            for v in map.iter_mut().chain(obs.iter_mut()).step_by(2) {
                *v = f32::MIN_POSITIVE / 3.0;
            }
            (map, obs)
        }
        _ => return None,
    })
}
