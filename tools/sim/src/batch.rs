//! The batched API for training: N environments stepped together, each
//! with its own scenario, robot, sensor and episode, writing flat
//! arrays (env-major) that the Python bindings hand out as numpy arrays.
//!
//! An environment whose episode ends is reset at once with a new scenario:
//! the outputs of that step are the new episode's first observation, with
//! `done` (and `success`) set for the episode that ended, whose record is
//! queued for [`BatchEnv::take_records`]. Every seed derives from the batch
//! seed, the environment index and the episode index, so a batch is a pure
//! function of its seed, its configuration and the commands it is given.

use crate::episode::{Episode, EpisodeRecord};
use crate::follower::PathFollower;
use crate::robot::TrackingModel;
use crate::scenario::{self, Scenario};
use crate::sensing::{MapSpec, Sensor};
use dreamflow_testkit::rng::SplitMix64;

/// Values per environment in [`Outputs::state`]:
/// `x, y, yaw, vx, vy, wz, goal_x, goal_y` (pose in the world frame, the
/// tracked body velocity, the goal in the body frame).
pub const STATE_LEN: usize = 8;

/// Most environments in one batch.
pub const MAX_ENVS: usize = 1 << 16;

/// Longest step (s): within it, a step's sub-steps keep every footprint
/// point to half a cell per sub-step at any accepted world resolution.
pub const MAX_DT: f32 = 1.0;

/// Where the episodes' scenarios come from.
#[derive(Clone, Debug, PartialEq)]
pub enum ScenarioSource {
    /// `scenario::training(seed, density)`, redrawn every episode.
    Training,
    /// `scenario::pits(seed, density)`, redrawn every episode.
    Pits,
    /// The same scenario every episode (a named or loaded one).
    Fixed(Scenario),
}

impl ScenarioSource {
    /// The source called `name`: `training`, `pits`, or a named scenario
    /// (`scenario::by_name`, seeded by `seed`); None for an unknown name.
    pub fn by_name(name: &str, seed: u64) -> Option<Self> {
        Some(match name {
            "training" => Self::Training,
            "pits" => Self::Pits,
            other => Self::Fixed(scenario::by_name(other, seed)?),
        })
    }
}

/// Batch configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct BatchConfig {
    /// Environments.
    pub envs: usize,
    /// Seed of everything.
    pub seed: u64,
    /// Obstacle density of generated scenarios (boxes per m^2, up to
    /// `scenario::MAX_DENSITY`).
    pub density: f32,
    /// Scenario source.
    pub source: ScenarioSource,
    /// Step (s, up to [`MAX_DT`]): the policy period, 50 Hz by default.
    pub dt: f32,
    /// Occlude the extended map too (a study option; off for the CFM's
    /// ground truth).
    pub occlude_extended: bool,
}

impl Default for BatchConfig {
    fn default() -> Self {
        Self {
            envs: 1,
            seed: 0,
            density: 0.2,
            source: ScenarioSource::Training,
            dt: 0.02,
            occlude_extended: false,
        }
    }
}

/// Reward terms (the reference reward of the training pipeline; see
/// `docs/simulator.md`).
pub mod reward {
    /// Per metre of progress towards the goal.
    pub const PROGRESS: f32 = 1.0;
    /// On success.
    pub const SUCCESS: f32 = 10.0;
    /// Per counted collision.
    pub const COLLISION: f32 = -1.0;
    /// Per step.
    pub const STEP: f32 = -0.01;
}

/// The arrays one step writes, env-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Outputs {
    /// `envs x LOCAL.cells()`: the occluded local maps (NaN unknown).
    pub local: Vec<f32>,
    /// `envs x EXTENDED.cells()`: the extended maps.
    pub extended: Vec<f32>,
    /// `envs x STATE_LEN`.
    pub state: Vec<f32>,
    /// `envs`: reward of the step.
    pub reward: Vec<f32>,
    /// `envs`: the episode ended at this step (the env was reset).
    pub done: Vec<u8>,
    /// `envs`: it ended at the goal.
    pub success: Vec<u8>,
    /// `envs`: collisions in the current episode so far.
    pub collisions: Vec<u32>,
}

impl Outputs {
    fn new(n: usize) -> Self {
        Self {
            local: vec![0.0; n * MapSpec::LOCAL.cells()],
            extended: vec![0.0; n * MapSpec::EXTENDED.cells()],
            state: vec![0.0; n * STATE_LEN],
            reward: vec![0.0; n],
            done: vec![0; n],
            success: vec![0; n],
            collisions: vec![0; n],
        }
    }

    /// Appends every array of environment order, little-endian, to `out`
    /// (local, extended, state, reward, done, success, collisions): the
    /// byte trace that the Rust/Python determinism test compares.
    pub fn append_le_bytes(&self, out: &mut Vec<u8>) {
        for v in self.local.iter().chain(&self.extended).chain(&self.state) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for v in &self.reward {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&self.done);
        out.extend_from_slice(&self.success);
        for v in &self.collisions {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
}

struct Env {
    episode: Episode,
    sensor: Sensor,
    episodes: u64,
    goal_distance: f32,
    collisions: u32,
    /// The baseline driver of this episode, built by the first
    /// [`BatchEnv::follower_commands`] of the episode (`Some(None)`: the
    /// planner found no path, the command is zero).
    follower: Option<Option<PathFollower>>,
}

/// N environments stepped together.
pub struct BatchEnv {
    config: BatchConfig,
    envs: Vec<Env>,
    out: Outputs,
    records: Vec<(usize, EpisodeRecord)>,
}

/// Seed of stream `tag` of episode `episode` of environment `env`.
fn derive(seed: u64, env: usize, episode: u64, tag: u64) -> u64 {
    let mut r = SplitMix64::new(seed ^ tag.wrapping_mul(0xD6E8_FEB8_6659_FD93));
    let a = r.next_u64() ^ (env as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    SplitMix64::new(a ^ episode.wrapping_mul(0xBF58_476D_1CE4_E5B9)).next_u64()
}

impl BatchEnv {
    /// A batch, every environment at the start of its first episode.
    pub fn new(config: BatchConfig) -> Self {
        assert!(
            (1..=MAX_ENVS).contains(&config.envs),
            "a batch has 1 to {MAX_ENVS} environments"
        );
        assert!(
            config.dt > 0.0 && config.dt <= MAX_DT,
            "dt must be in (0, {MAX_DT}] s"
        );
        Self::check_density(config.density);
        let envs = (0..config.envs)
            .map(|i| Self::start(&config, i, 0))
            .collect();
        let mut b = Self {
            out: Outputs::new(config.envs),
            config,
            envs,
            records: Vec::new(),
        };
        for i in 0..b.config.envs {
            b.observe(i);
        }
        b
    }

    fn start(config: &BatchConfig, env: usize, episode: u64) -> Env {
        let s = derive(config.seed, env, episode, 1);
        let scenario = match &config.source {
            ScenarioSource::Training => scenario::training(s, config.density),
            ScenarioSource::Pits => scenario::pits(s, config.density),
            ScenarioSource::Fixed(sc) => sc.clone(),
        };
        let episode_state = Episode::new(scenario, derive(config.seed, env, episode, 2));
        let goal_distance = episode_state.goal_distance();
        Env {
            episode: episode_state,
            sensor: Sensor::new(derive(config.seed, env, episode, 3)),
            episodes: episode,
            goal_distance,
            collisions: 0,
            follower: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &BatchConfig {
        &self.config
    }

    /// Changes the density of the scenarios of episodes started from now on
    /// (a curriculum).
    pub fn set_density(&mut self, density: f32) {
        Self::check_density(density);
        self.config.density = density;
    }

    fn check_density(density: f32) {
        assert!(
            (0.0..=scenario::MAX_DENSITY).contains(&density),
            "density {density} outside 0..={}",
            scenario::MAX_DENSITY
        );
    }

    /// The outputs of the last step (or of the start).
    pub fn outputs(&self) -> &Outputs {
        &self.out
    }

    /// The scenario environment `i` runs now.
    pub fn scenario(&self, i: usize) -> &Scenario {
        &self.envs[i].episode.scenario
    }

    /// The records of the episodes that ended since the last call, with
    /// their environment index, in the order they ended.
    pub fn take_records(&mut self) -> Vec<(usize, EpisodeRecord)> {
        std::mem::take(&mut self.records)
    }

    fn observe(&mut self, i: usize) {
        let env = &mut self.envs[i];
        let (ls, es) = (&MapSpec::LOCAL, &MapSpec::EXTENDED);
        let local = &mut self.out.local[i * ls.cells()..(i + 1) * ls.cells()];
        let ext = &mut self.out.extended[i * es.cells()..(i + 1) * es.cells()];
        let robot = &env.episode.robot;
        let world = &env.episode.scenario.world;
        env.sensor.observe(world, &robot.pose, (ls, es), local, ext);
        if self.config.occlude_extended {
            env.sensor.scan(world, &robot.pose, es, true, ext);
        }
        let p = robot.pose;
        let g = env.episode.scenario.goal;
        let (s, c) = p.yaw.sin_cos();
        let (dx, dy) = (g[0] - p.x, g[1] - p.y);
        let state = &mut self.out.state[i * STATE_LEN..(i + 1) * STATE_LEN];
        state.copy_from_slice(&[
            p.x,
            p.y,
            p.yaw,
            robot.vel[0],
            robot.vel[1],
            robot.vel[2],
            c * dx + s * dy,
            -s * dx + c * dy,
        ]);
        self.out.collisions[i] = robot.collisions;
    }

    /// The command `(vx, vy, wz)` the privileged baseline driver
    /// ([`PathFollower`], as `follower::run_episode` drives it) gives every
    /// environment at its current pose, written to `out` (`envs x 3`).
    ///
    /// An environment's driver is built on the first call of its episode:
    /// the baseline's plan (`follower::baseline_plan`) from the robot's
    /// position, which is the scenario's start when the call comes before
    /// the episode's first step, as in `run_episode`; from the scenario's
    /// start when the current position has no path (too close to an
    /// obstacle). A reset episode gets a new driver. An environment whose
    /// scenario has no path gets zero commands until its next episode.
    /// Calling it again at the same poses gives the same commands; it draws
    /// no random numbers, so it leaves the batch's outputs unchanged.
    pub fn follower_commands(&mut self, out: &mut [f32]) {
        assert_eq!(
            out.len(),
            self.config.envs * 3,
            "one (vx, vy, wz) per environment"
        );
        let model = TrackingModel::default();
        for (env, cmd) in self.envs.iter_mut().zip(out.chunks_exact_mut(3)) {
            let pose = env.episode.robot.pose;
            let scenario = &env.episode.scenario;
            let follower = env.follower.get_or_insert_with(|| {
                let start = [scenario.start.x, scenario.start.y];
                PathFollower::for_scenario(scenario, &model, [pose.x, pose.y])
                    .or_else(|| PathFollower::for_scenario(scenario, &model, start))
            });
            let c = follower.as_mut().map_or([0.0; 3], |f| f.command(&pose));
            cmd.copy_from_slice(&c);
        }
    }

    /// Steps every environment under its command (`envs x 3`: vx, vy, wz
    /// in the body frame; non-finite components count as 0) and writes the
    /// outputs.
    pub fn step(&mut self, commands: &[f32]) -> &Outputs {
        assert_eq!(
            commands.len(),
            self.config.envs * 3,
            "one (vx, vy, wz) per environment"
        );
        let dt = self.config.dt;
        for i in 0..self.config.envs {
            let cmd = [commands[3 * i], commands[3 * i + 1], commands[3 * i + 2]];
            let env = &mut self.envs[i];
            let ended = env.episode.step(cmd, dt);
            let d = env.episode.goal_distance();
            let new_collisions = env.episode.robot.collisions - env.collisions;
            let mut r = reward::STEP
                + reward::PROGRESS * (env.goal_distance - d)
                + reward::COLLISION * new_collisions as f32;
            env.goal_distance = d;
            env.collisions = env.episode.robot.collisions;
            self.out.done[i] = ended.is_some() as u8;
            self.out.success[i] = ended.is_some_and(|e| e.success) as u8;
            if let Some(rec) = ended {
                if rec.success {
                    r += reward::SUCCESS;
                }
                self.records.push((i, rec));
                let next = env.episodes + 1;
                *env = Self::start(&self.config, i, next);
            }
            self.out.reward[i] = r;
            self.observe(i);
        }
        &self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(config: BatchConfig, steps: usize) -> (Vec<u8>, Vec<(usize, EpisodeRecord)>) {
        let mut b = BatchEnv::new(config);
        let mut rng = SplitMix64::new(9);
        let mut bytes = Vec::new();
        let n = b.config().envs;
        for _ in 0..steps {
            let cmds: Vec<f32> = (0..3 * n).map(|_| rng.uniform(-1.0, 1.0)).collect();
            b.step(&cmds).append_le_bytes(&mut bytes);
        }
        (bytes, b.take_records())
    }

    #[test]
    fn batches_are_deterministic_and_envs_differ() {
        let cfg = BatchConfig {
            envs: 3,
            seed: 5,
            ..BatchConfig::default()
        };
        // 1,100 steps: past the 20 s limit, so every environment resets
        // (new scenario, new seeds) at least once.
        let (a, ra) = run(cfg.clone(), 1100);
        let (b, rb) = run(cfg.clone(), 1100);
        let reset: std::collections::BTreeSet<usize> = ra.iter().map(|(i, _)| *i).collect();
        assert_eq!(reset.len(), 3, "every env reset: {ra:?}");
        assert_eq!(a, b);
        assert_eq!(ra, rb);
        let (c, _) = run(BatchConfig { seed: 6, ..cfg }, 50);
        assert_ne!(a[..c.len()], c[..]);
        let b = BatchEnv::new(BatchConfig {
            envs: 2,
            ..BatchConfig::default()
        });
        assert_ne!(b.scenario(0).world, b.scenario(1).world);
    }

    #[test]
    fn ended_episodes_reset_and_are_recorded() {
        // Standing still in the hallway: every episode times out after
        // 20 s = 1000 steps; the env then restarts at the start.
        let cfg = BatchConfig {
            envs: 2,
            source: ScenarioSource::Fixed(scenario::hallway()),
            ..BatchConfig::default()
        };
        let mut b = BatchEnv::new(cfg);
        let start = b.outputs().state.clone();
        let mut done_at = Vec::new();
        for k in 0..2100 {
            let out = b.step(&[0.0; 6]);
            if out.done[0] == 1 {
                done_at.push(k);
                assert_eq!(out.state[..3], start[..3], "reset to the start pose");
            }
        }
        assert_eq!(done_at, vec![999, 1999]);
        let recs = b.take_records();
        assert_eq!(recs.len(), 4);
        assert!(recs.iter().all(|(_, r)| !r.success));
        // Driving down the hallway succeeds, with the success bonus.
        let cfg = BatchConfig {
            envs: 1,
            source: ScenarioSource::Fixed(scenario::hallway()),
            ..BatchConfig::default()
        };
        let mut b = BatchEnv::new(cfg);
        let mut total = 0.0;
        let mut finished = false;
        for _ in 0..1000 {
            let out = b.step(&[0.8, 0.0, 0.0]);
            total += out.reward[0];
            if out.done[0] == 1 {
                assert_eq!(out.success[0], 1);
                finished = true;
                break;
            }
        }
        assert!(finished);
        // Progress 8.6 m, bonus 10, about 540 steps at -0.01.
        assert!(total > 12.5 && total < 14.0, "{total}");
    }

    #[test]
    fn follower_commands_drive_the_baseline() {
        // Environment 0's first episode under follower_commands is the
        // episode follower::run_episode drives with the same seeds.
        let cfg = BatchConfig {
            envs: 2,
            seed: 3,
            source: ScenarioSource::Fixed(scenario::maze_hard()),
            ..BatchConfig::default()
        };
        let mut b = BatchEnv::new(cfg.clone());
        let mut cmds = vec![0f32; 6];
        let first = loop {
            b.follower_commands(&mut cmds);
            let again = cmds.clone();
            b.follower_commands(&mut cmds);
            assert_eq!(cmds, again, "same pose, same command");
            b.step(&cmds);
            if let Some(&(0, rec)) = b.take_records().iter().find(|(i, _)| *i == 0) {
                break rec;
            }
        };
        let (want, _) =
            crate::follower::run_episode(&scenario::maze_hard(), derive(3, 0, 0, 2), cfg.dt)
                .unwrap();
        assert_eq!(first, want);
        assert!(first.success);
        // Training worlds: 1,500 steps, every environment resets (a new
        // plan per episode) and most episodes succeed.
        let mut b = BatchEnv::new(BatchConfig {
            envs: 4,
            seed: 11,
            ..BatchConfig::default()
        });
        let mut cmds = vec![0f32; 12];
        let mut records = Vec::new();
        for _ in 0..1500 {
            b.follower_commands(&mut cmds);
            assert!(cmds.iter().all(|c| c.is_finite()));
            b.step(&cmds);
            records.extend(b.take_records());
        }
        let reset: std::collections::BTreeSet<usize> = records.iter().map(|(i, _)| *i).collect();
        assert_eq!(reset.len(), 4, "{records:?}");
        let wins = records.iter().filter(|(_, r)| r.success).count();
        assert!(
            records.len() >= 8 && wins * 10 >= records.len() * 8,
            "{records:?}"
        );
    }
}
