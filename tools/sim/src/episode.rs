//! Episodes and metrics. Success: within 0.4 m of the goal within 20 s.
//! `P_i` is the distance the robot travelled, `L_i` the shortest way to
//! success: the planner's shortest collision-free path to the goal less the
//! success radius (an episode ends on entering the radius, so the full
//! path length would give every success an SPL of 1); SPL is the mean of
//! `S_i L_i / max(P_i, L_i)`; CR the mean number of collisions per episode
//! (see `robot` for the count).

use crate::robot::{Robot, TrackingModel};
use crate::scenario::Scenario;

/// Success radius (m).
pub const SUCCESS_RADIUS: f32 = 0.4;
/// Time limit (s).
pub const TIME_LIMIT_S: f32 = 20.0;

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
    /// [`SUCCESS_RADIUS`].
    pub shortest: f32,
    /// Collisions.
    pub collisions: u32,
}

/// A running episode.
#[derive(Clone, Debug)]
pub struct Episode {
    /// The scenario.
    pub scenario: Scenario,
    /// The robot.
    pub robot: Robot,
    time_s: f32,
    path: f32,
    done: Option<EpisodeRecord>,
}

impl Episode {
    /// Starts at the scenario's start.
    pub fn new(scenario: Scenario, seed: u64) -> Self {
        Self {
            robot: Robot::new(scenario.start, TrackingModel::default(), seed),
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
        let success = self.goal_distance() <= SUCCESS_RADIUS;
        if success || self.time_s >= TIME_LIMIT_S {
            self.done = Some(EpisodeRecord {
                success,
                time_s: self.time_s,
                path: self.path,
                shortest: self.scenario.shortest,
                collisions: self.robot.collisions,
            });
        }
        self.done
    }
}

/// Success rate, SPL and CR over records.
pub fn metrics(records: &[EpisodeRecord]) -> (f32, f32, f32) {
    let n = records.len().max(1) as f32;
    let sr = records.iter().filter(|r| r.success).count() as f32 / n;
    let spl = records
        .iter()
        .map(|r| {
            let l = (r.shortest - SUCCESS_RADIUS).max(0.0);
            if r.success {
                if l > 0.0 {
                    l / r.path.max(l)
                } else {
                    1.0
                }
            } else {
                0.0
            }
        })
        .sum::<f32>()
        / n;
    let cr = records.iter().map(|r| r.collisions as f32).sum::<f32>() / n;
    (sr, spl, cr)
}
