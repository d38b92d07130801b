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
use crate::world::World;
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

/// For every cell of a map, the cells its sensor ray crosses on the way
/// (body frame, so computed once per map geometry) and where (fraction
/// `t` of the way).
#[derive(Clone, Debug, PartialEq)]
struct OcclusionTable {
    spec: MapSpec,
    /// `starts[i]..starts[i + 1]` index `occluders` for cell `i`.
    starts: Vec<u32>,
    occluders: Vec<(u32, f32)>,
}

impl OcclusionTable {
    fn new(spec: MapSpec) -> Self {
        let mut starts = vec![0u32];
        let mut occluders = Vec::new();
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
                            occluders.push((o as u32, t));
                            last = Some(o);
                        }
                    }
                }
                starts.push(occluders.len() as u32);
            }
        }
        Self {
            spec,
            starts,
            occluders,
        }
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
    ///
    /// Occlusion uses the map's own cells as occluders: a cell is hidden
    /// when a cell its sensor ray crosses is higher than the ray there (1 cm
    /// of slack). The crossings depend only on the map geometry and are
    /// computed once; a step costs a few comparisons per cell.
    pub fn scan(
        &mut self,
        world: &World,
        pose: &Pose,
        spec: &MapSpec,
        occlusion: bool,
        out: &mut [f32],
    ) {
        let (s, c) = pose.yaw.sin_cos();
        for r in 0..spec.rows {
            for col in 0..spec.cols {
                let [bx, by] = spec.cell_center(r, col);
                out[r * spec.cols + col] =
                    world.height(pose.x + c * bx - s * by, pose.y + s * bx + c * by);
            }
        }
        if !occlusion {
            return;
        }
        if self.table.as_ref().is_none_or(|t| t.spec != *spec) {
            self.table = Some(OcclusionTable::new(*spec));
        }
        let table = self.table.as_ref().expect("built above");
        // Decide visibility on the clean heights first, then add noise.
        let hs = self.height;
        self.hidden.resize(spec.cells(), false);
        for (i, h) in self.hidden.iter_mut().enumerate() {
            let target = out[i];
            let range = table.starts[i] as usize..table.starts[i + 1] as usize;
            *h = table.occluders[range]
                .iter()
                .any(|&(o, t)| out[o as usize] > hs + t * (target - hs) + 0.01);
        }
        for (v, &h) in out.iter_mut().zip(&self.hidden) {
            *v = if h {
                f32::NAN
            } else {
                *v + (self.rng.unit_f32() * 2.0 - 1.0) * self.noise
            };
        }
    }
}
