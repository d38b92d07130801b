//! The Go2-sized robot: a pose, a body velocity that tracks the commanded
//! one through a model of the locomotion controller (first-order lag,
//! acceleration limits, seeded noise), and an oriented rectangular
//! footprint that may not overlap an obstacle cell. A blocked motion does
//! not happen (no penetration): the robot keeps its pose (or slides along
//! one world axis, or only turns), its velocity drops to zero, and a
//! collision is counted when contact begins. Contact ends once the
//! footprint grown by half a cell is clear, so pushing on a wall counts
//! once (the CR of the paper: collisions per episode).

use crate::sensing::Lattice;
use crate::world::World;
use dreamflow_testkit::rng::SplitMix64;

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
        }
    }
}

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
            pose,
            vel: [0.0; 3],
            model,
            collisions: 0,
            in_contact: false,
            rng: SplitMix64::new(seed),
        }
    }

    /// Whether the footprint at `pose` overlaps an obstacle: sample points
    /// on a grid of at most half a cell inside the rectangle and on its
    /// border; a point in a cell whose |height| exceeds the obstacle height
    /// (or outside the world) is an overlap.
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
        let [len, wid] = [
            model.footprint[0] + 2.0 * margin,
            model.footprint[1] + 2.0 * margin,
        ];
        let step = world.resolution * 0.5;
        let nx = (len / step).ceil() as usize;
        let ny = (wid / step).ceil() as usize;
        let lattice = Lattice {
            origin: [-len / 2.0, -wid / 2.0],
            row_step: [len / nx as f32, 0.0],
            col_step: [0.0, wid / ny as f32],
            rows: nx + 1,
            cols: ny + 1,
        };
        let limit = model.obstacle_height;
        !lattice.walk(world, pose, |h| h.abs() <= limit)
    }

    fn noise(&mut self) -> f32 {
        (self.rng.unit_f32() * 2.0 - 1.0) * self.model.noise_rel
    }

    /// Advances by `dt` under the body-velocity command `cmd`.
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
            let dv = (target - self.vel[i]) * (1.0 - (-dt / tau).exp());
            self.vel[i] += dv.clamp(-acc * dt, acc * dt);
        }
        let real = [
            self.vel[0] * (1.0 + self.noise()),
            self.vel[1] * (1.0 + self.noise()),
            self.vel[2] * (1.0 + self.noise()),
        ];
        let (s, c) = self.pose.yaw.sin_cos();
        let dx = (c * real[0] - s * real[1]) * dt;
        let dy = (s * real[0] + c * real[1]) * dt;
        let yaw = self.pose.yaw + real[2] * dt;
        let full = Pose {
            x: self.pose.x + dx,
            y: self.pose.y + dy,
            yaw,
        };
        // Try the full motion, then sliding along world x or y alone, then
        // turning in place; a blocked part of the motion does not happen.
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
        let blocked = free != Some(0);
        if let Some(k) = free {
            self.pose = candidates[k];
        }
        if blocked {
            if !self.in_contact {
                self.collisions += 1;
            }
            self.vel[0] = 0.0;
            self.vel[1] = 0.0;
            if free.is_none() {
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
