//! The link over classic CAN (11-bit identifiers, 8 data bytes, 1 Mbit/s):
//! the serial frame's unstuffed bytes, `packet ++ CRC-32 (u32 LE)`, cut
//! into segments of 7 bytes. Each CAN frame's first data byte is the
//! segment header:
//!
//! | bits | field |
//! |---|---|
//! | 0-4 | segment index (0..=31) |
//! | 5 | last segment of the packet |
//! | 6-7 | the packet's sequence number mod 4 (tells trains apart) |
//!
//! and bytes 1..8 carry up to 7 packet bytes (the last frame may be
//! shorter). The identifier says the message type and the direction; lower
//! identifiers win the bus arbitration, so the e-stop outranks everything:
//!
//! | ID | direction | message |
//! |---|---|---|
//! | 0x101 | runtime -> robot | Mode (mode request, e-stop) |
//! | 0x102 | runtime -> robot | Command |
//! | 0x103 | runtime -> robot | Heartbeat |
//! | 0x183 | robot -> runtime | Heartbeat |
//! | 0x190 | robot -> runtime | State (27 segments) |
//!
//! A receiver reassembles per identifier; a segment out of order, from
//! another train, or a train cut short is a framing error, and the CRC-32
//! of the reassembled bytes guards against anything else.

use crate::msg::{self, Header, Message, MsgType};
use crate::serial::{FrameError, MAX_RAW};
use byteorder::{ByteOrder, LittleEndian as LE};
use dreamflow_core::weight_file::crc32::crc32;
use heapless::Vec;

/// Who sends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// The runtime sends to the robot.
    ToRobot,
    /// The robot sends to the runtime.
    ToRuntime,
}

/// A classic CAN frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CanFrame {
    /// 11-bit identifier.
    pub id: u16,
    /// Data length (0..=8).
    pub len: u8,
    /// Data.
    pub data: [u8; 8],
}

impl CanFrame {
    /// The data bytes in use.
    pub fn bytes(&self) -> &[u8] {
        &self.data[..(self.len as usize).min(8)]
    }
}

/// Segments per packet at most.
pub const MAX_SEGMENTS: usize = MAX_RAW.div_ceil(7);

/// The identifier of a type in a direction (`None`: not sent that way).
pub const fn can_id(ty: MsgType, dir: Direction) -> Option<u16> {
    match (ty, dir) {
        (MsgType::Mode, Direction::ToRobot) => Some(0x101),
        (MsgType::Command, Direction::ToRobot) => Some(0x102),
        (MsgType::Heartbeat, Direction::ToRobot) => Some(0x103),
        (MsgType::Heartbeat, Direction::ToRuntime) => Some(0x183),
        (MsgType::State, Direction::ToRuntime) => Some(0x190),
        _ => None,
    }
}

/// The identifiers of the frames travelling in `dir` (0xFFFF: none).
pub const fn ids_of(dir: Direction) -> [u16; 3] {
    match dir {
        Direction::ToRuntime => [0x183, 0x190, 0xFFFF],
        Direction::ToRobot => [0x101, 0x102, 0x103],
    }
}

/// Cuts a message into CAN frames (`None`: the type is not sent in
/// `dir`).
pub fn segment(
    m: &Message,
    seq: u32,
    stamp_us: u64,
    dir: Direction,
) -> Option<Vec<CanFrame, MAX_SEGMENTS>> {
    let id = can_id(m.ty(), dir)?;
    let mut raw = [0u8; MAX_RAW];
    let n = msg::encode(m, seq, stamp_us, &mut raw).expect("MAX_RAW holds every packet");
    let c = crc32(&raw[..n]);
    LE::write_u32(&mut raw[n..], c);
    let total = n + 4;
    let mut out = Vec::new();
    for (k, chunk) in raw[..total].chunks(7).enumerate() {
        let last = (k + 1) * 7 >= total;
        let mut f = CanFrame {
            id,
            len: chunk.len() as u8 + 1,
            data: [0; 8],
        };
        f.data[0] = k as u8 | (u8::from(last) << 5) | (((seq & 3) as u8) << 6);
        f.data[1..1 + chunk.len()].copy_from_slice(chunk);
        out.push(f).expect("MAX_SEGMENTS");
    }
    Some(out)
}

#[derive(Default)]
struct Train {
    id: u16,
    buf: Vec<u8, MAX_RAW>,
    next: u8,
    tag: u8,
    open: bool,
}

/// Reassembles packets from CAN frames, one train per identifier.
pub struct Reassembler {
    trains: [Train; 3],
}

impl Reassembler {
    /// A reassembler for the frames travelling in `dir`.
    pub fn new(dir: Direction) -> Self {
        let ids = ids_of(dir);
        Self {
            trains: ids.map(|id| Train {
                id,
                ..Default::default()
            }),
        }
    }

    /// Feeds one frame: `None` while a train is incomplete or for frames
    /// of other identifiers; the outcome when a train ends or breaks.
    pub fn push(&mut self, f: &CanFrame) -> Option<Result<(Header, Message), FrameError>> {
        let t = self.trains.iter_mut().find(|t| t.id == f.id)?;
        let d = f.bytes();
        if d.is_empty() {
            t.open = false;
            return Some(Err(FrameError::Short));
        }
        let (index, last, tag) = (d[0] & 0x1F, d[0] & 0x20 != 0, d[0] >> 6);
        let mut broken = false;
        if index == 0 {
            broken = t.open; // the previous train was cut short
            t.buf.clear();
            t.open = true;
            t.tag = tag;
            t.next = 0;
        } else if !t.open || index != t.next || tag != t.tag {
            t.open = false;
            return Some(Err(FrameError::Segment));
        }
        if t.buf.extend_from_slice(&d[1..]).is_err() {
            t.open = false;
            return Some(Err(FrameError::Oversized));
        }
        t.next = index + 1;
        if broken {
            // Report the broken train now; the new one goes on.
            return Some(Err(FrameError::Segment));
        }
        if !last {
            return None;
        }
        t.open = false;
        let n = t.buf.len();
        if n < 4 {
            return Some(Err(FrameError::Short));
        }
        let stored = LE::read_u32(&t.buf[n - 4..]);
        let computed = crc32(&t.buf[..n - 4]);
        if stored != computed {
            return Some(Err(FrameError::Crc { stored, computed }));
        }
        Some(msg::decode(&t.buf[..n - 4]).map_err(FrameError::Packet))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Command, Heartbeat, ModeRequest, RobotMode, RobotState};

    #[test]
    fn every_message_goes_through_segmentation() {
        let to_robot = [
            Message::Mode(ModeRequest {
                mode: RobotMode::Walk,
                estop: false,
            }),
            Message::Command(Command {
                velocity: [0.1, 0.2, 0.3],
                runtime_mode: 2,
                flags: 0,
            }),
            Message::Heartbeat(Heartbeat {
                mode: 2,
                ack_seq: 9,
            }),
        ];
        let mut r = Reassembler::new(Direction::ToRobot);
        for (k, m) in to_robot.iter().enumerate() {
            let frames = segment(m, k as u32, 5, Direction::ToRobot).unwrap();
            let mut got = None;
            for f in &frames {
                assert!(f.len <= 8 && f.id < 0x800);
                got = r.push(f);
            }
            assert_eq!(got.unwrap().unwrap().1, *m);
        }
        let s = Message::State(RobotState::default());
        assert!(segment(&s, 0, 0, Direction::ToRobot).is_none());
        let frames = segment(&s, 7, 0, Direction::ToRuntime).unwrap();
        assert_eq!(frames.len(), 27);
        let mut r = Reassembler::new(Direction::ToRuntime);
        let outs: std::vec::Vec<_> = frames.iter().filter_map(|f| r.push(f)).collect();
        assert_eq!(outs.len(), 1);
        assert_eq!(outs[0].unwrap().1, s);
    }

    #[test]
    fn broken_trains_are_framing_errors() {
        let s = Message::State(RobotState::default());
        let a = segment(&s, 1, 0, Direction::ToRuntime).unwrap();
        let b = segment(&s, 2, 0, Direction::ToRuntime).unwrap();
        let mut r = Reassembler::new(Direction::ToRuntime);
        // A dropped segment.
        let mut outs = std::vec::Vec::new();
        for (k, f) in a.iter().enumerate() {
            if k != 5 {
                outs.extend(r.push(f));
            }
        }
        assert!(outs.iter().all(|o| o.is_err()) && !outs.is_empty());
        // Interleaved trains: b starts while a runs.
        let mut outs = std::vec::Vec::new();
        outs.extend(r.push(&a[0]));
        for f in &b {
            outs.extend(r.push(f));
        }
        assert!(outs[0].is_err());
        assert_eq!(outs.last().unwrap().unwrap().0.seq, 2);
        // A flipped bit in one segment: the CRC catches it.
        let mut c = a.clone();
        c[10].data[3] ^= 1;
        let outs: std::vec::Vec<_> = c.iter().filter_map(|f| r.push(f)).collect();
        assert!(matches!(outs[0], Err(FrameError::Crc { .. })));
    }
}
