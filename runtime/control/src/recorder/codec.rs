//! The record codec: one control step as a fixed-size little-endian record
//! (`record_len(cells)` bytes, CRC-32 last), its encoder (the body on the
//! step, the CRC on the writer thread) and its decoder. The layout is in
//! `docs/control-loop.md`.

use crate::controller::StepOutput;
use crate::messages::{Goal, HeightMap, Operator, RobotState, StepInputs};
use crate::safety::Mode;
use dreamflow_core::capacity::MAX_MAP_CELLS;
use dreamflow_core::weight_file::crc32::crc32;
use dreamflow_core::TickStatus;
use std::fmt;

/// Timing of one step, recorded beside it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Timing {
    /// Wake-up error: actual wake time minus the deadline (ns).
    pub wake_error_ns: i64,
    /// Time spent in the step (ns).
    pub compute_ns: u32,
}

/// Bytes of one record for a map of `cells` cells.
pub fn record_len(cells: usize) -> usize {
    8 + 8 + 1 + 1 // tick, now, flags, operator
        + 8 + 36 * 4 // state
        + 8 + 8 + 4 // goal
        + 8 + 2 + 4 * cells // map
        + 1 + 1 + 2 + 12 + 12 + 12 // outputs
        + 4 + 8 // timing
        + 4 // crc
}

struct W<'a> {
    b: &'a mut [u8],
    at: usize,
}

impl W<'_> {
    fn put(&mut self, bytes: &[u8]) {
        self.b[self.at..self.at + bytes.len()].copy_from_slice(bytes);
        self.at += bytes.len();
    }
    fn f32s(&mut self, v: &[f32]) {
        for x in v {
            self.put(&x.to_le_bytes());
        }
    }
}

/// Encodes one step into `buf` (`record_len(cells)` bytes), CRC included.
pub fn encode(
    buf: &mut [u8],
    cells: usize,
    now_ns: u64,
    inputs: &StepInputs,
    out: &StepOutput,
    timing: Timing,
) {
    encode_body(buf, cells, now_ns, inputs, out, timing);
    seal(buf);
}

/// Writes the CRC-32 of a record's body into its last 4 bytes. The
/// recorder's writer thread does this, off the control step.
pub fn seal(buf: &mut [u8]) {
    let end = buf.len() - 4;
    let crc = crc32(&buf[..end]);
    buf[end..].copy_from_slice(&crc.to_le_bytes());
}

/// Encodes everything of one step but the CRC (the last 4 bytes of
/// `buf`, left as they are): what `Recorder::push` does on the step.
pub(crate) fn encode_body(
    buf: &mut [u8],
    cells: usize,
    now_ns: u64,
    inputs: &StepInputs,
    out: &StepOutput,
    timing: Timing,
) {
    let mut w = W { b: buf, at: 0 };
    w.put(&out.tick.to_le_bytes());
    w.put(&now_ns.to_le_bytes());
    let flags = inputs.state.is_some() as u8
        | (inputs.goal.is_some() as u8) << 1
        | (inputs.map.is_some() as u8) << 2;
    w.put(&[flags]);
    let op = inputs.operator;
    w.put(&[op.enable as u8 | (op.estop as u8) << 1 | (op.reset as u8) << 2]);
    let s = inputs.state.unwrap_or_default();
    w.put(&s.stamp_ns.to_le_bytes());
    w.f32s(&s.base_lin_vel);
    w.f32s(&s.base_ang_vel);
    w.f32s(&s.projected_gravity);
    w.f32s(&s.joint_pos);
    w.f32s(&s.joint_vel);
    w.f32s(&s.position);
    w.f32s(&[s.yaw]);
    let g = inputs.goal.unwrap_or_default();
    w.put(&g.stamp_ns.to_le_bytes());
    w.f32s(&g.position);
    w.put(&g.id.to_le_bytes());
    match &inputs.map {
        Some(m) => {
            w.put(&m.stamp_ns.to_le_bytes());
            w.put(&m.len.to_le_bytes());
            w.f32s(&m.cells[..cells]);
        }
        None => {
            w.put(&0u64.to_le_bytes());
            w.put(&0u16.to_le_bytes());
            w.b[w.at..w.at + 4 * cells].fill(0);
            w.at += 4 * cells;
        }
    }
    w.put(&[out.mode as u8, out.ran_policy as u8]);
    w.put(&out.reasons.to_le_bytes());
    w.f32s(&out.command);
    w.f32s(&out.policy_action);
    for v in [
        out.status.unknown_cells,
        out.status.invalid_obs,
        out.status.nonfinite_outputs,
    ] {
        w.put(&v.to_le_bytes());
    }
    w.put(&timing.compute_ns.to_le_bytes());
    w.put(&timing.wake_error_ns.to_le_bytes());
    debug_assert_eq!(w.at + 4, w.b.len(), "the body fills all but the CRC");
}

/// A decoded record.
#[derive(Clone, Debug)]
pub struct Record {
    /// Step time (ns).
    pub now_ns: u64,
    /// Inputs of the step.
    pub inputs: Box<StepInputs>,
    /// Recorded outputs.
    pub out: StepOutput,
    /// Recorded timing.
    pub timing: Timing,
}

/// Why a record could not be decoded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// Fewer bytes than a record.
    Truncated,
    /// CRC-32 mismatch.
    Checksum,
    /// A field holds an impossible value.
    Field(&'static str),
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Truncated => write!(f, "truncated (fewer bytes than its length)"),
            Self::Checksum => write!(f, "CRC-32 mismatch"),
            Self::Field(what) => write!(f, "impossible value in {what}"),
        }
    }
}

impl std::error::Error for DecodeError {}

struct R<'a> {
    b: &'a [u8],
    at: usize,
}

impl R<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.b[self.at..self.at + N]);
        self.at += N;
        a
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn f32s<const N: usize>(&mut self) -> [f32; N] {
        core::array::from_fn(|_| self.f32())
    }
}

/// Decodes one record of a map of `cells` cells.
pub fn decode(b: &[u8], cells: usize) -> Result<Record, DecodeError> {
    if cells > MAX_MAP_CELLS {
        return Err(DecodeError::Field("map cells"));
    }
    let len = record_len(cells);
    if b.len() < len {
        return Err(DecodeError::Truncated);
    }
    let stored = u32::from_le_bytes(b[len - 4..len].try_into().expect("4 bytes"));
    if crc32(&b[..len - 4]) != stored {
        return Err(DecodeError::Checksum);
    }
    let mut r = R { b, at: 0 };
    let tick = r.u64();
    let now_ns = r.u64();
    let [flags] = r.take::<1>();
    let [op] = r.take::<1>();
    let state = RobotState {
        stamp_ns: r.u64(),
        base_lin_vel: r.f32s(),
        base_ang_vel: r.f32s(),
        projected_gravity: r.f32s(),
        joint_pos: r.f32s(),
        joint_vel: r.f32s(),
        position: r.f32s(),
        yaw: r.f32(),
    };
    let goal = Goal {
        stamp_ns: r.u64(),
        position: r.f32s(),
        id: u32::from_le_bytes(r.take()),
    };
    let mut map = HeightMap {
        stamp_ns: r.u64(),
        len: u16::from_le_bytes(r.take()),
        ..HeightMap::default()
    };
    for c in map.cells[..cells].iter_mut() {
        *c = r.f32();
    }
    let [mode, ran] = r.take::<2>();
    let reasons = u16::from_le_bytes(r.take());
    let command = r.f32s();
    let policy_action = r.f32s();
    let mut st = [0u32; 3];
    for v in st.iter_mut() {
        *v = u32::from_le_bytes(r.take());
    }
    let timing = Timing {
        compute_ns: u32::from_le_bytes(r.take()),
        wake_error_ns: i64::from_le_bytes(r.take()),
    };
    let inputs = Box::new(StepInputs {
        state: (flags & 1 != 0).then_some(state),
        goal: (flags & 2 != 0).then_some(goal),
        map: (flags & 4 != 0).then_some(map),
        operator: Operator {
            enable: op & 1 != 0,
            estop: op & 2 != 0,
            reset: op & 4 != 0,
        },
    });
    Ok(Record {
        now_ns,
        inputs,
        out: StepOutput {
            tick,
            mode: Mode::from_u8(mode).ok_or(DecodeError::Field("mode"))?,
            command,
            policy_action,
            ran_policy: ran != 0,
            status: TickStatus {
                unknown_cells: st[0],
                invalid_obs: st[1],
                nonfinite_outputs: st[2],
            },
            reasons,
        },
        timing,
    })
}

/// The tick (sequence number) of an encoded record: its first 8 bytes.
pub fn record_tick(b: &[u8]) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(..8)?.try_into().ok()?))
}
