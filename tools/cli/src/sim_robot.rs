//! The simulated robot behind the control loop: a robot-side stub that
//! turns the simulator's state into the loop's inputs (robot state, goal,
//! the occluded local height map in the weight file's geometry) and applies
//! the loop's commands to the simulated robot. `dreamflow loop --sim` runs
//! the real-time loop against it; the tests below run the deterministic
//! controller step against it.

use dreamflow_control::controller::StepOutput;
use dreamflow_control::messages::{Goal, HeightMap, Operator, RobotState, StepInputs};
use dreamflow_control::robot::{Health, IoError, RobotIo};
use dreamflow_core::weight_file::MapConfig;
use dreamflow_sim::episode::{Episode, EpisodeConfig, EpisodeRecord};
use dreamflow_sim::scenario::Scenario;
use dreamflow_sim::{MapSpec, Pose, Sensor};

/// A simulated Go2 in a scenario.
pub struct SimRobot {
    episode: Episode,
    sensor: Sensor,
    spec: MapSpec,
    local: Vec<f32>,
    /// Poses since the start (for pictures).
    pub poses: Vec<Pose>,
    ended: Option<EpisodeRecord>,
    /// The loop period (s) each command is applied for behind
    /// [`RobotIo::send`].
    pub dt: f32,
    last_ns: Option<u64>,
}

impl SimRobot {
    /// The robot at the scenario's start; the local map in the weight
    /// file's geometry; noise seeds from `seed`; time limit, success radius
    /// and robot constants from `config`.
    pub fn new(scenario: Scenario, seed: u64, map: &MapConfig, config: &EpisodeConfig) -> Self {
        let spec = map.geometry();
        let episode = Episode::new(scenario, seed, config);
        let poses = vec![episode.robot.pose];
        Self {
            episode,
            sensor: Sensor::new(seed ^ 0x5EED),
            local: vec![0.0; spec.cells()],
            spec,
            poses,
            ended: None,
            dt: 0.02,
            last_ns: None,
        }
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.episode.scenario
    }

    /// The episode's settings.
    pub fn config(&self) -> &EpisodeConfig {
        &self.episode.config
    }

    /// The episode's record once it ended (goal reached or time out).
    pub fn ended(&self) -> Option<EpisodeRecord> {
        self.ended
    }

    /// Collisions so far.
    pub fn collisions(&self) -> u32 {
        self.episode.robot.collisions
    }

    /// The loop's inputs at `now_ns`: robot state, goal (id 1), and the
    /// local map as the LiDAR sees it now; the operator enables motion.
    pub fn inputs(&mut self, now_ns: u64, inputs: &mut StepInputs) {
        let r = &self.episode.robot;
        inputs.state = Some(RobotState {
            stamp_ns: now_ns,
            base_lin_vel: [r.vel[0], r.vel[1], 0.0],
            base_ang_vel: [0.0, 0.0, r.vel[2]],
            projected_gravity: [0.0, 0.0, -1.0],
            position: [r.pose.x, r.pose.y],
            yaw: r.pose.yaw,
            ..Default::default()
        });
        inputs.goal = Some(Goal {
            stamp_ns: now_ns,
            position: self.episode.scenario.goal,
            id: 1,
        });
        let world = &self.episode.scenario.world;
        self.sensor
            .scan(world, &r.pose, &self.spec, true, &mut self.local);
        let map = inputs.map.get_or_insert_with(HeightMap::default);
        map.stamp_ns = now_ns;
        map.len = self.local.len() as u16;
        map.cells[..self.local.len()].copy_from_slice(&self.local);
        inputs.operator = Operator {
            enable: true,
            estop: false,
            reset: false,
        };
    }

    /// Applies `command` for `dt`; after the episode ended the robot holds
    /// still.
    pub fn apply(&mut self, command: [f32; 3], dt: f32) {
        if self.ended.is_none() {
            self.ended = self.episode.step(command, dt);
            self.poses.push(self.episode.robot.pose);
        }
    }
}

/// The simulated robot behind the loop's robot interface: `receive` is
/// [`SimRobot::inputs`], `send` applies the command for `dt`.
impl RobotIo for SimRobot {
    fn name(&self) -> &str {
        "simulator"
    }
    fn open(&mut self) -> Result<(), IoError> {
        Ok(())
    }
    fn receive(&mut self, now_ns: u64, inputs: &mut StepInputs) {
        self.inputs(now_ns, inputs);
        self.last_ns = Some(now_ns);
    }
    fn send(&mut self, _now_ns: u64, out: &StepOutput) {
        self.apply(out.command, self.dt);
    }
    fn health(&self, _now_ns: u64) -> Health {
        Health::open(self.last_ns)
    }
    fn close(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamflow_common::fixture::{paper_spec, FloatModel};
    use dreamflow_common::AlignedBuf;
    use dreamflow_control::config::Config;
    use dreamflow_control::controller::Controller;
    use dreamflow_core::{Dtype, Policy, WeightFile};
    use dreamflow_sim::{Robot, TrackingModel};

    /// Runs the deterministic controller against the simulated robot for
    /// `steps` at the configured loop rate; returns the command bits and
    /// the final pose.
    fn run(scenario: Scenario, steps: u64) -> (Vec<[u32; 3]>, Pose, u32) {
        let buf = AlignedBuf::new(&FloatModel::seeded(paper_spec(1), 1).to_dfw(Dtype::I8));
        let file = WeightFile::parse(buf.bytes()).unwrap();
        let policy = Policy::new(&file).unwrap();
        let geo = policy.config().map;
        let cfg = Config::default();
        let dt = 1.0 / cfg.rates.loop_hz as f32;
        let period = cfg.period_ns();
        let mut ctl = Box::new(Controller::new(cfg, policy));
        let mut robot = SimRobot::new(scenario, 3, &geo, &EpisodeConfig::default());
        let mut inputs = Box::<StepInputs>::default();
        let mut cmds = Vec::new();
        for k in 0..steps {
            let now = (k + 1) * period;
            robot.inputs(now, &mut inputs);
            let m = inputs.map.as_ref().unwrap();
            assert_eq!(m.len as usize, geo.cells());
            let out = ctl.step(now, &inputs);
            assert!(out.command.iter().all(|v| v.is_finite()));
            robot.apply(out.command, dt);
            let pose = *robot.poses.last().unwrap();
            assert!(
                !Robot::collides(&robot.scenario().world, &TrackingModel::default(), &pose),
                "no penetration under the runtime's commands"
            );
            cmds.push(out.command.map(f32::to_bits));
        }
        (cmds, *robot.poses.last().unwrap(), robot.collisions())
    }

    #[test]
    fn the_runtime_drives_the_simulated_robot_deterministically() {
        let s = dreamflow_sim::scenario::maze_easy();
        let (a, pose_a, _) = run(s.clone(), 400);
        let (b, pose_b, _) = run(s.clone(), 400);
        assert_eq!(a, b, "same seeds, same command bits");
        assert_eq!(pose_a, pose_b);
        // The loop enabled the robot and the policy commanded motion: the
        // robot left its start (the fixture's commands are not trained,
        // only finite and within limits).
        assert!(a
            .iter()
            .any(|c| c.iter().any(|&v| f32::from_bits(v) != 0.0)));
        let moved =
            (pose_a.x - s.start.x).hypot(pose_a.y - s.start.y) + (pose_a.yaw - s.start.yaw).abs();
        assert!(moved > 0.05, "moved {moved}");
    }

    #[test]
    fn the_map_the_loop_gets_is_the_occluded_scan() {
        let s = dreamflow_sim::scenario::hallway();
        let buf = AlignedBuf::new(&FloatModel::seeded(paper_spec(1), 1).to_dfw(Dtype::F32));
        let file = WeightFile::parse(buf.bytes()).unwrap();
        let geo = Policy::new(&file).unwrap().config().map;
        assert_eq!((geo.rows, geo.cols), (30, 20));
        let mut robot = SimRobot::new(s, 1, &geo, &EpisodeConfig::default());
        let mut inputs = StepInputs::default();
        robot.inputs(1, &mut inputs);
        let m = inputs.map.unwrap();
        let cells = &m.cells[..m.len as usize];
        // In the hallway, the 1 m walls beside the robot hide what is
        // behind them: some cells unknown, the corridor floor known.
        assert!(cells.iter().any(|v| v.is_nan()));
        assert!(cells.iter().filter(|v| v.abs() < 0.05).count() > 50);
        assert_eq!(inputs.goal.unwrap().position, robot.scenario().goal);
    }
}
