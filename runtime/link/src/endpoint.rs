//! One side of the link, transport aside: numbers outgoing packets per
//! type, and judges incoming ones per type ([`crate::seq::Stream`]), keeping the
//! [`Counters`]. The serial and CAN links, and the robot stub, are this
//! plus a byte or frame transport.

use crate::can::{self, CanFrame, Direction, Reassembler};
use crate::msg::{Header, Message, MsgType};
use crate::seq::{Counters, Stream, Verdict};
use crate::serial::{self, Deframer, FrameError, MAX_FRAME};
use heapless::Vec;

/// Link state of one side.
pub struct Endpoint {
    deframer: Deframer,
    reassembler: Reassembler,
    streams: [Stream; 4],
    tx_seq: [u32; 4],
    /// Sequence number of the last packet accepted from the peer.
    pub last_rx_seq: u32,
    /// What arrived.
    pub counters: Counters,
    /// Direction this side sends in.
    pub sends: Direction,
}

impl Endpoint {
    /// A fresh side sending in `sends`, with the lateness bound `late_us`
    /// (0: none).
    pub fn new(sends: Direction, late_us: u64) -> Self {
        let receives = match sends {
            Direction::ToRobot => Direction::ToRuntime,
            Direction::ToRuntime => Direction::ToRobot,
        };
        Self {
            deframer: Deframer::new(),
            reassembler: Reassembler::new(receives),
            streams: [Stream::new(late_us); 4],
            tx_seq: [0; 4],
            last_rx_seq: 0,
            counters: Counters::default(),
            sends,
        }
    }

    /// Forgets the receive history (after a reopen).
    pub fn reset_rx(&mut self) {
        self.deframer = Deframer::new();
        self.streams.iter_mut().for_each(Stream::reset);
    }

    /// The sequence number the next packet of type `ty` will carry.
    pub fn tx_seq(&self, ty: MsgType) -> u32 {
        self.tx_seq[ty.index()]
    }

    /// Sets the sequence number the next packet of type `ty` carries (a
    /// link whose packets of that type were also sent by another writer,
    /// e.g. the panic hook's last-resort zero command, skips theirs).
    pub fn set_tx_seq(&mut self, ty: MsgType, seq: u32) {
        self.tx_seq[ty.index()] = seq;
    }

    fn next_seq(&mut self, ty: MsgType) -> u32 {
        let s = self.tx_seq[ty.index()];
        self.tx_seq[ty.index()] = s.wrapping_add(1);
        s
    }

    /// The serial frame of `m` (next sequence number of its type), with a
    /// leading flush zero.
    pub fn frame(&mut self, m: &Message, stamp_us: u64, out: &mut [u8; MAX_FRAME + 1]) -> usize {
        let seq = self.next_seq(m.ty());
        serial::encode_frame(m, seq, stamp_us, true, out)
    }

    /// The CAN frames of `m` (`None`: the type is not sent this way).
    pub fn can_frames(
        &mut self,
        m: &Message,
        stamp_us: u64,
    ) -> Option<Vec<CanFrame, { can::MAX_SEGMENTS }>> {
        can::can_id(m.ty(), self.sends)?;
        let seq = self.next_seq(m.ty());
        can::segment(m, seq, stamp_us, self.sends)
    }

    fn outcome(
        &mut self,
        r: Result<(Header, Message), FrameError>,
        rx_us: u64,
    ) -> Option<(Header, Message)> {
        let c = &mut self.counters;
        match r {
            Err(FrameError::Crc { .. }) => c.crc_errors += 1,
            Err(FrameError::Packet(_)) => c.decode_errors += 1,
            Err(_) => c.framing_errors += 1,
            Ok((h, m)) => {
                let v = self.streams[h.ty.index()].judge(h.seq, h.stamp_us, rx_us, c);
                if v == Verdict::Accept {
                    self.last_rx_seq = h.seq;
                    return Some((h, m));
                }
            }
        }
        None
    }

    /// Feeds received serial bytes at `rx_us`; `f` gets every accepted
    /// message.
    pub fn on_bytes(&mut self, bytes: &[u8], rx_us: u64, mut f: impl FnMut(Header, Message)) {
        self.counters.bytes += bytes.len() as u64;
        for &b in bytes {
            if let Some(r) = self.deframer.push(b) {
                if let Some((h, m)) = self.outcome(r, rx_us) {
                    f(h, m);
                }
            }
        }
    }

    /// Feeds one received CAN frame at `rx_us`; returns the message it
    /// completed, if accepted.
    pub fn on_can(&mut self, frame: &CanFrame, rx_us: u64) -> Option<(Header, Message)> {
        self.counters.bytes += frame.len as u64;
        let r = self.reassembler.push(frame)?;
        self.outcome(r, rx_us)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Command, RobotState};

    #[test]
    fn duplicates_reorders_and_corruption_are_counted() {
        let mut robot = Endpoint::new(Direction::ToRuntime, 0);
        let mut rt = Endpoint::new(Direction::ToRobot, 0);
        let mut frames = std::vec::Vec::new();
        let mut out = [0u8; MAX_FRAME + 1];
        for k in 0..5 {
            let n = robot.frame(&Message::State(RobotState::default()), k * 20_000, &mut out);
            frames.push(out[..n].to_vec());
        }
        let mut wire = std::vec::Vec::new();
        wire.extend_from_slice(&frames[0]);
        wire.extend_from_slice(&frames[0]); // duplicate
        wire.extend_from_slice(&frames[2]); // gap of one
        wire.extend_from_slice(&frames[1]); // reordered
        let mut bad = frames[3].clone();
        bad[20] = bad[20].wrapping_add(1).max(1); // corrupted
        wire.extend_from_slice(&bad);
        wire.extend_from_slice(&frames[4]);
        let mut got = std::vec::Vec::new();
        rt.on_bytes(&wire, 0, |h, _| got.push(h.seq));
        assert_eq!(got, [0, 2, 4]);
        let c = rt.counters;
        assert_eq!((c.ok, c.duplicates, c.reordered), (3, 1, 1));
        assert_eq!(c.crc_errors + c.framing_errors, 1);
        assert_eq!(c.gaps, 2);
        // The same over CAN.
        let mut rt = Endpoint::new(Direction::ToRobot, 0);
        let mut robot = Endpoint::new(Direction::ToRuntime, 0);
        let a = robot
            .can_frames(&Message::State(RobotState::default()), 0)
            .unwrap();
        let mut n = 0;
        for f in a.iter().chain(a.iter()) {
            n += rt.on_can(f, 0).is_some() as usize;
        }
        assert_eq!((n, rt.counters.duplicates), (1, 1));
        assert!(robot
            .can_frames(&Message::Command(Command::default()), 0)
            .is_none());
    }
}
