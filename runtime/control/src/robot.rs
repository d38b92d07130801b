//! The robot interface: how the loop receives state, maps and goals, and
//! sends commands. Every robot link implements [`RobotIo`]: the
//! simulator's robot and the kinematic stand-in (`tools/cli`), the serial
//! and CAN links and the height-map feed (`runtime/io`). [`drive`] runs
//! the fixed-rate loop over a list of them: the CLI only wires.
//!
//! Lifecycle: `open` once before the loop (an unavailable device is an
//! [`IoError`] naming it); then every tick `receive` (each device fills in
//! what arrived, in list order, so a map adapter sees the state its robot
//! link has just delivered) and `send` (the step's output); `health`
//! whenever asked; `close` once after the loop. At run time nothing a
//! device meets (bad frames, a vanished device) is an error: it is counted
//! in its [`Health`], and the loop goes on sending the safe command.

use crate::controller::{Controller, StepOutput};
use crate::messages::{Operator, StepInputs};
use crate::recorder::{Recorder, Timing};
use crate::rt::{monotonic_ns, run_fixed_rate_with_stats, LoopStats};
use dreamflow_link::seq::Counters;
use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};

/// A device that could not be opened.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IoError {
    /// The device (path, interface, address) or configuration key.
    pub device: String,
    /// What went wrong.
    pub message: String,
}

impl fmt::Display for IoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.device, self.message)
    }
}

impl std::error::Error for IoError {}

/// The health of a device.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Health {
    /// Open and usable now.
    pub open: bool,
    /// Loop time of the last message accepted.
    pub last_rx_ns: Option<u64>,
    /// Frame counters (links; zero for devices without frames).
    pub link: Counters,
    /// Read or write failures at run time (a vanished device).
    pub io_errors: u64,
    /// Reopen attempts after a failure.
    pub reopens: u64,
    /// Messages that could not be sent whole (a full device buffer).
    pub tx_dropped: u64,
    /// Messages received but not delivered (e.g. a map that would leave
    /// too few known cells).
    pub withheld: u64,
}

impl Health {
    /// An open device without frames or failures whose last message came
    /// at `last_rx_ns` (the in-process devices: goal, operator, stand-ins).
    pub fn open(last_rx_ns: Option<u64>) -> Self {
        Self {
            open: true,
            last_rx_ns,
            ..Default::default()
        }
    }

    /// Age of the last accepted message at `now_ns` (s), if any.
    pub fn age_s(&self, now_ns: u64) -> Option<f64> {
        self.last_rx_ns
            .map(|t| now_ns.saturating_sub(t) as f64 * 1e-9)
    }
}

/// One robot link (or input source, or command sink).
pub trait RobotIo {
    /// A short name for status lines (`serial /dev/ttyUSB0`).
    fn name(&self) -> &str;
    /// Opens the device; an error names it.
    fn open(&mut self) -> Result<(), IoError>;
    /// Fills in what arrived by `now_ns`: sets `inputs.state`, `goal` or
    /// `map` to `Some` when a new one arrived (receive stamps on the
    /// loop's clock), and may raise `inputs.operator.estop`. Must not
    /// block.
    fn receive(&mut self, now_ns: u64, inputs: &mut StepInputs);
    /// Sends the step's output (the command, heartbeat and mode). Must not
    /// block.
    fn send(&mut self, now_ns: u64, out: &StepOutput);
    /// Health now.
    fn health(&self, now_ns: u64) -> Health;
    /// Closes the device (after sending a last safe command where it can).
    fn close(&mut self);
}

impl<T: RobotIo + ?Sized> RobotIo for &mut T {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn open(&mut self) -> Result<(), IoError> {
        (**self).open()
    }
    fn receive(&mut self, now_ns: u64, inputs: &mut StepInputs) {
        (**self).receive(now_ns, inputs)
    }
    fn send(&mut self, now_ns: u64, out: &StepOutput) {
        (**self).send(now_ns, out)
    }
    fn health(&self, now_ns: u64) -> Health {
        (**self).health(now_ns)
    }
    fn close(&mut self) {
        (**self).close()
    }
}

/// Opens every device in order; the first failure is returned (the ones
/// already open are closed).
pub fn open_all(devices: &mut [Box<dyn RobotIo + '_>]) -> Result<(), IoError> {
    for k in 0..devices.len() {
        if let Err(e) = devices[k].open() {
            for d in devices[..k].iter_mut() {
                d.close();
            }
            return Err(e);
        }
    }
    Ok(())
}

/// What the status callback gets once per `status_every` ticks.
pub struct Status<'a, 'w, 'd> {
    /// Loop time (ns).
    pub now_ns: u64,
    /// Ticks so far.
    pub ticks: u64,
    /// The last step's output.
    pub out: &'a StepOutput,
    /// The controller.
    pub controller: &'a Controller<'w>,
    /// The devices.
    pub devices: &'a [Box<dyn RobotIo + 'd>],
    /// Deadline accounting so far.
    pub stats: &'a LoopStats,
}

/// How [`drive`] runs.
pub struct DriveOptions<'s> {
    /// Ticks to run at most.
    pub max_ticks: u64,
    /// The operator levels set before the devices' `receive` (devices may
    /// raise the e-stop).
    pub operator: Operator,
    /// Set from outside (a signal) to stop after the current tick.
    pub stop: Option<&'s AtomicBool>,
    /// Call the status callback every this many ticks (0: never).
    pub status_every: u64,
}

/// Runs the controller at its configured rate against `devices`: every
/// tick, clear the inputs, let each device fill in what arrived, step,
/// record, send to each device. Returns the deadline accounting and the
/// last output.
pub fn drive<'w, 'd>(
    ctl: &mut Controller<'w>,
    devices: &mut [Box<dyn RobotIo + 'd>],
    recorder: Option<&Recorder>,
    opts: &DriveOptions<'_>,
    mut status: impl FnMut(&Status<'_, 'w, 'd>),
) -> (LoopStats, Option<StepOutput>) {
    let cfg = ctl.config().clone();
    let mut stats = LoopStats::with_capacity(opts.max_ticks.min(1 << 20) as usize);
    let mut inputs = Box::<StepInputs>::default();
    let mut last = None;
    let period = cfg.period_ns();
    let spin = cfg.realtime.spin_us as u64 * 1000;
    run_fixed_rate_with_stats(
        period,
        spin,
        opts.max_ticks,
        &mut stats,
        |tick, deadline, wake, so_far| {
            let t0 = monotonic_ns();
            inputs.state = None;
            inputs.goal = None;
            inputs.map = None;
            inputs.operator = opts.operator;
            for d in devices.iter_mut() {
                d.receive(deadline, &mut inputs);
            }
            let out = ctl.step(deadline, &inputs);
            for d in devices.iter_mut() {
                d.send(deadline, &out);
            }
            let compute = (monotonic_ns() - t0) as u32;
            if let Some(rec) = recorder {
                rec.push(
                    deadline,
                    &inputs,
                    &out,
                    Timing {
                        wake_error_ns: wake,
                        compute_ns: compute,
                    },
                );
            }
            if opts.status_every > 0 && tick % opts.status_every == 0 {
                status(&Status {
                    now_ns: deadline,
                    ticks: tick + 1,
                    out: &out,
                    controller: ctl,
                    devices,
                    stats: so_far,
                });
            }
            last = Some(out);
            !opts.stop.is_some_and(|s| s.load(Ordering::Relaxed))
        },
    );
    (stats, last)
}
