//! Scenarios: the training worlds (8 m x 8 m, random boxes with a density
//! for a curriculum), Hallway (a passage just wider than the robot), Maze
//! Easy and Maze Hard (same maze; the hard goal lies behind dead ends), and
//! an out-of-distribution set with pits. Every generated scenario comes with
//! a start and a goal that the planner connects.

use crate::planner::shortest_path;
use crate::robot::{Pose, TrackingModel};
use crate::world::World;
use dreamflow_testkit::rng::SplitMix64;

/// A world with a start and a goal.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Name.
    pub name: String,
    /// Terrain.
    pub world: World,
    /// Start pose.
    pub start: Pose,
    /// Goal position.
    pub goal: [f32; 2],
    /// Shortest collision-free path length from start to goal (m).
    pub shortest: f32,
}

fn finish(name: &str, world: World, start: Pose, goal: [f32; 2]) -> Option<Scenario> {
    let shortest = shortest_path(&world, &TrackingModel::default(), [start.x, start.y], goal)?;
    Some(Scenario {
        name: name.into(),
        world,
        start,
        goal,
        shortest,
    })
}

/// A training world: `density` boxes per square metre (curriculum: 0.05 to
/// 0.5), sizes 0.2-1.0 m, heights 0.3-1.0 m; start and goal at least 3 m
/// apart, both free, connected (resampled until they are).
pub fn training(seed: u64, density: f32) -> Scenario {
    let mut rng = SplitMix64::new(seed);
    loop {
        let mut w = World::flat(8.0, 8.0, 0.1);
        let n = (density * 64.0).round() as usize;
        for _ in 0..n {
            let (x, y) = (rng.uniform(0.0, 8.0), rng.uniform(0.0, 8.0));
            let (sx, sy) = (rng.uniform(0.2, 1.0), rng.uniform(0.2, 1.0));
            w.set_box(
                [x - sx / 2.0, y - sy / 2.0],
                [x + sx / 2.0, y + sy / 2.0],
                rng.uniform(0.3, 1.0),
            );
        }
        for _ in 0..50 {
            let start = Pose {
                x: rng.uniform(0.6, 7.4),
                y: rng.uniform(0.6, 7.4),
                yaw: rng.uniform(-std::f32::consts::PI, std::f32::consts::PI),
            };
            let goal = [rng.uniform(0.6, 7.4), rng.uniform(0.6, 7.4)];
            if (goal[0] - start.x).hypot(goal[1] - start.y) < 3.0
                || crate::robot::Robot::collides(&w, &TrackingModel::default(), &start)
            {
                continue;
            }
            if let Some(s) = finish(
                &format!("training-{seed}-d{density}"),
                w.clone(),
                start,
                goal,
            ) {
                return s;
            }
        }
    }
}

/// Hallway: an 8 m passage 0.5 m wide (the robot is 0.31 m wide) between
/// 1 m walls; the goal is at its far end.
pub fn hallway() -> Scenario {
    let mut w = World::flat(10.0, 4.0, 0.1);
    w.set_box([1.0, 0.0], [9.0, 1.74], 1.0);
    w.set_box([1.0, 2.26], [9.0, 4.0], 1.0);
    finish(
        "hallway",
        w,
        Pose {
            x: 0.5,
            y: 2.0,
            yaw: 0.0,
        },
        [9.5, 2.0],
    )
    .expect("hallway is solvable")
}

fn maze() -> World {
    let mut w = World::flat(8.0, 8.0, 0.1);
    let wall = |w: &mut World, a: [f32; 2], b: [f32; 2]| w.set_box(a, b, 1.0);
    // Outer ring of walls with an opening at the start side.
    wall(&mut w, [0.0, 0.0], [8.0, 0.15]);
    wall(&mut w, [0.0, 7.85], [8.0, 8.0]);
    wall(&mut w, [0.0, 0.0], [0.15, 8.0]);
    wall(&mut w, [7.85, 0.0], [8.0, 8.0]);
    // Corridors 1.3 m wide with dead ends.
    wall(&mut w, [2.0, 0.0], [2.15, 6.0]);
    wall(&mut w, [4.0, 2.0], [4.15, 8.0]);
    wall(&mut w, [6.0, 0.0], [6.15, 6.0]);
    wall(&mut w, [4.15, 4.0], [5.3, 4.15]); // a dead-end pocket
    w
}

/// Maze Easy: the goal is down the start corridor, in sight.
pub fn maze_easy() -> Scenario {
    finish(
        "maze-easy",
        maze(),
        Pose {
            x: 1.0,
            y: 1.0,
            yaw: std::f32::consts::FRAC_PI_2,
        },
        [1.0, 5.5],
    )
    .expect("solvable")
}

/// Maze Hard: the goal is three corridors away, behind dead ends.
pub fn maze_hard() -> Scenario {
    finish(
        "maze-hard",
        maze(),
        Pose {
            x: 1.0,
            y: 1.0,
            yaw: std::f32::consts::FRAC_PI_2,
        },
        [7.0, 1.0],
    )
    .expect("solvable")
}

/// Out of distribution: a training world of `density` with pits
/// (0.3-0.8 m deep, 0.3-1.0 m wide) instead of boxes for half the obstacles.
pub fn pits(seed: u64, density: f32) -> Scenario {
    let mut s = training(seed, density / 2.0);
    let mut rng = SplitMix64::new(seed ^ 0x9E37);
    let n = (density / 2.0 * 64.0).round() as usize;
    for _ in 0..100 {
        let mut w = s.world.clone();
        for _ in 0..n {
            let (x, y) = (rng.uniform(0.0, 8.0), rng.uniform(0.0, 8.0));
            let size = rng.uniform(0.3, 1.0);
            w.set_box(
                [x - size / 2.0, y - size / 2.0],
                [x + size / 2.0, y + size / 2.0],
                -rng.uniform(0.3, 0.8),
            );
        }
        let start_free = !crate::robot::Robot::collides(&w, &TrackingModel::default(), &s.start);
        if start_free {
            if let Some(ok) = finish(&format!("pits-{seed}-d{density}"), w, s.start, s.goal) {
                s = ok;
                return s;
            }
        }
    }
    s
}
