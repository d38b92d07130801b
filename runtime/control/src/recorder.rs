//! The flight recorder: every step's inputs, outputs, timings and mode as a
//! fixed-size binary record, pushed by the loop into a preallocated
//! single-producer single-consumer ring and written to disk by a thread
//! outside the tick. Pushing never allocates, locks, blocks or makes a
//! system call; when the ring is full the record is dropped and counted
//! (never silently). The log format is in `docs/control-loop.md`.

use crate::controller::StepOutput;
use crate::messages::{Goal, HeightMap, Operator, RobotState, StepInputs};
use crate::safety::Mode;
use dreamflow_core::capacity::MAX_MAP_CELLS;
use dreamflow_core::weight_file::crc32::crc32;
use dreamflow_core::TickStatus;
use std::cell::UnsafeCell;
use std::io::{self, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// Log file magic.
pub const LOG_MAGIC: [u8; 8] = *b"DFRLOG01";
/// Log format version.
pub const LOG_VERSION: u16 = 1;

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
/// `buf`, left as they are): what [`Recorder::push`] does on the step.
fn encode_body(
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
    let len = record_len(cells);
    if b.len() < len || cells > MAX_MAP_CELLS {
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

/// What the log header holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LogHeader {
    /// Cells per map.
    pub map_cells: u32,
    /// Bytes per record.
    pub record_len: u32,
    /// CRC-32 of the weight file that ran.
    pub weights_crc32: u32,
    /// Kernel path name.
    pub kernels: String,
    /// The loop configuration (TOML) that ran.
    pub config_toml: String,
}

impl LogHeader {
    /// Serializes the header.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(&LOG_MAGIC);
        b.extend_from_slice(&LOG_VERSION.to_le_bytes());
        b.extend_from_slice(&self.map_cells.to_le_bytes());
        b.extend_from_slice(&self.record_len.to_le_bytes());
        b.extend_from_slice(&self.weights_crc32.to_le_bytes());
        for s in [&self.kernels, &self.config_toml] {
            b.extend_from_slice(&(s.len() as u32).to_le_bytes());
            b.extend_from_slice(s.as_bytes());
        }
        b
    }

    /// Parses a header; returns it and its length.
    pub fn parse(b: &[u8]) -> Result<(Self, usize), DecodeError> {
        if b.len() < 22 || b[..8] != LOG_MAGIC {
            return Err(DecodeError::Field("log magic"));
        }
        if u16::from_le_bytes([b[8], b[9]]) != LOG_VERSION {
            return Err(DecodeError::Field("log version"));
        }
        let u32_at = |at: usize| -> Result<u32, DecodeError> {
            b.get(at..at + 4)
                .map(|s| u32::from_le_bytes(s.try_into().expect("4 bytes")))
                .ok_or(DecodeError::Truncated)
        };
        let map_cells = u32_at(10)?;
        let record_len = u32_at(14)?;
        let weights_crc32 = u32_at(18)?;
        let mut at = 22;
        let mut strings = Vec::new();
        for _ in 0..2 {
            let n = u32_at(at)? as usize;
            let s = b.get(at + 4..at + 4 + n).ok_or(DecodeError::Truncated)?;
            strings.push(
                String::from_utf8(s.to_vec()).map_err(|_| DecodeError::Field("header string"))?,
            );
            at += 4 + n;
        }
        let config_toml = strings.pop().expect("two strings");
        let kernels = strings.pop().expect("two strings");
        Ok((
            Self {
                map_cells,
                record_len,
                weights_crc32,
                kernels,
                config_toml,
            },
            at,
        ))
    }
}

/// The preallocated SPSC ring of fixed-size records.
struct Ring {
    slots: Box<[UnsafeCell<u8>]>,
    slot_len: usize,
    capacity: usize,
    head: AtomicUsize, // next slot the producer writes (monotonic)
    tail: AtomicUsize, // next slot the consumer reads (monotonic)
}

// SAFETY: one producer writes only slots in [tail + n_filled, ...) that the
// consumer does not read until `head` is published with Release; the
// consumer reads only slots in [tail, head) and releases them by advancing
// `tail`. The two never touch the same slot at once.
unsafe impl Sync for Ring {}

impl Ring {
    fn slot(&self, i: usize) -> *mut u8 {
        let at = (i % self.capacity) * self.slot_len;
        // SAFETY: `at + slot_len <= slots.len()`; the pointer is derived
        // from the whole slice, so it may cover the whole slot.
        unsafe { UnsafeCell::raw_get(self.slots.as_ptr().add(at)) }
    }
}

/// The producer side, held by the loop.
pub struct Recorder {
    ring: Arc<Ring>,
    cells: usize,
    dropped: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    writer: Option<JoinHandle<io::Result<u64>>>,
}

impl Recorder {
    /// Starts a recorder: writes `header` to `sink` at once, then records
    /// from a ring of `capacity` slots on a writer thread that polls every
    /// `poll` and writes what it finds.
    pub fn start<S: Write + Send + 'static>(
        mut sink: S,
        header: &LogHeader,
        capacity: usize,
        poll: Duration,
    ) -> io::Result<Self> {
        sink.write_all(&header.to_bytes())?;
        let cells = header.map_cells as usize;
        let slot_len = record_len(cells);
        let ring = Arc::new(Ring {
            slots: (0..slot_len * capacity)
                .map(|_| UnsafeCell::new(0))
                .collect(),
            slot_len,
            capacity,
            head: AtomicUsize::new(0),
            tail: AtomicUsize::new(0),
        });
        let stop = Arc::new(AtomicBool::new(false));
        let (r, s) = (ring.clone(), stop.clone());
        let writer = std::thread::Builder::new()
            .name("dreamflow-recorder".into())
            .spawn(move || -> io::Result<u64> {
                let mut written = 0u64;
                let mut buf = vec![0u8; slot_len];
                loop {
                    let done = s.load(Ordering::Acquire);
                    let head = r.head.load(Ordering::Acquire);
                    let mut tail = r.tail.load(Ordering::Relaxed);
                    while tail != head {
                        // SAFETY: slot `tail` was published by the producer
                        // (head > tail) and is not reused until we advance
                        // `tail` below.
                        unsafe {
                            std::ptr::copy_nonoverlapping(r.slot(tail), buf.as_mut_ptr(), slot_len)
                        };
                        tail += 1;
                        r.tail.store(tail, Ordering::Release);
                        seal(&mut buf);
                        sink.write_all(&buf)?;
                        written += 1;
                    }
                    if done {
                        sink.flush()?;
                        return Ok(written);
                    }
                    std::thread::sleep(poll);
                }
            })?;
        Ok(Self {
            ring,
            cells,
            dropped: Arc::new(AtomicU64::new(0)),
            stop,
            writer: Some(writer),
        })
    }

    /// Records one step. Never blocks or allocates: a full ring drops the
    /// record and counts it. Returns false when dropped.
    pub fn push(&self, now_ns: u64, inputs: &StepInputs, out: &StepOutput, timing: Timing) -> bool {
        let r = &self.ring;
        let head = r.head.load(Ordering::Relaxed);
        let tail = r.tail.load(Ordering::Acquire);
        if head - tail >= r.capacity {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        // SAFETY: slot `head` is free (head - tail < capacity) and only this
        // producer writes it until `head` is published.
        let slot = unsafe { std::slice::from_raw_parts_mut(r.slot(head), r.slot_len) };
        // The CRC is left to the writer thread: the step only copies.
        encode_body(slot, self.cells, now_ns, inputs, out, timing);
        r.head.store(head + 1, Ordering::Release);
        true
    }

    /// Records dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Stops the writer after it drained the ring; returns records written.
    pub fn finish(mut self) -> io::Result<u64> {
        self.stop.store(true, Ordering::Release);
        match self.writer.take().expect("writer").join() {
            Ok(r) => r,
            Err(_) => Err(io::Error::other("recorder thread panicked")),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}
