//! Byte layout of the `.dfw` weight file, version 1.0: offsets, sizes and
//! codes. `docs/weight-file.md` is the human-readable twin of this module;
//! the two must change together. Everything is little-endian.

/// The 8 magic bytes at offset 0.
pub const MAGIC: [u8; 8] = *b"DFWEIGHT";
/// Format major version this runtime reads (a different major is refused).
pub const VERSION_MAJOR: u16 = 1;
/// Format minor version this runtime writes (higher minors are refused too:
/// version 1.0 has no optional extensions yet).
pub const VERSION_MINOR: u16 = 0;
/// Header size in bytes.
pub const HEADER_LEN: usize = 64;
/// Configuration block size in bytes.
pub const CONFIG_LEN: usize = 440;
/// Tensor-table entry size in bytes.
pub const TENSOR_ENTRY_LEN: usize = 96;
/// Alignment of every tensor's data and scales, from the start of the file.
pub const DATA_ALIGN: u64 = 64;
/// Most tensors in one file (4 networks x [`crate::capacity::MAX_LAYERS`] x 2).
pub const MAX_TENSORS: usize = 64;
/// Width of the zero-padded `model_id` field.
pub const MODEL_ID_LEN: usize = 32;

/// Header field offsets.
pub mod header {
    /// `[u8; 8]` magic.
    pub const MAGIC: usize = 0;
    /// `u16` major version.
    pub const VERSION_MAJOR: usize = 8;
    /// `u16` minor version.
    pub const VERSION_MINOR: usize = 10;
    /// `u32` header length (64).
    pub const HEADER_LEN: usize = 12;
    /// `u64` total file length.
    pub const FILE_LEN: usize = 16;
    /// `u32` offset of the configuration block.
    pub const CONFIG_OFFSET: usize = 24;
    /// `u32` length of the configuration block.
    pub const CONFIG_LEN: usize = 28;
    /// `u32` offset of the tensor table.
    pub const TABLE_OFFSET: usize = 32;
    /// `u32` number of tensor-table entries.
    pub const TENSOR_COUNT: usize = 36;
    /// `u64` offset of the data region.
    pub const DATA_OFFSET: usize = 40;
    /// `u32` flags (bit 0: trained weights).
    pub const FLAGS: usize = 48;
    /// `u32` CRC-32 of bytes `[0, 60)` followed by `[64, file_len)`.
    pub const CRC32: usize = 60;
}

/// Header flag: the weights come from training (clear: a test fixture).
pub const FLAG_TRAINED: u32 = 1;

/// Configuration block field offsets (relative to the block).
pub mod config {
    /// `[u8; 32]` model identifier, ASCII, zero padded.
    pub const MODEL_ID: usize = 0;
    /// `u16` latent width (`z_e`, `z_hat`).
    pub const LATENT_DIM: usize = 32;
    /// `u16` context width `c`.
    pub const CONTEXT_DIM: usize = 34;
    /// `u16` one observation's width.
    pub const OBS_DIM: usize = 36;
    /// `u16` observations in the history.
    pub const HISTORY_LEN: usize = 38;
    /// `u16` Euler steps K.
    pub const CFM_STEPS: usize = 40;
    /// `u8` tau encoding code.
    pub const TAU_ENCODING: usize = 42;
    /// `u8` actor input code.
    pub const ACTOR_INPUT: usize = 43;
    /// `u16` tau encoding width.
    pub const TAU_DIM: usize = 44;
    /// `u16` action width (3).
    pub const ACTION_DIM: usize = 46;
    /// `f32` sinusoidal max period.
    pub const TAU_MAX_PERIOD: usize = 48;
    /// `u16` map rows (along robot x).
    pub const MAP_ROWS: usize = 52;
    /// `u16` map columns (along robot y).
    pub const MAP_COLS: usize = 54;
    /// `f32` cell size (m).
    pub const MAP_RESOLUTION: usize = 56;
    /// `f32` map centre x in the robot frame (m).
    pub const MAP_CENTER_X: usize = 60;
    /// `f32` map centre y in the robot frame (m).
    pub const MAP_CENTER_Y: usize = 64;
    /// `u8` unknown-cell policy code.
    pub const UNKNOWN_POLICY: usize = 68;
    /// `f32` height used for unknown cells (m).
    pub const UNKNOWN_FILL: usize = 72;
    /// `f32` lower height clip (m).
    pub const HEIGHT_CLIP_LO: usize = 76;
    /// `f32` upper height clip (m).
    pub const HEIGHT_CLIP_HI: usize = 80;
    /// `f32` height scale.
    pub const HEIGHT_SCALE: usize = 84;
    /// `[f32; 3]` action scale.
    pub const ACTION_SCALE: usize = 88;
    /// `u16` number of observation terms.
    pub const N_OBS_TERMS: usize = 100;
    /// `[ObsTerm; 16]` observation terms, 12 bytes each.
    pub const OBS_TERMS: usize = 104;
    /// Size of one observation-term record.
    pub const OBS_TERM_LEN: usize = 12;
    /// `[NetDesc; 4]` networks, 36 bytes each, in [`super::NetworkId`] order.
    pub const NETWORKS: usize = 296;
    /// Size of one network descriptor.
    pub const NET_DESC_LEN: usize = 36;
    /// Size of one layer record inside a network descriptor.
    pub const LAYER_LEN: usize = 4;
}

/// Tensor-table entry field offsets (relative to the entry).
pub mod entry {
    /// `[u8; 48]` name, ASCII, zero padded.
    pub const NAME: usize = 0;
    /// `u8` dtype code.
    pub const DTYPE: usize = 48;
    /// `u8` rank (1 or 2).
    pub const RANK: usize = 49;
    /// `u32` first dimension (rows).
    pub const DIM0: usize = 52;
    /// `u32` second dimension (columns; 1 for rank 1).
    pub const DIM1: usize = 56;
    /// `u64` data offset from the file start.
    pub const DATA_OFFSET: usize = 64;
    /// `u64` data length in bytes.
    pub const DATA_LEN: usize = 72;
    /// `u64` offset of the per-row f32 scales (int8 only, else 0).
    pub const SCALE_OFFSET: usize = 80;
}

/// Whether `fields`, `(offset, length)` pairs in offset order, lie one after
/// the other without overlapping (padding between them allowed) and end by
/// `len`. The compile-time checks below use it on each record of the format.
const fn in_order_within(fields: &[(usize, usize)], len: usize) -> bool {
    let mut i = 0;
    while i < fields.len() {
        let end = fields[i].0 + fields[i].1;
        let next = if i + 1 < fields.len() {
            fields[i + 1].0
        } else {
            len
        };
        if end > next {
            return false;
        }
        i += 1;
    }
    true
}

// The header: every field in order, the CRC-32 its last four bytes.
const _: () = assert!(in_order_within(
    &[
        (header::MAGIC, MAGIC.len()),
        (header::VERSION_MAJOR, 2),
        (header::VERSION_MINOR, 2),
        (header::HEADER_LEN, 4),
        (header::FILE_LEN, 8),
        (header::CONFIG_OFFSET, 4),
        (header::CONFIG_LEN, 4),
        (header::TABLE_OFFSET, 4),
        (header::TENSOR_COUNT, 4),
        (header::DATA_OFFSET, 8),
        (header::FLAGS, 4),
        (header::CRC32, 4),
    ],
    HEADER_LEN
));
const _: () = assert!(header::CRC32 + 4 == HEADER_LEN);

// The configuration block: every field in order; the observation terms
// and the network descriptors are arrays at the capacities that end where
// the next field starts and where the block ends.
const _: () = assert!(in_order_within(
    &[
        (config::MODEL_ID, MODEL_ID_LEN),
        (config::LATENT_DIM, 2),
        (config::CONTEXT_DIM, 2),
        (config::OBS_DIM, 2),
        (config::HISTORY_LEN, 2),
        (config::CFM_STEPS, 2),
        (config::TAU_ENCODING, 1),
        (config::ACTOR_INPUT, 1),
        (config::TAU_DIM, 2),
        (config::ACTION_DIM, 2),
        (config::TAU_MAX_PERIOD, 4),
        (config::MAP_ROWS, 2),
        (config::MAP_COLS, 2),
        (config::MAP_RESOLUTION, 4),
        (config::MAP_CENTER_X, 4),
        (config::MAP_CENTER_Y, 4),
        (config::UNKNOWN_POLICY, 1),
        (config::UNKNOWN_FILL, 4),
        (config::HEIGHT_CLIP_LO, 4),
        (config::HEIGHT_CLIP_HI, 4),
        (config::HEIGHT_SCALE, 4),
        (config::ACTION_SCALE, 4 * crate::capacity::ACTION_DIM),
        (config::N_OBS_TERMS, 2),
        (
            config::OBS_TERMS,
            crate::capacity::MAX_OBS_TERMS * config::OBS_TERM_LEN
        ),
        (config::NETWORKS, 4 * config::NET_DESC_LEN),
    ],
    CONFIG_LEN
));
const _: () = assert!(
    config::OBS_TERMS + crate::capacity::MAX_OBS_TERMS * config::OBS_TERM_LEN == config::NETWORKS
);
const _: () = assert!(config::NETWORKS + NetworkId::ALL.len() * config::NET_DESC_LEN == CONFIG_LEN);
// An observation term: `u16` kind, `u16` size, `f32` scale, `f32` clip.
const _: () = assert!(in_order_within(
    &[(0, 2), (2, 2), (4, 4), (8, 4)],
    config::OBS_TERM_LEN
));
// A network descriptor: `u8` layer count, 3 bytes padding, then
// [`crate::capacity::MAX_LAYERS`] layers of `u16` width, `u8` activation.
const _: () = assert!(4 + crate::capacity::MAX_LAYERS * config::LAYER_LEN == config::NET_DESC_LEN);
const _: () = assert!(in_order_within(&[(0, 2), (2, 1)], config::LAYER_LEN));

// A tensor-table entry: every field in order, the name at its full width.
const _: () = assert!(in_order_within(
    &[
        (entry::NAME, crate::tensor_name::NAME_LEN),
        (entry::DTYPE, 1),
        (entry::RANK, 1),
        (entry::DIM0, 4),
        (entry::DIM1, 4),
        (entry::DATA_OFFSET, 8),
        (entry::DATA_LEN, 8),
        (entry::SCALE_OFFSET, 8),
    ],
    TENSOR_ENTRY_LEN
));

// The tensor table starts 8-byte aligned right after the configuration
// block, and its entries stay 8-byte aligned (the parser reads it in place).
const _: () =
    assert!((HEADER_LEN + CONFIG_LEN).is_multiple_of(8) && TENSOR_ENTRY_LEN.is_multiple_of(8));
// Tensor data alignment is a multiple of the buffer's 8-byte alignment.
const _: () = assert!(DATA_ALIGN.is_multiple_of(8));
// Room for a weight and a bias per layer of every network.
const _: () = assert!(MAX_TENSORS == NetworkId::ALL.len() * crate::capacity::MAX_LAYERS * 2);

/// Storage type of a tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Dtype {
    /// IEEE binary32.
    F32 = 0,
    /// IEEE binary16.
    F16 = 1,
    /// Signed 8-bit with per-row f32 scales (symmetric, zero point 0).
    I8 = 2,
}

impl Dtype {
    /// Decodes a dtype code.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Self::F32),
            1 => Some(Self::F16),
            2 => Some(Self::I8),
            _ => None,
        }
    }
    /// Bytes per element.
    pub fn size(self) -> u64 {
        match self {
            Self::F32 => 4,
            Self::F16 => 2,
            Self::I8 => 1,
        }
    }
    /// Lower-case name (`f32`, `f16`, `int8`).
    pub fn name(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::F16 => "f16",
            Self::I8 => "int8",
        }
    }
}

/// Activation after a dense layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Activation {
    /// `x`.
    Identity = 0,
    /// `max(x, 0)`.
    Relu = 1,
    /// `x` for `x > 0`, else `exp(x) - 1` (alpha = 1, as `torch.nn.ELU()`).
    Elu = 2,
    /// `tanh(x)`.
    Tanh = 3,
    /// `x * sigmoid(x)` (`torch.nn.SiLU`).
    Silu = 4,
}

impl Activation {
    /// Decodes an activation code.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Self::Identity),
            1 => Some(Self::Relu),
            2 => Some(Self::Elu),
            3 => Some(Self::Tanh),
            4 => Some(Self::Silu),
            _ => None,
        }
    }
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Identity => "identity",
            Self::Relu => "relu",
            Self::Elu => "elu",
            Self::Tanh => "tanh",
            Self::Silu => "silu",
        }
    }
}

/// How the flow time `tau` enters the CFM velocity field (its first
/// `tau_dim` inputs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TauEncoding {
    /// One input: `tau` itself (`tau_dim` = 1).
    Scalar,
    /// `tau_dim` inputs: `[sin(tau*w_0..), cos(tau*w_0..)]` with
    /// `w_i = max_period^(-i/half)`, `half = tau_dim/2`.
    Sinusoidal {
        /// The `max_period` of the frequencies.
        max_period: f32,
    },
}

/// Which latents the actor reads after `c`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum ActorInput {
    /// `[c, z_hat]` (the paper's actor).
    ContextPredicted = 0,
    /// `[c, z_e, z_hat]`.
    ContextLocalPredicted = 1,
}

/// What the runtime does with unknown (non-finite) height-map cells.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UnknownPolicy {
    /// Replace by a constant height (m) before clipping and scaling.
    Fill(f32),
}

/// The four networks, in the order of their descriptors and as the prefix
/// of their tensor names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NetworkId {
    /// Height map -> `z_e` (VAE encoder mean).
    LocalEncoder = 0,
    /// Proprioceptive history -> `c`.
    ContextEncoder = 1,
    /// `v(tau, c, z)`.
    Cfm = 2,
    /// `[c, (z_e,) z_hat]` -> action.
    Actor = 3,
}

impl NetworkId {
    /// All networks in file order.
    pub const ALL: [Self; 4] = [
        Self::LocalEncoder,
        Self::ContextEncoder,
        Self::Cfm,
        Self::Actor,
    ];
    /// Tensor-name prefix.
    pub fn name(self) -> &'static str {
        match self {
            Self::LocalEncoder => "local_encoder",
            Self::ContextEncoder => "context_encoder",
            Self::Cfm => "cfm",
            Self::Actor => "actor",
        }
    }
}

/// Observation terms the layout may declare, with their natural width.
/// The std side assembles the observation in the declared order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u16)]
pub enum ObsTermKind {
    /// Body-frame linear velocity (m/s), 3.
    BaseLinVel = 1,
    /// Body-frame angular velocity (rad/s), 3.
    BaseAngVel = 2,
    /// Gravity direction in the body frame (unit), 3.
    ProjectedGravity = 3,
    /// Goal position in the yaw-aligned body frame (m), 2.
    GoalPosition = 4,
    /// Previous action `(vx, vy, wz)` as sent, 3.
    PreviousAction = 5,
    /// Joint positions relative to default (rad), 12.
    JointPos = 6,
    /// Joint velocities (rad/s), 12.
    JointVel = 7,
    /// Distance to the goal (m), 1.
    GoalDistance = 8,
}

impl ObsTermKind {
    /// Decodes a term code.
    pub fn from_code(code: u16) -> Option<Self> {
        Some(match code {
            1 => Self::BaseLinVel,
            2 => Self::BaseAngVel,
            3 => Self::ProjectedGravity,
            4 => Self::GoalPosition,
            5 => Self::PreviousAction,
            6 => Self::JointPos,
            7 => Self::JointVel,
            8 => Self::GoalDistance,
            _ => return None,
        })
    }
    /// The term's width.
    pub fn size(self) -> usize {
        match self {
            Self::BaseLinVel | Self::BaseAngVel | Self::ProjectedGravity => 3,
            Self::GoalPosition => 2,
            Self::PreviousAction => 3,
            Self::JointPos | Self::JointVel => 12,
            Self::GoalDistance => 1,
        }
    }
    /// Snake-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::BaseLinVel => "base_lin_vel",
            Self::BaseAngVel => "base_ang_vel",
            Self::ProjectedGravity => "projected_gravity",
            Self::GoalPosition => "goal_position",
            Self::PreviousAction => "previous_action",
            Self::JointPos => "joint_pos",
            Self::JointVel => "joint_vel",
            Self::GoalDistance => "goal_distance",
        }
    }
}
