//! # dreamflow-core
//!
//! The `no_std`, allocation-free inference core of DreamFlow Runtime. It
//! parses a `.dfw` weight file in place ([`WeightFile`]), binds it into a
//! [`Policy`] with all working memory inside, and runs the DreamFlow tick:
//! height map -> local latent `z_e`; proprioceptive history -> context `c`;
//! K Euler steps of the CFM velocity field `v(tau, c, z)` from `z_e` ->
//! `z_hat`; actor -> `(vx, vy, wz)`.
//!
//! Rules this crate keeps (see `docs/inference-core.md`): no heap, no
//! locks, no system calls and no panics on the tick path; buffers sized by
//! [`capacity`] at compile time; every fallible step returns a typed error;
//! the tick's instruction path does not depend on input values; non-finite
//! inputs never become non-finite commands. `unsafe` lives only in the SIMD
//! kernel modules (`kernels/x86.rs`, `kernels/activation_avx2.rs`,
//! `kernels/amx.rs`, `kernels/neon.rs`) and in `kernels/mod.rs`'s calls
//! into them.

#![no_std]
#![deny(missing_docs)]
// `x.max(lo).min(hi)` is deliberate: unlike `clamp` it maps NaN to a bound
// (the NaN-to-finite policy relies on it).
#![allow(clippy::manual_clamp)]

#[cfg(test)]
extern crate std;

pub mod capacity;
pub mod error;
pub mod geometry;
pub mod kernels;
pub mod network;
pub mod policy;
pub mod preprocess;
pub mod shape;
pub mod tensor_name;
pub mod weight_file;

pub use error::{LoadError, StageError};
pub use geometry::MapGeometry;
pub use kernels::KernelPath;
pub use policy::{Policy, TickOutput, TickStatus};
pub use shape::Shape;
pub use tensor_name::TensorName;
pub use weight_file::layout::{
    Activation, ActorInput, Dtype, NetworkId, ObsTermKind, TauEncoding, UnknownPolicy,
};
pub use weight_file::{MapConfig, ModelConfig, WeightFile};
