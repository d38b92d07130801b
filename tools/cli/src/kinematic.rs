//! The kinematic robot stand-in behind the loop's robot interface: it
//! tracks every command exactly (no lag, no noise), sees flat ground with
//! every fifth cell unknown, and gets a goal 4 m ahead. For trying the loop
//! without a simulator or hardware (`dreamflow loop` without `--sim`).

use dreamflow_control::controller::StepOutput;
use dreamflow_control::messages::{Goal, HeightMap, RobotState, StepInputs};
use dreamflow_control::robot::{Health, IoError, RobotIo};

/// The stand-in.
pub struct KinematicRobot {
    /// Position (m).
    pub pos: [f32; 2],
    /// Heading (rad).
    pub yaw: f32,
    vel: [f32; 3],
    dt: f32,
    map: Box<HeightMap>,
    last_ns: Option<u64>,
}

impl KinematicRobot {
    /// At the origin, for a loop period `dt` and `cells` map cells.
    pub fn new(dt: f32, cells: usize) -> Self {
        let mut map = Box::new(HeightMap {
            len: cells as u16,
            ..Default::default()
        });
        for (i, c) in map.cells[..cells].iter_mut().enumerate() {
            *c = if i % 5 == 0 { f32::NAN } else { 0.0 };
        }
        Self {
            pos: [0.0; 2],
            yaw: 0.0,
            vel: [0.0; 3],
            dt,
            map,
            last_ns: None,
        }
    }
}

impl RobotIo for KinematicRobot {
    fn name(&self) -> &str {
        "kinematic stand-in"
    }
    fn open(&mut self) -> Result<(), IoError> {
        Ok(())
    }
    fn receive(&mut self, now_ns: u64, inputs: &mut StepInputs) {
        inputs.state = Some(RobotState {
            stamp_ns: now_ns,
            base_lin_vel: [self.vel[0], self.vel[1], 0.0],
            base_ang_vel: [0.0, 0.0, self.vel[2]],
            projected_gravity: [0.0, 0.0, -1.0],
            position: self.pos,
            yaw: self.yaw,
            ..Default::default()
        });
        inputs.goal = Some(Goal {
            stamp_ns: now_ns,
            position: [4.0, 0.5],
            id: 1,
        });
        self.map.stamp_ns = now_ns;
        inputs.map = Some(*self.map);
        self.last_ns = Some(now_ns);
    }
    fn send(&mut self, _now_ns: u64, out: &StepOutput) {
        let (s, c) = self.yaw.sin_cos();
        let cmd = out.command;
        self.pos[0] += (c * cmd[0] - s * cmd[1]) * self.dt;
        self.pos[1] += (s * cmd[0] + c * cmd[1]) * self.dt;
        self.yaw += cmd[2] * self.dt;
        self.vel = cmd;
    }
    fn health(&self, _now_ns: u64) -> Health {
        Health::open(self.last_ns)
    }
    fn close(&mut self) {}
}
