//! Writes `.dfw` files exactly as `docs/weight-file.md` specifies: header,
//! configuration block, tensor table, 64-byte-aligned data, CRC-32. Used
//! for test fixtures and by the fault tests to build files with one thing
//! wrong.

use dreamflow_core::weight_file::crc32::Crc32;
use dreamflow_core::weight_file::layout::{self, config as off, entry, header as hdr};
use dreamflow_core::{Activation, ActorInput, MapConfig, NetworkId, ObsTermKind, UnknownPolicy};
use half::f16;

/// One observation term of the layout.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObsTermSpec {
    /// The term.
    pub kind: ObsTermKind,
    /// Scale.
    pub scale: f32,
    /// Clip (> 0).
    pub clip: f32,
}

/// How tau is encoded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TauSpec {
    /// `tau` itself.
    Scalar,
    /// Sinusoidal encoding of `dim` values.
    Sinusoidal {
        /// Width (even).
        dim: usize,
        /// Max period.
        max_period: f32,
    },
}

impl TauSpec {
    /// Width of the encoding.
    pub fn dim(&self) -> usize {
        match self {
            Self::Scalar => 1,
            Self::Sinusoidal { dim, .. } => *dim,
        }
    }
}

/// Everything the configuration block holds.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelSpec {
    /// Identifier (at most 32 ASCII bytes).
    pub model_id: String,
    /// Header flag: trained weights.
    pub trained: bool,
    /// Latent width.
    pub latent_dim: usize,
    /// Context width.
    pub context_dim: usize,
    /// History length.
    pub history_len: usize,
    /// Euler steps K.
    pub cfm_steps: usize,
    /// Tau encoding.
    pub tau: TauSpec,
    /// Actor input.
    pub actor_input: ActorInput,
    /// The map block: geometry and conditioning (the core's own type, so
    /// the writer and the parser share one definition).
    pub map: MapConfig,
    /// Action scale.
    pub action_scale: [f32; 3],
    /// Observation terms.
    pub obs_terms: Vec<ObsTermSpec>,
    /// Hidden and output layers `(out_dim, activation)` of each network, in
    /// [`NetworkId`] order.
    pub networks: [Vec<(usize, Activation)>; 4],
}

impl ModelSpec {
    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_terms.iter().map(|t| t.kind.size()).sum()
    }

    /// Input width of network `id`.
    pub fn network_input(&self, id: NetworkId) -> usize {
        match id {
            NetworkId::LocalEncoder => self.map.cells(),
            NetworkId::ContextEncoder => self.obs_dim() * self.history_len,
            NetworkId::Cfm => self.tau.dim() + self.context_dim + self.latent_dim,
            NetworkId::Actor => match self.actor_input {
                ActorInput::ContextPredicted => self.context_dim + self.latent_dim,
                ActorInput::ContextLocalPredicted => self.context_dim + 2 * self.latent_dim,
            },
        }
    }

    /// `(in, out)` of every layer of network `id`.
    pub fn layer_shapes(&self, id: NetworkId) -> Vec<(usize, usize)> {
        let mut input = self.network_input(id);
        self.networks[id as usize]
            .iter()
            .map(|&(out, _)| {
                let s = (input, out);
                input = out;
                s
            })
            .collect()
    }

    /// The configuration block bytes.
    pub fn config_bytes(&self) -> Vec<u8> {
        let mut b = vec![0u8; layout::CONFIG_LEN];
        let id = self.model_id.as_bytes();
        b[..id.len().min(32)].copy_from_slice(&id[..id.len().min(32)]);
        put_u16(&mut b, off::LATENT_DIM, self.latent_dim);
        put_u16(&mut b, off::CONTEXT_DIM, self.context_dim);
        put_u16(&mut b, off::OBS_DIM, self.obs_dim());
        put_u16(&mut b, off::HISTORY_LEN, self.history_len);
        put_u16(&mut b, off::CFM_STEPS, self.cfm_steps);
        match self.tau {
            TauSpec::Scalar => b[off::TAU_ENCODING] = 0,
            TauSpec::Sinusoidal { max_period, .. } => {
                b[off::TAU_ENCODING] = 1;
                put_f32(&mut b, off::TAU_MAX_PERIOD, max_period);
            }
        }
        b[off::ACTOR_INPUT] = self.actor_input as u8;
        put_u16(&mut b, off::TAU_DIM, self.tau.dim());
        put_u16(&mut b, off::ACTION_DIM, 3);
        put_u16(&mut b, off::MAP_ROWS, self.map.rows);
        put_u16(&mut b, off::MAP_COLS, self.map.cols);
        put_f32(&mut b, off::MAP_RESOLUTION, self.map.resolution);
        put_f32(&mut b, off::MAP_CENTER_X, self.map.center[0]);
        put_f32(&mut b, off::MAP_CENTER_Y, self.map.center[1]);
        let UnknownPolicy::Fill(fill) = self.map.unknown;
        b[off::UNKNOWN_POLICY] = 0;
        put_f32(&mut b, off::UNKNOWN_FILL, fill);
        put_f32(&mut b, off::HEIGHT_CLIP_LO, self.map.clip[0]);
        put_f32(&mut b, off::HEIGHT_CLIP_HI, self.map.clip[1]);
        put_f32(&mut b, off::HEIGHT_SCALE, self.map.scale);
        for (i, s) in self.action_scale.iter().enumerate() {
            put_f32(&mut b, off::ACTION_SCALE + 4 * i, *s);
        }
        put_u16(&mut b, off::N_OBS_TERMS, self.obs_terms.len());
        for (t, term) in self.obs_terms.iter().enumerate() {
            let at = off::OBS_TERMS + t * off::OBS_TERM_LEN;
            put_u16(&mut b, at, term.kind as usize);
            put_u16(&mut b, at + 2, term.kind.size());
            put_f32(&mut b, at + 4, term.scale);
            put_f32(&mut b, at + 8, term.clip);
        }
        for id in NetworkId::ALL {
            let at = off::NETWORKS + id as usize * off::NET_DESC_LEN;
            let layers = &self.networks[id as usize];
            b[at] = layers.len() as u8;
            for (l, &(out, act)) in layers.iter().enumerate() {
                let la = at + 4 + l * off::LAYER_LEN;
                put_u16(&mut b, la, out);
                b[la + 2] = act as u8;
            }
        }
        b
    }
}

/// Stored tensor contents.
#[derive(Clone, Debug, PartialEq)]
pub enum TensorData {
    /// f32 values.
    F32(Vec<f32>),
    /// f16 values.
    F16(Vec<f16>),
    /// int8 values with per-row scales.
    I8 {
        /// Quantized values.
        q: Vec<i8>,
        /// Per-row scales.
        scales: Vec<f32>,
    },
}

/// One tensor to write.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Name.
    pub name: String,
    /// `[rows]` (rank 1) or `[rows, cols]`.
    pub shape: Vec<usize>,
    /// Contents.
    pub data: TensorData,
}

fn put_u16(b: &mut [u8], at: usize, v: usize) {
    b[at..at + 2].copy_from_slice(&(v as u16).to_le_bytes());
}
fn put_u32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}
fn put_u64(b: &mut [u8], at: usize, v: u64) {
    b[at..at + 8].copy_from_slice(&v.to_le_bytes());
}
fn put_f32(b: &mut [u8], at: usize, v: f32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

fn align(b: &mut Vec<u8>) {
    while !(b.len() as u64).is_multiple_of(layout::DATA_ALIGN) {
        b.push(0);
    }
}

/// Serializes a whole file.
pub fn write_dfw(spec: &ModelSpec, tensors: &[Tensor]) -> Vec<u8> {
    let mut b = vec![0u8; layout::HEADER_LEN];
    b.extend_from_slice(&spec.config_bytes());
    align(&mut b);
    let table_offset = b.len();
    b.resize(table_offset + tensors.len() * layout::TENSOR_ENTRY_LEN, 0);
    align(&mut b);
    let data_offset = b.len();
    for (k, t) in tensors.iter().enumerate() {
        align(&mut b);
        let start = b.len() as u64;
        let (dtype, bytes): (u8, Vec<u8>) = match &t.data {
            TensorData::F32(v) => (0, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            TensorData::F16(v) => (1, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            TensorData::I8 { q, .. } => (2, q.iter().map(|&x| x as u8).collect()),
        };
        b.extend_from_slice(&bytes);
        let mut scale_offset = 0u64;
        if let TensorData::I8 { scales, .. } = &t.data {
            align(&mut b);
            scale_offset = b.len() as u64;
            for s in scales {
                b.extend_from_slice(&s.to_le_bytes());
            }
        }
        let e = table_offset + k * layout::TENSOR_ENTRY_LEN;
        let name = t.name.as_bytes();
        b[e + entry::NAME..e + entry::NAME + name.len()].copy_from_slice(name);
        b[e + entry::DTYPE] = dtype;
        b[e + entry::RANK] = t.shape.len() as u8;
        put_u32(&mut b, e + entry::DIM0, t.shape[0] as u32);
        put_u32(
            &mut b,
            e + entry::DIM1,
            t.shape.get(1).copied().unwrap_or(1) as u32,
        );
        put_u64(&mut b, e + entry::DATA_OFFSET, start);
        put_u64(&mut b, e + entry::DATA_LEN, bytes.len() as u64);
        put_u64(&mut b, e + entry::SCALE_OFFSET, scale_offset);
    }
    b[hdr::MAGIC..hdr::MAGIC + 8].copy_from_slice(&layout::MAGIC);
    put_u16(&mut b, hdr::VERSION_MAJOR, layout::VERSION_MAJOR as usize);
    put_u16(&mut b, hdr::VERSION_MINOR, layout::VERSION_MINOR as usize);
    put_u32(&mut b, hdr::HEADER_LEN, layout::HEADER_LEN as u32);
    let file_len = b.len() as u64;
    put_u64(&mut b, hdr::FILE_LEN, file_len);
    put_u32(&mut b, hdr::CONFIG_OFFSET, layout::HEADER_LEN as u32);
    put_u32(&mut b, hdr::CONFIG_LEN, layout::CONFIG_LEN as u32);
    put_u32(&mut b, hdr::TABLE_OFFSET, table_offset as u32);
    put_u32(&mut b, hdr::TENSOR_COUNT, tensors.len() as u32);
    put_u64(&mut b, hdr::DATA_OFFSET, data_offset as u64);
    put_u32(
        &mut b,
        hdr::FLAGS,
        if spec.trained {
            layout::FLAG_TRAINED
        } else {
            0
        },
    );
    refresh_crc(&mut b);
    b
}

/// Recomputes the header CRC-32 after an edit (fault tests use it to get
/// past the checksum to the check they aim at).
pub fn refresh_crc(b: &mut [u8]) {
    let mut c = Crc32::new();
    c.update(&b[..hdr::CRC32]);
    c.update(&b[layout::HEADER_LEN..]);
    let v = c.finish();
    put_u32(b, hdr::CRC32, v);
}

/// Byte offset of tensor `k`'s table entry in a file written by
/// [`write_dfw`] (for fault tests).
pub fn entry_offset(b: &[u8], k: usize) -> usize {
    let t = u32::from_le_bytes(
        b[hdr::TABLE_OFFSET..hdr::TABLE_OFFSET + 4]
            .try_into()
            .unwrap(),
    );
    t as usize + k * layout::TENSOR_ENTRY_LEN
}
