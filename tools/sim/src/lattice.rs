//! The fixed-point lattice walker: the world-grid cells under a rotated
//! lattice of body-frame points (a robot-centric map's cell centres at a
//! pose), stepped along each row in 48.16 fixed point, so each lookup is
//! two adds, two shifts and one bounds check.

use crate::robot::Pose;
use crate::world::{World, OUTSIDE_HEIGHT};
use dreamflow_core::MapGeometry;

/// Fractional bits of the fixed-point world-grid coordinates of a
/// [`Lattice`] walk.
const FRAC_BITS: u32 = 16;

/// Points `origin + r row_step + c col_step` of the body frame, for
/// `r < rows`, `c < cols` (row-major).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lattice {
    /// Body-frame point of `(0, 0)` (m).
    pub origin: [f32; 2],
    /// Body-frame step from row to row (m).
    pub row_step: [f32; 2],
    /// Body-frame step from column to column (m).
    pub col_step: [f32; 2],
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
}

/// Fixed-point world-grid coordinates of a lattice at a pose: each row's
/// first point (computed on demand, in f64), and the step along a row.
struct FixedLattice {
    /// Rotation `(sin, cos)` of the pose.
    sc: (f64, f64),
    /// Pose position relative to the world's origin (m).
    rel: (f64, f64),
    /// Body-frame origin and row step of the lattice (m).
    origin: (f64, f64),
    row_step: (f64, f64),
    /// 1 / world resolution.
    inv: f64,
    /// Step along a row, 48.16 fixed point, in cells.
    du: i64,
    dv: i64,
    cols: u64,
    rows: u64,
}

/// `v` cells in 48.16 fixed point, saturating far outside any world (where
/// every lookup then misses).
fn to_fixed(v: f64) -> i64 {
    let f = v * (1u64 << FRAC_BITS) as f64;
    if f.is_finite() {
        f.clamp(-(2f64.powi(60)), 2f64.powi(60)) as i64
    } else {
        i64::MIN / 4
    }
}

impl FixedLattice {
    /// `(u, v)` of row `r`'s first point.
    #[inline]
    fn row_start(&self, r: usize) -> (i64, i64) {
        let (s, c) = self.sc;
        let bx = self.origin.0 + r as f64 * self.row_step.0;
        let by = self.origin.1 + r as f64 * self.row_step.1;
        let (wx, wy) = (c * bx - s * by, s * bx + c * by);
        (
            to_fixed((self.rel.0 + wx) * self.inv),
            to_fixed((self.rel.1 + wy) * self.inv),
        )
    }

    #[inline]
    fn height(&self, world: &World, u: i64, v: i64) -> f32 {
        let (wc, wr) = ((u >> FRAC_BITS) as u64, (v >> FRAC_BITS) as u64);
        if wc < self.cols && wr < self.rows {
            world.heights[(wr * self.cols + wc) as usize]
        } else {
            OUTSIDE_HEIGHT
        }
    }
}

impl Lattice {
    /// The cell centres of map `spec`, in its row-major order.
    pub fn of_map(spec: &MapGeometry) -> Self {
        Self {
            origin: spec.cell_center(0, 0),
            row_step: [spec.resolution, 0.0],
            col_step: [0.0, spec.resolution],
            rows: spec.rows,
            cols: spec.cols,
        }
    }

    fn fixed(&self, world: &World, pose: &Pose) -> FixedLattice {
        let (s, c) = pose.yaw.sin_cos();
        let (s, c) = (s as f64, c as f64);
        let inv = 1.0 / world.resolution as f64;
        let (bx, by) = (self.col_step[0] as f64, self.col_step[1] as f64);
        let (cx, cy) = (c * bx - s * by, s * bx + c * by);
        FixedLattice {
            sc: (s, c),
            rel: (
                pose.x as f64 - world.origin[0] as f64,
                pose.y as f64 - world.origin[1] as f64,
            ),
            origin: (self.origin[0] as f64, self.origin[1] as f64),
            row_step: (self.row_step[0] as f64, self.row_step[1] as f64),
            inv,
            du: to_fixed(cx * inv),
            dv: to_fixed(cy * inv),
            cols: world.cols as u64,
            rows: world.rows as u64,
        }
    }

    /// Writes the terrain height under every point into `out` (row-major,
    /// `rows * cols`), at the robot's `pose`: the same values as
    /// `walk` (property-tested). A row whose two end points lie in
    /// the world lies in it entirely (the world is convex), and is read
    /// without per-point bounds tests.
    pub fn fill(&self, world: &World, pose: &Pose, out: &mut [f32]) {
        let f = self.fixed(world, pose);
        let (du, dv) = (f.du, f.dv);
        let (cols, rows) = (f.cols, f.rows);
        let heights = &world.heights[..];
        let last = self.cols.saturating_sub(1) as i64;
        let inside =
            |u: i64, v: i64| ((u >> FRAC_BITS) as u64) < cols && ((v >> FRAC_BITS) as u64) < rows;
        for (r, row) in out.chunks_exact_mut(self.cols).take(self.rows).enumerate() {
            let (u0, v0) = f.row_start(r);
            let (mut u, mut v) = (u0, v0);
            let end = (
                u0.wrapping_add(du.wrapping_mul(last)),
                v0.wrapping_add(dv.wrapping_mul(last)),
            );
            if inside(u0, v0) && inside(end.0, end.1) {
                for o in row {
                    let (wc, wr) = ((u >> FRAC_BITS) as u64, (v >> FRAC_BITS) as u64);
                    *o = heights[(wr * cols + wc) as usize];
                    u = u.wrapping_add(du);
                    v = v.wrapping_add(dv);
                }
            } else {
                for o in row {
                    *o = f.height(world, u, v);
                    u = u.wrapping_add(du);
                    v = v.wrapping_add(dv);
                }
            }
        }
    }

    /// Calls `f` with the terrain height under every point, in row-major
    /// order, at the robot's `pose`, testing every point's bounds: the
    /// reference [`Self::fill`] is tested against. Stops early when `f`
    /// returns false; returns whether it ran to the end.
    #[cfg(test)]
    fn walk(&self, world: &World, pose: &Pose, mut f: impl FnMut(f32) -> bool) -> bool {
        let fl = self.fixed(world, pose);
        for r in 0..self.rows {
            let (mut u, mut v) = fl.row_start(r);
            for _ in 0..self.cols {
                if !f(fl.height(world, u, v)) {
                    return false;
                }
                u = u.wrapping_add(fl.du);
                v = v.wrapping_add(fl.dv);
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// The row-wise fill gives the per-point walk's values, inside,
        /// across and outside the world's edges.
        #[test]
        fn fill_equals_walk(
            x in -8.0f32..16.0,
            y in -8.0f32..16.0,
            yaw in -7.0f32..7.0,
        ) {
            let mut w = World::flat(8.0, 6.0, 0.1);
            for (k, h) in w.heights.iter_mut().enumerate() {
                *h = (k % 97) as f32 * 0.01;
            }
            let pose = Pose { x, y, yaw };
            let spec = MapGeometry::EXTENDED;
            let lattice = Lattice::of_map(&spec);
            let mut filled = vec![0f32; spec.cells()];
            lattice.fill(&w, &pose, &mut filled);
            let mut walked = Vec::new();
            lattice.walk(&w, &pose, |h| { walked.push(h); true });
            prop_assert_eq!(filled, walked);
        }
    }
}
