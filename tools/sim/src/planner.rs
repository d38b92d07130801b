//! Shortest collision-free paths on the grid, for SPL's `L_i` and for
//! checking that scenarios are solvable: 8-connected Dijkstra over cells
//! that are free after inflating the obstacles by the footprint's half
//! width (the robot can always turn to pass where its width fits).

use crate::robot::TrackingModel;
use crate::world::World;
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Free cells after inflation by the footprint's half width, row-major like
/// the world.
pub fn free_mask(world: &World, model: &TrackingModel) -> Vec<bool> {
    free_mask_inflated(world, model, model.footprint[1] / 2.0)
}

/// Free cells after inflating obstacles (and the border) by `radius` (m).
pub fn free_mask_inflated(world: &World, model: &TrackingModel, radius: f32) -> Vec<bool> {
    let reach = (radius / world.resolution).ceil() as isize;
    let (rows, cols) = (world.rows as isize, world.cols as isize);
    let obstacle: Vec<bool> = world
        .heights
        .iter()
        .map(|h| h.abs() > model.obstacle_height)
        .collect();
    let mut free = vec![true; world.heights.len()];
    for r in 0..rows {
        for c in 0..cols {
            if !obstacle[(r * cols + c) as usize] {
                continue;
            }
            for dr in -reach..=reach {
                for dc in -reach..=reach {
                    let d = ((dr * dr + dc * dc) as f32).sqrt() * world.resolution;
                    let (rr, cc) = (r + dr, c + dc);
                    if d <= radius + world.resolution * 0.5
                        && rr >= 0
                        && cc >= 0
                        && rr < rows
                        && cc < cols
                    {
                        free[(rr * cols + cc) as usize] = false;
                    }
                }
            }
        }
    }
    // The world's border is a wall too.
    for r in 0..rows {
        for c in 0..cols {
            let edge = r.min(c).min(rows - 1 - r).min(cols - 1 - c);
            if (edge as f32) < radius / world.resolution {
                free[(r * cols + c) as usize] = false;
            }
        }
    }
    free
}

/// Length (m) of the shortest inflated-free path between two world points,
/// or None when there is none.
pub fn shortest_path(
    world: &World,
    model: &TrackingModel,
    from: [f32; 2],
    to: [f32; 2],
) -> Option<f32> {
    plan(world, model, from, to).map(|p| p.length)
}

/// A shortest path: the 8-connected grid path, shortened by cutting every
/// corner the free cells allow (the grid metric alone overestimates
/// straight diagonal runs by up to 8%).
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// Length of the shortened path (m).
    pub length: f32,
    /// Cell centres from the start's cell to the goal's cell (world, m);
    /// consecutive ones see each other through free cells.
    pub waypoints: Vec<[f32; 2]>,
}

/// Whether the segment `a`-`b` stays in free cells (sampled every quarter
/// cell).
pub fn line_of_sight(world: &World, free: &[bool], a: [f32; 2], b: [f32; 2]) -> bool {
    let len = (b[0] - a[0]).hypot(b[1] - a[1]);
    let n = (len / (world.resolution * 0.25)).ceil().max(1.0) as usize;
    (0..=n).all(|k| {
        let t = k as f32 / n as f32;
        world
            .cell(a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t)
            .is_some_and(|(r, c)| free[r * world.cols + c])
    })
}

/// Greedy string pulling: from each kept waypoint, jump to the farthest
/// later one in sight.
fn shortcut(world: &World, free: &[bool], path: &[[f32; 2]]) -> Vec<[f32; 2]> {
    let mut out = vec![path[0]];
    let mut i = 0;
    while i + 1 < path.len() {
        let j = (i + 1..path.len())
            .rev()
            .find(|&j| line_of_sight(world, free, path[i], path[j]))
            .unwrap_or(i + 1);
        out.push(path[j]);
        i = j;
    }
    out
}

/// The shortest inflated-free path between two world points, or None.
pub fn plan(world: &World, model: &TrackingModel, from: [f32; 2], to: [f32; 2]) -> Option<Plan> {
    plan_on(world, &free_mask(world, model), from, to)
}

/// [`plan`] on a precomputed [`free_mask`] of `world` (for many queries on
/// one world).
pub fn plan_on(world: &World, free: &[bool], from: [f32; 2], to: [f32; 2]) -> Option<Plan> {
    assert_eq!(free.len(), world.heights.len(), "a mask of this world");
    let (s, g) = (world.cell(from[0], from[1])?, world.cell(to[0], to[1])?);
    let cols = world.cols;
    let idx = |(r, c): (usize, usize)| r * cols + c;
    if !free[idx(s)] || !free[idx(g)] {
        return None;
    }
    let mut dist = vec![u64::MAX; free.len()];
    let mut came_from = vec![usize::MAX; free.len()];
    let mut heap = BinaryHeap::new();
    // Integer costs: 1000 per straight step, 1414 per diagonal one.
    dist[idx(s)] = 0;
    heap.push(Reverse((0u64, idx(s))));
    while let Some(Reverse((d, i))) = heap.pop() {
        if i == idx(g) {
            let mut waypoints = Vec::new();
            let mut k = i;
            loop {
                let (r, c) = (k / cols, k % cols);
                waypoints.push([
                    world.origin[0] + (c as f32 + 0.5) * world.resolution,
                    world.origin[1] + (r as f32 + 0.5) * world.resolution,
                ]);
                if k == idx(s) {
                    break;
                }
                k = came_from[k];
            }
            waypoints.reverse();
            let waypoints = shortcut(world, free, &waypoints);
            let length = waypoints
                .windows(2)
                .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
                .sum();
            return Some(Plan { length, waypoints });
        }
        if d > dist[i] {
            continue;
        }
        let (r, c) = ((i / cols) as isize, (i % cols) as isize);
        for (dr, dc, w) in [
            (0, 1, 1000),
            (1, 0, 1000),
            (0, -1, 1000),
            (-1, 0, 1000),
            (1, 1, 1414),
            (1, -1, 1414),
            (-1, 1, 1414),
            (-1, -1, 1414),
        ] {
            let (rr, cc) = (r + dr, c + dc);
            if rr < 0 || cc < 0 || rr >= world.rows as isize || cc >= cols as isize {
                continue;
            }
            let j = rr as usize * cols + cc as usize;
            // No corner cutting: both side cells of a diagonal must be free.
            let side_free = dr == 0
                || dc == 0
                || (free[(r as usize) * cols + cc as usize]
                    && free[rr as usize * cols + c as usize]);
            if free[j] && side_free && d + w < dist[j] {
                dist[j] = d + w;
                came_from[j] = i;
                heap.push(Reverse((d + w, j)));
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_and_around_a_wall() {
        let m = TrackingModel::default();
        let mut w = World::flat(8.0, 8.0, 0.1);
        let l = shortest_path(&w, &m, [1.05, 4.05], [7.05, 4.05]).unwrap();
        assert!((l - 6.0).abs() < 1e-3, "{l}");
        w.set_box([3.9, 1.0], [4.1, 8.0], 1.0); // wall with a gap at y < 1
        let p = plan(&w, &m, [1.05, 4.05], [7.05, 4.05]).unwrap();
        // Around the wall's end near (4, 0.9): two straight legs, shorter
        // than the 8-connected grid path, longer than the straight line.
        let legs = 2.95f32.hypot(3.2) * 2.0;
        assert!(
            p.length > legs && p.length < legs + 0.6,
            "detour {}",
            p.length
        );
        // Consecutive waypoints see each other through free cells.
        let free = free_mask(&w, &m);
        for pair in p.waypoints.windows(2) {
            assert!(line_of_sight(&w, &free, pair[0], pair[1]));
        }
        assert!(p.waypoints.len() <= 5, "{:?}", p.waypoints);
        assert!(p.waypoints.iter().any(|q| q[1] < 1.0), "through the gap");
        w.set_box([3.9, 0.0], [4.1, 1.0], 1.0); // closed
        assert_eq!(shortest_path(&w, &m, [1.05, 4.05], [7.05, 4.05]), None);
    }
}
