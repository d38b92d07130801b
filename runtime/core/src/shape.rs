//! Tensor shapes as the weight file stores them: rank 1 or 2, `Copy`.

use core::fmt;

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
