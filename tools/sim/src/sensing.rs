//! The robot's height maps, robot-centric and yaw-aligned, in the layout of
//! the weight file (row `r` along body +x, column `c` along body +y, cell
//! centre `center + ((r - (rows-1)/2) res, (c - (cols-1)/2) res)`):
//!
//! - the local map as the LiDAR sees it: a cell is unknown (NaN) when the
//!   straight line from the sensor to the terrain at the cell passes below
//!   the terrain of another cell on the way; visible cells get seeded
//!   uniform noise;
//! - the extended map: exact terrain heights, unoccluded (occlusion is an
//!   option for studies).

use crate::robot::Pose;
use crate::world::{World, OUTSIDE_HEIGHT};
use dreamflow_testkit::rng::SplitMix64;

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

/// The sensor rays of one map geometry: for every cell `i`, the cells its
/// ray crosses on the way and where (fraction `t` of the way); stored
/// twice, by target (`rays`, the definition) and by occluder (`shadows`,
/// what a step walks). Body frame, so computed once per map geometry.
#[derive(Clone, Debug, PartialEq)]
struct OcclusionTable {
    spec: MapSpec,
    /// `ray_starts[i]..ray_starts[i + 1]` index `rays` for target cell `i`:
    /// `(occluder, t)`.
    ray_starts: Vec<u32>,
    rays: Vec<(u32, f32)>,
    /// `shadow_starts[o]..shadow_starts[o + 1]` index `shadows` for
    /// occluder cell `o`: `(target, t)`.
    shadow_starts: Vec<u32>,
    shadows: Vec<(u32, f32)>,
}

impl OcclusionTable {
    fn new(spec: MapSpec) -> Self {
        let mut ray_starts = vec![0u32];
        let mut rays = Vec::new();
        let res = spec.resolution;
        let cell_of = |x: f32, y: f32| -> Option<usize> {
            let r = ((x - spec.center[0]) / res + (spec.rows as f32 - 1.0) / 2.0).round();
            let c = ((y - spec.center[1]) / res + (spec.cols as f32 - 1.0) / 2.0).round();
            (r >= 0.0 && c >= 0.0 && (r as usize) < spec.rows && (c as usize) < spec.cols)
                .then_some(r as usize * spec.cols + c as usize)
        };
        for r in 0..spec.rows {
            for c in 0..spec.cols {
                let me = r * spec.cols + c;
                let [x, y] = spec.cell_center(r, c);
                let dist = (x * x + y * y).sqrt();
                let n = (dist / (res * 0.5)).floor() as usize;
                let mut last = None;
                for k in 1..n {
                    let t = k as f32 / n as f32;
                    if let Some(o) = cell_of(t * x, t * y) {
                        if o != me && last != Some(o) {
                            rays.push((o as u32, t));
                            last = Some(o);
                        }
                    }
                }
                ray_starts.push(rays.len() as u32);
            }
        }
        let cells = spec.cells();
        let mut by_occluder: Vec<Vec<(u32, f32)>> = vec![Vec::new(); cells];
        for i in 0..cells {
            for &(o, t) in &rays[ray_starts[i] as usize..ray_starts[i + 1] as usize] {
                by_occluder[o as usize].push((i as u32, t));
            }
        }
        let mut shadow_starts = vec![0u32];
        let mut shadows = Vec::with_capacity(rays.len());
        for list in by_occluder {
            shadows.extend(list);
            shadow_starts.push(shadows.len() as u32);
        }
        Self {
            spec,
            ray_starts,
            rays,
            shadow_starts,
            shadows,
        }
    }

    /// Whether occluder height `h_o` hides a target of height `h_i` at
    /// fraction `t` of the ray from a sensor at `hs` (the definition).
    #[inline]
    fn hides(h_o: f32, h_i: f32, t: f32, hs: f32) -> bool {
        h_o > hs + t * (h_i - hs) + SLACK
    }

    /// Marks the hidden cells of `heights` in `hidden`, walking the
    /// shadows of the cells that can hide anything at all: the ray height
    /// `hs + t (h_i - hs)` never drops below `min(hs, min_i h_i)`, so a
    /// cell not higher than that plus the slack (less a margin for
    /// rounding) is skipped; on flat ground, every cell is. Equal to
    /// [`Self::hidden_reference`] (property-tested).
    fn hidden(&self, heights: &[f32], hs: f32, hidden: &mut [bool]) {
        hidden.fill(false);
        let floor = heights.iter().fold(hs, |m, &h| m.min(h)) + SLACK - 1e-5;
        for (o, &h_o) in heights.iter().enumerate() {
            if h_o <= floor {
                continue;
            }
            let range = self.shadow_starts[o] as usize..self.shadow_starts[o + 1] as usize;
            for &(i, t) in &self.shadows[range] {
                let i = i as usize;
                hidden[i] |= Self::hides(h_o, heights[i], t, hs);
            }
        }
    }

    /// The definition, target by target along its ray.
    #[cfg(test)]
    fn hidden_reference(&self, heights: &[f32], hs: f32, hidden: &mut [bool]) {
        for (i, h) in hidden.iter_mut().enumerate() {
            let range = self.ray_starts[i] as usize..self.ray_starts[i + 1] as usize;
            *h = self.rays[range]
                .iter()
                .any(|&(o, t)| Self::hides(heights[o as usize], heights[i], t, hs));
        }
    }
}

/// Slack of the occlusion test (m): an occluder must rise this much above
/// the ray.
const SLACK: f32 = 0.01;

/// The LiDAR model.
#[derive(Clone, Debug)]
pub struct Sensor {
    /// Sensor height above the ground under the robot (m).
    pub height: f32,
    /// Noise half-width on visible cells (m).
    pub noise: f32,
    rng: SplitMix64,
    table: Option<OcclusionTable>,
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
            self.occlude(spec, out);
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
        self.occlude(ls, local);
    }

    /// Occlusion and noise on clean heights `out` of map `spec`.
    ///
    /// Occlusion uses the map's own cells as occluders: a cell is hidden
    /// when a cell its sensor ray crosses is higher than the ray there (1 cm
    /// of slack). The crossings depend only on the map geometry and are
    /// computed once; a step costs a few comparisons per cell.
    fn occlude(&mut self, spec: &MapSpec, out: &mut [f32]) {
        if self.table.as_ref().is_none_or(|t| t.spec != *spec) {
            self.table = Some(OcclusionTable::new(*spec));
        }
        let table = self.table.as_ref().expect("built above");
        // Decide visibility on the clean heights first, then add noise.
        self.hidden.resize(spec.cells(), false);
        table.hidden(out, self.height, &mut self.hidden);
        for (v, &h) in out.iter_mut().zip(&self.hidden) {
            *v = if h {
                f32::NAN
            } else {
                *v + (self.rng.unit_f32() * 2.0 - 1.0) * self.noise
            };
        }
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
    let one = (1u64 << FRAC_BITS) as f64;
    let fixed = |v: f64| -> i64 {
        let f = v * one;
        // Far outside any world: saturate (every lookup then misses).
        if f.is_finite() {
            f.clamp(-(2f64.powi(60)), 2f64.powi(60)) as i64
        } else {
            i64::MIN / 4
        }
    };
    let (s, c) = pose.yaw.sin_cos();
    let (s, c) = (s as f64, c as f64);
    let inv = 1.0 / world.resolution as f64;
    let res = spec.resolution as f64;
    let (du_col, dv_col) = (fixed(-s * res * inv), fixed(c * res * inv));
    let (cols, rows) = (world.cols as u64, world.rows as u64);
    for r in 0..spec.rows {
        let [bx, by] = spec.cell_center(r, 0);
        let (bx, by) = (bx as f64, by as f64);
        let mut u = fixed((pose.x as f64 + c * bx - s * by - world.origin[0] as f64) * inv);
        let mut v = fixed((pose.y as f64 + s * bx + c * by - world.origin[1] as f64) * inv);
        for o in &mut out[r * spec.cols..(r + 1) * spec.cols] {
            let (wc, wr) = ((u >> FRAC_BITS) as u64, (v >> FRAC_BITS) as u64);
            *o = if wc < cols && wr < rows {
                world.heights[(wr * cols + wc) as usize]
            } else {
                OUTSIDE_HEIGHT
            };
            u = u.wrapping_add(du_col);
            v = v.wrapping_add(dv_col);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// The shadow walk marks exactly the cells the definition hides,
        /// on terrains of boxes, pits and rough ground.
        #[test]
        fn shadow_walk_equals_the_ray_definition(
            seed in any::<u64>(),
            rough in 0.0f32..0.3,
            pit in any::<bool>(),
        ) {
            let spec = MapSpec::LOCAL;
            let table = OcclusionTable::new(spec);
            let mut rng = SplitMix64::new(seed);
            let mut h: Vec<f32> = (0..spec.cells()).map(|_| rng.uniform(-rough, rough)).collect();
            for _ in 0..4 {
                let i = (rng.next_u64() % spec.cells() as u64) as usize;
                h[i] = if pit { -rng.uniform(0.2, 1.0) } else { rng.uniform(0.2, 1.5) };
            }
            let (mut fast, mut slow) = (vec![false; spec.cells()], vec![false; spec.cells()]);
            table.hidden(&h, 0.45, &mut fast);
            table.hidden_reference(&h, 0.45, &mut slow);
            prop_assert_eq!(fast, slow);
        }
    }
}
