//! Shared pieces of the control tests: a seeded test-fixture policy and a
//! minimal kinematic stand-in for the robot (ideal velocity tracking), so
//! the tests exercise the controller, not a simulator.

#![allow(dead_code)]

use dreamflow_control::config::Config;
use dreamflow_control::controller::{Controller, StepOutput};
use dreamflow_control::messages::{Goal, HeightMap, Operator, RobotState, StepInputs};
use dreamflow_core::{Dtype, Policy, WeightFile};
use dreamflow_testkit::fixture::{small_spec, FloatModel};
use dreamflow_testkit::AlignedBuf;

pub const PERIOD_NS: u64 = 20_000_000;

/// The small fixture (test weights, not trained) as an aligned file.
pub fn fixture(seed: u64, edit: impl FnOnce(&mut FloatModel)) -> AlignedBuf {
    let mut m = FloatModel::seeded(small_spec(seed), seed);
    edit(&mut m);
    AlignedBuf::new(&m.to_dfw(Dtype::F32))
}

/// A fixture whose actor always asks for far more than the limits allow.
pub fn greedy_fixture() -> AlignedBuf {
    fixture(1, |m| {
        let last = m.layers[3].last_mut().unwrap();
        last.1 = vec![40.0, -40.0, 40.0];
    })
}

/// A controller on the policy packed at load, as the runtime binds it (and
/// as `replay` does). The packing arena lives as long as the test process.
pub fn controller<'w>(file: &'w WeightFile<'w>, cfg: Config) -> Box<Controller<'w>> {
    let path = dreamflow_core::KernelPath::detect();
    let arena = vec![0u8; Policy::arena_len_for(file, path).unwrap()].leak();
    Box::new(Controller::new(
        cfg,
        Policy::with_arena(file, path, arena).unwrap(),
    ))
}

/// Robot and world: the robot tracks the command exactly.
pub struct World {
    pub t_ns: u64,
    pub pos: [f32; 2],
    pub yaw: f32,
    pub vel: [f32; 3],
    pub goal: [f32; 2],
    pub goal_id: u32,
    pub send_state: bool,
    pub send_map: bool,
    pub send_goal: bool,
    pub operator: Operator,
    pub cells: usize,
}

impl World {
    pub fn new(cells: usize) -> Self {
        Self {
            t_ns: 1_000_000_000,
            pos: [0.0; 2],
            yaw: 0.0,
            vel: [0.0; 3],
            goal: [3.0, 1.0],
            goal_id: 1,
            send_state: true,
            send_map: true,
            send_goal: true,
            operator: Operator {
                enable: true,
                estop: false,
                reset: false,
            },
            cells,
        }
    }

    pub fn state(&self) -> RobotState {
        RobotState {
            stamp_ns: self.t_ns,
            base_lin_vel: [self.vel[0], self.vel[1], 0.0],
            base_ang_vel: [0.0, 0.0, self.vel[2]],
            projected_gravity: [0.0, 0.0, -1.0],
            position: self.pos,
            yaw: self.yaw,
            ..Default::default()
        }
    }

    pub fn inputs(&self) -> StepInputs {
        let mut map = HeightMap {
            stamp_ns: self.t_ns,
            len: self.cells as u16,
            ..Default::default()
        };
        for (i, c) in map.cells[..self.cells].iter_mut().enumerate() {
            *c = if i % 7 == 0 {
                f32::NAN
            } else {
                0.05 * (i % 3) as f32
            };
        }
        StepInputs {
            state: self.send_state.then(|| self.state()),
            goal: self.send_goal.then_some(Goal {
                stamp_ns: self.t_ns,
                position: self.goal,
                id: self.goal_id,
            }),
            map: self.send_map.then_some(map),
            operator: self.operator,
        }
    }

    /// Applies a command for one period.
    pub fn advance(&mut self, cmd: [f32; 3]) {
        let dt = PERIOD_NS as f32 * 1e-9;
        let (s, c) = self.yaw.sin_cos();
        self.pos[0] += (c * cmd[0] - s * cmd[1]) * dt;
        self.pos[1] += (s * cmd[0] + c * cmd[1]) * dt;
        self.yaw += cmd[2] * dt;
        self.vel = cmd;
        self.t_ns += PERIOD_NS;
    }

    /// One controller step, then the world moves.
    pub fn step(&mut self, ctl: &mut Controller<'_>) -> StepOutput {
        let out = ctl.step(self.t_ns, &self.inputs());
        self.advance(out.command);
        out
    }
}
