//! The LiDAR model: the robot's height maps, robot-centric and yaw-aligned,
//! in the layout of the weight file ([`MapGeometry`]):
//!
//! - the local map as the LiDAR sees it: a cell is unknown (NaN) when the
//!   straight line from the sensor to the terrain at the cell passes below
//!   the terrain of another cell on the way ([`crate::occlusion`]); visible
//!   cells get seeded uniform noise;
//! - the extended map: exact terrain heights, unoccluded (occlusion is an
//!   option for studies).
//!
//! The exact terrain under a map's cells is [`crate::terrain`]'s.

use crate::occlusion::{Method, OcclusionTable, Scratch};
use crate::robot::Pose;
use crate::terrain::{sample_terrain, sample_terrain_reference, window_offset};
use crate::world::World;
use dreamflow_common::rng::SplitMix64;
use dreamflow_core::MapGeometry;
use std::sync::Arc;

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
        spec: &MapGeometry,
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
        specs: (&MapGeometry, &MapGeometry),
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
        specs: (&MapGeometry, &MapGeometry),
        local: &mut [f32],
        extended: &mut [f32],
    ) {
        let (ls, es) = specs;
        sample_terrain_reference(world, pose, es, extended);
        sample_terrain_reference(world, pose, ls, local);
        self.occlude(world, pose, ls, local, Method::Reference);
    }

    fn ensure_table(&mut self, spec: &MapGeometry) {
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
        spec: &MapGeometry,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::{sample_terrain, sample_terrain_reference};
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
            let (ls, es) = (MapGeometry::LOCAL, MapGeometry::EXTENDED);
            let clean = |f: fn(&World, &Pose, &MapGeometry, &mut [f32]), spec: &MapGeometry| {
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
    }
}
