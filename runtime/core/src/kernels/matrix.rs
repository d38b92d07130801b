//! The matrix view every kernel reads: a row-major window into a weight
//! tensor, with a stride so column sub-views of a wider matrix need no copy.

/// A row-major matrix view: element `(j, i)` is `data[j * stride + i]`.
/// Column sub-views of a wider matrix keep the parent's stride.
#[derive(Clone, Copy, Debug)]
pub struct MatRef<'a, T> {
    /// Elements, starting at `(0, 0)` of the view.
    pub data: &'a [T],
    /// Number of rows (outputs).
    pub rows: usize,
    /// Number of columns (inputs).
    pub cols: usize,
    /// Distance between rows, in elements (`>= cols`).
    pub stride: usize,
}

impl<'a, T> MatRef<'a, T> {
    /// A view, if every row fits in `data`.
    pub fn new(data: &'a [T], rows: usize, cols: usize, stride: usize) -> Option<Self> {
        let fits = rows > 0
            && cols > 0
            && cols <= stride
            && (rows - 1)
                .checked_mul(stride)
                .and_then(|v| v.checked_add(cols))
                .is_some_and(|end| end <= data.len());
        fits.then_some(Self {
            data,
            rows,
            cols,
            stride,
        })
    }

    /// Whether every row fits in `data` (what [`Self::new`] checks; the
    /// fields are public, so [`dense`](super::dense) checks again before any SIMD load).
    pub fn fits(&self) -> bool {
        Self::new(self.data, self.rows, self.cols, self.stride).is_some()
    }

    /// Columns `start..start + n` of this view.
    pub fn columns(&self, start: usize, n: usize) -> Option<Self> {
        if start.checked_add(n)? > self.cols {
            return None;
        }
        Self::new(self.data.get(start..)?, self.rows, n, self.stride)
    }

    /// Rows `start..` of this view (`None` when none is left).
    pub fn rows_from(&self, start: usize) -> Option<Self> {
        let data = self.data.get(start.checked_mul(self.stride)?..)?;
        Self::new(data, self.rows.checked_sub(start)?, self.cols, self.stride)
    }

    /// Row `j` (`cols` elements). Panics if `j >= rows`; kernels only call
    /// it with `j < rows`.
    pub fn row(&self, j: usize) -> &'a [T] {
        &self.data[j * self.stride..j * self.stride + self.cols]
    }
}
