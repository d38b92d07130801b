"""Byte layout of the `.dfw` weight file, version 1.0: named offsets, sizes,
codes and the runtime's capacities.

The Python twin of `runtime/core/src/weight_file/layout.rs` (offsets and
codes) and `runtime/core/src/capacity.rs` (capacities); the names are the
Rust names. `tests/test_layout_pin.py` parses those Rust files and fails
when any value here differs, so the two sides cannot drift. Human-readable
form: docs/weight-file.md.
"""

from __future__ import annotations

MAGIC = b"DFWEIGHT"
VERSION_MAJOR = 1
VERSION_MINOR = 0
HEADER_LEN = 64
CONFIG_LEN = 440
TENSOR_ENTRY_LEN = 96
DATA_ALIGN = 64
MAX_TENSORS = 64
MODEL_ID_LEN = 32
FLAG_TRAINED = 1
#: Width of the zero-padded tensor name (docs/weight-file.md, tensor table).
NAME_LEN = 48


class header:  # noqa: N801 (mirrors `layout::header`)
    """Header field offsets."""

    MAGIC = 0
    VERSION_MAJOR = 8
    VERSION_MINOR = 10
    HEADER_LEN = 12
    FILE_LEN = 16
    CONFIG_OFFSET = 24
    CONFIG_LEN = 28
    TABLE_OFFSET = 32
    TENSOR_COUNT = 36
    DATA_OFFSET = 40
    FLAGS = 48
    CRC32 = 60


class config:  # noqa: N801 (mirrors `layout::config`)
    """Configuration block field offsets (relative to the block)."""

    MODEL_ID = 0
    LATENT_DIM = 32
    CONTEXT_DIM = 34
    OBS_DIM = 36
    HISTORY_LEN = 38
    CFM_STEPS = 40
    TAU_ENCODING = 42
    ACTOR_INPUT = 43
    TAU_DIM = 44
    ACTION_DIM = 46
    TAU_MAX_PERIOD = 48
    MAP_ROWS = 52
    MAP_COLS = 54
    MAP_RESOLUTION = 56
    MAP_CENTER_X = 60
    MAP_CENTER_Y = 64
    UNKNOWN_POLICY = 68
    UNKNOWN_FILL = 72
    HEIGHT_CLIP_LO = 76
    HEIGHT_CLIP_HI = 80
    HEIGHT_SCALE = 84
    ACTION_SCALE = 88
    N_OBS_TERMS = 100
    OBS_TERMS = 104
    OBS_TERM_LEN = 12
    NETWORKS = 296
    NET_DESC_LEN = 36
    LAYER_LEN = 4


class entry:  # noqa: N801 (mirrors `layout::entry`)
    """Tensor-table entry field offsets (relative to the entry)."""

    NAME = 0
    DTYPE = 48
    RANK = 49
    DIM0 = 52
    DIM1 = 56
    DATA_OFFSET = 64
    DATA_LEN = 72
    SCALE_OFFSET = 80


class capacity:  # noqa: N801 (mirrors `capacity.rs`)
    """Compile-time capacities of the runtime core."""

    MAX_WIDTH = 1024
    MAX_MAP_CELLS = 4096
    MAX_LATENT = 256
    MAX_CONTEXT = 128
    MAX_OBS = 128
    MAX_HISTORY = 64
    MAX_HISTORY_INPUT = 2048
    MAX_LAYERS = 8
    MAX_OBS_TERMS = 16
    MAX_CFM_STEPS = 64
    MAX_TAU_DIM = 64
    MAX_INT8_INPUT = 1024
    ACTION_DIM = 3


# Codes (Rust enums in layout.rs: discriminant and `name()`).
#: `NetworkId`, in file order.
NETWORKS = ("local_encoder", "context_encoder", "cfm", "actor")
#: `Activation` name -> code.
ACTIVATIONS = {"identity": 0, "relu": 1, "elu": 2, "tanh": 3, "silu": 4}
#: `Dtype` name -> code.
DTYPES = {"f32": 0, "f16": 1, "int8": 2}
#: Bytes per element of each dtype (`Dtype::size`).
DTYPE_SIZES = {"f32": 4, "f16": 2, "int8": 1}
#: `ObsTermKind` name -> (code, size).
OBS_TERMS = {
    "base_lin_vel": (1, 3),
    "base_ang_vel": (2, 3),
    "projected_gravity": (3, 3),
    "goal_position": (4, 2),
    "previous_action": (5, 3),
    "joint_pos": (6, 12),
    "joint_vel": (7, 12),
    "goal_distance": (8, 1),
}
#: `TauEncoding` (no Rust discriminant: 0 = Scalar, 1 = Sinusoidal, read in config.rs).
TAU_ENCODINGS = {"scalar": 0, "sinusoidal": 1}
#: `ActorInput` name -> code, and the Rust variant of each name.
ACTOR_INPUTS = {"c_zhat": 0, "c_ze_zhat": 1}
ACTOR_INPUT_VARIANTS = {"c_zhat": "ContextPredicted", "c_ze_zhat": "ContextLocalPredicted"}
#: `UnknownPolicy` codes.
UNKNOWN_POLICIES = {"fill": 0}

#: Capacities by the configuration quantity they bound (what `ModelConfig.validate` and `convert` check).
CAPACITY = {
    "latent": capacity.MAX_LATENT,
    "context": capacity.MAX_CONTEXT,
    "obs_dim": capacity.MAX_OBS,
    "history": capacity.MAX_HISTORY,
    "history_input": capacity.MAX_HISTORY_INPUT,
    "cfm_steps": capacity.MAX_CFM_STEPS,
    "tau_dim": capacity.MAX_TAU_DIM,
    "map_cells": capacity.MAX_MAP_CELLS,
    "layers": capacity.MAX_LAYERS,
    "width": capacity.MAX_WIDTH,
    "obs_terms": capacity.MAX_OBS_TERMS,
    "int8_input": capacity.MAX_INT8_INPUT,
}

#: Plausible ranges of the floating-point configuration fields, by the Rust
#: field name: `(min, min_open, max, text)`; `max` is always included. The
#: twin of `weight_file::config::ranges` (pinned by `tests/test_layout_pin.py`);
#: the runtime refuses a file with a value outside them, so the exporter does too.
RANGES = {
    "tau_max_period": (1.0, False, 1.0e5, "[1, 100000]"),
    "map_resolution": (0.01, False, 1.0, "[0.01, 1] m"),
    "map_center_x": (-10.0, False, 10.0, "[-10, 10] m"),
    "map_center_y": (-10.0, False, 10.0, "[-10, 10] m"),
    "unknown_fill": (-10.0, False, 10.0, "[-10, 10] m"),
    "height_clip_lo": (-10.0, False, 10.0, "[-10, 10] m"),
    "height_clip_hi": (-10.0, False, 10.0, "[-10, 10] m"),
    "height_scale": (-100.0, False, 100.0, "[-100, 100]"),
    "action_scale": (0.0, True, 10.0, "(0, 10]"),
    "obs_term.scale": (-1000.0, False, 1000.0, "[-1000, 1000]"),
    "obs_term.clip": (0.0, True, 1000.0, "(0, 1000]"),
}


def in_range(field: str, value: float) -> bool:
    """Whether `value` is finite and within `RANGES[field]`, compared as the
    runtime does: in f32."""
    import numpy as np

    lo, lo_open, hi, _ = RANGES[field]
    if not np.isfinite(value) or abs(float(value)) > float(np.finfo(np.float32).max):
        return False
    v = np.float32(value)
    above = v > np.float32(lo) if lo_open else v >= np.float32(lo)
    return bool(above and v <= np.float32(hi))
