//! The robot's height maps, robot-centric and yaw-aligned, in the layout of
//! the weight file (row `r` along body +x, column `c` along body +y, cell
//! centre `center + ((r - (rows-1)/2) res, (c - (cols-1)/2) res)`):
//!
//! - the local map as the LiDAR sees it: a cell is unknown (NaN) when the
//!   straight line from the sensor to the terrain at the cell passes below
//!   the terrain of another cell on the way ([`crate::occlusion`]); visible
//!   cells get seeded uniform noise;
//! - the extended map: exact terrain heights, unoccluded (occlusion is an
//!   option for studies).

use crate::occlusion::{Method, OcclusionTable, Scratch};
use crate::robot::Pose;
use crate::world::{World, OUTSIDE_HEIGHT};
use dreamflow_common::rng::SplitMix64;
use std::sync::Arc;

/// Geometry of one robot-centric map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapSpec {
    /// Cells along body x.
    pub rows: usize,
    /// Cells along body y.
    pub cols: usize,
    /// Cell size (m).
    pub resolution: f32,
    /// Map centre in the body frame (m).
    pub center: [f32; 2],
}

impl MapSpec {
    /// The paper's local map: 3 m x 2 m at 0.1 m.
    pub const LOCAL: Self = Self {
        rows: 30,
        cols: 20,
        resolution: 0.1,
        center: [0.0, 0.0],
    };
    /// The paper's extended map: 6 m x 4 m at 0.1 m.
    pub const EXTENDED: Self = Self {
        rows: 60,
        cols: 40,
        resolution: 0.1,
        center: [0.0, 0.0],
    };

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.rows * self.cols
    }

    /// Body-frame centre of cell `(r, c)`.
    pub fn cell_center(&self, r: usize, c: usize) -> [f32; 2] {
        [
            self.center[0] + (r as f32 - (self.rows as f32 - 1.0) / 2.0) * self.resolution,
            self.center[1] + (c as f32 - (self.cols as f32 - 1.0) / 2.0) * self.resolution,
        ]
    }
}

/// The LiDAR model.
#[derive(Clone, Debug)]
pub struct Sensor {
    /// Sensor height above the ground under the robot (m).
    pub height: f32,
    /// Noise half-width on visible cells (m).
    pub noise: f32,
    rng: SplitMix64,
    table: Option<Arc<OcclusionTable>>,
    scratch: Scratch,
    hidden: Vec<bool>,
}

impl Sensor {
    /// A sensor at the Go2's LiDAR height (0.45 m), noise from `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            height: 0.45,
            noise: 0.01,
            rng: SplitMix64::new(seed),
            table: None,
            scratch: Scratch::default(),
            hidden: Vec::new(),
        }
    }

    /// Fills `out` (`spec.cells()`) with the map around `pose`; with
    /// `occlusion`, hidden cells are NaN and visible ones noisy.
    pub fn scan(
        &mut self,
        world: &World,
        pose: &Pose,
        spec: &MapSpec,
        occlusion: bool,
        out: &mut [f32],
    ) {
        sample_terrain(world, pose, spec, out);
        if occlusion {
            self.occlude(world, pose, spec, out, Method::Auto);
        }
    }

    /// Both maps of a step: `extended` exact (the privileged ground truth),
    /// `local` as the LiDAR sees it. When the local map's cells are a
    /// subset of the extended map's (same resolution, centres on the same
    /// lattice, as for the paper's maps), the local terrain is copied out
    /// of the extended map instead of being sampled twice.
    pub fn observe(
        &mut self,
        world: &World,
        pose: &Pose,
        specs: (&MapSpec, &MapSpec),
        local: &mut [f32],
        extended: &mut [f32],
    ) {
        let (ls, es) = specs;
        sample_terrain(world, pose, es, extended);
        match window_offset(ls, es) {
            Some((r0, c0)) => {
                for r in 0..ls.rows {
                    let src = (r + r0) * es.cols + c0;
                    local[r * ls.cols..(r + 1) * ls.cols]
                        .copy_from_slice(&extended[src..src + ls.cols]);
                }
            }
            None => sample_terrain(world, pose, ls, local),
        }
        self.occlude(world, pose, ls, local, Method::Auto);
    }

    /// The plain twin of [`Self::observe`]: both maps sampled point by
    /// point with [`World::height`] in f32, occlusion decided target by
    /// target along each ray (the definition). Same noise stream: the
    /// outputs are the same bits whenever the two samplings pick the same
    /// cells (property-tested); the benchmark compares their speed.
    pub fn observe_reference(
        &mut self,
        world: &World,
        pose: &Pose,
        specs: (&MapSpec, &MapSpec),
        local: &mut [f32],
        extended: &mut [f32],
    ) {
        let (ls, es) = specs;
        sample_terrain_reference(world, pose, es, extended);
        sample_terrain_reference(world, pose, ls, local);
        self.occlude(world, pose, ls, local, Method::Reference);
    }

    fn ensure_table(&mut self, spec: &MapSpec) {
        if self.table.as_ref().is_none_or(|t| t.spec != *spec) {
            self.table = Some(OcclusionTable::shared(spec));
        }
    }

    fn add_noise(&mut self, out: &mut [f32]) {
        for (v, &h) in out.iter_mut().zip(&self.hidden) {
            *v = if h {
                f32::NAN
            } else {
                *v + (self.rng.unit_f32() * 2.0 - 1.0) * self.noise
            };
        }
    }

    /// Occlusion and noise on clean heights `out` of map `spec`.
    ///
    /// Occlusion uses the map's own cells as occluders (the definition and
    /// its evaluation are in [`crate::occlusion`]).
    fn occlude(
        &mut self,
        world: &World,
        pose: &Pose,
        spec: &MapSpec,
        out: &mut [f32],
        method: Method,
    ) {
        // The LiDAR rides `height` above the ground under the robot.
        let hs = world.height(pose.x, pose.y) + self.height;
        self.ensure_table(spec);
        let table = self.table.as_ref().expect("built above");
        // Decide visibility on the clean heights first, then add noise.
        self.hidden.resize(spec.cells(), false);
        table.hidden(out, hs, method, &mut self.scratch, &mut self.hidden);
        self.add_noise(out);
    }
}

/// Where map `inner`'s cells sit inside map `outer` (row, column of
/// `inner`'s cell (0, 0)), when every cell of `inner` is a cell of `outer`.
pub fn window_offset(inner: &MapSpec, outer: &MapSpec) -> Option<(usize, usize)> {
    if inner.resolution != outer.resolution {
        return None;
    }
    let [x0, y0] = inner.cell_center(0, 0);
    let [ox, oy] = outer.cell_center(0, 0);
    let (fr, fc) = ((x0 - ox) / outer.resolution, (y0 - oy) / outer.resolution);
    let (r0, c0) = (fr.round(), fc.round());
    let aligned = (fr - r0).abs() < 1e-4 && (fc - c0).abs() < 1e-4;
    (aligned
        && r0 >= 0.0
        && c0 >= 0.0
        && r0 as usize + inner.rows <= outer.rows
        && c0 as usize + inner.cols <= outer.cols)
        .then_some((r0 as usize, c0 as usize))
}

/// The plain twin of [`sample_terrain`]: every cell centre rotated into
/// the world in f32 and looked up with [`World::height`].
pub fn sample_terrain_reference(world: &World, pose: &Pose, spec: &MapSpec, out: &mut [f32]) {
    let (s, c) = pose.yaw.sin_cos();
    for r in 0..spec.rows {
        for col in 0..spec.cols {
            let [bx, by] = spec.cell_center(r, col);
            out[r * spec.cols + col] =
                world.height(pose.x + c * bx - s * by, pose.y + s * bx + c * by);
        }
    }
}

/// Fractional bits of the fixed-point cell coordinates in
/// [`sample_terrain`].
const FRAC_BITS: u32 = 16;

/// Exact terrain of map `spec` around `pose` into `out` (nearest cell;
/// outside the world: [`crate::world::OUTSIDE_HEIGHT`]).
///
/// The sample points form a rotated lattice, so their world-grid
/// coordinates are affine in the map indices: they are computed once per
/// row in f64 and stepped along the row in 48.16 fixed point (error below
/// 1e-3 cell over a 60-cell row), which turns each lookup into two adds,
/// two shifts and one bounds check.
pub fn sample_terrain(world: &World, pose: &Pose, spec: &MapSpec, out: &mut [f32]) {
    let [x0, y0] = spec.cell_center(0, 0);
    let lattice = Lattice {
        origin: [x0, y0],
        row_step: [spec.resolution, 0.0],
        col_step: [0.0, spec.resolution],
        rows: spec.rows,
        cols: spec.cols,
    };
    lattice.fill(world, pose, out);
}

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
    /// [`Self::walk`] (property-tested). A row whose two end points lie in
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
        /// The fast observation equals its plain twin bit for bit whenever
        /// the two samplings pick the same cells (they differ only within
        /// 1e-3 cell of a grid line, tested below).
        #[test]
        fn observe_equals_its_plain_twin(
            seed in any::<u64>(),
            x in 1.0f32..7.0,
            y in 1.0f32..7.0,
            yaw in -3.2f32..3.2,
        ) {
            let mut w = World::flat(8.0, 8.0, 0.1);
            let mut rng = SplitMix64::new(seed);
            for _ in 0..12 {
                let (bx, by) = (rng.uniform(0.0, 8.0), rng.uniform(0.0, 8.0));
                let h = if rng.unit_f32() < 0.3 { -rng.uniform(0.2, 0.8) } else { rng.uniform(0.2, 1.2) };
                w.set_box([bx, by], [bx + rng.uniform(0.1, 0.8), by + rng.uniform(0.1, 0.8)], h);
            }
            let pose = Pose { x, y, yaw };
            let (ls, es) = (MapSpec::LOCAL, MapSpec::EXTENDED);
            let clean = |f: fn(&World, &Pose, &MapSpec, &mut [f32]), spec: &MapSpec| {
                let mut v = vec![0f32; spec.cells()];
                f(&w, &pose, spec, &mut v);
                v
            };
            prop_assume!(clean(sample_terrain, &es) == clean(sample_terrain_reference, &es));
            prop_assume!(clean(sample_terrain, &ls) == clean(sample_terrain_reference, &ls));
            let (mut a, mut b) = (Sensor::new(seed), Sensor::new(seed));
            let (mut la, mut ea) = (vec![0f32; ls.cells()], vec![0f32; es.cells()]);
            let (mut lb, mut eb) = (vec![0f32; ls.cells()], vec![0f32; es.cells()]);
            a.observe(&w, &pose, (&ls, &es), &mut la, &mut ea);
            b.observe_reference(&w, &pose, (&ls, &es), &mut lb, &mut eb);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&la), bits(&lb));
            prop_assert_eq!(bits(&ea), bits(&eb));
        }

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
            let spec = MapSpec::EXTENDED;
            let [x0, y0] = spec.cell_center(0, 0);
            let lattice = Lattice {
                origin: [x0, y0],
                row_step: [spec.resolution, 0.0],
                col_step: [0.0, spec.resolution],
                rows: spec.rows,
                cols: spec.cols,
            };
            let mut filled = vec![0f32; spec.cells()];
            lattice.fill(&w, &pose, &mut filled);
            let mut walked = Vec::new();
            lattice.walk(&w, &pose, |h| { walked.push(h); true });
            prop_assert_eq!(filled, walked);
        }

        /// Fixed-point sampling picks the cell the plain f32 lookup picks,
        /// except where a sample point lies within 1e-3 cell of a grid
        /// line (where either cell is right), inside and outside the world.
        #[test]
        fn fast_sampling_equals_the_plain_lookup(
            seed in any::<u64>(),
            x in -1.0f32..9.0,
            y in -1.0f32..9.0,
            yaw in -7.0f32..7.0,
        ) {
            let mut w = World::flat(8.0, 8.0, 0.1);
            let mut rng = SplitMix64::new(seed);
            for h in &mut w.heights {
                *h = rng.uniform(-1.0, 1.0);
            }
            let pose = Pose { x, y, yaw };
            for spec in [MapSpec::LOCAL, MapSpec::EXTENDED] {
                let (mut fast, mut plain) = (vec![0f32; spec.cells()], vec![0f32; spec.cells()]);
                sample_terrain(&w, &pose, &spec, &mut fast);
                sample_terrain_reference(&w, &pose, &spec, &mut plain);
                let (s, c) = yaw.sin_cos();
                for r in 0..spec.rows {
                    for col in 0..spec.cols {
                        let i = r * spec.cols + col;
                        if fast[i] == plain[i] {
                            continue;
                        }
                        let [bx, by] = spec.cell_center(r, col);
                        let u = (x + c * bx - s * by) / 0.1;
                        let v = (y + s * bx + c * by) / 0.1;
                        let edge = (u - u.round()).abs().min((v - v.round()).abs());
                        prop_assert!(edge < 1e-3, "cell ({r}, {col}) differs {edge} cell from an edge");
                    }
                }
            }
        }
    }
}
