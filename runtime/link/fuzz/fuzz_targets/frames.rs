//! The link's frame decoders on arbitrary bytes: the serial byte stream
//! through the deframer (COBS, CRC-32, packet), the packet decoder alone,
//! and the bytes cut into CAN frames through the reassembler. Every call
//! returns a message or a typed error, never panics; a decoded message
//! encodes back to a packet that decodes to the same message.
#![no_main]

use dreamflow_link::can::{CanFrame, Direction, Reassembler};
use dreamflow_link::msg::{self, MAX_PACKET};
use dreamflow_link::serial::Deframer;
use libfuzzer_sys::fuzz_target;

fn check(h: &msg::Header, m: &msg::Message) {
    let mut buf = [0u8; MAX_PACKET];
    let n = msg::encode(m, h.seq, h.stamp_us, &mut buf).expect("fits");
    let (h2, m2) = msg::decode(&buf[..n]).expect("re-decodes");
    assert_eq!(h2, *h);
    // Bit-level equality (NaN payloads included).
    let mut b2 = [0u8; MAX_PACKET];
    let n2 = msg::encode(&m2, h2.seq, h2.stamp_us, &mut b2).expect("fits");
    assert_eq!(&buf[..n], &b2[..n2]);
}

fuzz_target!(|data: &[u8]| {
    if let Ok((h, m)) = msg::decode(data) {
        check(&h, &m);
    }
    let mut d = Deframer::new();
    for &b in data {
        if let Some(Ok((h, m))) = d.push(b) {
            check(&h, &m);
        }
    }
    for dir in [Direction::ToRobot, Direction::ToRuntime] {
        let mut r = Reassembler::new(dir);
        // Each frame: 2 bytes of identifier, 1 length byte, up to 8 data.
        let mut rest = data;
        while rest.len() >= 3 {
            let id = u16::from_le_bytes([rest[0], rest[1]]) & 0x7FF;
            let len = (rest[2] % 9) as usize;
            let take = len.min(rest.len() - 3);
            let mut f = CanFrame {
                id,
                len: take as u8,
                data: [0; 8],
            };
            f.data[..take].copy_from_slice(&rest[3..3 + take]);
            if let Some(Ok((h, m))) = r.push(&f) {
                check(&h, &m);
            }
            rest = &rest[3 + take..];
        }
    }
});
