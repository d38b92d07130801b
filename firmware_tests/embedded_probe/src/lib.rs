//! A `no_std` static library for `thumbv7em-none-eabihf` that links the
//! DreamFlow core with **no global allocator and no `alloc` crate**: if the
//! core needed either, this would not build. It exposes one C function that
//! parses a weight file, binds it and runs one tick, as firmware would.

#![no_std]

use core::panic::PanicInfo;
use dreamflow_core::{Policy, WeightFile};

/// Result codes of [`dreamflow_probe_tick`].
#[repr(i32)]
pub enum ProbeStatus {
    /// The tick ran and its status is ok.
    Ok = 0,
    /// The weight file was refused.
    BadWeights = 1,
    /// A slice length did not match the model.
    BadLength = 2,
    /// The tick ran but reported a fault (invalid observation or output).
    Fault = 3,
}

/// Parses `weights`, binds it and runs one tick on `map` and `obs`, writing
/// `(vx, vy, wz)` into `action`. The policy lives on the stack for this
/// probe; firmware keeps it in a `static`.
///
/// # Safety
/// `weights` points to `weights_len` bytes, 8-byte aligned; `map` to
/// `map_len` and `obs` to `obs_len` f32 values; `action` to 3 writable f32.
#[no_mangle]
pub unsafe extern "C" fn dreamflow_probe_tick(
    weights: *const u8,
    weights_len: usize,
    map: *const f32,
    map_len: usize,
    obs: *const f32,
    obs_len: usize,
    action: *mut f32,
) -> i32 {
    // SAFETY: the caller's contract above.
    let (weights, map, obs, action) = unsafe {
        (
            core::slice::from_raw_parts(weights, weights_len),
            core::slice::from_raw_parts(map, map_len),
            core::slice::from_raw_parts(obs, obs_len),
            core::slice::from_raw_parts_mut(action, 3),
        )
    };
    let Ok(file) = WeightFile::parse(weights) else {
        return ProbeStatus::BadWeights as i32;
    };
    let Ok(mut policy) = Policy::new(&file) else {
        return ProbeStatus::BadWeights as i32;
    };
    if policy.reset_history(obs).is_err() {
        return ProbeStatus::BadLength as i32;
    }
    match policy.tick(map, obs) {
        Ok(out) => {
            action.copy_from_slice(&out.action);
            if out.status.is_ok() {
                ProbeStatus::Ok as i32
            } else {
                ProbeStatus::Fault as i32
            }
        }
        Err(_) => ProbeStatus::BadLength as i32,
    }
}

#[panic_handler]
fn panic(_: &PanicInfo) -> ! {
    loop {}
}
