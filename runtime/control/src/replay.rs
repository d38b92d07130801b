//! Bit-exact replay of a flight-recorder log: the recorded inputs are fed,
//! step by step and with the recorded clock, to a fresh [`Controller`]
//! built from the logged configuration and the given weights; every output
//! (mode, command, policy action, status, reasons) must equal the recorded
//! one bit for bit. The first divergence is reported with its tick and
//! field. Same binary and same kernel path give the same bits; the header
//! names the kernel path that ran.

use crate::config::{Config, ConfigError};
use crate::controller::{Controller, StepOutput};
use crate::recorder::{decode, DecodeError, LogHeader};
use dreamflow_core::{KernelPath, LoadError, Policy, WeightFile};
use std::fmt;

/// The first difference between the log and the replay.
#[derive(Clone, Debug, PartialEq)]
pub struct Divergence {
    /// Tick of the first differing record.
    pub tick: u64,
    /// The first differing field.
    pub field: &'static str,
    /// Recorded output.
    pub recorded: StepOutput,
    /// Replayed output.
    pub replayed: StepOutput,
}

/// Outcome of a replay.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayReport {
    /// Records replayed.
    pub records: u64,
    /// Whether the weight file's CRC-32 equals the logged one.
    pub same_weights: bool,
    /// The first divergence, if any.
    pub divergence: Option<Divergence>,
}

/// Why a replay could not run.
#[derive(Debug)]
pub enum ReplayError {
    /// Bad log bytes (record index when known).
    Log(Option<u64>, DecodeError),
    /// The logged configuration does not validate.
    Config(ConfigError),
    /// The weight file was refused.
    Weights(LoadError),
    /// The logged kernel path is unknown or unsupported here.
    Kernels(String),
}

impl fmt::Display for ReplayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Log(Some(i), e) => write!(f, "log record {i}: {e:?}"),
            Self::Log(None, e) => write!(f, "log header: {e:?}"),
            Self::Config(e) => write!(f, "logged configuration: {e}"),
            Self::Weights(e) => write!(f, "weights: {e}"),
            Self::Kernels(k) => write!(f, "kernel path `{k}` unknown or unsupported on this CPU"),
        }
    }
}

impl std::error::Error for ReplayError {}

fn first_difference(a: &StepOutput, b: &StepOutput) -> Option<&'static str> {
    let bits = |v: &[f32; 3]| v.map(f32::to_bits);
    // Upstream first: the policy's outputs, then what safety made of them.
    if a.mode != b.mode {
        Some("mode")
    } else if a.ran_policy != b.ran_policy {
        Some("ran_policy")
    } else if bits(&a.policy_action) != bits(&b.policy_action) {
        Some("policy_action")
    } else if a.status != b.status {
        Some("status")
    } else if bits(&a.command) != bits(&b.command) {
        Some("command")
    } else if a.reasons != b.reasons {
        Some("reasons")
    } else if a.tick != b.tick {
        Some("tick")
    } else {
        None
    }
}

/// Replays `log` with the weight file `weights` (8-byte aligned bytes).
pub fn replay(log: &[u8], weights: &[u8]) -> Result<ReplayReport, ReplayError> {
    let (header, mut at) = LogHeader::parse(log).map_err(|e| ReplayError::Log(None, e))?;
    let cfg = Config::from_toml(&header.config_toml).map_err(ReplayError::Config)?;
    let file = WeightFile::parse(weights).map_err(ReplayError::Weights)?;
    let path = KernelPath::from_name(&header.kernels)
        .filter(|p| p.is_supported())
        .ok_or_else(|| ReplayError::Kernels(header.kernels.clone()))?;
    let policy = Policy::with_path(&file, path).map_err(ReplayError::Weights)?;
    let mut ctl = Box::new(Controller::new(cfg, policy));
    let cells = header.map_cells as usize;
    let len = header.record_len as usize;
    let mut records = 0u64;
    let mut divergence = None;
    while at < log.len() {
        let rec = decode(&log[at..], cells).map_err(|e| ReplayError::Log(Some(records), e))?;
        at += len;
        let out = ctl.step(rec.now_ns, &rec.inputs);
        records += 1;
        if let Some(field) = first_difference(&rec.out, &out) {
            divergence = Some(Divergence {
                tick: rec.out.tick,
                field,
                recorded: rec.out,
                replayed: out,
            });
            break;
        }
    }
    Ok(ReplayReport {
        records,
        same_weights: file.crc32 == header.weights_crc32,
        divergence,
    })
}
