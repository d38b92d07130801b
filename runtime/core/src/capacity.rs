//! Compile-time capacities of the core: every buffer the tick uses is an
//! array of one of these sizes, so the whole working set is fixed before the
//! first tick. A weight file that needs more is refused at load with
//! [`crate::LoadError::CapacityExceeded`]; nothing here ever grows.

/// Widest vector any layer reads or writes (inputs and outputs).
pub const MAX_WIDTH: usize = 1024;
/// Largest local height map, in cells (rows x cols).
pub const MAX_MAP_CELLS: usize = 4096;
/// Largest latent (`z_e`, `z_hat`).
pub const MAX_LATENT: usize = 256;
/// Largest context vector `c`.
pub const MAX_CONTEXT: usize = 128;
/// Largest single observation vector (one history entry).
pub const MAX_OBS: usize = 128;
/// Longest proprioceptive history.
pub const MAX_HISTORY: usize = 64;
/// Largest context-encoder input (`obs_dim * history_len`).
pub const MAX_HISTORY_INPUT: usize = 2048;
/// Most dense layers in one network.
pub const MAX_LAYERS: usize = 8;
/// Most observation terms in the layout.
pub const MAX_OBS_TERMS: usize = 16;
/// Most CFM Euler steps.
pub const MAX_CFM_STEPS: usize = 64;
/// Largest `tau` encoding width.
pub const MAX_TAU_DIM: usize = 64;
/// Largest input of an int8 layer: bounds the i32 accumulator (see
/// `kernels::quantize`): `127 * 16383 * 1032 < 2^31`.
pub const MAX_INT8_INPUT: usize = 1024;
/// Number of action components (`vx, vy, wz`).
pub const ACTION_DIM: usize = 3;
