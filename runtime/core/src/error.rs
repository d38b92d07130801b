//! Typed errors of the core. Every failure names the facts: which tensor,
//! which shapes, which byte offset. Errors are plain `Copy` values: building
//! one never allocates.

use core::fmt;

/// Maximum length of a tensor name in the weight file (bytes).
pub const NAME_LEN: usize = 48;

/// A tensor name as stored in the weight file (ASCII, at most 48 bytes).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct TensorName {
    bytes: [u8; NAME_LEN],
    len: u8,
}

impl TensorName {
    /// Builds a name from bytes; longer input is truncated to [`NAME_LEN`].
    pub fn from_bytes(src: &[u8]) -> Self {
        let mut bytes = [0u8; NAME_LEN];
        let len = src.len().min(NAME_LEN);
        bytes[..len].copy_from_slice(&src[..len]);
        Self {
            bytes,
            len: len as u8,
        }
    }

    /// Builds `"{net}.{layer}.{suffix}"` without allocating.
    pub fn layer(net: &str, layer: usize, suffix: &str) -> Self {
        let mut w = NameWriter {
            name: Self::from_bytes(b""),
        };
        let _ = fmt::write(&mut w, format_args!("{net}.{layer}.{suffix}"));
        w.name
    }

    /// The name as a string (non-UTF-8 bytes render as `?`).
    pub fn as_str(&self) -> &str {
        core::str::from_utf8(&self.bytes[..self.len as usize]).unwrap_or("?")
    }

    /// The raw bytes of the name.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len as usize]
    }
}

struct NameWriter {
    name: TensorName,
}

impl fmt::Write for NameWriter {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let len = self.name.len as usize;
        let take = s.len().min(NAME_LEN - len);
        self.name.bytes[len..len + take].copy_from_slice(&s.as_bytes()[..take]);
        self.name.len += take as u8;
        Ok(())
    }
}

impl fmt::Debug for TensorName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl fmt::Display for TensorName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A tensor shape: rank 1 (`[n]`) or rank 2 (`[rows, cols]`).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Shape {
    /// Number of dimensions (1 or 2).
    pub rank: u8,
    /// Dimensions; unused ones are 1.
    pub dims: [u32; 2],
}

impl Shape {
    /// A vector shape `[n]`.
    pub const fn vector(n: usize) -> Self {
        Self {
            rank: 1,
            dims: [n as u32, 1],
        }
    }
    /// A matrix shape `[rows, cols]`.
    pub const fn matrix(rows: usize, cols: usize) -> Self {
        Self {
            rank: 2,
            dims: [rows as u32, cols as u32],
        }
    }
    /// Number of elements.
    pub fn elements(&self) -> u64 {
        self.dims[0] as u64 * self.dims[1] as u64
    }
}

impl fmt::Debug for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.rank {
            1 => write!(f, "[{}]", self.dims[0]),
            _ => write!(f, "[{}, {}]", self.dims[0], self.dims[1]),
        }
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self, f)
    }
}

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
