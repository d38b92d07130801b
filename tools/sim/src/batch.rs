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

use crate::episode::{ConfigError, Episode, EpisodeConfig, EpisodeRecord};
use crate::follower::PathFollower;
use crate::map_file::MapFileError;
use crate::robot::TrackingModel;
use crate::scenario::{self, Scenario};
use crate::sensing::Sensor;
use dreamflow_common::rng::SplitMix64;
use dreamflow_core::MapGeometry;
use std::fmt;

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
        Self::by_name_with(name, seed, &TrackingModel::default())
    }

    /// [`Self::by_name`], a named generated scenario generated for the
    /// robot of `model` (`scenario::by_name_with`).
    pub fn by_name_with(name: &str, seed: u64, model: &TrackingModel) -> Option<Self> {
        Some(match name {
            "training" => Self::Training,
            "pits" => Self::Pits,
            other => Self::Fixed(scenario::by_name_with(other, seed, model)?),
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
    /// Time limit, success radius and robot constants of every episode
    /// (each in its range, `episode::limits`). Generated scenarios are
    /// generated for this robot; a fixed one is [`scenario::fit`] to it
    /// when it is not the default robot.
    pub episode: EpisodeConfig,
}

/// Why [`BatchEnv::try_new`] refused a configuration.
#[derive(Debug)]
pub enum BatchError {
    /// `envs` outside 1 to [`MAX_ENVS`].
    Envs(usize),
    /// `dt` outside (0, [`MAX_DT`]] s.
    Dt(f32),
    /// `density` outside 0 to `scenario::MAX_DENSITY`.
    Density(f32),
    /// An episode setting outside its range.
    Setting(ConfigError),
    /// The fixed scenario does not suit the configured robot (start in
    /// collision, or no path for its planner).
    Scenario(MapFileError),
}

impl fmt::Display for BatchError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Envs(n) => write!(f, "envs must be 1 to {MAX_ENVS}, got {n}"),
            Self::Dt(dt) => write!(f, "dt must be in (0, {MAX_DT}] s, got {dt}"),
            Self::Density(d) => write!(
                f,
                "density {d} outside 0..={} boxes per m^2",
                scenario::MAX_DENSITY
            ),
            Self::Setting(e) => write!(f, "{e}"),
            Self::Scenario(e) => write!(f, "the fixed scenario for this robot: {e}"),
        }
    }
}

impl std::error::Error for BatchError {}

impl Default for BatchConfig {
    fn default() -> Self {
        Self {
            envs: 1,
            seed: 0,
            density: 0.2,
            source: ScenarioSource::Training,
            dt: 0.02,
            occlude_extended: false,
            episode: EpisodeConfig::default(),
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
            local: vec![0.0; n * MapGeometry::LOCAL.cells()],
            extended: vec![0.0; n * MapGeometry::EXTENDED.cells()],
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
    /// Checks the sizes and settings of `config` (not its scenario source):
    /// `envs`, `dt`, `density` and the episode settings.
    pub fn check(config: &BatchConfig) -> Result<(), BatchError> {
        if !(1..=MAX_ENVS).contains(&config.envs) {
            return Err(BatchError::Envs(config.envs));
        }
        if !(config.dt > 0.0 && config.dt <= MAX_DT) {
            return Err(BatchError::Dt(config.dt));
        }
        if !(0.0..=scenario::MAX_DENSITY).contains(&config.density) {
            return Err(BatchError::Density(config.density));
        }
        config.episode.check().map_err(BatchError::Setting)
    }

    /// A batch, every environment at the start of its first episode.
    /// Panics on a configuration [`Self::try_new`] refuses.
    pub fn new(config: BatchConfig) -> Self {
        Self::try_new(config).unwrap_or_else(|e| panic!("{e}"))
    }

    /// A batch, every environment at the start of its first episode; or
    /// why the configuration is refused.
    pub fn try_new(mut config: BatchConfig) -> Result<Self, BatchError> {
        Self::check(&config)?;
        let model = config.episode.model;
        if model != TrackingModel::default() {
            if let ScenarioSource::Fixed(sc) = &mut config.source {
                *sc = scenario::fit(sc.clone(), &model).map_err(BatchError::Scenario)?;
            }
        }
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
        Ok(b)
    }

    fn start(config: &BatchConfig, env: usize, episode: u64) -> Env {
        let s = derive(config.seed, env, episode, 1);
        let model = &config.episode.model;
        let scenario = match &config.source {
            ScenarioSource::Training => scenario::training_with(s, config.density, model),
            ScenarioSource::Pits => scenario::pits_with(s, config.density, model),
            ScenarioSource::Fixed(sc) => sc.clone(),
        };
        let seed = derive(config.seed, env, episode, 2);
        let episode_state = Episode::new(scenario, seed, &config.episode);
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
        let (ls, es) = (&MapGeometry::LOCAL, &MapGeometry::EXTENDED);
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
        let model = self.config.episode.model;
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
        let (want, _) = crate::follower::run_episode(
            &scenario::maze_hard(),
            derive(3, 0, 0, 2),
            cfg.dt,
            &EpisodeConfig::default(),
        )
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

    #[test]
    fn episode_settings_reach_every_environment() {
        // A 5 s limit: standing still, every episode ends after 250 steps.
        let mut episode = EpisodeConfig {
            time_limit: 5.0,
            ..EpisodeConfig::default()
        };
        let cfg = BatchConfig {
            envs: 2,
            source: ScenarioSource::Fixed(scenario::hallway()),
            episode,
            ..BatchConfig::default()
        };
        let mut b = BatchEnv::new(cfg.clone());
        let done = (1..=600).filter(|_| b.step(&[0.0; 6]).done[0] == 1).count();
        assert_eq!(done, 2);
        // A slower robot: a smaller speed limit caps the tracked velocity.
        episode.model.max_speed = [0.3, 0.3, 1.0];
        let mut b = BatchEnv::new(BatchConfig {
            episode,
            ..cfg.clone()
        });
        for _ in 0..100 {
            b.step(&[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        }
        let vx = b.outputs().state[3];
        assert!(vx > 0.25 && vx <= 0.3 * 1.05, "{vx}");
        // Training worlds are generated for the robot: a wide one fits.
        episode.model.footprint = [0.9, 0.6];
        let b = BatchEnv::new(BatchConfig {
            envs: 3,
            episode,
            ..BatchConfig::default()
        });
        for i in 0..3 {
            let s = b.scenario(i);
            assert!(!crate::Robot::collides(&s.world, &episode.model, &s.start));
            let l = crate::planner::shortest_path(
                &s.world,
                &episode.model,
                [s.start.x, s.start.y],
                s.goal,
            );
            assert_eq!(l, Some(s.shortest));
        }
        // The hallway (0.5 m wide) does not fit a 0.6 m wide robot; bad
        // values are typed errors.
        let e = BatchEnv::try_new(BatchConfig {
            episode,
            ..cfg.clone()
        })
        .err()
        .unwrap();
        assert!(matches!(e, BatchError::Scenario(_)), "{e}");
        episode.success_radius = 0.0;
        let e = BatchEnv::try_new(BatchConfig {
            episode,
            ..cfg.clone()
        })
        .err()
        .unwrap();
        assert!(e.to_string().contains("success_radius"), "{e}");
        let e = BatchEnv::try_new(BatchConfig { envs: 0, ..cfg })
            .err()
            .unwrap();
        assert!(matches!(e, BatchError::Envs(0)));
    }
}
