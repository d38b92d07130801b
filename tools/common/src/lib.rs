//! # dreamflow-common
//!
//! The std-side pieces the shipped tools (the simulator, its Python
//! wheel, the CLI) share with the tests, so that no shipped crate depends
//! on the test kit (`docs/architecture.md`):
//! - [`rng`]: SplitMix64, the seeded generator of the fixtures and of
//!   every random draw in the simulator;
//! - [`AlignedBuf`]: an 8-byte-aligned byte buffer to parse files from;
//! - [`writer`]: builds `.dfw` files byte by byte as `docs/weight-file.md`
//!   describes them (the Rust twin of the Python exporter);
//! - [`fixture`]: float models with weights drawn from a fixed seed,
//!   **test fixtures, never trained weights** (their files carry the
//!   fixture flag and a `fixture-` model id); `dreamflow fixture` and
//!   `dreamflow demo-fixture` write and run them.

mod aligned;
pub mod files;
pub mod fixture;
pub mod rng;
pub mod writer;

pub use aligned::AlignedBuf;
