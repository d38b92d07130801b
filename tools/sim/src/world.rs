//! The terrain: a height grid (m) over the world plane, row-major with row
//! `r` along +y and column `c` along +x, cell `(r, c)` centred at
//! `origin + ((c + 0.5) res, (r + 0.5) res)`. Outside the grid is a wall:
//! 10 m high in the maps, an obstacle for collisions, so the robot cannot
//! leave the grid.

/// A rectangular height grid.
#[derive(Clone, Debug, PartialEq)]
pub struct World {
    /// Cell size (m).
    pub resolution: f32,
    /// Columns (along x).
    pub cols: usize,
    /// Rows (along y).
    pub rows: usize,
    /// World position of the grid's corner (m).
    pub origin: [f32; 2],
    /// Heights (m), `rows * cols`, row-major.
    pub heights: Vec<f32>,
}

/// Height of everything outside the grid (m).
pub const OUTSIDE_HEIGHT: f32 = 10.0;

impl World {
    /// Flat ground of `size_x` x `size_y` m at `resolution`, corner at 0.
    pub fn flat(size_x: f32, size_y: f32, resolution: f32) -> Self {
        let cols = (size_x / resolution).round() as usize;
        let rows = (size_y / resolution).round() as usize;
        Self {
            resolution,
            cols,
            rows,
            origin: [0.0, 0.0],
            heights: vec![0.0; rows * cols],
        }
    }

    /// World extent `[x_max, y_max]` (m).
    pub fn extent(&self) -> [f32; 2] {
        [
            self.origin[0] + self.cols as f32 * self.resolution,
            self.origin[1] + self.rows as f32 * self.resolution,
        ]
    }

    /// The cell holding world point `(x, y)`, if inside.
    pub fn cell(&self, x: f32, y: f32) -> Option<(usize, usize)> {
        let fc = (x - self.origin[0]) / self.resolution;
        let fr = (y - self.origin[1]) / self.resolution;
        // Truncation is floor for non-negative values (and avoids a libm
        // call on the x86-64 baseline, which has no rounding instruction);
        // NaN fails the comparisons.
        if fc >= 0.0 && fr >= 0.0 {
            let (c, r) = (fc as usize, fr as usize);
            if c < self.cols && r < self.rows {
                return Some((r, c));
            }
        }
        None
    }

    /// Terrain height at `(x, y)` (nearest cell; outside: a wall).
    pub fn height(&self, x: f32, y: f32) -> f32 {
        match self.cell(x, y) {
            Some((r, c)) => self.heights[r * self.cols + c],
            None => OUTSIDE_HEIGHT,
        }
    }

    /// Sets every cell whose centre lies in the axis-aligned box to `h`
    /// (a box or wall for `h > 0`, a pit for `h < 0`).
    pub fn set_box(&mut self, min: [f32; 2], max: [f32; 2], h: f32) {
        for r in 0..self.rows {
            let y = self.origin[1] + (r as f32 + 0.5) * self.resolution;
            if y < min[1] || y > max[1] {
                continue;
            }
            for c in 0..self.cols {
                let x = self.origin[0] + (c as f32 + 0.5) * self.resolution;
                if x >= min[0] && x <= max[0] {
                    self.heights[r * self.cols + c] = h;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_and_boxes() {
        let mut w = World::flat(2.0, 1.0, 0.1);
        assert_eq!((w.cols, w.rows), (20, 10));
        assert_eq!(w.cell(0.05, 0.05), Some((0, 0)));
        assert_eq!(w.cell(1.99, 0.99), Some((9, 19)));
        assert_eq!(w.cell(2.0, 0.5), None);
        assert_eq!(w.height(-0.1, 0.5), OUTSIDE_HEIGHT);
        w.set_box([0.5, 0.2], [0.8, 0.4], 0.5);
        assert_eq!(w.height(0.65, 0.35), 0.5);
        assert_eq!(w.height(0.45, 0.35), 0.0);
    }
}
