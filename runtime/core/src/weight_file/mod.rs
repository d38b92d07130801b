//! The `.dfw` weight file: header, configuration block, tensor table and
//! data region, parsed from a borrowed byte slice without allocation or
//! copying. The byte-by-byte description is `docs/weight-file.md`; the
//! offsets live in [`layout`]. Tensor data is borrowed in place, so the
//! buffer must be 8-byte aligned (every tensor starts on a 64-byte file
//! offset).

mod bytes;
pub mod config;
pub mod crc32;
pub mod layout;

use bytes::{u16_at, u32_at, u64_at, u8_at};
use layout::{entry, header as hdr, Dtype};

pub use config::{LayerDecl, MapConfig, ModelConfig, NetworkDecl, ObsTerm};

use crate::error::LoadError;
use crate::shape::Shape;
use crate::tensor_name::{TensorName, NAME_LEN};

/// One tensor of the table, its bytes borrowed from the file.
#[derive(Clone, Copy, Debug)]
pub struct TensorRef<'a> {
    /// Name, e.g. `cfm.0.weight`.
    pub name: TensorName,
    /// Storage type.
    pub dtype: Dtype,
    /// Shape (`[out, in]` for weights, `[out]` for biases).
    pub shape: Shape,
    /// Raw little-endian element bytes (`shape.elements() * dtype.size()`).
    pub data: &'a [u8],
    /// Per-row f32 scales for int8 tensors, raw bytes (`4 * rows`).
    pub scales: Option<&'a [u8]>,
}

/// A parsed, checksum-verified weight file.
#[derive(Clone, Debug)]
pub struct WeightFile<'a> {
    bytes: &'a [u8],
    /// Format version `(major, minor)`.
    pub version: (u16, u16),
    /// Header flags (see [`layout::FLAG_TRAINED`]).
    pub flags: u32,
    /// Stored CRC-32.
    pub crc32: u32,
    /// The model configuration.
    pub config: ModelConfig,
    table_offset: usize,
    tensor_count: usize,
    data_offset: u64,
}

impl<'a> WeightFile<'a> {
    /// Parses a whole file: header, checksum, configuration, tensor table
    /// (bounds, alignment, duplicate names). Tensor values are checked for
    /// finiteness when a model binds them ([`crate::Policy::new`]).
    pub fn parse(bytes: &'a [u8]) -> Result<Self, LoadError> {
        if cfg!(target_endian = "big") {
            return Err(LoadError::BigEndianTarget);
        }
        if !(bytes.as_ptr() as usize).is_multiple_of(8) {
            return Err(LoadError::MisalignedBuffer);
        }
        let avail = bytes.len() as u64;
        if bytes.len() < layout::HEADER_LEN {
            return Err(LoadError::Truncated {
                what: "header",
                needed: layout::HEADER_LEN as u64,
                available: avail,
            });
        }
        if bytes[hdr::MAGIC..hdr::MAGIC + 8] != layout::MAGIC {
            return Err(LoadError::BadMagic);
        }
        let major = u16_at(bytes, hdr::VERSION_MAJOR);
        let minor = u16_at(bytes, hdr::VERSION_MINOR);
        if major != layout::VERSION_MAJOR || minor > layout::VERSION_MINOR {
            return Err(LoadError::UnsupportedVersion { major, minor });
        }
        let header_len = u32_at(bytes, hdr::HEADER_LEN);
        if header_len as usize != layout::HEADER_LEN {
            return Err(LoadError::InvalidField {
                field: "header_len",
                value: header_len as u64,
            });
        }
        let file_len = u64_at(bytes, hdr::FILE_LEN);
        if file_len > avail {
            return Err(LoadError::Truncated {
                what: "file (header file_len)",
                needed: file_len,
                available: avail,
            });
        }
        if file_len < layout::HEADER_LEN as u64 {
            return Err(LoadError::InvalidField {
                field: "file_len",
                value: file_len,
            });
        }
        let bytes = &bytes[..file_len as usize];
        let stored = u32_at(bytes, hdr::CRC32);
        let mut crc = crc32::Crc32::new();
        crc.update(&bytes[..hdr::CRC32]);
        crc.update(&bytes[layout::HEADER_LEN..]);
        let computed = crc.finish();
        if stored != computed {
            return Err(LoadError::ChecksumMismatch { stored, computed });
        }
        let flags = u32_at(bytes, hdr::FLAGS);
        if flags & !layout::FLAG_TRAINED != 0 {
            return Err(LoadError::InvalidField {
                field: "flags",
                value: flags as u64,
            });
        }

        let config_offset = u32_at(bytes, hdr::CONFIG_OFFSET) as u64;
        let config_len = u32_at(bytes, hdr::CONFIG_LEN) as u64;
        if config_offset != layout::HEADER_LEN as u64 {
            return Err(LoadError::InvalidField {
                field: "config_offset",
                value: config_offset,
            });
        }
        if config_len != layout::CONFIG_LEN as u64 {
            return Err(LoadError::InvalidField {
                field: "config_len",
                value: config_len,
            });
        }
        let config_end = config_offset + config_len;
        if config_end > file_len {
            return Err(LoadError::Truncated {
                what: "configuration block",
                needed: config_end,
                available: file_len,
            });
        }
        let config = ModelConfig::parse(&bytes[config_offset as usize..config_end as usize])?;

        let table_offset = u32_at(bytes, hdr::TABLE_OFFSET) as u64;
        let tensor_count = u32_at(bytes, hdr::TENSOR_COUNT) as u64;
        if table_offset < config_end || !table_offset.is_multiple_of(8) {
            return Err(LoadError::InvalidField {
                field: "table_offset",
                value: table_offset,
            });
        }
        if tensor_count as usize > layout::MAX_TENSORS {
            return Err(LoadError::CapacityExceeded {
                what: "tensor_count",
                value: tensor_count,
                max: layout::MAX_TENSORS as u64,
            });
        }
        let table_end = table_offset + tensor_count * layout::TENSOR_ENTRY_LEN as u64;
        if table_end > file_len {
            return Err(LoadError::Truncated {
                what: "tensor table",
                needed: table_end,
                available: file_len,
            });
        }
        let data_offset = u64_at(bytes, hdr::DATA_OFFSET);
        if data_offset < table_end
            || !data_offset.is_multiple_of(layout::DATA_ALIGN)
            || data_offset > file_len
        {
            return Err(LoadError::InvalidField {
                field: "data_offset",
                value: data_offset,
            });
        }
        let file = Self {
            bytes,
            version: (major, minor),
            flags,
            crc32: stored,
            config,
            table_offset: table_offset as usize,
            tensor_count: tensor_count as usize,
            data_offset,
        };
        for i in 0..file.tensor_count {
            let t = file.entry(i)?;
            for j in 0..i {
                if file.entry(j)?.name == t.name {
                    return Err(LoadError::DuplicateTensor { tensor: t.name });
                }
            }
        }
        Ok(file)
    }

    /// True when the header says the weights come from training.
    pub fn is_trained(&self) -> bool {
        self.flags & layout::FLAG_TRAINED != 0
    }

    /// Number of tensors in the table.
    pub fn tensor_count(&self) -> usize {
        self.tensor_count
    }

    /// Total file length in bytes.
    pub fn len(&self) -> usize {
        self.bytes.len()
    }

    /// True for a file of zero bytes (never, once parsed).
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// The `i`-th tensor-table entry, with its bounds checked.
    pub fn entry(&self, i: usize) -> Result<TensorRef<'a>, LoadError> {
        if i >= self.tensor_count {
            return Err(LoadError::InvalidField {
                field: "tensor index",
                value: i as u64,
            });
        }
        let at = self.table_offset + i * layout::TENSOR_ENTRY_LEN;
        let e = &self.bytes[at..at + layout::TENSOR_ENTRY_LEN];
        let raw_name = &e[entry::NAME..entry::NAME + NAME_LEN];
        let name_len = raw_name.iter().position(|&b| b == 0).unwrap_or(NAME_LEN);
        let name_bytes = &raw_name[..name_len];
        if name_len == 0
            || !name_bytes.iter().all(|b| b.is_ascii_graphic())
            || raw_name[name_len..].iter().any(|&b| b != 0)
        {
            return Err(LoadError::BadTensorName { index: i as u32 });
        }
        let name = TensorName::from_bytes(name_bytes);
        let code = u8_at(e, entry::DTYPE);
        let dtype = Dtype::from_code(code).ok_or(LoadError::DtypeMismatch {
            tensor: name,
            found: code,
        })?;
        let rank = u8_at(e, entry::RANK);
        let d0 = u32_at(e, entry::DIM0);
        let d1 = u32_at(e, entry::DIM1);
        if !(rank == 1 || rank == 2) || (rank == 1 && d1 != 1) {
            return Err(LoadError::InvalidField {
                field: "tensor rank",
                value: rank as u64,
            });
        }
        let shape = Shape {
            rank,
            dims: [d0, d1],
        };
        let offset = u64_at(e, entry::DATA_OFFSET);
        let len = u64_at(e, entry::DATA_LEN);
        let want = shape
            .elements()
            .checked_mul(dtype.size())
            .ok_or(LoadError::BadTensorData {
                tensor: name,
                offset,
                len,
            })?;
        let data = self.region(name, offset, len, want)?;
        let scale_offset = u64_at(e, entry::SCALE_OFFSET);
        let scales = match dtype {
            Dtype::I8 => Some(self.region(name, scale_offset, d0 as u64 * 4, d0 as u64 * 4)?),
            _ if scale_offset != 0 => {
                return Err(LoadError::BadTensorData {
                    tensor: name,
                    offset: scale_offset,
                    len: 0,
                })
            }
            _ => None,
        };
        Ok(TensorRef {
            name,
            dtype,
            shape,
            data,
            scales,
        })
    }

    fn region(
        &self,
        name: TensorName,
        offset: u64,
        len: u64,
        want: u64,
    ) -> Result<&'a [u8], LoadError> {
        let bad = LoadError::BadTensorData {
            tensor: name,
            offset,
            len,
        };
        let end = offset.checked_add(len).ok_or(bad)?;
        if len != want
            || offset < self.data_offset
            || !offset.is_multiple_of(layout::DATA_ALIGN)
            || end > self.bytes.len() as u64
        {
            return Err(bad);
        }
        Ok(&self.bytes[offset as usize..end as usize])
    }

    /// Finds a tensor by name.
    pub fn tensor(&self, name: &TensorName) -> Result<TensorRef<'a>, LoadError> {
        for i in 0..self.tensor_count {
            let t = self.entry(i)?;
            if t.name == *name {
                return Ok(t);
            }
        }
        Err(LoadError::MissingTensor { tensor: *name })
    }
}
