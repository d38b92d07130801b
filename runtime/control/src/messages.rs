//! The inputs and outputs of one control step. Plain `Copy` data with
//! fixed sizes (the map lives in a fixed array), so a step and the flight
//! recorder never allocate.

use dreamflow_core::capacity::MAX_MAP_CELLS;

/// Robot state from the low-level controller.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RobotState {
    /// Time the message was received, ns on the loop's clock.
    pub stamp_ns: u64,
    /// Body-frame linear velocity (m/s).
    pub base_lin_vel: [f32; 3],
    /// Body-frame angular velocity (rad/s).
    pub base_ang_vel: [f32; 3],
    /// Gravity direction in the body frame (unit vector).
    pub projected_gravity: [f32; 3],
    /// Joint positions relative to the default pose (rad).
    pub joint_pos: [f32; 12],
    /// Joint velocities (rad/s).
    pub joint_vel: [f32; 12],
    /// Position in the odometry frame (m).
    pub position: [f32; 2],
    /// Heading in the odometry frame (rad).
    pub yaw: f32,
}

/// Navigation goal in the odometry frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Goal {
    /// Time received (ns).
    pub stamp_ns: u64,
    /// Goal position (m).
    pub position: [f32; 2],
    /// Goal identifier: a new id is a new goal (re-arms after "reached").
    pub id: u32,
}

/// A robot-centric height map in the geometry of the weight file (the
/// height-map adapter's output): heights in m, NaN unknown.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeightMap {
    /// Time received (ns).
    pub stamp_ns: u64,
    /// Cells in use.
    pub len: u16,
    /// Cell heights, row-major (see `docs/weight-file.md`).
    pub cells: [f32; MAX_MAP_CELLS],
}

impl Default for HeightMap {
    fn default() -> Self {
        Self {
            stamp_ns: 0,
            len: 0,
            cells: [f32::NAN; MAX_MAP_CELLS],
        }
    }
}

/// Operator commands for one step. `enable` is a level (hold it to stay
/// enabled); `estop` is a level that latches the fault; `reset` clears a
/// latched fault when the e-stop is released.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Operator {
    /// Operator allows motion.
    pub enable: bool,
    /// Emergency stop pressed.
    pub estop: bool,
    /// Clear a fault.
    pub reset: bool,
}

/// Everything that arrived for one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepInputs {
    /// A new robot state, if one arrived.
    pub state: Option<RobotState>,
    /// A new goal, if one arrived.
    pub goal: Option<Goal>,
    /// A new height map, if one arrived (boxed elsewhere; copied in).
    pub map: Option<HeightMap>,
    /// Operator commands.
    pub operator: Operator,
}

impl StepInputs {
    /// Sets the receive stamp of every message present to `now_ns` (what a
    /// driver does when messages arrive within the step).
    pub fn restamp(&mut self, now_ns: u64) {
        if let Some(s) = self.state.as_mut() {
            s.stamp_ns = now_ns;
        }
        if let Some(g) = self.goal.as_mut() {
            g.stamp_ns = now_ns;
        }
        if let Some(m) = self.map.as_mut() {
            m.stamp_ns = now_ns;
        }
    }
}
