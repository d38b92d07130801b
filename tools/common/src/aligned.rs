//! An 8-byte-aligned byte buffer: [`dreamflow_core::WeightFile::parse`]
//! borrows tensors in place and refuses a buffer that does not start on
//! an 8-byte boundary, which a `Vec<u8>` does not promise.

/// Bytes stored in `u64` words, so the start is 8-byte aligned as
/// [`dreamflow_core::WeightFile::parse`] requires.
#[derive(Clone, Debug)]
pub struct AlignedBuf {
    words: Vec<u64>,
    len: usize,
}

impl AlignedBuf {
    /// Copies bytes into an aligned buffer.
    pub fn new(bytes: &[u8]) -> Self {
        let mut words = vec![0u64; bytes.len().div_ceil(8)];
        for (w, chunk) in words.iter_mut().zip(bytes.chunks(8)) {
            let mut a = [0u8; 8];
            a[..chunk.len()].copy_from_slice(chunk);
            *w = u64::from_le_bytes(a);
        }
        Self {
            words,
            len: bytes.len(),
        }
    }

    /// Reads a file into an aligned buffer.
    pub fn read(path: impl AsRef<std::path::Path>) -> std::io::Result<Self> {
        Ok(Self::new(&std::fs::read(path)?))
    }

    /// The bytes.
    pub fn bytes(&self) -> &[u8] {
        let all: &[u8] = bytemuck::cast_slice(&self.words);
        &all[..self.len]
    }
}
