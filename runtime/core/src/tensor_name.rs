//! Tensor names as the weight file stores them: fixed-size, `Copy`, built
//! and compared without allocating, so errors can carry them.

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
