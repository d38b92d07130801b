//! Shortest collision-free paths on the grid, for SPL's `L_i` and for
//! checking that scenarios are solvable: 8-connected Dijkstra over cells
//! that are free after inflating the obstacles by the footprint's half
//! width (the robot can always turn to pass where its width fits).

use crate::robot::TrackingModel;
use crate::world::World;
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Free cells after inflation, row-major like the world.
pub fn free_mask(world: &World, model: &TrackingModel) -> Vec<bool> {
    let radius = model.footprint[1] / 2.0;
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

/// A shortest path on the grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// Length (m), in the grid's metric (1 or sqrt 2 cells per step).
    pub length: f32,
    /// Cell centres from the start's cell to the goal's cell (world, m).
    pub waypoints: Vec<[f32; 2]>,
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
            return Some(Plan {
                length: d as f32 / 1000.0 * world.resolution,
                waypoints,
            });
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
        assert!(p.length > 8.0, "detour {}", p.length);
        // The waypoints are 8-connected, free and add up to the length.
        let free = free_mask(&w, &m);
        let mut sum = 0.0;
        for pair in p.waypoints.windows(2) {
            let d = (pair[1][0] - pair[0][0]).hypot(pair[1][1] - pair[0][1]);
            assert!(d < 0.15, "steps are one cell");
            sum += d;
        }
        for q in &p.waypoints {
            let (r, c) = w.cell(q[0], q[1]).unwrap();
            assert!(free[r * w.cols + c]);
        }
        assert!((sum - p.length).abs() < 1e-2, "{sum} vs {}", p.length);
        assert!(p.waypoints.iter().any(|q| q[1] < 1.0), "through the gap");
        w.set_box([3.9, 0.0], [4.1, 1.0], 1.0); // closed
        assert_eq!(shortest_path(&w, &m, [1.05, 4.05], [7.05, 4.05]), None);
    }
}
