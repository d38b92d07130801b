//! # dreamflow-testkit
//!
//! Helpers for the tests and benchmarks, and only for them (a
//! dev-dependency everywhere but in test-only crates, see
//! `docs/architecture.md`):
//! - [`mod@reference`]: an f64 re-implementation of the pipeline, the oracle
//!   for the core's stage wiring;
//! - [`writer`], [`fixture`], [`rng`] and [`AlignedBuf`], re-exported from
//!   `dreamflow-common` (where the shipped tools get them), so tests keep
//!   one import path for everything they build files with.

pub mod reference;

pub use dreamflow_common::{fixture, rng, writer, AlignedBuf};
