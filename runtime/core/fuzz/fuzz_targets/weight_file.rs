//! Fuzz target: arbitrary bytes as a `.dfw` file. Parsing, binding and (if
//! both succeed) one tick must return, never panic or read out of bounds,
//! and the action must be finite. Each input is tried twice: as given, and
//! with its header CRC-32 repaired, so mutations reach the checks behind
//! the checksum.
//! Run: `cd runtime/core/fuzz && cargo +nightly fuzz run weight_file`.
#![no_main]

use dreamflow_core::weight_file::crc32::Crc32;
use dreamflow_core::weight_file::layout::{header, HEADER_LEN};
use dreamflow_core::{Policy, WeightFile};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    check(data);
    if data.len() >= HEADER_LEN {
        let mut fixed = data.to_vec();
        let mut c = Crc32::new();
        c.update(&fixed[..header::CRC32]);
        c.update(&fixed[HEADER_LEN..]);
        fixed[header::CRC32..header::CRC32 + 4].copy_from_slice(&c.finish().to_le_bytes());
        check(&fixed);
    }
});

fn check(data: &[u8]) {
    // The parser needs an 8-byte-aligned buffer, as a real loader gives it.
    let mut words = vec![0u64; data.len().div_ceil(8)];
    // SAFETY: `words` holds at least `data.len()` bytes; u8 has no invalid
    // values and alignment 1.
    let bytes = unsafe {
        core::ptr::copy_nonoverlapping(data.as_ptr(), words.as_mut_ptr() as *mut u8, data.len());
        core::slice::from_raw_parts(words.as_ptr() as *const u8, data.len())
    };
    let Ok(file) = WeightFile::parse(bytes) else { return };
    let Ok(mut policy) = Policy::new(&file).map(Box::new) else { return };
    let cfg = policy.config().clone();
    let map = vec![f32::NAN; cfg.map.cells()];
    let obs = vec![0.5f32; cfg.obs_dim];
    let _ = policy.reset_history(&obs);
    let out = policy.tick(&map, &obs).expect("lengths come from the config");
    assert!(out.action.iter().all(|a| a.is_finite()));
}
