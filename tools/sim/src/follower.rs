//! A privileged baseline driver: it knows the whole map, plans the shortest
//! inflated-free path once and follows it by pure pursuit. It drives the
//! `dreamflow sim run` pictures and gives reference SR/SPL/CR figures; it is
//! not the DreamFlow policy.

use crate::episode::EpisodeConfig;
use crate::planner::Plan;
use crate::robot::{Pose, TrackingModel};
use crate::scenario::Scenario;

/// Pure pursuit on a planned path.
#[derive(Clone, Debug)]
pub struct PathFollower {
    waypoints: Vec<[f32; 2]>,
    next: usize,
    /// Look-ahead distance (m).
    pub lookahead: f32,
    /// Cruise speed (m/s).
    pub speed: f32,
    /// Yaw-rate gain (1/s) and limit (rad/s).
    pub turn_gain: f32,
    /// Yaw-rate limit (rad/s).
    pub max_turn: f32,
}

impl PathFollower {
    /// Follows `plan` with the defaults: 0.5 m look-ahead, 0.9 m/s, yaw
    /// gain 2.5 /s up to 1.5 rad/s.
    pub fn new(plan: &Plan) -> Self {
        // Resample the legs every 0.1 m: the pursuit point then slides along
        // the path instead of jumping from corner to corner.
        let mut waypoints = vec![plan.waypoints[0]];
        for w in plan.waypoints.windows(2) {
            let n = ((w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]) / 0.1)
                .ceil()
                .max(1.0) as usize;
            for k in 1..=n {
                let t = k as f32 / n as f32;
                waypoints.push([
                    w[0][0] + (w[1][0] - w[0][0]) * t,
                    w[0][1] + (w[1][1] - w[0][1]) * t,
                ]);
            }
        }
        Self {
            waypoints,
            next: 0,
            lookahead: 0.5,
            speed: 0.9,
            turn_gain: 2.5,
            max_turn: 1.5,
        }
    }

    /// The command `(vx, vy, wz)` at `pose`: steer at the first waypoint
    /// farther than the look-ahead, slow down for large heading errors
    /// (turning in place beyond 60 degrees).
    pub fn command(&mut self, pose: &Pose) -> [f32; 3] {
        let d = |w: [f32; 2]| (w[0] - pose.x).hypot(w[1] - pose.y);
        while self.next + 1 < self.waypoints.len() && d(self.waypoints[self.next]) < self.lookahead
        {
            self.next += 1;
        }
        let Some(&target) = self.waypoints.get(self.next) else {
            return [0.0; 3];
        };
        let heading = (target[1] - pose.y).atan2(target[0] - pose.x);
        let mut err = heading - pose.yaw;
        while err > std::f32::consts::PI {
            err -= std::f32::consts::TAU;
        }
        while err < -std::f32::consts::PI {
            err += std::f32::consts::TAU;
        }
        let wz = (self.turn_gain * err).clamp(-self.max_turn, self.max_turn);
        let vx = if err.abs() > std::f32::consts::FRAC_PI_3 {
            0.0
        } else {
            self.speed * err.cos()
        };
        [vx, 0.0, wz]
    }
}

/// Obstacle clearance (m) the baseline plans with where it can (for the
/// Go2; see [`clearance`]).
pub const CLEARANCE: f32 = 0.4;

/// The clearance the baseline plans with for `model`: a bit more than the
/// half length (5 cm), and at least [`CLEARANCE`] (exactly that for the
/// default robot).
pub fn clearance(model: &TrackingModel) -> f32 {
    CLEARANCE.max(model.footprint[0] / 2.0 + 0.05)
}

/// The baseline's plan in `scenario` from `from` to the goal: kept clear
/// of obstacles by [`clearance`] (a bit more than the half length) where
/// the map allows it, so the long body does not clip corners; else planned
/// with the standard inflation. None when the planner finds no path.
pub fn baseline_plan(scenario: &Scenario, model: &TrackingModel, from: [f32; 2]) -> Option<Plan> {
    let wide = crate::planner::free_mask_inflated(&scenario.world, model, clearance(model));
    crate::planner::plan_on(&scenario.world, &wide, from, scenario.goal)
        .or_else(|| crate::planner::plan(&scenario.world, model, from, scenario.goal))
}

impl PathFollower {
    /// The baseline driver of `scenario`: [`baseline_plan`] from `from`,
    /// followed with the defaults of [`PathFollower::new`]. None when the
    /// planner finds no path.
    pub fn for_scenario(
        scenario: &Scenario,
        model: &TrackingModel,
        from: [f32; 2],
    ) -> Option<Self> {
        baseline_plan(scenario, model, from).map(|p| Self::new(&p))
    }
}

/// Runs one episode of `scenario` with the baseline (robot noise from
/// `seed`, steps of `dt`, the time limit, success radius and robot of
/// `config`); returns its record and the poses, start included. None when
/// the planner finds no path.
pub fn run_episode(
    scenario: &Scenario,
    seed: u64,
    dt: f32,
    config: &EpisodeConfig,
) -> Option<(crate::episode::EpisodeRecord, Vec<Pose>)> {
    let s = scenario.start;
    let mut follower = PathFollower::for_scenario(scenario, &config.model, [s.x, s.y])?;
    let mut episode = crate::episode::Episode::new(scenario.clone(), seed, config);
    let mut poses = vec![episode.robot.pose];
    loop {
        let cmd = follower.command(&episode.robot.pose);
        let end = episode.step(cmd, dt);
        poses.push(episode.robot.pose);
        if let Some(rec) = end {
            return Some((rec, poses));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario;

    #[test]
    fn baseline_reaches_the_goal_of_the_named_scenarios() {
        for s in [
            scenario::hallway(),
            scenario::maze_easy(),
            scenario::maze_hard(),
        ] {
            let (rec, poses) = run_episode(&s, 1, 0.02, &EpisodeConfig::default()).unwrap();
            assert!(rec.success, "{}: {rec:?}", s.name);
            assert!(rec.path >= rec.shortest * 0.9, "{}: {rec:?}", s.name);
            assert_eq!(poses.len() as f32, (rec.time_s / 0.02).round() + 1.0);
        }
        assert_eq!(clearance(&crate::TrackingModel::default()), CLEARANCE);
    }
}
