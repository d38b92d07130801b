//! The Go2-sized robot: a pose, a body velocity that tracks the commanded
//! one through a model of the locomotion controller (speed limits,
//! first-order lag, acceleration limits, seeded noise), and an oriented
//! rectangular footprint that may not overlap an obstacle cell (an exact
//! rectangle-square overlap test). A step moves in sub-steps of at most
//! half a cell; a blocked motion does not happen (no penetration): the
//! robot keeps its pose (or slides along one world axis, or only turns),
//! its velocity drops to zero, and a collision is counted when contact
//! begins. Contact ends once the footprint grown by half a cell is clear,
//! so pushing on a wall counts once (the CR of the paper: collisions per
//! episode).

use crate::world::World;
use dreamflow_common::rng::SplitMix64;

/// Position (m) and heading (rad) in the world frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pose {
    /// x (m).
    pub x: f32,
    /// y (m).
    pub y: f32,
    /// Heading (rad).
    pub yaw: f32,
}

/// Constants of the tracking model and the body (`docs/simulator.md`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackingModel {
    /// Time constant of linear velocity tracking (s).
    pub tau_lin: f32,
    /// Time constant of yaw-rate tracking (s).
    pub tau_ang: f32,
    /// Linear acceleration limit (m/s^2).
    pub acc_lin: f32,
    /// Angular acceleration limit (rad/s^2).
    pub acc_ang: f32,
    /// Velocity noise, uniform half-width relative to the speed (1).
    pub noise_rel: f32,
    /// Footprint length x width (m): the Go2 standing footprint.
    pub footprint: [f32; 2],
    /// Terrain steps higher than this (or pits deeper) are obstacles (m).
    pub obstacle_height: f32,
    /// Largest trackable `|vx|, |vy|, |wz|` (m/s, m/s, rad/s): commands are
    /// clamped to these before tracking.
    pub max_speed: [f32; 3],
}

impl Default for TrackingModel {
    fn default() -> Self {
        Self {
            tau_lin: 0.15,
            tau_ang: 0.10,
            acc_lin: 3.0,
            acc_ang: 6.0,
            noise_rel: 0.05,
            footprint: [0.70, 0.31],
            obstacle_height: 0.15,
            max_speed: [1.5, 1.0, 2.0],
        }
    }
}

/// Most sub-steps of one step: enough to keep every footprint point
/// within half a cell per sub-step for steps up to 1 s, at any accepted
/// world resolution (0.01 m and up) and any robot within
/// `episode::limits` (tested).
pub const MAX_SUBSTEPS: usize = 4096;

/// The robot.
#[derive(Clone, Debug)]
pub struct Robot {
    /// Pose.
    pub pose: Pose,
    /// Body velocity `(vx, vy, wz)`.
    pub vel: [f32; 3],
    /// Model constants.
    pub model: TrackingModel,
    /// Collisions (contact beginnings) so far.
    pub collisions: u32,
    /// In contact after the last step.
    pub in_contact: bool,
    rng: SplitMix64,
}

impl Robot {
    /// A robot at rest at `pose`, noise drawn from `seed`.
    pub fn new(pose: Pose, model: TrackingModel, seed: u64) -> Self {
        Self {
            pose: Pose {
                yaw: wrap_angle(pose.yaw),
                ..pose
            },
            vel: [0.0; 3],
            model,
            collisions: 0,
            in_contact: false,
            rng: SplitMix64::new(seed),
        }
    }

    /// Whether the footprint at `pose` overlaps an obstacle cell (a cell
    /// whose |height| exceeds the obstacle height, or any cell outside the
    /// world): an exact separating-axis test of the oriented rectangle
    /// against each obstacle square under its bounding box. Touching is
    /// not overlapping.
    pub fn collides(world: &World, model: &TrackingModel, pose: &Pose) -> bool {
        Self::collides_with_margin(world, model, pose, 0.0)
    }

    /// [`Self::collides`] for the footprint grown by `margin` on every side.
    pub fn collides_with_margin(
        world: &World,
        model: &TrackingModel,
        pose: &Pose,
        margin: f32,
    ) -> bool {
        // A centre outside the world is in the outside wall.
        if world.cell(pose.x, pose.y).is_none() {
            return true;
        }
        let a = model.footprint[0] / 2.0 + margin;
        let b = model.footprint[1] / 2.0 + margin;
        let (s, c) = pose.yaw.sin_cos();
        let (ac, as_) = (c.abs(), s.abs());
        // Half extents of the rectangle's axis-aligned bounding box.
        let ex = a * ac + b * as_;
        let ey = a * as_ + b * ac;
        let res = world.resolution;
        let h = res / 2.0;
        let to_cell = |v: f32, o: f32| ((v - o) / res).floor();
        let (c0, c1) = (
            to_cell(pose.x - ex, world.origin[0]),
            to_cell(pose.x + ex, world.origin[0]),
        );
        let (r0, r1) = (
            to_cell(pose.y - ey, world.origin[1]),
            to_cell(pose.y + ey, world.origin[1]),
        );
        if !(c0.is_finite() && c1.is_finite() && r0.is_finite() && r1.is_finite()) {
            return true;
        }
        let (cols, rows) = (world.cols as i64, world.rows as i64);
        for r in r0 as i64..=r1 as i64 {
            for col in c0 as i64..=c1 as i64 {
                let inside = (0..rows).contains(&r) && (0..cols).contains(&col);
                let obstacle = !inside
                    || world.heights[(r * cols + col) as usize].abs() > model.obstacle_height;
                if !obstacle {
                    continue;
                }
                // Separating axes: world x, world y, body x, body y.
                let dx = world.origin[0] + (col as f32 + 0.5) * res - pose.x;
                let dy = world.origin[1] + (r as f32 + 0.5) * res - pose.y;
                let separated = dx.abs() >= h + ex
                    || dy.abs() >= h + ey
                    || (c * dx + s * dy).abs() >= a + h * (ac + as_)
                    || (-s * dx + c * dy).abs() >= b + h * (ac + as_);
                if !separated {
                    return true;
                }
            }
        }
        false
    }

    fn noise(&mut self) -> f32 {
        (self.rng.unit_f32() * 2.0 - 1.0) * self.model.noise_rel
    }

    /// Advances by `dt` under the body-velocity command `cmd` (non-finite
    /// components count as 0; each is clamped to the model's speed limit).
    pub fn step(&mut self, world: &World, cmd: [f32; 3], dt: f32) {
        let m = self.model;
        for (i, (tau, acc)) in [
            (m.tau_lin, m.acc_lin),
            (m.tau_lin, m.acc_lin),
            (m.tau_ang, m.acc_ang),
        ]
        .into_iter()
        .enumerate()
        {
            let target = if cmd[i].is_finite() { cmd[i] } else { 0.0 };
            let target = target.clamp(-m.max_speed[i], m.max_speed[i]);
            let dv = (target - self.vel[i]) * (1.0 - (-dt / tau).exp());
            self.vel[i] += dv.clamp(-acc * dt, acc * dt);
        }
        let mut real = [
            self.vel[0] * (1.0 + self.noise()),
            self.vel[1] * (1.0 + self.noise()),
            self.vel[2] * (1.0 + self.noise()),
        ];
        // Sub-steps: no point of the footprint moves more than half a cell
        // in one, so no obstacle cell can be jumped over.
        let reach = (m.footprint[0].hypot(m.footprint[1])) / 2.0;
        let travel = (real[0].hypot(real[1]) + real[2].abs() * reach) * dt;
        let n = ((travel / (world.resolution * 0.5)).ceil() as usize).clamp(1, MAX_SUBSTEPS);
        let h = dt / n as f32;
        let (mut blocked, mut turn_blocked) = (false, false);
        for _ in 0..n {
            let (s, c) = self.pose.yaw.sin_cos();
            let dx = (c * real[0] - s * real[1]) * h;
            let dy = (s * real[0] + c * real[1]) * h;
            let yaw = wrap_angle(self.pose.yaw + real[2] * h);
            let full = Pose {
                x: self.pose.x + dx,
                y: self.pose.y + dy,
                yaw,
            };
            // Try the full motion, then sliding along world x or y alone,
            // then turning in place; a blocked part does not happen.
            let candidates = [
                full,
                Pose {
                    y: self.pose.y,
                    ..full
                },
                Pose {
                    x: self.pose.x,
                    ..full
                },
                Pose { yaw, ..self.pose },
            ];
            let free = candidates
                .iter()
                .position(|p| !Self::collides(world, &m, p));
            if let Some(k) = free {
                self.pose = candidates[k];
            }
            if free != Some(0) {
                blocked = true;
                // The rest of the step keeps only what was not blocked.
                real[0] = 0.0;
                real[1] = 0.0;
                if free.is_none() {
                    real[2] = 0.0;
                    turn_blocked = true;
                }
            }
        }
        if blocked {
            if !self.in_contact {
                self.collisions += 1;
            }
            self.vel[0] = 0.0;
            self.vel[1] = 0.0;
            if turn_blocked {
                self.vel[2] = 0.0;
            }
        }
        // A contact begins with a blocked motion and lasts while the
        // footprint, grown by half a cell, still touches an obstacle:
        // pushing on a wall is one collision.
        self.in_contact = blocked
            || (self.in_contact
                && Self::collides_with_margin(world, &m, &self.pose, world.resolution * 0.5));
    }
}

/// `a` wrapped to `(-pi, pi]`.
pub fn wrap_angle(a: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    if a > -PI && a <= PI {
        return a;
    }
    // The f32 remainder is exact, so this holds for any finite angle.
    let mut w = a % TAU;
    if w > PI {
        w -= TAU;
    } else if w <= -PI {
        w += TAU;
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::PI;

    #[test]
    fn angles_wrap_into_the_half_open_interval() {
        for a in [
            0.0, PI, -PI, 3.2, -3.2, 7.0, -7.0, 1e5, -1e5, 1e30, -1e30, 123.456,
        ] {
            let w = wrap_angle(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            if a.abs() < 1e4 {
                let turns = (a - w) / std::f32::consts::TAU;
                assert!((turns - turns.round()).abs() < 1e-3, "{a} -> {w}");
            }
        }
        assert_eq!(wrap_angle(-PI), PI);
    }

    #[test]
    fn the_sub_step_bound_covers_every_accepted_robot() {
        use crate::episode::limits::*;
        // The fastest accepted robot, at full noise, in a 1 s step at the
        // finest accepted resolution.
        let reach = FOOTPRINT_LENGTH.hi.hypot(FOOTPRINT_WIDTH.hi) / 2.0;
        let speed = MAX_VX.hi.hypot(MAX_VY.hi) + MAX_WZ.hi * reach;
        let travel = speed * (1.0 + NOISE_REL.hi) * 1.0;
        let n = (travel / (0.01 * 0.5)).ceil() as usize;
        assert!(n <= MAX_SUBSTEPS, "{n}");
        // The default robot needs far fewer (the bound never clamps it).
        let m = TrackingModel::default();
        let reach = m.footprint[0].hypot(m.footprint[1]) / 2.0;
        let speed = m.max_speed[0].hypot(m.max_speed[1]) + m.max_speed[2] * reach;
        assert!(speed * (1.0 + m.noise_rel) / 0.005 < 1000.0);
    }

    #[test]
    fn long_steps_do_not_jump_thin_walls() {
        // A wall one cell thick; a 1 s step at full speed moves 1.5 m,
        // which lands beyond the wall without sub-steps.
        let mut w = World::flat(8.0, 4.0, 0.1);
        w.set_box([4.0, 0.0], [4.09, 4.0], 1.0);
        let mut r = Robot::new(
            Pose {
                x: 3.0,
                y: 2.0,
                yaw: 0.0,
            },
            TrackingModel::default(),
            1,
        );
        for _ in 0..20 {
            r.step(&w, [1.5, 0.0, 0.0], 1.0);
        }
        assert!(
            r.pose.x < 4.0 - 0.35,
            "stayed in front of the wall: {:?}",
            r.pose
        );
        assert!(r.pose.x > 3.5, "and got close to it: {:?}", r.pose);
        assert!(r.collisions >= 1);
    }
}
