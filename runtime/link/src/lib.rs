//! # dreamflow-link
//!
//! The wire formats between the DreamFlow runtime and the robot, `no_std`
//! and allocation-free (fixed buffers from `heapless`, fields through
//! `byteorder`), every decoder returning a typed error and never panicking
//! (fuzzed: `fuzz/`):
//!
//! - [`msg`]: the Go2 link protocol, version [`msg::VERSION`]: velocity
//!   command, heartbeat, mode and e-stop, robot state, each with a sequence
//!   number and a timestamp (`docs/robot-link.md`);
//! - [`cobs`] and [`serial`]: serial framing, COBS-stuffed packet plus
//!   CRC-32, frames delimited by 0x00;
//! - [`can`]: the same packets over classic CAN, segmented over 11-bit IDs;
//! - [`seq`]: per-stream sequence and lateness accounting (gaps,
//!   duplicates, reordered and late frames) and the link counters;
//! - [`heightmap`]: the height-map datagram format (grid_map layout,
//!   chunked, sequence numbers, CRC-32; `docs/height-map-feed.md`).
//!
//! The CRC is the inference core's CRC-32 (IEEE, the value of
//! `zlib.crc32`), `dreamflow_core::weight_file::crc32`.

#![no_std]
#![deny(missing_docs)]

#[cfg(test)]
extern crate std;

pub mod can;
pub mod cobs;
pub mod endpoint;
pub mod heightmap;
pub mod msg;
pub mod seq;
pub mod serial;

pub use dreamflow_core::weight_file::crc32::crc32;
