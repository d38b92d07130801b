//! The model configuration block of a `.dfw` file: dimensions, K, tau
//! encoding, actor input, map geometry and unknown-cell policy, observation
//! layout with per-term scale and clip, and the layer list of each network.
//! Parsing validates every field against the format and the runtime's
//! capacities; it never allocates.

use super::bytes::{f32_at, u16_at, u8_at};
use super::layout::{
    config as off, Activation, ActorInput, NetworkId, ObsTermKind, TauEncoding, UnknownPolicy,
    CONFIG_LEN, MODEL_ID_LEN,
};
use crate::capacity::*;
use crate::error::LoadError;
use crate::geometry::MapGeometry;

/// The plausible range of one floating-point configuration field. Values
/// outside it are refused at load with [`LoadError::OutOfRange`] naming the
/// field and [`FloatRange::text`]; non-finite values are refused before
/// that with [`LoadError::InvalidField`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FloatRange {
    /// Field name, as in `docs/weight-file.md`.
    pub field: &'static str,
    /// Lower bound.
    pub min: f32,
    /// Whether the lower bound itself is excluded (`(min, max]`).
    pub min_open: bool,
    /// Upper bound (always included).
    pub max: f32,
    /// The range as printed in errors and documented, with its unit.
    pub text: &'static str,
}

impl FloatRange {
    /// Whether `v` lies in the range (false for NaN).
    pub fn contains(&self, v: f32) -> bool {
        let above = if self.min_open {
            v > self.min
        } else {
            v >= self.min
        };
        above && v <= self.max
    }

    fn check(&self, v: f32) -> Result<f32, LoadError> {
        if self.contains(v) {
            Ok(v)
        } else {
            Err(LoadError::OutOfRange {
                field: self.field,
                bits: v.to_bits(),
                range: self.text,
            })
        }
    }
}

const fn closed(field: &'static str, min: f32, max: f32, text: &'static str) -> FloatRange {
    FloatRange {
        field,
        min,
        min_open: false,
        max,
        text,
    }
}

const fn open_min(field: &'static str, min: f32, max: f32, text: &'static str) -> FloatRange {
    FloatRange {
        field,
        min,
        min_open: true,
        max,
        text,
    }
}

/// Plausible ranges of the floating-point configuration fields, checked by
/// [`ModelConfig::parse`] and mirrored by the exporter
/// (`model_export/dreamflow_export/layout.py`, `RANGES`). Integer fields
/// (dimensions, map rows and columns) are bounded by the capacities.
pub mod ranges {
    use super::{closed, open_min, FloatRange};

    /// Sinusoidal tau encoding: the longest period.
    pub const TAU_MAX_PERIOD: FloatRange = closed("tau_max_period", 1.0, 1.0e5, "[1, 100000]");
    /// Cell size.
    pub const MAP_RESOLUTION: FloatRange = closed("map_resolution", 0.01, 1.0, "[0.01, 1] m");
    /// Map centre, x, in the robot frame.
    pub const MAP_CENTER_X: FloatRange = closed("map_center_x", -10.0, 10.0, "[-10, 10] m");
    /// Map centre, y, in the robot frame.
    pub const MAP_CENTER_Y: FloatRange = closed("map_center_y", -10.0, 10.0, "[-10, 10] m");
    /// Height given to unknown cells.
    pub const UNKNOWN_FILL: FloatRange = closed("unknown_fill", -10.0, 10.0, "[-10, 10] m");
    /// Lower height clip.
    pub const HEIGHT_CLIP_LO: FloatRange = closed("height_clip_lo", -10.0, 10.0, "[-10, 10] m");
    /// Upper height clip (also above `height_clip_lo`).
    pub const HEIGHT_CLIP_HI: FloatRange = closed("height_clip_hi", -10.0, 10.0, "[-10, 10] m");
    /// Multiplier of the clipped heights.
    pub const HEIGHT_SCALE: FloatRange = closed("height_scale", -100.0, 100.0, "[-100, 100]");
    /// Each component of the actor-output scale.
    pub const ACTION_SCALE: FloatRange = open_min("action_scale", 0.0, 10.0, "(0, 10]");
    /// An observation term's multiplier.
    pub const OBS_SCALE: FloatRange = closed("obs_term.scale", -1000.0, 1000.0, "[-1000, 1000]");
    /// An observation term's symmetric clip.
    pub const OBS_CLIP: FloatRange = open_min("obs_term.clip", 0.0, 1000.0, "(0, 1000]");

    /// Every range, in configuration-block order.
    pub const ALL: [FloatRange; 11] = [
        TAU_MAX_PERIOD,
        MAP_RESOLUTION,
        MAP_CENTER_X,
        MAP_CENTER_Y,
        UNKNOWN_FILL,
        HEIGHT_CLIP_LO,
        HEIGHT_CLIP_HI,
        HEIGHT_SCALE,
        ACTION_SCALE,
        OBS_SCALE,
        OBS_CLIP,
    ];
}

/// One observation term: `o = clamp(raw * scale, -clip, clip)` per element.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObsTerm {
    /// What the term holds.
    pub kind: ObsTermKind,
    /// Its width (the kind's natural width).
    pub size: usize,
    /// Multiplier applied to the raw value.
    pub scale: f32,
    /// Symmetric clip applied after scaling (> 0).
    pub clip: f32,
}

/// One dense layer as declared: output width and activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerDecl {
    /// Output width.
    pub out_dim: usize,
    /// Activation applied to the output.
    pub activation: Activation,
}

/// A network's declared layers, first to last.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NetworkDecl {
    /// The layers.
    pub layers: heapless::Vec<LayerDecl, MAX_LAYERS>,
}

impl NetworkDecl {
    /// Output width of the last layer.
    pub fn out_dim(&self) -> usize {
        self.layers.last().map_or(0, |l| l.out_dim)
    }
}

/// The weight file's map block: the height map's geometry (as
/// [`MapGeometry`] defines it, see [`MapConfig::geometry`]) and its
/// conditioning (unknown cells, clip, scale). The geometry's fields stay
/// flat here, as the block stores them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapConfig {
    /// Cells along the robot's x axis (forward).
    pub rows: usize,
    /// Cells along the robot's y axis (left).
    pub cols: usize,
    /// Cell size (m).
    pub resolution: f32,
    /// Map centre in the robot frame (m).
    pub center: [f32; 2],
    /// Treatment of unknown cells.
    pub unknown: UnknownPolicy,
    /// Height clip range (m), applied before scaling.
    pub clip: [f32; 2],
    /// Height scale.
    pub scale: f32,
}

impl MapConfig {
    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.rows * self.cols
    }

    /// A map block of `geometry` with its conditioning.
    pub fn new(geometry: MapGeometry, unknown: UnknownPolicy, clip: [f32; 2], scale: f32) -> Self {
        let MapGeometry {
            rows,
            cols,
            resolution,
            center,
        } = geometry;
        Self {
            rows,
            cols,
            resolution,
            center,
            unknown,
            clip,
            scale,
        }
    }

    /// The map's geometry (size, cell size, placement), without the
    /// conditioning.
    pub fn geometry(&self) -> MapGeometry {
        MapGeometry {
            rows: self.rows,
            cols: self.cols,
            resolution: self.resolution,
            center: self.center,
        }
    }
}

/// The whole model configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelConfig {
    /// Model identifier (ASCII).
    pub model_id: [u8; MODEL_ID_LEN],
    /// Latent width.
    pub latent_dim: usize,
    /// Context width.
    pub context_dim: usize,
    /// One observation's width (sum of the term sizes).
    pub obs_dim: usize,
    /// Observations in the history fed to the context encoder.
    pub history_len: usize,
    /// Euler steps K.
    pub cfm_steps: usize,
    /// How tau is fed.
    pub tau_encoding: TauEncoding,
    /// Width of the tau encoding.
    pub tau_dim: usize,
    /// Which latents the actor reads.
    pub actor_input: ActorInput,
    /// Map geometry and preprocessing.
    pub map: MapConfig,
    /// Scale from the actor's output to `(vx, vy, wz)`.
    pub action_scale: [f32; ACTION_DIM],
    /// Observation terms in order.
    pub obs_terms: heapless::Vec<ObsTerm, MAX_OBS_TERMS>,
    /// The four networks, indexed by [`NetworkId`].
    pub networks: [NetworkDecl; 4],
}

impl ModelConfig {
    /// The model identifier as text.
    pub fn model_id_str(&self) -> &str {
        let end = self
            .model_id
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(MODEL_ID_LEN);
        core::str::from_utf8(&self.model_id[..end]).unwrap_or("?")
    }

    /// The declared layers of one network.
    pub fn network(&self, id: NetworkId) -> &NetworkDecl {
        &self.networks[id as usize]
    }

    /// Input width of a network, implied by the rest of the configuration.
    pub fn network_input(&self, id: NetworkId) -> usize {
        match id {
            NetworkId::LocalEncoder => self.map.cells(),
            NetworkId::ContextEncoder => self.obs_dim * self.history_len,
            NetworkId::Cfm => self.tau_dim + self.context_dim + self.latent_dim,
            NetworkId::Actor => {
                let latents = match self.actor_input {
                    ActorInput::ContextPredicted => 1,
                    ActorInput::ContextLocalPredicted => 2,
                };
                self.context_dim + latents * self.latent_dim
            }
        }
    }

    /// Required output width of a network.
    pub fn network_output(&self, id: NetworkId) -> usize {
        match id {
            NetworkId::LocalEncoder | NetworkId::Cfm => self.latent_dim,
            NetworkId::ContextEncoder => self.context_dim,
            NetworkId::Actor => ACTION_DIM,
        }
    }

    /// Input width of layer `i` of a network.
    pub fn layer_input(&self, id: NetworkId, i: usize) -> usize {
        if i == 0 {
            self.network_input(id)
        } else {
            self.network(id).layers[i - 1].out_dim
        }
    }

    /// Total multiply-adds of one tick (the CFM counted K times).
    pub fn macs_per_tick(&self) -> u64 {
        let mut total = 0u64;
        for id in NetworkId::ALL {
            let mut macs = 0u64;
            for (i, l) in self.network(id).layers.iter().enumerate() {
                macs += (self.layer_input(id, i) * l.out_dim) as u64;
            }
            if id == NetworkId::Cfm {
                macs *= self.cfm_steps as u64;
            }
            total += macs;
        }
        total
    }

    /// Parses and validates a configuration block, section by section in
    /// block order (the first fault found is the one reported): the
    /// dimensions, the tau encoding, the actor's input and output, the map,
    /// the action scale, the observation terms, the networks, and last the
    /// widths the sections imply together.
    pub fn parse(b: &[u8]) -> Result<Self, LoadError> {
        if b.len() < CONFIG_LEN {
            return Err(LoadError::Truncated {
                what: "configuration block",
                needed: CONFIG_LEN as u64,
                available: b.len() as u64,
            });
        }
        let f = Fields(b);
        let mut model_id = [0u8; MODEL_ID_LEN];
        model_id.copy_from_slice(&b[off::MODEL_ID..off::MODEL_ID + MODEL_ID_LEN]);
        let dims = Dims::parse(&f)?;
        let tau_encoding = parse_tau(&f, dims.tau_dim)?;
        let actor_input = parse_actor_io(&f)?;
        let map = parse_map(&f)?;
        let action_scale = parse_action_scale(&f)?;
        let obs_terms = parse_obs_terms(&f, dims.obs_dim, dims.history_len)?;
        let networks = parse_networks(&f)?;
        let cfg = Self {
            model_id,
            latent_dim: dims.latent_dim,
            context_dim: dims.context_dim,
            obs_dim: dims.obs_dim,
            history_len: dims.history_len,
            cfm_steps: dims.cfm_steps,
            tau_encoding,
            tau_dim: dims.tau_dim,
            actor_input,
            map,
            action_scale,
            obs_terms,
            networks,
        };
        cfg.check_network_widths()?;
        Ok(cfg)
    }

    /// Every network's input within its capacity, and its output the width
    /// the rest of the configuration requires.
    fn check_network_widths(&self) -> Result<(), LoadError> {
        for id in NetworkId::ALL {
            let (what, max) = input_capacity(id);
            within(what, self.network_input(id), max)?;
            let out = self.network(id).out_dim();
            let want = self.network_output(id);
            if out != want {
                return Err(LoadError::Inconsistent {
                    what: match id {
                        NetworkId::LocalEncoder => "local_encoder output (latent_dim)",
                        NetworkId::ContextEncoder => "context_encoder output (context_dim)",
                        NetworkId::Cfm => "cfm output (latent_dim)",
                        NetworkId::Actor => "actor output (action_dim)",
                    },
                    found: out as u64,
                    expected: want as u64,
                });
            }
        }
        Ok(())
    }
}

// The CFM's and the actor's inputs are sums of fields each bounded by its
// own capacity; these sums fit the widest layer input the kernels take.
const _: () = assert!(MAX_TAU_DIM + MAX_CONTEXT + MAX_LATENT <= MAX_WIDTH);
const _: () = assert!(MAX_CONTEXT + 2 * MAX_LATENT <= MAX_WIDTH);

/// The capacity a network's input width is checked against, and the name
/// the error gives it.
fn input_capacity(id: NetworkId) -> (&'static str, usize) {
    match id {
        NetworkId::LocalEncoder => ("local_encoder input width", MAX_MAP_CELLS),
        NetworkId::ContextEncoder => ("context_encoder input width", MAX_HISTORY_INPUT),
        NetworkId::Cfm => ("cfm input width", MAX_WIDTH),
        NetworkId::Actor => ("actor input width", MAX_WIDTH),
    }
}

/// The one capacity check of the block: `value <= max`, else
/// [`LoadError::CapacityExceeded`] naming `what` and the very `max` checked.
fn within(what: &'static str, value: usize, max: usize) -> Result<usize, LoadError> {
    if value > max {
        return Err(LoadError::CapacityExceeded {
            what,
            value: value as u64,
            max: max as u64,
        });
    }
    Ok(value)
}

/// A count or width field: at least 1 ([`LoadError::InvalidField`] for 0)
/// and within its capacity ([`within`]).
fn count(field: &'static str, value: usize, max: usize) -> Result<usize, LoadError> {
    if value == 0 {
        return Err(LoadError::InvalidField { field, value: 0 });
    }
    within(field, value, max)
}

/// The block's bytes with typed, checked field readers (the length was
/// checked once, in [`ModelConfig::parse`]).
struct Fields<'a>(&'a [u8]);

impl Fields<'_> {
    /// A `u16` count or width at `at` ([`count`]).
    fn count(&self, field: &'static str, at: usize, max: usize) -> Result<usize, LoadError> {
        count(field, u16_at(self.0, at) as usize, max)
    }

    /// An `f32` at `at` that must be finite ([`LoadError::InvalidField`]).
    fn finite(&self, field: &'static str, at: usize) -> Result<f32, LoadError> {
        let v = f32_at(self.0, at);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(LoadError::InvalidField {
                field,
                value: v.to_bits() as u64,
            })
        }
    }

    /// An `f32` at `at`: finite first ([`LoadError::InvalidField`]), then
    /// within its plausible range ([`LoadError::OutOfRange`]).
    fn ranged(&self, r: &FloatRange, at: usize) -> Result<f32, LoadError> {
        r.check(self.finite(r.field, at)?)
    }

    /// A `u8` code at `at`.
    fn code(&self, at: usize) -> u8 {
        u8_at(self.0, at)
    }
}

/// The dimensions section.
struct Dims {
    latent_dim: usize,
    context_dim: usize,
    obs_dim: usize,
    history_len: usize,
    cfm_steps: usize,
    tau_dim: usize,
}

impl Dims {
    fn parse(f: &Fields<'_>) -> Result<Self, LoadError> {
        Ok(Self {
            latent_dim: f.count("latent_dim", off::LATENT_DIM, MAX_LATENT)?,
            context_dim: f.count("context_dim", off::CONTEXT_DIM, MAX_CONTEXT)?,
            obs_dim: f.count("obs_dim", off::OBS_DIM, MAX_OBS)?,
            history_len: f.count("history_len", off::HISTORY_LEN, MAX_HISTORY)?,
            cfm_steps: f.count("cfm_steps", off::CFM_STEPS, MAX_CFM_STEPS)?,
            tau_dim: f.count("tau_dim", off::TAU_DIM, MAX_TAU_DIM)?,
        })
    }
}

/// The tau encoding, consistent with `tau_dim`.
fn parse_tau(f: &Fields<'_>, tau_dim: usize) -> Result<TauEncoding, LoadError> {
    match f.code(off::TAU_ENCODING) {
        0 if tau_dim != 1 => Err(LoadError::Inconsistent {
            what: "tau_dim for scalar tau encoding",
            found: tau_dim as u64,
            expected: 1,
        }),
        0 => Ok(TauEncoding::Scalar),
        1 if !tau_dim.is_multiple_of(2) => Err(LoadError::InvalidField {
            field: "tau_dim",
            value: tau_dim as u64,
        }),
        1 => Ok(TauEncoding::Sinusoidal {
            max_period: f.ranged(&ranges::TAU_MAX_PERIOD, off::TAU_MAX_PERIOD)?,
        }),
        v => Err(LoadError::InvalidField {
            field: "tau_encoding",
            value: v as u64,
        }),
    }
}

/// The actor's input code, and its output width (always [`ACTION_DIM`]).
fn parse_actor_io(f: &Fields<'_>) -> Result<ActorInput, LoadError> {
    let actor_input = match f.code(off::ACTOR_INPUT) {
        0 => ActorInput::ContextPredicted,
        1 => ActorInput::ContextLocalPredicted,
        v => {
            return Err(LoadError::InvalidField {
                field: "actor_input",
                value: v as u64,
            })
        }
    };
    let action_dim = u16_at(f.0, off::ACTION_DIM) as usize;
    if action_dim != ACTION_DIM {
        return Err(LoadError::Inconsistent {
            what: "action_dim",
            found: action_dim as u64,
            expected: ACTION_DIM as u64,
        });
    }
    Ok(actor_input)
}

/// The map section: geometry, unknown-cell policy, clip and scale.
fn parse_map(f: &Fields<'_>) -> Result<MapConfig, LoadError> {
    let rows = f.count("map_rows", off::MAP_ROWS, MAX_MAP_CELLS)?;
    let cols = f.count("map_cols", off::MAP_COLS, MAX_MAP_CELLS)?;
    within("map_rows * map_cols", rows * cols, MAX_MAP_CELLS)?;
    let unknown = match f.code(off::UNKNOWN_POLICY) {
        0 => UnknownPolicy::Fill(f.ranged(&ranges::UNKNOWN_FILL, off::UNKNOWN_FILL)?),
        v => {
            return Err(LoadError::InvalidField {
                field: "unknown_policy",
                value: v as u64,
            })
        }
    };
    let clip_lo = f.ranged(&ranges::HEIGHT_CLIP_LO, off::HEIGHT_CLIP_LO)?;
    let clip_hi = f.ranged(&ranges::HEIGHT_CLIP_HI, off::HEIGHT_CLIP_HI)?;
    if clip_lo.partial_cmp(&clip_hi) != Some(core::cmp::Ordering::Less) {
        return Err(LoadError::InvalidField {
            field: "height_clip_hi",
            value: clip_hi.to_bits() as u64,
        });
    }
    Ok(MapConfig {
        rows,
        cols,
        resolution: f.ranged(&ranges::MAP_RESOLUTION, off::MAP_RESOLUTION)?,
        center: [
            f.ranged(&ranges::MAP_CENTER_X, off::MAP_CENTER_X)?,
            f.ranged(&ranges::MAP_CENTER_Y, off::MAP_CENTER_Y)?,
        ],
        unknown,
        clip: [clip_lo, clip_hi],
        scale: f.ranged(&ranges::HEIGHT_SCALE, off::HEIGHT_SCALE)?,
    })
}

/// The scale of each action component.
fn parse_action_scale(f: &Fields<'_>) -> Result<[f32; ACTION_DIM], LoadError> {
    let mut action_scale = [0f32; ACTION_DIM];
    for (i, s) in action_scale.iter_mut().enumerate() {
        *s = f.ranged(&ranges::ACTION_SCALE, off::ACTION_SCALE + 4 * i)?;
    }
    Ok(action_scale)
}

/// The observation terms, their widths summing to `obs_dim`, and the
/// history they make within the context encoder's capacity.
fn parse_obs_terms(
    f: &Fields<'_>,
    obs_dim: usize,
    history_len: usize,
) -> Result<heapless::Vec<ObsTerm, MAX_OBS_TERMS>, LoadError> {
    let n_terms = f.count("n_obs_terms", off::N_OBS_TERMS, MAX_OBS_TERMS)?;
    let mut obs_terms = heapless::Vec::new();
    let mut obs_sum = 0usize;
    for t in 0..n_terms {
        let at = off::OBS_TERMS + t * off::OBS_TERM_LEN;
        let code = u16_at(f.0, at);
        let kind = ObsTermKind::from_code(code).ok_or(LoadError::InvalidField {
            field: "obs_term.kind",
            value: code as u64,
        })?;
        let size = u16_at(f.0, at + 2) as usize;
        if size != kind.size() {
            return Err(LoadError::Inconsistent {
                what: "obs_term.size",
                found: size as u64,
                expected: kind.size() as u64,
            });
        }
        let term = ObsTerm {
            kind,
            size,
            scale: f.ranged(&ranges::OBS_SCALE, at + 4)?,
            clip: f.ranged(&ranges::OBS_CLIP, at + 8)?,
        };
        obs_sum += size;
        // Capacity is MAX_OBS_TERMS and t < n_terms <= MAX_OBS_TERMS.
        let _ = obs_terms.push(term);
    }
    if obs_sum != obs_dim {
        return Err(LoadError::Inconsistent {
            what: "obs_dim (sum of obs_term sizes)",
            found: obs_dim as u64,
            expected: obs_sum as u64,
        });
    }
    within(
        "obs_dim * history_len",
        obs_dim * history_len,
        MAX_HISTORY_INPUT,
    )?;
    Ok(obs_terms)
}

/// The four network descriptors: layer counts, widths and activations.
fn parse_networks(f: &Fields<'_>) -> Result<[NetworkDecl; 4], LoadError> {
    let mut networks: [NetworkDecl; 4] = core::array::from_fn(|_| NetworkDecl {
        layers: heapless::Vec::new(),
    });
    for id in NetworkId::ALL {
        let at = off::NETWORKS + id as usize * off::NET_DESC_LEN;
        let n_layers = count("n_layers", f.code(at) as usize, MAX_LAYERS)?;
        for l in 0..n_layers {
            let la = at + 4 + l * off::LAYER_LEN;
            let out_dim = f.count("layer out_dim", la, MAX_WIDTH)?;
            let code = f.code(la + 2);
            let activation = Activation::from_code(code).ok_or(LoadError::InvalidField {
                field: "layer activation",
                value: code as u64,
            })?;
            // Capacity is MAX_LAYERS and l < n_layers <= MAX_LAYERS.
            let _ = networks[id as usize].layers.push(LayerDecl {
                out_dim,
                activation,
            });
        }
    }
    Ok(networks)
}
