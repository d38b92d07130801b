//! # dreamflow-control
//!
//! The std side around the inference core, what makes it safe on a robot:
//!
//! - [`controller`]: the loop's logic as a deterministic step function of
//!   (inputs, time); the very same code runs in real time, in the simulator
//!   and in replay;
//! - [`safety`]: the mode state machine, command limits and ramps;
//! - [`watchdog`]: per-input staleness;
//! - [`observation`]: the raw observation vector as the weight file
//!   declares it;
//! - [`recorder`] and [`replay`]: the flight recorder (preallocated ring,
//!   disk writer thread outside the tick) and bit-exact replay;
//! - [`rt`]: the fixed-rate loop on absolute deadlines, with real-time
//!   settings and deadline accounting;
//! - [`config`]: the TOML configuration with errors that name the key;
//! - [`robot`]: the robot interface every link implements, and the loop
//!   over a list of devices;
//! - [`status`]: the status line's snapshot, handed to a printer thread
//!   without allocating or waiting in the loop.
//!
//! Behaviour is documented in `docs/control-loop.md`.

pub mod config;
pub mod controller;
pub mod guard;
pub mod messages;
pub mod observation;
pub mod recorder;
pub mod replay;
pub mod robot;
pub mod rt;
pub mod safety;
pub mod status;
pub mod watchdog;
