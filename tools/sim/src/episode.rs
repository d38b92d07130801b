//! Episodes and metrics. Success: within the success radius (0.4 m by
//! default) of the goal within the time limit (20 s by default). `P_i` is
//! the distance the robot travelled, `L_i` the shortest way to success: the
//! planner's shortest collision-free path to the goal less the success
//! radius (an episode ends on entering the radius, so the full path length
//! would give every success an SPL of 1); SPL is the mean of
//! `S_i L_i / max(P_i, L_i)`; CR the mean number of collisions per episode
//! (see `robot` for the count).
//!
//! [`EpisodeConfig`] holds an episode's time limit, success radius and
//! robot constants; [`EpisodeSettings`] is a partial one (the values a
//! scenario file, a command line or a Python call gives), laid over the
//! defaults. Every value has a range ([`limits`]), checked with a typed
//! [`ConfigError`].

use crate::robot::{Robot, TrackingModel};
use crate::scenario::Scenario;
use std::fmt;

/// Success radius (m): the default (the paper's).
pub const SUCCESS_RADIUS: f32 = 0.4;
/// Time limit (s): the default (the paper's).
pub const TIME_LIMIT_S: f32 = 20.0;

/// The accepted range of one setting: `[lo, hi]`, or `(lo, hi]` when
/// `lo_open`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limit {
    /// The setting's name: the Python keyword, the CLI flag (with `-` for
    /// `_`), the scenario file's key (robot constants under `robot:`); a
    /// component of a vector is `name[i]`.
    pub key: &'static str,
    /// The scenario file's key (`robot.` in front of a robot constant).
    pub yaml_key: &'static str,
    /// Lower bound.
    pub lo: f32,
    /// Upper bound (included).
    pub hi: f32,
    /// The lower bound is excluded.
    pub lo_open: bool,
    /// Unit, for messages.
    pub unit: &'static str,
}

impl Limit {
    /// Whether `v` is in the range (NaN is not).
    pub fn contains(&self, v: f32) -> bool {
        (if self.lo_open {
            v > self.lo
        } else {
            v >= self.lo
        }) && v <= self.hi
    }

    /// `v`, or the error naming this setting and its range.
    pub fn check(&self, v: f32) -> Result<f32, ConfigError> {
        if self.contains(v) {
            Ok(v)
        } else {
            Err(ConfigError {
                limit: *self,
                value: v,
            })
        }
    }
}

impl fmt::Display for Limit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let open = if self.lo_open { '(' } else { '[' };
        write!(f, "{open}{}, {}]", self.lo, self.hi)?;
        if !self.unit.is_empty() {
            write!(f, " {}", self.unit)?;
        }
        Ok(())
    }
}

/// The ranges of the settings (`docs/simulator.md`, "Episode settings").
/// They keep the simulator's guarantees: with any accepted robot and a
/// step of up to 1 s, the sub-steps of a motion stay within half a cell at
/// any accepted world resolution (see `robot`).
pub mod limits {
    use super::Limit;

    const fn limit(
        key: &'static str,
        yaml_key: &'static str,
        lo: f32,
        hi: f32,
        lo_open: bool,
        unit: &'static str,
    ) -> Limit {
        Limit {
            key,
            yaml_key,
            lo,
            hi,
            lo_open,
            unit,
        }
    }

    /// Time limit: (0, 600] s.
    pub const TIME_LIMIT: Limit = limit("time_limit", "time_limit", 0.0, 600.0, true, "s");
    /// Success radius: [0.05, 5] m.
    pub const SUCCESS_RADIUS: Limit =
        limit("success_radius", "success_radius", 0.05, 5.0, false, "m");
    /// Footprint length (along the heading): [0.2, 1.5] m.
    pub const FOOTPRINT_LENGTH: Limit =
        limit("footprint[0]", "robot.footprint[0]", 0.2, 1.5, false, "m");
    /// Footprint width: [0.1, 1] m.
    pub const FOOTPRINT_WIDTH: Limit =
        limit("footprint[1]", "robot.footprint[1]", 0.1, 1.0, false, "m");
    /// Linear tracking time constant: [0, 2] s (0: no lag).
    pub const TAU_LIN: Limit = limit("tau_lin", "robot.tau_lin", 0.0, 2.0, false, "s");
    /// Yaw-rate tracking time constant: [0, 2] s (0: no lag).
    pub const TAU_ANG: Limit = limit("tau_ang", "robot.tau_ang", 0.0, 2.0, false, "s");
    /// Linear acceleration limit: (0, 20] m/s^2.
    pub const ACC_LIN: Limit = limit("acc_lin", "robot.acc_lin", 0.0, 20.0, true, "m/s^2");
    /// Angular acceleration limit: (0, 50] rad/s^2.
    pub const ACC_ANG: Limit = limit("acc_ang", "robot.acc_ang", 0.0, 50.0, true, "rad/s^2");
    /// Largest `|vx|`: (0, 4] m/s.
    pub const MAX_VX: Limit = limit("max_speed[0]", "robot.max_speed[0]", 0.0, 4.0, true, "m/s");
    /// Largest `|vy|`: [0, 2] m/s (0: no sideways motion).
    pub const MAX_VY: Limit = limit("max_speed[1]", "robot.max_speed[1]", 0.0, 2.0, false, "m/s");
    /// Largest `|wz|`: (0, 4] rad/s.
    pub const MAX_WZ: Limit = limit(
        "max_speed[2]",
        "robot.max_speed[2]",
        0.0,
        4.0,
        true,
        "rad/s",
    );
    /// Relative velocity noise: [0, 0.5].
    pub const NOISE_REL: Limit = limit("noise_rel", "robot.noise_rel", 0.0, 0.5, false, "");
    /// Obstacle height: [0.02, 0.5] m.
    pub const OBSTACLE_HEIGHT: Limit = limit(
        "obstacle_height",
        "robot.obstacle_height",
        0.02,
        0.5,
        false,
        "m",
    );

    /// Every limit, in the order of [`super::EpisodeConfig::values`].
    pub const ALL: [Limit; 13] = [
        TIME_LIMIT,
        SUCCESS_RADIUS,
        FOOTPRINT_LENGTH,
        FOOTPRINT_WIDTH,
        TAU_LIN,
        TAU_ANG,
        ACC_LIN,
        ACC_ANG,
        MAX_VX,
        MAX_VY,
        MAX_WZ,
        NOISE_REL,
        OBSTACLE_HEIGHT,
    ];
}

/// A setting outside its range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConfigError {
    /// The setting and its range.
    pub limit: Limit,
    /// The refused value.
    pub value: f32,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} = {} is outside {}",
            self.limit.key, self.value, self.limit
        )
    }
}

impl std::error::Error for ConfigError {}

/// An episode's settings: time limit, success radius and the robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeConfig {
    /// Time limit (s), [`limits::TIME_LIMIT`].
    pub time_limit: f32,
    /// Success radius (m), [`limits::SUCCESS_RADIUS`].
    pub success_radius: f32,
    /// The robot's constants (each with its limit in [`limits`]).
    pub model: TrackingModel,
}

impl Default for EpisodeConfig {
    /// The paper's 20 s and 0.4 m, and the Go2 of `TrackingModel::default`.
    fn default() -> Self {
        Self {
            time_limit: TIME_LIMIT_S,
            success_radius: SUCCESS_RADIUS,
            model: TrackingModel::default(),
        }
    }
}

impl EpisodeConfig {
    /// Every value, in the order of [`limits::ALL`].
    pub fn values(&self) -> [f32; 13] {
        let m = &self.model;
        [
            self.time_limit,
            self.success_radius,
            m.footprint[0],
            m.footprint[1],
            m.tau_lin,
            m.tau_ang,
            m.acc_lin,
            m.acc_ang,
            m.max_speed[0],
            m.max_speed[1],
            m.max_speed[2],
            m.noise_rel,
            m.obstacle_height,
        ]
    }

    /// Checks every value against its range; the first one outside is the
    /// error.
    pub fn check(&self) -> Result<(), ConfigError> {
        for (limit, v) in limits::ALL.iter().zip(self.values()) {
            limit.check(v)?;
        }
        Ok(())
    }
}

/// Robot constants that are given (the others keep the value underneath).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RobotSettings {
    /// `TrackingModel::footprint`.
    pub footprint: Option<[f32; 2]>,
    /// `TrackingModel::tau_lin`.
    pub tau_lin: Option<f32>,
    /// `TrackingModel::tau_ang`.
    pub tau_ang: Option<f32>,
    /// `TrackingModel::acc_lin`.
    pub acc_lin: Option<f32>,
    /// `TrackingModel::acc_ang`.
    pub acc_ang: Option<f32>,
    /// `TrackingModel::max_speed`.
    pub max_speed: Option<[f32; 3]>,
    /// `TrackingModel::noise_rel`.
    pub noise_rel: Option<f32>,
    /// `TrackingModel::obstacle_height`.
    pub obstacle_height: Option<f32>,
}

/// A partial [`EpisodeConfig`]: the values that a scenario file, a command
/// line or a Python call gives. Precedence: explicit values (CLI, Python)
/// over the scenario file's over the defaults, key by key.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpisodeSettings {
    /// Time limit (s).
    pub time_limit: Option<f32>,
    /// Success radius (m).
    pub success_radius: Option<f32>,
    /// Robot constants.
    pub robot: RobotSettings,
}

impl EpisodeSettings {
    /// These values over `lower`: each value given here wins.
    pub fn over(&self, lower: &Self) -> Self {
        let (r, l) = (&self.robot, &lower.robot);
        Self {
            time_limit: self.time_limit.or(lower.time_limit),
            success_radius: self.success_radius.or(lower.success_radius),
            robot: RobotSettings {
                footprint: r.footprint.or(l.footprint),
                tau_lin: r.tau_lin.or(l.tau_lin),
                tau_ang: r.tau_ang.or(l.tau_ang),
                acc_lin: r.acc_lin.or(l.acc_lin),
                acc_ang: r.acc_ang.or(l.acc_ang),
                max_speed: r.max_speed.or(l.max_speed),
                noise_rel: r.noise_rel.or(l.noise_rel),
                obstacle_height: r.obstacle_height.or(l.obstacle_height),
            },
        }
    }

    /// `base` with these values laid over it, checked
    /// ([`EpisodeConfig::check`]).
    pub fn apply(&self, base: EpisodeConfig) -> Result<EpisodeConfig, ConfigError> {
        let mut c = base;
        let r = &self.robot;
        let m = &mut c.model;
        c.time_limit = self.time_limit.unwrap_or(c.time_limit);
        c.success_radius = self.success_radius.unwrap_or(c.success_radius);
        m.footprint = r.footprint.unwrap_or(m.footprint);
        m.tau_lin = r.tau_lin.unwrap_or(m.tau_lin);
        m.tau_ang = r.tau_ang.unwrap_or(m.tau_ang);
        m.acc_lin = r.acc_lin.unwrap_or(m.acc_lin);
        m.acc_ang = r.acc_ang.unwrap_or(m.acc_ang);
        m.max_speed = r.max_speed.unwrap_or(m.max_speed);
        m.noise_rel = r.noise_rel.unwrap_or(m.noise_rel);
        m.obstacle_height = r.obstacle_height.unwrap_or(m.obstacle_height);
        c.check()?;
        Ok(c)
    }

    /// These values over the defaults, checked.
    pub fn resolve(&self) -> Result<EpisodeConfig, ConfigError> {
        self.apply(EpisodeConfig::default())
    }

    /// Checks the values given here, each against its range (the
    /// defaults are in theirs).
    pub fn check(&self) -> Result<(), ConfigError> {
        self.resolve().map(|_| ())
    }
}

/// The record of one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeRecord {
    /// Reached the goal in time.
    pub success: bool,
    /// Time used (s).
    pub time_s: f32,
    /// Path travelled `P_i` (m).
    pub path: f32,
    /// Shortest collision-free path to the goal (m); `L_i` is this less
    /// the success radius.
    pub shortest: f32,
    /// Collisions.
    pub collisions: u32,
    /// The episode's success radius (m).
    pub success_radius: f32,
}

/// A running episode.
#[derive(Clone, Debug)]
pub struct Episode {
    /// The scenario.
    pub scenario: Scenario,
    /// The robot.
    pub robot: Robot,
    /// Time limit, success radius and the robot's constants.
    pub config: EpisodeConfig,
    time_s: f32,
    path: f32,
    done: Option<EpisodeRecord>,
}

impl Episode {
    /// Starts at the scenario's start, with the robot of `config`
    /// (robot noise from `seed`). The scenario's `shortest` should be the
    /// planner's for that robot (`scenario::fit`).
    pub fn new(scenario: Scenario, seed: u64, config: &EpisodeConfig) -> Self {
        Self {
            robot: Robot::new(scenario.start, config.model, seed),
            config: *config,
            scenario,
            time_s: 0.0,
            path: 0.0,
            done: None,
        }
    }

    /// Distance from the robot to the goal (m).
    pub fn goal_distance(&self) -> f32 {
        let g = self.scenario.goal;
        (g[0] - self.robot.pose.x).hypot(g[1] - self.robot.pose.y)
    }

    /// Time since the start (s).
    pub fn time_s(&self) -> f32 {
        self.time_s
    }

    /// One step; returns the record once the episode ended.
    pub fn step(&mut self, cmd: [f32; 3], dt: f32) -> Option<EpisodeRecord> {
        if self.done.is_some() {
            return self.done;
        }
        let before = self.robot.pose;
        self.robot.step(&self.scenario.world, cmd, dt);
        self.path += (self.robot.pose.x - before.x).hypot(self.robot.pose.y - before.y);
        self.time_s += dt;
        let success = self.goal_distance() <= self.config.success_radius;
        if success || self.time_s >= self.config.time_limit {
            self.done = Some(EpisodeRecord {
                success,
                time_s: self.time_s,
                path: self.path,
                shortest: self.scenario.shortest,
                collisions: self.robot.collisions,
                success_radius: self.config.success_radius,
            });
        }
        self.done
    }
}

impl EpisodeRecord {
    /// This episode's term of SPL: `S L / max(P, L)` with `L` the shortest
    /// way to the success radius (1 for a success that needed no travel).
    pub fn spl(&self) -> f32 {
        let l = (self.shortest - self.success_radius).max(0.0);
        match (self.success, l > 0.0) {
            (false, _) => 0.0,
            (true, true) => l / self.path.max(l),
            (true, false) => 1.0,
        }
    }
}

/// Success rate, SPL and CR over records (each record's `L_i` with its own
/// success radius).
pub fn metrics(records: &[EpisodeRecord]) -> (f32, f32, f32) {
    let n = records.len().max(1) as f32;
    let sr = records.iter().filter(|r| r.success).count() as f32 / n;
    let spl = records.iter().map(EpisodeRecord::spl).sum::<f32>() / n;
    let cr = records.iter().map(|r| r.collisions as f32).sum::<f32>() / n;
    (sr, spl, cr)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_have_ranges_and_precedence() {
        let d = EpisodeConfig::default();
        assert_eq!((d.time_limit, d.success_radius), (20.0, 0.4));
        d.check().unwrap();
        // Every limit refuses its bounds' outsides and NaN, and names the key.
        for (i, l) in limits::ALL.iter().enumerate() {
            let set = |v: f32| {
                let mut vals = d.values();
                vals[i] = v;
                let mut c = d;
                let m = &mut c.model;
                [c.time_limit, c.success_radius] = [vals[0], vals[1]];
                m.footprint = [vals[2], vals[3]];
                [m.tau_lin, m.tau_ang, m.acc_lin, m.acc_ang] = [vals[4], vals[5], vals[6], vals[7]];
                m.max_speed = [vals[8], vals[9], vals[10]];
                [m.noise_rel, m.obstacle_height] = [vals[11], vals[12]];
                assert_eq!(c.values().map(f32::to_bits), vals.map(f32::to_bits));
                c.check()
            };
            assert!(set(l.hi).is_ok() && set(l.hi * 0.5 + l.lo * 0.5).is_ok());
            assert_eq!(set(l.lo).is_ok(), !l.lo_open, "{}", l.key);
            for bad in [l.hi * 1.01, l.lo - 0.01, f32::NAN, f32::INFINITY] {
                let e = set(bad).unwrap_err();
                assert_eq!(e.limit, *l);
                assert!(e.to_string().starts_with(l.key), "{e}");
            }
        }
        let e = limits::TIME_LIMIT.check(700.0).unwrap_err();
        assert_eq!(e.to_string(), "time_limit = 700 is outside (0, 600] s");
        assert_eq!(limits::NOISE_REL.to_string(), "[0, 0.5]");
        // Explicit values over the file's over the defaults, key by key.
        let file = EpisodeSettings {
            time_limit: Some(10.0),
            success_radius: Some(1.0),
            robot: RobotSettings {
                tau_lin: Some(0.3),
                ..Default::default()
            },
        };
        let cli = EpisodeSettings {
            time_limit: Some(30.0),
            ..Default::default()
        };
        let c = cli.over(&file).resolve().unwrap();
        assert_eq!((c.time_limit, c.success_radius), (30.0, 1.0));
        assert_eq!(c.model.tau_lin, 0.3);
        assert_eq!(c.model.tau_ang, d.model.tau_ang);
        assert_eq!(EpisodeSettings::default().resolve().unwrap(), d);
        let bad = EpisodeSettings {
            robot: RobotSettings {
                max_speed: Some([1.0, 1.0, 9.0]),
                ..Default::default()
            },
            ..Default::default()
        };
        assert_eq!(bad.check().unwrap_err().limit, limits::MAX_WZ);
    }

    #[test]
    fn episodes_end_at_the_configured_limits() {
        let s = crate::scenario::hallway();
        let config = EpisodeConfig {
            time_limit: 1.0,
            ..EpisodeConfig::default()
        };
        let mut ep = Episode::new(s.clone(), 1, &config);
        let steps = (1..).find(|_| ep.step([0.0; 3], 0.02).is_some()).unwrap();
        // 50 steps of 0.02 s, summed in f32, fall just short of 1 s.
        assert_eq!(steps, 51);
        // A 5 m radius: success about 4 m down the 9 m hallway.
        let config = EpisodeConfig {
            success_radius: 5.0,
            ..EpisodeConfig::default()
        };
        let mut ep = Episode::new(s.clone(), 1, &config);
        let rec = (0..).find_map(|_| ep.step([1.0, 0.0, 0.0], 0.02)).unwrap();
        assert!(rec.success && rec.success_radius == 5.0);
        assert!((ep.goal_distance() - 5.0).abs() < 0.05);
        // SPL's L_i uses the record's radius.
        let (_, spl, _) = metrics(&[rec]);
        let l = s.shortest - 5.0;
        assert!((spl - l / rec.path.max(l)).abs() < 1e-6, "{spl}");
    }
}
