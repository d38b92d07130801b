//! The Go2 link protocol, version 1 (`docs/robot-link.md` has the byte
//! tables). A packet is a 16-byte header and a fixed-size payload, all
//! little-endian:
//!
//! | offset | type | field |
//! |---:|---|---|
//! | 0 | `u8` | protocol version ([`VERSION`]) |
//! | 1 | `u8` | message type ([`MsgType`]) |
//! | 2 | `u16` | payload length (fixed per type) |
//! | 4 | `u32` | sequence number (per sender and type, +1 per packet, wraps) |
//! | 8 | `u64` | timestamp (µs, the sender's monotonic clock) |
//! | 16 | .. | payload |
//!
//! Frames: body frame x forward, y left, z up; the odometry frame is the
//! robot's fixed world frame (z up). Units SI (m, s, rad).

use byteorder::{ByteOrder, LittleEndian as LE};
use core::fmt;

/// Protocol version carried in every packet.
pub const VERSION: u8 = 1;
/// Header length (bytes).
pub const HEADER_LEN: usize = 16;
/// Largest packet (header plus the robot state).
pub const MAX_PACKET: usize = HEADER_LEN + RobotState::LEN;

/// Message types.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MsgType {
    /// Runtime -> robot: body-velocity command.
    Command = 0x01,
    /// Either direction: liveness.
    Heartbeat = 0x02,
    /// Runtime -> robot: requested locomotion mode and the e-stop.
    Mode = 0x03,
    /// Robot -> runtime: the robot state.
    State = 0x10,
}

impl MsgType {
    /// Every type.
    pub const ALL: [MsgType; 4] = [Self::Command, Self::Heartbeat, Self::Mode, Self::State];

    /// Decodes a type byte.
    pub fn from_u8(v: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|t| *t as u8 == v)
    }

    /// The payload length of this type.
    pub const fn payload_len(self) -> usize {
        match self {
            Self::Command => Command::LEN,
            Self::Heartbeat => Heartbeat::LEN,
            Self::Mode => ModeRequest::LEN,
            Self::State => RobotState::LEN,
        }
    }

    /// Index 0..4 (for per-type tables).
    pub const fn index(self) -> usize {
        match self {
            Self::Command => 0,
            Self::Heartbeat => 1,
            Self::Mode => 2,
            Self::State => 3,
        }
    }
}

/// Why a packet does not decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// Fewer bytes than the header, or than the header's payload length.
    Truncated {
        /// Bytes needed.
        need: usize,
        /// Bytes present.
        got: usize,
    },
    /// Another protocol version.
    Version(u8),
    /// An unknown message type.
    UnknownType(u8),
    /// The payload length does not match the type's.
    Length {
        /// The type.
        ty: MsgType,
        /// The length in the header.
        got: u16,
    },
    /// Bytes after the payload.
    Trailing(usize),
    /// A field out of its range (an enum byte with no meaning).
    Field(&'static str),
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Truncated { need, got } => write!(f, "truncated: {got} of {need} bytes"),
            Self::Version(v) => write!(f, "protocol version {v}, expected {VERSION}"),
            Self::UnknownType(t) => write!(f, "unknown message type {t:#04x}"),
            Self::Length { ty, got } => write!(
                f,
                "{ty:?}: payload length {got}, expected {}",
                ty.payload_len()
            ),
            Self::Trailing(n) => write!(f, "{n} bytes after the payload"),
            Self::Field(name) => write!(f, "field `{name}` out of range"),
        }
    }
}

/// The packet header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header {
    /// Message type.
    pub ty: MsgType,
    /// Sequence number.
    pub seq: u32,
    /// Sender timestamp (µs, sender's monotonic clock).
    pub stamp_us: u64,
}

/// Body-velocity command (runtime -> robot), 16 bytes.
///
/// | offset | type | field |
/// |---:|---|---|
/// | 0 | `f32` x 3 | vx (m/s), vy (m/s), wz (rad/s), body frame |
/// | 12 | `u8` | the runtime's mode (0 Idle, 1 Ready, 2 Active, 3 Stopping, 4 Fault) |
/// | 13 | `u8` | flags: bit 0 the command is the safe zero |
/// | 14 | `u16` | reserved, 0 |
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Command {
    /// `(vx, vy, wz)`.
    pub velocity: [f32; 3],
    /// The runtime's mode byte.
    pub runtime_mode: u8,
    /// Flags ([`Command::FLAG_ZERO`]).
    pub flags: u8,
}

impl Command {
    /// Payload length.
    pub const LEN: usize = 16;
    /// Flag: this is the safe zero command.
    pub const FLAG_ZERO: u8 = 1;
}

/// Heartbeat (either direction), 8 bytes.
///
/// | offset | type | field |
/// |---:|---|---|
/// | 0 | `u8` | sender's mode (runtime: its mode; robot: [`RobotMode`]) |
/// | 1 | `u8` | reserved, 0 |
/// | 2 | `u16` | reserved, 0 |
/// | 4 | `u32` | sequence number of the last packet received from the peer (any type) |
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Heartbeat {
    /// Sender's mode byte.
    pub mode: u8,
    /// Last sequence number received from the peer.
    pub ack_seq: u32,
}

impl Heartbeat {
    /// Payload length.
    pub const LEN: usize = 8;
}

/// Locomotion modes of the low-level controller.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[repr(u8)]
pub enum RobotMode {
    /// Motors damped (lying down).
    #[default]
    Damp = 0,
    /// Standing still, ignoring velocity commands.
    Stand = 1,
    /// Walking: tracking velocity commands.
    Walk = 2,
    /// Stopped by itself: heartbeats from the runtime ceased (the robot
    /// holds zero velocity until heartbeats and a Walk request return).
    LinkLost = 3,
    /// E-stop latched.
    EStop = 4,
}

impl RobotMode {
    /// Decodes a mode byte.
    pub fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            0 => Self::Damp,
            1 => Self::Stand,
            2 => Self::Walk,
            3 => Self::LinkLost,
            4 => Self::EStop,
            _ => return None,
        })
    }
}

/// Mode request and e-stop (runtime -> robot), 4 bytes.
///
/// | offset | type | field |
/// |---:|---|---|
/// | 0 | `u8` | requested [`RobotMode`] (0 Damp, 1 Stand, 2 Walk; 3 and 4 are refused) |
/// | 1 | `u8` | e-stop: 0 released, 1 pressed (the robot stops and latches) |
/// | 2 | `u16` | reserved, 0 |
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ModeRequest {
    /// Requested mode (Damp, Stand or Walk).
    pub mode: RobotMode,
    /// E-stop pressed.
    pub estop: bool,
}

impl ModeRequest {
    /// Payload length.
    pub const LEN: usize = 4;
}

/// Robot state (robot -> runtime), 164 bytes.
///
/// | offset | type | field |
/// |---:|---|---|
/// | 0 | `f32` x 4 | orientation quaternion w, x, y, z (body to odometry frame) |
/// | 16 | `f32` x 3 | IMU angular velocity (rad/s, body frame) |
/// | 28 | `f32` x 3 | IMU linear acceleration (m/s², body frame, gravity included) |
/// | 40 | `f32` x 12 | joint positions (rad; FR, FL, RR, RL x hip, thigh, calf) |
/// | 88 | `f32` x 12 | joint velocities (rad/s, same order) |
/// | 136 | `f32` x 3 | odometry position (m, odometry frame) |
/// | 148 | `f32` x 3 | odometry linear velocity (m/s, body frame) |
/// | 160 | `u8` | foot contacts: bit 0 FR, 1 FL, 2 RR, 3 RL |
/// | 161 | `u8` | [`RobotMode`] |
/// | 162 | `u8` | flags: bit 0 e-stop latched, bit 1 stopped for lost heartbeats |
/// | 163 | `u8` | reserved, 0 |
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobotState {
    /// Orientation `(w, x, y, z)`.
    pub orientation: [f32; 4],
    /// Angular velocity (rad/s, body).
    pub gyro: [f32; 3],
    /// Linear acceleration (m/s², body).
    pub accel: [f32; 3],
    /// Joint positions (rad).
    pub joint_pos: [f32; 12],
    /// Joint velocities (rad/s).
    pub joint_vel: [f32; 12],
    /// Odometry position (m).
    pub position: [f32; 3],
    /// Odometry linear velocity (m/s, body).
    pub lin_vel: [f32; 3],
    /// Foot contact bits.
    pub contacts: u8,
    /// The robot's mode.
    pub mode: RobotMode,
    /// Flags ([`RobotState::FLAG_ESTOP`], [`RobotState::FLAG_LINK_LOST`]).
    pub flags: u8,
}

impl Default for RobotState {
    fn default() -> Self {
        Self {
            orientation: [1.0, 0.0, 0.0, 0.0],
            gyro: [0.0; 3],
            accel: [0.0, 0.0, 9.81],
            joint_pos: [0.0; 12],
            joint_vel: [0.0; 12],
            position: [0.0; 3],
            lin_vel: [0.0; 3],
            contacts: 0b1111,
            mode: RobotMode::Damp,
            flags: 0,
        }
    }
}

impl RobotState {
    /// Payload length.
    pub const LEN: usize = 164;
    /// Flag: e-stop latched.
    pub const FLAG_ESTOP: u8 = 1;
    /// Flag: stopped because the runtime's heartbeats ceased.
    pub const FLAG_LINK_LOST: u8 = 2;

    /// Heading (rad) of the orientation: the yaw of its z-y-x Euler angles.
    pub fn yaw(&self) -> f32 {
        let [w, x, y, z] = self.orientation;
        libm::atan2f(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    }

    /// Gravity's direction in the body frame: `R^T (0, 0, -1)` of the
    /// orientation (unit for a unit quaternion).
    pub fn projected_gravity(&self) -> [f32; 3] {
        let [w, x, y, z] = self.orientation;
        // Third row of R (body -> odom), negated: R^T e_z = R[2, :].
        [
            -2.0 * (x * z - w * y),
            -2.0 * (y * z + w * x),
            -(1.0 - 2.0 * (x * x + y * y)),
        ]
    }

    /// The quaternion of a pure heading.
    pub fn orientation_from_yaw(yaw: f32) -> [f32; 4] {
        let (s, c) = libm::sincosf(yaw / 2.0);
        [c, 0.0, 0.0, s]
    }
}

/// A decoded message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Message {
    /// Velocity command.
    Command(Command),
    /// Heartbeat.
    Heartbeat(Heartbeat),
    /// Mode request.
    Mode(ModeRequest),
    /// Robot state.
    State(RobotState),
}

impl Message {
    /// The message's type.
    pub fn ty(&self) -> MsgType {
        match self {
            Self::Command(_) => MsgType::Command,
            Self::Heartbeat(_) => MsgType::Heartbeat,
            Self::Mode(_) => MsgType::Mode,
            Self::State(_) => MsgType::State,
        }
    }
}

/// Why a packet does not encode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BufferTooSmall {
    /// Bytes needed.
    pub need: usize,
}

fn put_f32s(out: &mut [u8], at: usize, v: &[f32]) -> usize {
    for (k, x) in v.iter().enumerate() {
        LE::write_f32(&mut out[at + 4 * k..], *x);
    }
    at + 4 * v.len()
}

fn get_f32s<const N: usize>(b: &[u8], at: usize) -> [f32; N] {
    let mut v = [0f32; N];
    for (k, x) in v.iter_mut().enumerate() {
        *x = LE::read_f32(&b[at + 4 * k..]);
    }
    v
}

/// Encodes `msg` with `header` fields `seq` and `stamp_us` into `out`;
/// returns the packet length.
pub fn encode(
    msg: &Message,
    seq: u32,
    stamp_us: u64,
    out: &mut [u8],
) -> Result<usize, BufferTooSmall> {
    let ty = msg.ty();
    let len = HEADER_LEN + ty.payload_len();
    if out.len() < len {
        return Err(BufferTooSmall { need: len });
    }
    let out = &mut out[..len];
    out.fill(0);
    out[0] = VERSION;
    out[1] = ty as u8;
    LE::write_u16(&mut out[2..], ty.payload_len() as u16);
    LE::write_u32(&mut out[4..], seq);
    LE::write_u64(&mut out[8..], stamp_us);
    let p = &mut out[HEADER_LEN..];
    match msg {
        Message::Command(c) => {
            put_f32s(p, 0, &c.velocity);
            p[12] = c.runtime_mode;
            p[13] = c.flags;
        }
        Message::Heartbeat(h) => {
            p[0] = h.mode;
            LE::write_u32(&mut p[4..], h.ack_seq);
        }
        Message::Mode(m) => {
            p[0] = m.mode as u8;
            p[1] = m.estop as u8;
        }
        Message::State(s) => {
            let mut at = put_f32s(p, 0, &s.orientation);
            at = put_f32s(p, at, &s.gyro);
            at = put_f32s(p, at, &s.accel);
            at = put_f32s(p, at, &s.joint_pos);
            at = put_f32s(p, at, &s.joint_vel);
            at = put_f32s(p, at, &s.position);
            at = put_f32s(p, at, &s.lin_vel);
            p[at] = s.contacts;
            p[at + 1] = s.mode as u8;
            p[at + 2] = s.flags;
        }
    }
    Ok(len)
}

/// Decodes one packet (exactly its bytes).
pub fn decode(b: &[u8]) -> Result<(Header, Message), DecodeError> {
    if b.len() < HEADER_LEN {
        return Err(DecodeError::Truncated {
            need: HEADER_LEN,
            got: b.len(),
        });
    }
    if b[0] != VERSION {
        return Err(DecodeError::Version(b[0]));
    }
    let ty = MsgType::from_u8(b[1]).ok_or(DecodeError::UnknownType(b[1]))?;
    let plen = LE::read_u16(&b[2..]);
    if plen as usize != ty.payload_len() {
        return Err(DecodeError::Length { ty, got: plen });
    }
    let need = HEADER_LEN + plen as usize;
    if b.len() < need {
        return Err(DecodeError::Truncated { need, got: b.len() });
    }
    if b.len() > need {
        return Err(DecodeError::Trailing(b.len() - need));
    }
    let header = Header {
        ty,
        seq: LE::read_u32(&b[4..]),
        stamp_us: LE::read_u64(&b[8..]),
    };
    let p = &b[HEADER_LEN..];
    let msg = match ty {
        MsgType::Command => Message::Command(Command {
            velocity: get_f32s(p, 0),
            runtime_mode: p[12],
            flags: p[13],
        }),
        MsgType::Heartbeat => Message::Heartbeat(Heartbeat {
            mode: p[0],
            ack_seq: LE::read_u32(&p[4..]),
        }),
        MsgType::Mode => Message::Mode(ModeRequest {
            mode: match RobotMode::from_u8(p[0]) {
                Some(m @ (RobotMode::Damp | RobotMode::Stand | RobotMode::Walk)) => m,
                _ => return Err(DecodeError::Field("mode")),
            },
            estop: match p[1] {
                0 => false,
                1 => true,
                _ => return Err(DecodeError::Field("estop")),
            },
        }),
        MsgType::State => Message::State(RobotState {
            orientation: get_f32s(p, 0),
            gyro: get_f32s(p, 16),
            accel: get_f32s(p, 28),
            joint_pos: get_f32s(p, 40),
            joint_vel: get_f32s(p, 88),
            position: get_f32s(p, 136),
            lin_vel: get_f32s(p, 148),
            contacts: p[160],
            mode: RobotMode::from_u8(p[161]).ok_or(DecodeError::Field("mode"))?,
            flags: p[162],
        }),
    };
    Ok((header, msg))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn state(seed: f32) -> RobotState {
        let mut s = RobotState::default();
        for (k, v) in s.joint_pos.iter_mut().enumerate() {
            *v = seed + k as f32 * 0.1;
        }
        s.joint_vel[3] = -seed;
        s.position = [seed, -seed, 0.3];
        s.lin_vel = [0.5, 0.0, 0.0];
        s.mode = RobotMode::Walk;
        s.contacts = 0b1010;
        s
    }

    #[test]
    fn every_message_round_trips() {
        let msgs = [
            Message::Command(Command {
                velocity: [0.5, -0.25, 1.0],
                runtime_mode: 2,
                flags: 0,
            }),
            Message::Heartbeat(Heartbeat {
                mode: 3,
                ack_seq: 77,
            }),
            Message::Mode(ModeRequest {
                mode: RobotMode::Walk,
                estop: true,
            }),
            Message::State(state(1.5)),
        ];
        let mut buf = [0u8; MAX_PACKET];
        for (k, m) in msgs.iter().enumerate() {
            let n = encode(m, k as u32 + 10, 123_456_789, &mut buf).unwrap();
            assert_eq!(n, HEADER_LEN + m.ty().payload_len());
            let (h, back) = decode(&buf[..n]).unwrap();
            assert_eq!(h.seq, k as u32 + 10);
            assert_eq!(h.stamp_us, 123_456_789);
            assert_eq!(h.ty, m.ty());
            assert_eq!(&back, m);
        }
    }

    #[test]
    fn bad_packets_are_typed_errors() {
        let mut buf = [0u8; MAX_PACKET];
        let n = encode(&Message::Heartbeat(Heartbeat::default()), 1, 2, &mut buf).unwrap();
        assert_eq!(
            decode(&buf[..3]),
            Err(DecodeError::Truncated { need: 16, got: 3 })
        );
        assert_eq!(
            decode(&buf[..n - 1]),
            Err(DecodeError::Truncated {
                need: n,
                got: n - 1
            })
        );
        assert_eq!(decode(&buf[..n + 1]), Err(DecodeError::Trailing(1)));
        let mut b = buf;
        b[0] = 2;
        assert_eq!(decode(&b[..n]), Err(DecodeError::Version(2)));
        let mut b = buf;
        b[1] = 0x7f;
        assert_eq!(decode(&b[..n]), Err(DecodeError::UnknownType(0x7f)));
        let mut b = buf;
        b[2] = 9;
        assert!(matches!(
            decode(&b[..n]),
            Err(DecodeError::Length { got: 9, .. })
        ));
        let n = encode(&Message::Mode(ModeRequest::default()), 1, 2, &mut buf).unwrap();
        buf[HEADER_LEN + 1] = 2;
        assert_eq!(decode(&buf[..n]), Err(DecodeError::Field("estop")));
        buf[HEADER_LEN + 1] = 0;
        buf[HEADER_LEN] = RobotMode::EStop as u8;
        assert_eq!(decode(&buf[..n]), Err(DecodeError::Field("mode")));
        assert_eq!(
            encode(&Message::State(state(0.0)), 0, 0, &mut [0u8; 20]),
            Err(BufferTooSmall { need: MAX_PACKET })
        );
    }

    #[test]
    fn orientation_helpers() {
        for yaw in [-3.0f32, -1.0, 0.0, 0.7, 3.1] {
            let s = RobotState {
                orientation: RobotState::orientation_from_yaw(yaw),
                ..Default::default()
            };
            assert!((s.yaw() - yaw).abs() < 1e-5);
            let g = s.projected_gravity();
            assert!((g[2] + 1.0).abs() < 1e-6 && g[0].abs() < 1e-6 && g[1].abs() < 1e-6);
        }
    }

    proptest! {
        #[test]
        fn decode_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = decode(&bytes);
        }

        #[test]
        fn state_round_trips_bit_exactly(vals in proptest::collection::vec(any::<u32>(), 40), seq: u32, stamp: u64) {
            let f = |k: usize| f32::from_bits(vals[k]);
            let mut s = RobotState::default();
            for k in 0..4 { s.orientation[k] = f(k); }
            for k in 0..12 { s.joint_pos[k] = f(4 + k); s.joint_vel[k] = f(16 + k); }
            for k in 0..3 { s.gyro[k] = f(28 + k); s.accel[k] = f(31 + k); s.position[k] = f(34 + k); s.lin_vel[k] = f(37 + k); }
            let mut buf = [0u8; MAX_PACKET];
            let n = encode(&Message::State(s), seq, stamp, &mut buf).unwrap();
            let (h, m) = decode(&buf[..n]).unwrap();
            prop_assert_eq!(h.seq, seq);
            prop_assert_eq!(h.stamp_us, stamp);
            let Message::State(back) = m else { panic!("type") };
            let bits = |s: &RobotState| {
                let mut v = std::vec::Vec::new();
                v.extend(s.orientation.iter().chain(&s.gyro).chain(&s.accel).chain(&s.joint_pos)
                    .chain(&s.joint_vel).chain(&s.position).chain(&s.lin_vel).map(|x| x.to_bits()));
                v
            };
            prop_assert_eq!(bits(&back), bits(&s));
        }
    }
}
