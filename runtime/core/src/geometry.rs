//! The geometry of a robot-centric, yaw-aligned height map: the one
//! definition the core (the weight file's map block, [`crate::MapConfig`]),
//! the simulator (its sensed maps) and the fixture writer share.
//!
//! Row `r` runs along the body's +x (forward), column `c` along +y (left);
//! the centre of cell `(r, c)` is
//! `center + ((r - (rows-1)/2) res, (c - (cols-1)/2) res)` in the body
//! frame (`docs/weight-file.md`, "Map conditioning").

/// Size, cell size and placement of one robot-centric map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapGeometry {
    /// Cells along the robot's x axis (forward).
    pub rows: usize,
    /// Cells along the robot's y axis (left).
    pub cols: usize,
    /// Cell size (m).
    pub resolution: f32,
    /// Map centre in the robot frame (m).
    pub center: [f32; 2],
}

impl MapGeometry {
    /// The paper's local map, the local encoder's input: 3 m x 2 m at
    /// 0.1 m, centred on the robot.
    pub const LOCAL: Self = Self {
        rows: 30,
        cols: 20,
        resolution: 0.1,
        center: [0.0, 0.0],
    };
    /// The paper's extended map, the privileged map training reconstructs:
    /// 6 m x 4 m at 0.1 m, centred on the robot.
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

    /// Body-frame centre of cell `(r, c)` (m).
    pub fn cell_center(&self, r: usize, c: usize) -> [f32; 2] {
        [
            self.center[0] + (r as f32 - (self.rows as f32 - 1.0) / 2.0) * self.resolution,
            self.center[1] + (c as f32 - (self.cols as f32 - 1.0) / 2.0) * self.resolution,
        ]
    }
}
