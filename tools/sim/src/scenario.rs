//! Scenarios: the training worlds (8 m x 8 m, random boxes with a density
//! for a curriculum), Hallway (a passage just wider than the robot), Maze
//! Easy and Maze Hard (same maze; the hard goal lies behind dead ends), and
//! an out-of-distribution set with pits. Every generated scenario comes with
//! a start and a goal that the planner connects.

use crate::episode::{EpisodeConfig, EpisodeSettings};
use crate::map_file::{self, MapFileError, MapMeta};
use crate::planner::shortest_path;
use crate::robot::{Pose, TrackingModel};
use crate::world::World;
use dreamflow_common::rng::SplitMix64;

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

fn finish(
    name: &str,
    world: World,
    start: Pose,
    goal: [f32; 2],
    model: &TrackingModel,
) -> Option<Scenario> {
    let shortest = shortest_path(&world, model, [start.x, start.y], goal)?;
    Some(Scenario {
        name: name.into(),
        world,
        start,
        goal,
        shortest,
    })
}

/// A free start pose and a goal at least `min_distance` apart, connected by
/// the planner, with the shortest path's length, for the robot of `model`;
/// None when 200 draws found none.
pub fn sample_start_goal(
    world: &World,
    rng: &mut SplitMix64,
    min_distance: f32,
    model: &TrackingModel,
) -> Option<(Pose, [f32; 2], f32)> {
    let margin = 0.6f32;
    let (lo, hi) = (world.origin, world.extent());
    if hi[0] - lo[0] <= 2.0 * margin || hi[1] - lo[1] <= 2.0 * margin {
        return None;
    }
    let free = crate::planner::free_mask(world, model);
    let is_free = |x: f32, y: f32| {
        world
            .cell(x, y)
            .is_some_and(|(r, c)| free[r * world.cols + c])
    };
    for _ in 0..200 {
        let start = Pose {
            x: rng.uniform(lo[0] + margin, hi[0] - margin),
            y: rng.uniform(lo[1] + margin, hi[1] - margin),
            yaw: rng.uniform(-std::f32::consts::PI, std::f32::consts::PI),
        };
        let goal = [
            rng.uniform(lo[0] + margin, hi[0] - margin),
            rng.uniform(lo[1] + margin, hi[1] - margin),
        ];
        if (goal[0] - start.x).hypot(goal[1] - start.y) < min_distance
            || !is_free(start.x, start.y)
            || !is_free(goal[0], goal[1])
            || crate::robot::Robot::collides(world, model, &start)
        {
            continue;
        }
        if let Some(p) = crate::planner::plan_on(world, &free, [start.x, start.y], goal) {
            return Some((start, goal, p.length));
        }
    }
    None
}

/// Highest obstacle density the generators accept (boxes per m^2).
pub const MAX_DENSITY: f32 = 1.0;

/// World redraws before a generator lowers the density by 10% (never
/// reached for the densities tested, up to [`MAX_DENSITY`]).
const MAX_REDRAWS: usize = 1000;

/// Training worlds a pit world is tried on before the density is lowered.
const PIT_BASES: u64 = 20;

/// The next density down: 10% lower, 0 below 0.01 boxes per m^2.
fn lower(density: f32) -> f32 {
    if density < 0.01 {
        0.0
    } else {
        density * 0.9
    }
}

/// A training world: `density` boxes per square metre (curriculum: 0.05 to
/// 0.5), sizes 0.2-1.0 m, heights 0.3-1.0 m; start and goal at least 3 m
/// apart, both free, connected (the world is redrawn until they are; after
/// 1,000 redraws the density is lowered by 10%).
pub fn training(seed: u64, density: f32) -> Scenario {
    training_with(seed, density, &TrackingModel::default())
}

/// [`training`] for the robot of `model`: start and goal free and
/// connected for its footprint and obstacle height (the same world as
/// [`training`] for the default robot).
pub fn training_with(seed: u64, density: f32, model: &TrackingModel) -> Scenario {
    assert!(
        (0.0..=MAX_DENSITY).contains(&density),
        "density {density} outside 0..={MAX_DENSITY} boxes per m^2"
    );
    let mut rng = SplitMix64::new(seed);
    for _ in 0..MAX_REDRAWS {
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
        if let Some((start, goal, shortest)) = sample_start_goal(&w, &mut rng, 3.0, model) {
            return Scenario {
                name: format!("training-{seed}-d{density}"),
                world: w,
                start,
                goal,
                shortest,
            };
        }
    }
    // Too dense to connect a start and a goal: lower the density by 10%
    // (an empty world always succeeds), so the generator never fails.
    training_with(seed, lower(density), model)
}

/// A scenario from a file (`map_file`), for the default robot, or for
/// the robot the file's `robot:` keys describe: [`from_file_with`] without
/// explicit settings.
pub fn from_file(path: &std::path::Path, seed: u64) -> Result<Scenario, MapFileError> {
    from_file_with(path, seed, &EpisodeSettings::default()).map(|(s, _)| s)
}

/// A scenario from a file (`map_file`) and its episode settings: the
/// file's `time_limit`, `success_radius` and `robot:` keys over the
/// defaults, and `explicit` over those (key by key). The start and goal
/// are the YAML's, or, when it has none, sampled from `seed` at least 3 m
/// apart (2 m, then 1 m, in worlds too small for that), for that robot.
/// Refused when a setting is out of range, the floor is not at 0 m, the
/// given start is outside or in collision, the goal is outside, or the
/// planner finds no path.
pub fn from_file_with(
    path: &std::path::Path,
    seed: u64,
    explicit: &EpisodeSettings,
) -> Result<(Scenario, EpisodeConfig), MapFileError> {
    let (meta, world) = map_file::load(path)?;
    let config = explicit
        .over(&meta.settings)
        .resolve()
        .map_err(MapFileError::Setting)?;
    let model = config.model;
    map_file::check_ground(&world, model.obstacle_height)?;
    let name = meta.name.clone().unwrap_or_else(|| {
        path.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scenario".into())
    });
    let start_goal = match (meta.start, meta.goal) {
        (Some([x, y, yaw]), Some(goal)) => (Pose { x, y, yaw }, goal),
        _ => {
            let mut rng = SplitMix64::new(seed);
            let (start, goal, _) = [3.0, 2.0, 1.0]
                .into_iter()
                .find_map(|d| sample_start_goal(&world, &mut rng, d, &model))
                .ok_or_else(|| {
                    MapFileError::Placement("no connected free start and goal found".into())
                })?;
            (start, goal)
        }
    };
    let (start, goal) = start_goal;
    let scenario = Scenario {
        name,
        world,
        start,
        goal,
        shortest: 0.0,
    };
    Ok((fit(scenario, &model)?, config))
}

/// `scenario` for the robot of `model`: refused when the start or goal is
/// outside the world, the footprint at the start overlaps an obstacle, or
/// the planner (inflated by this robot's half width) finds no path;
/// otherwise `shortest` is the planner's for this robot (for the default
/// robot, a generated scenario comes back unchanged).
pub fn fit(mut scenario: Scenario, model: &TrackingModel) -> Result<Scenario, MapFileError> {
    let (start, goal, world) = (scenario.start, scenario.goal, &scenario.world);
    let Pose { x, y, yaw } = start;
    if world.cell(x, y).is_none() || world.cell(goal[0], goal[1]).is_none() {
        return Err(MapFileError::Placement(format!(
            "start ({x}, {y}) or goal ({}, {}) is outside the world",
            goal[0], goal[1]
        )));
    }
    if crate::robot::Robot::collides(world, model, &start) {
        return Err(MapFileError::Placement(format!(
            "the footprint at the start ({x}, {y}, yaw {yaw}) overlaps an obstacle"
        )));
    }
    scenario.shortest = shortest_path(world, model, [x, y], goal).ok_or_else(|| {
        MapFileError::Placement(format!(
            "the planner finds no path from ({x}, {y}) to ({}, {})",
            goal[0], goal[1]
        ))
    })?;
    Ok(scenario)
}

/// Writes `scenario` as a scenario file (YAML at `path`, PNG beside it),
/// start and goal included.
pub fn to_file(scenario: &Scenario, path: &std::path::Path) -> Result<(), MapFileError> {
    let meta = MapMeta {
        image: String::new(),
        resolution: scenario.world.resolution,
        origin: scenario.world.origin,
        height_scale: 1.0,
        height_offset: 0.0,
        negate: false,
        name: Some(scenario.name.clone()),
        start: Some([scenario.start.x, scenario.start.y, scenario.start.yaw]),
        goal: Some(scenario.goal),
        ..MapMeta::default()
    };
    map_file::save(path, &scenario.world, meta)
}

/// The named scenarios: `hallway`, `maze-easy`, `maze-hard`,
/// `training-<density>` and `pits-<density>` (seeded by `seed`; density
/// up to [`MAX_DENSITY`]).
pub fn by_name(name: &str, seed: u64) -> Option<Scenario> {
    by_name_with(name, seed, &TrackingModel::default())
}

/// [`by_name`], the generated scenarios (`training-<density>`,
/// `pits-<density>`) generated for the robot of `model`; the fixed ones
/// (hallway, mazes) are as designed, for the default robot ([`fit`] them
/// to another).
pub fn by_name_with(name: &str, seed: u64, model: &TrackingModel) -> Option<Scenario> {
    let density = |prefix: &str| {
        name.strip_prefix(prefix)?
            .parse::<f32>()
            .ok()
            .filter(|d| (0.0..=MAX_DENSITY).contains(d))
    };
    Some(match name {
        "hallway" => hallway(),
        "maze-easy" => maze_easy(),
        "maze-hard" => maze_hard(),
        _ => {
            if let Some(d) = density("training-") {
                training_with(seed, d, model)
            } else if let Some(d) = density("pits-") {
                pits_with(seed, d, model)
            } else {
                return None;
            }
        }
    })
}

/// Hallway: an 8 m passage 0.5 m (five cells) wide, the narrowest the
/// planner's inflation passes (the robot is 0.31 m wide), between
/// 1 m walls; the goal is at its far end.
pub fn hallway() -> Scenario {
    let mut w = World::flat(10.0, 4.0, 0.1);
    w.set_box([1.0, 0.0], [9.0, 1.69], 1.0);
    w.set_box([1.0, 2.21], [9.0, 4.0], 1.0);
    finish(
        "hallway",
        w,
        Pose {
            x: 0.5,
            y: 1.95,
            yaw: 0.0,
        },
        [9.5, 1.95],
        &TrackingModel::default(),
    )
    .expect("hallway is solvable")
}

fn maze() -> World {
    let mut w = World::flat(8.0, 8.0, 0.1);
    let wall = |w: &mut World, a: [f32; 2], b: [f32; 2]| w.set_box(a, b, 1.0);
    // Outer ring of walls.
    wall(&mut w, [0.0, 0.0], [8.0, 0.15]);
    wall(&mut w, [0.0, 7.85], [8.0, 8.0]);
    wall(&mut w, [0.0, 0.0], [0.15, 8.0]);
    wall(&mut w, [7.85, 0.0], [8.0, 8.0]);
    // The start corridor (x < 2) opens to the middle one at the top; the
    // middle one (2.15 < x < 4) opens to the east part only at the bottom,
    // so its upper half is a dead end for a robot heading east; a pocket
    // in the east part is another.
    wall(&mut w, [2.0, 0.0], [2.15, 4.5]);
    wall(&mut w, [4.0, 1.6], [4.15, 8.0]);
    wall(&mut w, [5.5, 3.0], [8.0, 3.15]);
    wall(&mut w, [5.5, 3.15], [5.65, 5.5]);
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
        &TrackingModel::default(),
    )
    .expect("solvable")
}

/// Maze Hard: the goal lies 4.5 m east of the start, behind two walls: the
/// way leads up the start corridor, down the middle one past its dead end
/// and under the second wall (9.5 m).
pub fn maze_hard() -> Scenario {
    finish(
        "maze-hard",
        maze(),
        Pose {
            x: 1.0,
            y: 1.0,
            yaw: std::f32::consts::FRAC_PI_2,
        },
        [5.5, 1.0],
        &TrackingModel::default(),
    )
    .expect("solvable")
}

/// Out of distribution: a training world of `density` with pits
/// (0.3-0.8 m deep, 0.3-1.0 m wide) instead of boxes for half the obstacles.
pub fn pits(seed: u64, density: f32) -> Scenario {
    pits_with(seed, density, &TrackingModel::default())
}

/// [`pits`] for the robot of `model` (as [`training_with`]).
pub fn pits_with(seed: u64, density: f32, model: &TrackingModel) -> Scenario {
    let n = (density / 2.0 * 64.0).round() as usize;
    // A training world of half the density (the first from `seed`, then
    // further ones), dug with pits until start and goal stay connected.
    for base in 0..PIT_BASES {
        let s = training_with(
            seed.wrapping_add(base.wrapping_mul(0x9E37_79B9)),
            density / 2.0,
            model,
        );
        let mut rng = SplitMix64::new(seed ^ 0x9E37 ^ base.wrapping_mul(0xA5A5));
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
            let start_free = !crate::robot::Robot::collides(&w, model, &s.start);
            if start_free {
                let name = format!("pits-{seed}-d{density}");
                if let Some(ok) = finish(&name, w, s.start, s.goal, model) {
                    return ok;
                }
            }
        }
    }
    // As for `training`: lower the density by 10%.
    pits_with(seed, lower(density), model)
}
