//! The terrain as an elevation-mapping node publishes it, in the layout of
//! ANYbotics' grid_map, for the height-map adapter's tests: an axis-aligned
//! map that follows the robot in whole cells over a circular buffer, one
//! `elevation` layer, NaN where nothing was seen.
//!
//! Layout (grid_map's conventions, `docs/simulator.md` "grid_map output"):
//! - `size = [nx, ny]` cells along world x and y, `resolution` (m),
//!   `position` the map centre in the world frame, `length = size * res`;
//! - the data is one column-major `nx x ny` matrix (Eigen's default):
//!   buffer index `(i, j)` is element `i + j * nx`;
//! - `start_index = [si, sj]`: buffer index `(i, j)` is the unwrapped index
//!   `u = (i - si) mod nx`, `v = (j - sj) mod ny`, whose centre is
//!   `position + length / 2 - ((u, v) + 0.5) res` (index 0 at max x, max y;
//!   the index grows towards -x and -y).

use crate::robot::Pose;
use crate::world::World;
use dreamflow_common::rng::SplitMix64;
use dreamflow_core::MapGeometry;

/// One layer of a grid_map.
#[derive(Clone, Debug, PartialEq)]
pub struct GridMap {
    /// Cell size (m).
    pub resolution: f32,
    /// Cells along world x and y.
    pub size: [usize; 2],
    /// Centre of the map in the world frame (m).
    pub position: [f32; 2],
    /// Circular-buffer start index.
    pub start_index: [usize; 2],
    /// `size[0] * size[1]` heights (m), column-major; NaN unknown.
    pub data: Vec<f32>,
}

impl GridMap {
    /// An all-unknown map of `size` cells centred at `position`.
    pub fn new(size: [usize; 2], resolution: f32, position: [f32; 2]) -> Self {
        Self {
            resolution,
            size,
            position,
            start_index: [0, 0],
            data: vec![f32::NAN; size[0] * size[1]],
        }
    }

    /// Side lengths (m).
    pub fn length(&self) -> [f32; 2] {
        [
            self.size[0] as f32 * self.resolution,
            self.size[1] as f32 * self.resolution,
        ]
    }

    /// Unwrapped index of buffer index `b`.
    pub fn unwrap_index(&self, b: [usize; 2]) -> [usize; 2] {
        [
            (b[0] + self.size[0] - self.start_index[0]) % self.size[0],
            (b[1] + self.size[1] - self.start_index[1]) % self.size[1],
        ]
    }

    /// Buffer index of unwrapped index `u`.
    pub fn buffer_index(&self, u: [usize; 2]) -> [usize; 2] {
        [
            (u[0] + self.start_index[0]) % self.size[0],
            (u[1] + self.start_index[1]) % self.size[1],
        ]
    }

    /// World centre of the cell at buffer index `b`.
    pub fn position_of(&self, b: [usize; 2]) -> [f32; 2] {
        let u = self.unwrap_index(b);
        let len = self.length();
        [
            self.position[0] + len[0] / 2.0 - (u[0] as f32 + 0.5) * self.resolution,
            self.position[1] + len[1] / 2.0 - (u[1] as f32 + 0.5) * self.resolution,
        ]
    }

    /// Buffer index of the cell holding world point `p`, if inside.
    pub fn index_of(&self, p: [f32; 2]) -> Option<[usize; 2]> {
        let len = self.length();
        let fu = (self.position[0] + len[0] / 2.0 - p[0]) / self.resolution;
        let fv = (self.position[1] + len[1] / 2.0 - p[1]) / self.resolution;
        if !(fu >= 0.0 && fv >= 0.0) {
            return None;
        }
        let (u, v) = (fu as usize, fv as usize);
        (u < self.size[0] && v < self.size[1]).then(|| self.buffer_index([u, v]))
    }

    /// The value at buffer index `b`.
    pub fn at(&self, b: [usize; 2]) -> f32 {
        self.data[b[0] + b[1] * self.size[0]]
    }

    fn at_mut(&mut self, b: [usize; 2]) -> &mut f32 {
        &mut self.data[b[0] + b[1] * self.size[0]]
    }

    /// Moves the map centre towards `to` by whole cells (as grid_map's
    /// `move`): the data stays in place, the start index shifts, and the
    /// cells that enter the map are cleared to NaN. Returns the index shift.
    pub fn move_to(&mut self, to: [f32; 2]) -> [i64; 2] {
        let mut shift = [0i64; 2];
        for (d, s) in shift.iter_mut().enumerate() {
            let k = ((to[d] - self.position[d]) / self.resolution).round() as i64;
            let n = self.size[d] as i64;
            if k == 0 {
                continue;
            }
            // Unwrapped indices of entering cells: [0, k) for k > 0 (new
            // cells at the +side), [n + k, n) for k < 0.
            let s_new = (self.start_index[d] as i64 - k).rem_euclid(n) as usize;
            self.start_index[d] = s_new;
            let entering = if k.abs() >= n {
                0..n
            } else if k > 0 {
                0..k
            } else {
                n + k..n
            };
            for u in entering {
                let b = (u as usize + s_new) % self.size[d];
                let other = self.size[1 - d];
                for o in 0..other {
                    let idx = if d == 0 { [b, o] } else { [o, b] };
                    *self.at_mut(idx) = f32::NAN;
                }
            }
            self.position[d] += k as f32 * self.resolution;
            *s = -k;
        }
        shift
    }

    /// A copy with start index `(0, 0)`: the same cells in unwrapped order.
    pub fn unwrapped(&self) -> GridMap {
        let mut out = GridMap::new(self.size, self.resolution, self.position);
        for v in 0..self.size[1] {
            for u in 0..self.size[0] {
                out.data[u + v * self.size[0]] = self.at(self.buffer_index([u, v]));
            }
        }
        out
    }
}

/// A robot-following elevation map fed by the LiDAR: each step the map
/// moves to the robot (whole cells), and every map cell whose centre falls
/// in a visible cell of the local scan takes the terrain height at its own
/// centre plus the sensor's noise. Cells never seen, or seen long ago and
/// scrolled out, are NaN.
#[derive(Clone, Debug)]
pub struct ElevationMapper {
    /// The map.
    pub map: GridMap,
    /// Noise half-width (m), as the sensor's.
    pub noise: f32,
    rng: SplitMix64,
}

impl ElevationMapper {
    /// A `size`-cell map at `resolution` around `pose` in `world`, noise
    /// from `seed`. The map's cell corners lie on the lattice of
    /// `resolution` through the world's origin (so at the world's own
    /// resolution its cells are the world's cells), for even sizes.
    pub fn new(world: &World, size: [usize; 2], resolution: f32, pose: &Pose, seed: u64) -> Self {
        let mut map = GridMap::new(size, resolution, [0.0, 0.0]);
        let snap = |x: f32, o: f32| o + ((x - o) / resolution).round() * resolution;
        map.position = [snap(pose.x, world.origin[0]), snap(pose.y, world.origin[1])];
        Self {
            map,
            noise: 0.01,
            rng: SplitMix64::new(seed),
        }
    }

    /// Moves to `pose` and fuses `local` (the occluded local scan of
    /// `spec` taken at `pose`).
    pub fn update(&mut self, world: &World, pose: &Pose, spec: &MapGeometry, local: &[f32]) {
        self.map.move_to([pose.x, pose.y]);
        let (s, c) = pose.yaw.sin_cos();
        let res = spec.resolution;
        let half = [spec.rows as f32 * res / 2.0, spec.cols as f32 * res / 2.0];
        for j in 0..self.map.size[1] {
            for i in 0..self.map.size[0] {
                let [x, y] = self.map.position_of([i, j]);
                let (dx, dy) = (x - pose.x, y - pose.y);
                let bx = c * dx + s * dy - spec.center[0];
                let by = -s * dx + c * dy - spec.center[1];
                if bx.abs() >= half[0] || by.abs() >= half[1] {
                    continue;
                }
                let r = ((bx + half[0]) / res) as usize;
                let col = ((by + half[1]) / res) as usize;
                let Some(&seen) =
                    local.get(r.min(spec.rows - 1) * spec.cols + col.min(spec.cols - 1))
                else {
                    continue;
                };
                if seen.is_finite() {
                    let noise = (self.rng.unit_f32() * 2.0 - 1.0) * self.noise;
                    *self.map.at_mut([i, j]) = world.height(x, y) + noise;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_math_follows_grid_map() {
        let mut m = GridMap::new([4, 3], 0.5, [1.0, 2.0]);
        // Index (0, 0) is the max-x, max-y corner.
        assert_eq!(m.position_of([0, 0]), [1.75, 2.5]);
        assert_eq!(m.position_of([3, 2]), [0.25, 1.5]);
        assert_eq!(m.index_of([1.75, 2.5]), Some([0, 0]));
        assert_eq!(m.index_of([0.1, 1.3]), Some([3, 2]));
        assert_eq!(m.index_of([2.1, 2.0]), None);
        // Column-major storage.
        *m.at_mut([1, 2]) = 7.0;
        assert_eq!(m.data[1 + 2 * 4], 7.0);
        // Moving +1 cell in x: start index -1 (wrapped), the cell keeps its
        // world position, the entering row is cleared.
        m.data.iter_mut().for_each(|v| *v = 1.0);
        let p = m.position_of([1, 2]);
        assert_eq!(m.move_to([1.5, 2.0]), [-1, 0]);
        assert_eq!(m.start_index, [3, 0]);
        assert_eq!(m.position_of([1, 2]), p);
        for j in 0..3 {
            assert!(m.at([3, j]).is_nan(), "entering cells unknown");
            assert_eq!(m.at([0, j]), 1.0);
        }
        assert_eq!(m.position_of([3, 0])[0], 2.25, "entered at the +x side");
        // Unwrapping puts the cleared row first.
        let u = m.unwrapped();
        assert!(u.data[0].is_nan() && u.data[1] == 1.0);
        assert_eq!(u.position_of([0, 0]), m.position_of([3, 0]));
        // A jump larger than the map clears everything.
        m.move_to([100.0, -50.0]);
        assert!(m.data.iter().all(|v| v.is_nan()));
    }
}
