//! Serial framing: a frame is `COBS(packet ++ CRC-32(packet) as u32 LE)`
//! followed by one 0x00 delimiter. The sender may start with a 0x00 to
//! flush a receiver that is mid-frame; empty frames are ignored. A
//! receiver ([`Deframer`]) accumulates bytes in a fixed buffer, and at each
//! delimiter unstuffs, checks the CRC, and decodes the packet; an
//! oversized frame is dropped up to the next delimiter.

use crate::cobs;
use crate::msg::{self, DecodeError, Header, Message, MAX_PACKET};
use byteorder::{ByteOrder, LittleEndian as LE};
use dreamflow_core::weight_file::crc32::crc32;
use heapless::Vec;

/// Largest unstuffed frame: packet and CRC.
pub const MAX_RAW: usize = MAX_PACKET + 4;
/// Largest frame on the wire, delimiter included.
pub const MAX_FRAME: usize = cobs::max_encoded_len(MAX_RAW) + 1;

/// Why a frame was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameError {
    /// Longer than [`MAX_FRAME`] (dropped up to the next delimiter).
    Oversized,
    /// The COBS stuffing is broken.
    Cobs(cobs::CobsError),
    /// Shorter than a CRC.
    Short,
    /// The CRC does not match.
    Crc {
        /// CRC in the frame.
        stored: u32,
        /// CRC of the bytes.
        computed: u32,
    },
    /// The CRC matches but the packet does not decode.
    Packet(DecodeError),
    /// (CAN) a segment out of order, from another train, or a train cut
    /// short.
    Segment,
}

/// Encodes a framed message into `out` (leading flush zero included when
/// `flush`); returns the length.
pub fn encode_frame(
    m: &Message,
    seq: u32,
    stamp_us: u64,
    flush: bool,
    out: &mut [u8; MAX_FRAME + 1],
) -> usize {
    let mut raw = [0u8; MAX_RAW];
    let n = msg::encode(m, seq, stamp_us, &mut raw).expect("MAX_RAW holds every packet");
    let c = crc32(&raw[..n]);
    LE::write_u32(&mut raw[n..], c);
    let start = flush as usize;
    out[0] = 0;
    let k = cobs::encode(&raw[..n + 4], &mut out[start..]).expect("MAX_FRAME holds every frame");
    out[start + k] = 0;
    start + k + 1
}

/// Decodes one frame's bytes (without the delimiter).
pub fn decode_frame(stuffed: &[u8]) -> Result<(Header, Message), FrameError> {
    let mut raw = [0u8; MAX_RAW];
    let n = cobs::decode(stuffed, &mut raw).map_err(|e| match e {
        cobs::CobsError::Output => FrameError::Oversized,
        e => FrameError::Cobs(e),
    })?;
    if n < 4 {
        return Err(FrameError::Short);
    }
    let stored = LE::read_u32(&raw[n - 4..]);
    let computed = crc32(&raw[..n - 4]);
    if stored != computed {
        return Err(FrameError::Crc { stored, computed });
    }
    msg::decode(&raw[..n - 4]).map_err(FrameError::Packet)
}

/// The receiver's state machine over a byte stream.
#[derive(Default)]
pub struct Deframer {
    buf: Vec<u8, MAX_FRAME>,
    overflow: bool,
}

impl Deframer {
    /// An empty receiver.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds one byte; a delimiter completing a non-empty frame returns
    /// its outcome.
    pub fn push(&mut self, b: u8) -> Option<Result<(Header, Message), FrameError>> {
        if b != 0 {
            if self.buf.push(b).is_err() {
                self.overflow = true;
            }
            return None;
        }
        let out = if self.overflow {
            Some(Err(FrameError::Oversized))
        } else if self.buf.is_empty() {
            None
        } else {
            Some(decode_frame(&self.buf))
        };
        self.buf.clear();
        self.overflow = false;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Command, Heartbeat, RobotState};

    fn frames(bytes: &[u8]) -> std::vec::Vec<Result<(Header, Message), FrameError>> {
        let mut d = Deframer::new();
        bytes.iter().filter_map(|&b| d.push(b)).collect()
    }

    #[test]
    fn frames_round_trip_in_a_stream() {
        let mut wire = std::vec::Vec::new();
        let mut out = [0u8; MAX_FRAME + 1];
        let msgs = [
            Message::State(RobotState::default()),
            Message::Command(Command::default()),
            Message::Heartbeat(Heartbeat {
                mode: 2,
                ack_seq: 0,
            }),
        ];
        for (k, m) in msgs.iter().enumerate() {
            let n = encode_frame(m, k as u32, 1000 * k as u64, k == 0, &mut out);
            assert!(out[..n - 1]
                .iter()
                .skip(usize::from(k == 0))
                .all(|&b| b != 0));
            wire.extend_from_slice(&out[..n]);
        }
        let got = frames(&wire);
        assert_eq!(got.len(), 3);
        for (k, g) in got.iter().enumerate() {
            let (h, m) = g.as_ref().unwrap();
            assert_eq!(h.seq, k as u32);
            assert_eq!(m, &msgs[k]);
        }
    }

    #[test]
    fn corruption_is_a_crc_error_and_the_next_frame_decodes() {
        let m = Message::Command(Command {
            velocity: [0.3, 0.3, 0.3],
            ..Default::default()
        });
        let mut out = [0u8; MAX_FRAME + 1];
        let n = encode_frame(&m, 5, 9, false, &mut out);
        // A flipped bit in the payload, stuffed again with the old CRC.
        let mut raw = [0u8; MAX_RAW];
        let k = cobs::decode(&out[..n - 1], &mut raw).unwrap();
        raw[crate::msg::HEADER_LEN + 1] ^= 0x04;
        let mut wire = std::vec![0u8; MAX_FRAME];
        let s = cobs::encode(&raw[..k], &mut wire).unwrap();
        wire.truncate(s);
        wire.push(0);
        wire.extend_from_slice(&out[..n]);
        let got = frames(&wire);
        assert_eq!(got.len(), 2);
        assert!(
            matches!(got[0], Err(FrameError::Crc { .. })),
            "{:?}",
            got[0]
        );
        assert_eq!(got[1].unwrap().1, m);
    }

    #[test]
    fn oversized_and_garbage_frames_are_rejected() {
        let mut wire = std::vec![0x55u8; 3 * MAX_FRAME];
        wire.push(0);
        wire.extend_from_slice(&[0x02, 0x01, 0x00]); // decodes to 1 byte: short
        wire.extend_from_slice(&[0x09, 0x01, 0x00]); // code past the end
        let got = frames(&wire);
        assert_eq!(got[0], Err(FrameError::Oversized));
        assert_eq!(got[1], Err(FrameError::Short));
        assert_eq!(got[2], Err(FrameError::Cobs(cobs::CobsError::Overrun)));
    }
}
