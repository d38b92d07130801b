//! Bit-exact replay of a flight-recorder log: the recorded inputs are fed,
//! step by step and with the recorded clock, to a fresh [`Controller`]
//! built from the logged configuration and the given weights; every output
//! (mode, command, policy action, status, reasons) must equal the recorded
//! one bit for bit. The first divergence is reported with its tick and
//! field. Same binary and same kernel path give the same bits; the header
//! names the kernel path that ran.
//!
//! Before anything is replayed the whole log is checked ([`verify`]): the
//! header's CRC, every record's CRC, the sequence (ticks from 0, each the
//! previous plus one: a gap or a duplicate is reported as such), and the
//! end record (present, its count, last tick and digest matching). A log
//! that fails is an error ([`ReplayError`]), never a divergence or a
//! success.

use crate::config::{Config, ConfigError};
use crate::controller::{Controller, StepOutput};
use crate::recorder::{decode, record_tick, DecodeError, EndRecord, LogHeader, END_LEN};
use dreamflow_core::weight_file::crc32::crc32;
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
    /// The log ends inside a record or inside its end record.
    Truncated {
        /// Whole records before the cut.
        records: u64,
        /// Bytes of the partial record or end record.
        trailing: usize,
    },
    /// The log ends on a record boundary without its end record (the
    /// recorder did not finish: killed, or its device failed).
    MissingEnd {
        /// Records in the log.
        records: u64,
    },
    /// Records are missing between two ticks (or before the first).
    Gap {
        /// Tick of the record before the gap (`None`: the log's start).
        after: Option<u64>,
        /// Tick of the record after it.
        next: u64,
    },
    /// A record's tick repeats (or goes back to) an earlier one.
    Duplicate {
        /// Record index.
        record: u64,
        /// Its tick.
        tick: u64,
        /// The tick before it.
        after: u64,
    },
    /// The end record disagrees with the log (which field).
    EndMismatch(&'static str),
    /// The recorder dropped records (ring overruns), as its end record says.
    Dropped(u64),
    /// The logged configuration does not validate.
    Config(ConfigError),
    /// The weight file was refused.
    Weights(LoadError),
    /// The logged kernel path is unknown or unsupported here.
    Kernels(String),
}

impl ReplayError {
    /// True for damage to the log itself (truncated, missing end record,
    /// gap, duplicate, bad CRC), as opposed to a setup problem.
    pub fn is_integrity(&self) -> bool {
        !matches!(self, Self::Config(_) | Self::Weights(_) | Self::Kernels(_))
    }
}

impl fmt::Display for ReplayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Log(Some(i), e) => write!(f, "damaged log: record {i}: {e}"),
            Self::Log(None, e) => write!(f, "damaged log: header: {e}"),
            Self::Truncated { records, trailing } => write!(
                f,
                "truncated log: {trailing} bytes of a partial record after record {records}"
            ),
            Self::MissingEnd { records } => write!(
                f,
                "incomplete log: no end record after {records} records (the recorder did not finish)"
            ),
            Self::Gap { after: Some(a), next } => {
                write!(f, "gap in the log: tick {next} follows tick {a}")
            }
            Self::Gap { after: None, next } => {
                write!(f, "gap in the log: it starts at tick {next}, not 0")
            }
            Self::Duplicate { record, tick, after } => write!(
                f,
                "duplicate in the log: record {record} has tick {tick} after tick {after}"
            ),
            Self::EndMismatch(what) => write!(f, "damaged log: the end record's {what} does not match"),
            Self::Dropped(n) => write!(
                f,
                "incomplete log: the recorder dropped {n} records (ring overrun)"
            ),
            Self::Config(e) => write!(f, "logged configuration: {e}"),
            Self::Weights(e) => write!(f, "weights: {e}"),
            Self::Kernels(k) => write!(f, "kernel path `{k}` unknown or unsupported on this CPU"),
        }
    }
}

impl std::error::Error for ReplayError {}

/// A log that passed [`verify`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VerifiedLog {
    /// Its header.
    pub header: LogHeader,
    /// Where the records start.
    pub records_at: usize,
    /// Records.
    pub records: u64,
    /// Its end record.
    pub end: EndRecord,
}

/// Checks a whole log without replaying it: header, every record's CRC,
/// the sequence, the end record.
pub fn verify(log: &[u8]) -> Result<VerifiedLog, ReplayError> {
    let (header, records_at) = LogHeader::parse(log).map_err(|e| ReplayError::Log(None, e))?;
    let len = header.record_len as usize;
    let cells = header.map_cells as usize;
    let mut at = records_at;
    let mut records = 0u64;
    let mut prev: Option<u64> = None;
    loop {
        let rest = &log[at..];
        if rest.is_empty() {
            return Err(ReplayError::MissingEnd { records });
        }
        if EndRecord::looks_like(rest) {
            if rest.len() < END_LEN {
                return Err(ReplayError::Truncated {
                    records,
                    trailing: rest.len(),
                });
            }
            let end = EndRecord::parse(rest).map_err(|e| ReplayError::Log(Some(records), e))?;
            if end.digest != crc32(&log[..at]) {
                return Err(ReplayError::EndMismatch("digest"));
            }
            if end.records != records {
                return Err(ReplayError::EndMismatch("record count"));
            }
            if end.last_tick != prev.unwrap_or(u64::MAX) {
                return Err(ReplayError::EndMismatch("last tick"));
            }
            if end.dropped != 0 {
                return Err(ReplayError::Dropped(end.dropped));
            }
            return Ok(VerifiedLog {
                header,
                records_at,
                records,
                end,
            });
        }
        if rest.len() < len {
            return Err(ReplayError::Truncated {
                records,
                trailing: rest.len(),
            });
        }
        decode(&rest[..len], cells).map_err(|e| ReplayError::Log(Some(records), e))?;
        let tick = record_tick(rest).unwrap_or(0);
        match prev {
            None if tick != 0 => {
                return Err(ReplayError::Gap {
                    after: None,
                    next: tick,
                })
            }
            Some(p) if tick <= p => {
                return Err(ReplayError::Duplicate {
                    record: records,
                    tick,
                    after: p,
                })
            }
            Some(p) if tick != p + 1 => {
                return Err(ReplayError::Gap {
                    after: Some(p),
                    next: tick,
                })
            }
            _ => {}
        }
        prev = Some(tick);
        records += 1;
        at += len;
    }
}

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

/// Replays `log` with the weight file `weights` (8-byte aligned bytes),
/// after [`verify`] passed.
pub fn replay(log: &[u8], weights: &[u8]) -> Result<ReplayReport, ReplayError> {
    let v = verify(log)?;
    let header = &v.header;
    let cfg = Config::from_toml(&header.config_toml).map_err(ReplayError::Config)?;
    let file = WeightFile::parse(weights).map_err(ReplayError::Weights)?;
    let path = KernelPath::from_name(&header.kernels)
        .filter(|p| p.is_supported())
        .ok_or_else(|| ReplayError::Kernels(header.kernels.clone()))?;
    // Packed at load like the deployed runtime, so the replay computes the
    // same values the recorded loop did.
    let mut arena = vec![0u8; Policy::arena_len_for(&file, path).map_err(ReplayError::Weights)?];
    let policy = Policy::with_arena(&file, path, &mut arena).map_err(ReplayError::Weights)?;
    let mut ctl = Box::new(Controller::new(cfg, policy));
    let cells = header.map_cells as usize;
    let len = header.record_len as usize;
    let mut records = 0u64;
    let mut divergence = None;
    let mut at = v.records_at;
    while records < v.records {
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
