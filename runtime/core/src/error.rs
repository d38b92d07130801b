//! Typed errors of the core. Every failure names the facts: which tensor,
//! which shapes, which byte offset. Errors are plain `Copy` values: building
//! one never allocates. The [`TensorName`] and [`Shape`] they carry live in
//! their own modules (`tensor_name.rs`, `shape.rs`) and are re-exported
//! here, so `dreamflow_core::error::{Shape, TensorName}` keep working.

use core::fmt;

pub use crate::shape::Shape;
pub use crate::tensor_name::{TensorName, NAME_LEN};

/// Why a weight file was refused at load.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LoadError {
    /// The file is shorter than a structure it must contain.
    Truncated {
        /// What was being read.
        what: &'static str,
        /// Bytes needed from the start of the file.
        needed: u64,
        /// Bytes available.
        available: u64,
    },
    /// The first 8 bytes are not `DFWEIGHT`.
    BadMagic,
    /// The format version is not one this runtime reads.
    UnsupportedVersion {
        /// Major version in the file.
        major: u16,
        /// Minor version in the file.
        minor: u16,
    },
    /// The stored CRC-32 does not match the bytes.
    ChecksumMismatch {
        /// CRC-32 stored in the header.
        stored: u32,
        /// CRC-32 computed over the file.
        computed: u32,
    },
    /// The byte buffer does not start on an 8-byte boundary.
    MisalignedBuffer,
    /// The core runs on little-endian targets only.
    BigEndianTarget,
    /// A header or configuration field holds a value the format forbids.
    InvalidField {
        /// Field name, as in `docs/weight-file.md`.
        field: &'static str,
        /// The value found.
        value: u64,
    },
    /// A configuration value is finite but outside its plausible range
    /// (`docs/weight-file.md`, "Plausible ranges").
    OutOfRange {
        /// Field name, as in `docs/weight-file.md`.
        field: &'static str,
        /// The value found, as `f32::to_bits` (see [`LoadError::value`]).
        bits: u32,
        /// The accepted range with its unit, for example `[0.01, 1] m`.
        range: &'static str,
    },
    /// A configuration value exceeds a compile-time capacity.
    CapacityExceeded {
        /// What overflowed, as in `docs/weight-file.md`.
        what: &'static str,
        /// The value the file asks for.
        value: u64,
        /// The runtime's capacity.
        max: u64,
    },
    /// Two configuration values disagree (for example an encoder output and
    /// the latent width).
    Inconsistent {
        /// What disagrees.
        what: &'static str,
        /// The value found.
        found: u64,
        /// The value required by the rest of the configuration.
        expected: u64,
    },
    /// A tensor the configuration requires is absent.
    MissingTensor {
        /// The missing tensor.
        tensor: TensorName,
    },
    /// A tensor appears twice in the table.
    DuplicateTensor {
        /// The repeated tensor.
        tensor: TensorName,
    },
    /// A tensor's name is empty or not printable ASCII.
    BadTensorName {
        /// Index in the tensor table.
        index: u32,
    },
    /// A tensor in the file is not used by the configuration.
    UnexpectedTensor {
        /// The extra tensor.
        tensor: TensorName,
    },
    /// A tensor has a shape other than the configuration implies.
    ShapeMismatch {
        /// The tensor.
        tensor: TensorName,
        /// Shape the runtime expects from the configuration.
        expected: Shape,
        /// Shape stored in the file.
        found: Shape,
    },
    /// A tensor's dtype is not allowed there (biases and scales are f32).
    DtypeMismatch {
        /// The tensor.
        tensor: TensorName,
        /// Dtype code stored in the file.
        found: u8,
    },
    /// A tensor's data lies outside the file, overlaps the tables, has the
    /// wrong length or is not aligned.
    BadTensorData {
        /// The tensor.
        tensor: TensorName,
        /// Offset stored in the file.
        offset: u64,
        /// Length stored in the file.
        len: u64,
    },
    /// A tensor holds NaN or infinity (or an int8 scale is not positive).
    NonFiniteWeight {
        /// The tensor.
        tensor: TensorName,
        /// Element index of the first bad value.
        index: u64,
    },
}

impl LoadError {
    /// The out-of-range value of [`LoadError::OutOfRange`], if that is the error.
    pub fn value(&self) -> Option<f32> {
        match *self {
            Self::OutOfRange { bits, .. } => Some(f32::from_bits(bits)),
            _ => None,
        }
    }
}

impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Truncated {
                what,
                needed,
                available,
            } => write!(
                f,
                "weight file truncated: {what} needs {needed} bytes, file has {available}"
            ),
            Self::BadMagic => write!(f, "not a DreamFlow weight file (bad magic)"),
            Self::UnsupportedVersion { major, minor } => {
                write!(f, "unsupported weight-file version {major}.{minor}")
            }
            Self::ChecksumMismatch { stored, computed } => write!(
                f,
                "checksum mismatch: stored {stored:#010x}, computed {computed:#010x}"
            ),
            Self::MisalignedBuffer => write!(f, "weight buffer is not 8-byte aligned"),
            Self::BigEndianTarget => write!(f, "the runtime needs a little-endian target"),
            Self::InvalidField { field, value } => {
                write!(f, "invalid value {value} for field `{field}`")
            }
            Self::OutOfRange { field, bits, range } => write!(
                f,
                "field `{field}` = {} is outside its range {range}",
                f32::from_bits(bits)
            ),
            Self::CapacityExceeded { what, value, max } => {
                write!(f, "{what} = {value} exceeds the runtime capacity {max}")
            }
            Self::Inconsistent {
                what,
                found,
                expected,
            } => write!(f, "inconsistent {what}: found {found}, expected {expected}"),
            Self::MissingTensor { tensor } => write!(f, "missing tensor `{tensor}`"),
            Self::DuplicateTensor { tensor } => write!(f, "duplicate tensor `{tensor}`"),
            Self::BadTensorName { index } => write!(f, "tensor #{index} has an invalid name"),
            Self::UnexpectedTensor { tensor } => {
                write!(f, "unexpected tensor `{tensor}` (not used by the configuration)")
            }
            Self::ShapeMismatch {
                tensor,
                expected,
                found,
            } => write!(
                f,
                "tensor `{tensor}`: runtime expects shape {expected}, file has {found}"
            ),
            Self::DtypeMismatch { tensor, found } => {
                write!(f, "tensor `{tensor}`: dtype code {found} not allowed here")
            }
            Self::BadTensorData {
                tensor,
                offset,
                len,
            } => write!(
                f,
                "tensor `{tensor}`: data at offset {offset} length {len} is out of bounds, misaligned or of the wrong size"
            ),
            Self::NonFiniteWeight { tensor, index } => {
                write!(f, "tensor `{tensor}`: non-finite or invalid value at element {index}")
            }
        }
    }
}

/// Why a stage call was refused (wrong caller-supplied lengths). The tick
/// itself never fails: see [`crate::TickStatus`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StageError {
    /// An input or output slice has the wrong length.
    Length {
        /// Which argument.
        what: &'static str,
        /// The length the model needs.
        expected: usize,
        /// The length given.
        found: usize,
    },
}

impl fmt::Display for StageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Length {
                what,
                expected,
                found,
            } => write!(f, "{what}: expected length {expected}, got {found}"),
        }
    }
}

/// Checks a slice length, returning [`StageError::Length`] on mismatch.
pub(crate) fn check_len(
    what: &'static str,
    found: usize,
    expected: usize,
) -> Result<(), StageError> {
    if found == expected {
        Ok(())
    } else {
        Err(StageError::Length {
            what,
            expected,
            found,
        })
    }
}
