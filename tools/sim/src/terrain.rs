//! The exact terrain under a robot-centric map's cells (nearest world
//! cell; outside the world, [`crate::world::OUTSIDE_HEIGHT`]): the fast
//! sampling along a fixed-point [`Lattice`], its plain twin, and where one
//! map's cells sit inside another's.

use crate::lattice::Lattice;
use crate::robot::Pose;
use crate::world::World;
use dreamflow_core::MapGeometry;

/// Where map `inner`'s cells sit inside map `outer` (row, column of
/// `inner`'s cell (0, 0)), when every cell of `inner` is a cell of `outer`.
pub fn window_offset(inner: &MapGeometry, outer: &MapGeometry) -> Option<(usize, usize)> {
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
pub fn sample_terrain_reference(world: &World, pose: &Pose, spec: &MapGeometry, out: &mut [f32]) {
    let (s, c) = pose.yaw.sin_cos();
    for r in 0..spec.rows {
        for col in 0..spec.cols {
            let [bx, by] = spec.cell_center(r, col);
            out[r * spec.cols + col] =
                world.height(pose.x + c * bx - s * by, pose.y + s * bx + c * by);
        }
    }
}

/// Exact terrain of map `spec` around `pose` into `out` (nearest cell;
/// outside the world: [`crate::world::OUTSIDE_HEIGHT`]).
///
/// The sample points form a rotated lattice, so their world-grid
/// coordinates are affine in the map indices: they are computed once per
/// row in f64 and stepped along the row in 48.16 fixed point (error below
/// 1e-3 cell over a 60-cell row), which turns each lookup into two adds,
/// two shifts and one bounds check.
pub fn sample_terrain(world: &World, pose: &Pose, spec: &MapGeometry, out: &mut [f32]) {
    Lattice::of_map(spec).fill(world, pose, out);
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamflow_common::rng::SplitMix64;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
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
            for spec in [MapGeometry::LOCAL, MapGeometry::EXTENDED] {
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
