//! Per-stream accounting of what arrives: each (sender, message type)
//! stream carries a sequence number that grows by one per packet (wrapping)
//! and a sender timestamp.
//!
//! - **Sequence.** With `d = seq - last` (wrapping, as `i32`): `d == 1` in
//!   order; `d > 1` accepted, `d - 1` frames counted as a gap; `d == 0` a
//!   duplicate (rejected); `-REORDER_WINDOW <= d < 0` reordered (older
//!   than one already accepted; rejected); anything further back is a
//!   restarted sender: accepted as a resynchronisation (counted), and the
//!   lateness baseline restarts.
//! - **Lateness.** The receiver keeps the smallest `receive time - sender
//!   stamp` seen since the last resynchronisation (the transport delay
//!   with no queueing, plus the unknown clock offset). A frame whose own
//!   difference exceeds that minimum by more than `late_us` sat in a queue
//!   too long: it is counted late and rejected. A stream delayed by a
//!   constant amount from its first frame is not detectable this way (the
//!   watchdogs of the consumer still age it by its receive time).

/// Reordering window: a sequence number up to this far behind the last
/// accepted one is a reordered frame; further behind, a restarted sender.
pub const REORDER_WINDOW: i32 = 1024;

/// What the counters saw since start (all links share this shape).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    /// Frames accepted.
    pub ok: u64,
    /// Frames whose CRC did not match.
    pub crc_errors: u64,
    /// Frames with broken stuffing, oversized, or (CAN) broken segment
    /// trains.
    pub framing_errors: u64,
    /// Frames whose CRC matched but whose packet did not decode.
    pub decode_errors: u64,
    /// Frames missing in sequence gaps.
    pub gaps: u64,
    /// Duplicates rejected.
    pub duplicates: u64,
    /// Reordered (older) frames rejected.
    pub reordered: u64,
    /// Late frames rejected.
    pub late: u64,
    /// Sender restarts seen (sequence jumped far back).
    pub resyncs: u64,
    /// Bytes received.
    pub bytes: u64,
}

/// The counters as the status lines print them: `ok N crc N framing N
/// decode N gaps N dup N reordered N late N resync N`.
impl core::fmt::Display for Counters {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "ok {} crc {} framing {} decode {} gaps {} dup {} reordered {} late {} resync {}",
            self.ok,
            self.crc_errors,
            self.framing_errors,
            self.decode_errors,
            self.gaps,
            self.duplicates,
            self.reordered,
            self.late,
            self.resyncs
        )
    }
}

impl Counters {
    /// Frames rejected for any reason.
    pub fn rejected(&self) -> u64 {
        self.crc_errors
            + self.framing_errors
            + self.decode_errors
            + self.duplicates
            + self.reordered
            + self.late
    }
}

/// The verdict on one frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Accept (in order, after a gap, or after a resynchronisation).
    Accept,
    /// Same sequence number as the last accepted.
    Duplicate,
    /// Older than the last accepted.
    Reordered,
    /// Sat in a queue longer than the lateness bound.
    Late,
}

/// The sequence and lateness state of one stream.
#[derive(Clone, Copy, Debug)]
pub struct Stream {
    last: Option<u32>,
    min_delta: i64,
    late_us: u64,
}

impl Stream {
    /// A stream with the lateness bound `late_us` (0: no lateness check).
    pub const fn new(late_us: u64) -> Self {
        Self {
            last: None,
            min_delta: i64::MAX,
            late_us,
        }
    }

    /// Forgets the history (e.g. the link reopened).
    pub fn reset(&mut self) {
        self.last = None;
        self.min_delta = i64::MAX;
    }

    /// Judges the frame `(seq, stamp_us)` received at `rx_us` (the
    /// receiver's clock), updating `c`.
    pub fn judge(&mut self, seq: u32, stamp_us: u64, rx_us: u64, c: &mut Counters) -> Verdict {
        let delta = (rx_us as i64).wrapping_sub(stamp_us as i64);
        if let Some(last) = self.last {
            let d = seq.wrapping_sub(last) as i32;
            if d == 0 {
                c.duplicates += 1;
                return Verdict::Duplicate;
            }
            if (-REORDER_WINDOW..0).contains(&d) {
                c.reordered += 1;
                return Verdict::Reordered;
            }
            if d < 0 {
                c.resyncs += 1;
                self.min_delta = i64::MAX;
            } else if self.late_us > 0
                && self.min_delta != i64::MAX
                && delta.saturating_sub(self.min_delta) > self.late_us as i64
            {
                // Late frames do not advance the sequence: a fresher one
                // with a higher number is still accepted.
                c.late += 1;
                return Verdict::Late;
            } else if d > 1 {
                c.gaps += (d - 1) as u64;
            }
        }
        self.min_delta = self.min_delta.min(delta);
        self.last = Some(seq);
        c.ok += 1;
        Verdict::Accept
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_faults_are_classified() {
        let mut s = Stream::new(0);
        let mut c = Counters::default();
        let mut j = |seq| s.judge(seq, 0, 0, &mut c);
        assert_eq!(j(10), Verdict::Accept);
        assert_eq!(j(11), Verdict::Accept);
        assert_eq!(j(11), Verdict::Duplicate);
        assert_eq!(j(14), Verdict::Accept); // gap of 2
        assert_eq!(j(13), Verdict::Reordered);
        assert_eq!(j(15), Verdict::Accept);
        assert_eq!(j(0), Verdict::Reordered); // 15 back: inside the window
        assert_eq!(c.duplicates, 1);
        assert_eq!(c.gaps, 2);
        assert_eq!(c.reordered, 2);
        assert_eq!(c.ok, 4);
    }

    #[test]
    fn wrap_and_restart() {
        let mut s = Stream::new(0);
        let mut c = Counters::default();
        assert_eq!(s.judge(u32::MAX, 0, 0, &mut c), Verdict::Accept);
        assert_eq!(s.judge(0, 0, 0, &mut c), Verdict::Accept);
        assert_eq!(c.gaps, 0);
        assert_eq!(s.judge(100_000, 0, 0, &mut c), Verdict::Accept);
        assert_eq!(c.gaps, 99_999);
        assert_eq!(s.judge(3, 0, 0, &mut c), Verdict::Accept);
        assert_eq!(c.resyncs, 1);
        assert_eq!(s.judge(4, 0, 0, &mut c), Verdict::Accept);
    }

    #[test]
    fn late_frames_are_rejected() {
        let mut s = Stream::new(50_000);
        let mut c = Counters::default();
        // Sender clock 1 s ahead of the receiver's; transport 1 ms.
        let tx = |k: u64| 1_000_000 + k * 20_000;
        assert_eq!(s.judge(0, tx(0), 1_000, &mut c), Verdict::Accept);
        assert_eq!(s.judge(1, tx(1), 21_000, &mut c), Verdict::Accept);
        // Frame 2 sat 80 ms in a queue.
        assert_eq!(s.judge(2, tx(2), 121_000, &mut c), Verdict::Late);
        assert_eq!(s.judge(3, tx(3), 61_000 + 10_000, &mut c), Verdict::Accept);
        assert_eq!(c.late, 1);
        assert_eq!(c.ok, 3);
        assert_eq!(c.gaps, 1, "the late frame is a gap of the accepted stream");
    }
}
