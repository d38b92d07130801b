//! The height-map datagram decoder on arbitrary bytes: a chunk or a typed
//! error, never a panic; a decoded chunk's cells lie inside its layer, and
//! it encodes back to the same bytes but for the reserved fields.
#![no_main]

use dreamflow_link::heightmap::{decode, encode, MAX_DATAGRAM};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(c) = decode(data) {
        assert!(c.first as usize + c.len() <= c.meta.cells());
        assert!(c.layer < c.meta.layer_count);
        let mut cells = [0f32; 320];
        c.copy_to(&mut cells[..c.len()]);
        let mut out = [0u8; MAX_DATAGRAM];
        let n = encode(
            &c.meta,
            c.layer,
            &c.layer_name,
            c.first,
            &cells[..c.len()],
            c.index,
            c.count,
            &mut out,
        )
        .expect("a decoded chunk re-encodes");
        // The same bytes, but for the reserved fields (receivers ignore
        // them) and so the CRC.
        let mut want = data.to_vec();
        want[7] = 0;
        want[82] = 0;
        want[83] = 0;
        assert_eq!(&out[..n - 4], &want[..n - 4]);
    }
});
