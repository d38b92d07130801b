//! # dreamflow-io
//!
//! The robot links behind `dreamflow_control::robot::RobotIo`:
//!
//! - [`serial`]: the Go2 link over a serial line (`serialport`), with the
//!   protocol of `dreamflow-link` (`docs/robot-link.md`);
//! - [`can`]: the same link over classic CAN, on a [`can::CanBus`]: the
//!   in-process bus or SocketCAN (feature `socketcan`, Linux);
//! - [`robot_side`]: the robot's side of the link (mode machine, stopping
//!   by itself when heartbeats cease) for the stub robot and the tests;
//! - [`maps`]: the height-map feed (UDP datagrams or a file, grid_map
//!   layout) and its adapter into the weight file's robot-centric grid
//!   (`docs/height-map-feed.md`);
//! - [`GoalSource`]: a fixed goal from the configuration.
//!
//! Every device opens with an error naming it, and at run time counts
//! what goes wrong instead of failing.

pub mod can;
pub mod maps;
pub mod robot_side;
pub mod serial;

use dreamflow_control::controller::StepOutput;
use dreamflow_control::messages::{Goal, StepInputs};
use dreamflow_control::robot::{Health, IoError, RobotIo};

/// CLOCK_MONOTONIC in µs (the loop's clock).
pub fn now_us() -> u64 {
    dreamflow_control::rt::monotonic_ns() / 1000
}

/// A fixed goal (odometry frame), delivered fresh every tick.
pub struct GoalSource {
    goal: [f32; 2],
    id: u32,
    name: String,
}

impl GoalSource {
    /// The goal `position` with `id`.
    pub fn new(position: [f32; 2], id: u32) -> Self {
        Self {
            goal: position,
            id,
            name: format!("goal ({:.2}, {:.2}) id {id}", position[0], position[1]),
        }
    }
}

impl RobotIo for GoalSource {
    fn name(&self) -> &str {
        &self.name
    }
    fn open(&mut self) -> Result<(), IoError> {
        Ok(())
    }
    fn receive(&mut self, now_ns: u64, inputs: &mut StepInputs) {
        inputs.goal = Some(Goal {
            stamp_ns: now_ns,
            position: self.goal,
            id: self.id,
        });
    }
    fn send(&mut self, _now_ns: u64, _out: &StepOutput) {}
    fn health(&self, now_ns: u64) -> Health {
        Health {
            open: true,
            last_rx_ns: Some(now_ns),
            ..Default::default()
        }
    }
    fn close(&mut self) {}
}
