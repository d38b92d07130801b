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
//! - [`last_resort`]: the zero command the panic hook writes by itself
//!   through a second handle on the link's device;
//! - [`maps`]: the height-map feed (UDP datagrams or a file, grid_map
//!   layout) and its adapter into the weight file's robot-centric grid
//!   (`docs/height-map-feed.md`);
//! - [`GoalSource`]: a fixed goal from the configuration;
//! - [`OperatorLatch`]: the operator's e-stop and reset from two atomic
//!   flags (set by signal handlers in `dreamflow run`).
//!
//! Every device opens with an error naming it, and at run time counts
//! what goes wrong instead of failing.

pub mod can;
pub mod last_resort;
pub mod maps;
pub mod robot_side;
pub mod serial;

use dreamflow_control::controller::StepOutput;
use dreamflow_control::messages::{Goal, StepInputs};
use dreamflow_control::robot::{Health, IoError, RobotIo};
use dreamflow_control::safety::Mode;
use std::sync::atomic::{AtomicBool, Ordering};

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
        Health::open(Some(now_ns))
    }
    fn close(&mut self) {}
}

/// The operator's e-stop and fault reset as a loop device, from two flags
/// that anything may set (signal handlers: only atomics). Placed first in
/// the device list, so the robot link after it sends the e-stop in its
/// Mode packet on the same tick.
///
/// - `estop` set: every tick raises `inputs.operator.estop` (the loop
///   latches Fault and ramps to zero; the link sends Mode with the e-stop;
///   the robot enters EStop).
/// - `reset` set: every tick raises `inputs.operator.reset` until the loop
///   has left Fault (the reset is honoured once the command is at rest and
///   the e-stop released); then it clears `reset`.
pub struct OperatorLatch {
    estop: &'static AtomicBool,
    reset: &'static AtomicBool,
}

impl OperatorLatch {
    /// A latch reading `estop` and `reset`.
    pub fn new(estop: &'static AtomicBool, reset: &'static AtomicBool) -> Self {
        Self { estop, reset }
    }
}

impl RobotIo for OperatorLatch {
    fn name(&self) -> &str {
        "operator"
    }
    fn open(&mut self) -> Result<(), IoError> {
        Ok(())
    }
    fn receive(&mut self, _now_ns: u64, inputs: &mut StepInputs) {
        inputs.operator.estop |= self.estop.load(Ordering::Relaxed);
        inputs.operator.reset |= self.reset.load(Ordering::Relaxed);
    }
    fn send(&mut self, _now_ns: u64, out: &StepOutput) {
        if out.mode != Mode::Fault {
            self.reset.store(false, Ordering::Relaxed);
        }
    }
    fn health(&self, now_ns: u64) -> Health {
        Health::open(Some(now_ns))
    }
    fn close(&mut self) {}
}
