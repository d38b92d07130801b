"""DreamFlow simulator: batched, deterministic Go2-scale height-map worlds.

The simulation runs in Rust (crate ``dreamflow-sim``); this package hands
its outputs out as numpy arrays. See ``docs/simulator.md``.

Example::

    import numpy as np
    import dreamflow_sim as ds

    env = ds.BatchEnv(envs=8, seed=0, density=0.2)
    obs = env.observations()           # local (8, 30, 20), extended (8, 60, 40), ...
    obs = env.step(np.zeros((8, 3), np.float32))
    cmd = env.follower_commands()      # the privileged baseline's (8, 3) commands

Episode settings (time limit, success radius, robot constants) are keyword
arguments of ``BatchEnv``; ``SETTING_RANGES`` gives their ranges.
"""

from ._native import (
    EXTENDED_SHAPE,
    LOCAL_SHAPE,
    RESOLUTION,
    SETTING_RANGES,
    STATE_FIELDS,
    SUCCESS_RADIUS,
    TIME_LIMIT_S,
    BatchEnv,
)

__all__ = [
    "BatchEnv",
    "EXTENDED_SHAPE",
    "LOCAL_SHAPE",
    "RESOLUTION",
    "SETTING_RANGES",
    "STATE_FIELDS",
    "SUCCESS_RADIUS",
    "TIME_LIMIT_S",
    "trace_bytes",
]

_FLOAT_KEYS = ("local", "extended", "state", "reward")


def trace_bytes(outputs: dict) -> bytes:
    """The outputs of one step as the bytes ``dreamflow sim trace`` writes.

    Order: local, extended, state, reward (float32), done, success (uint8),
    collisions (uint32), all little-endian and environment-major.
    """
    parts = [outputs[k].astype("<f4", copy=False).tobytes() for k in _FLOAT_KEYS]
    parts.append(outputs["done"].astype("u1", copy=False).tobytes())
    parts.append(outputs["success"].astype("u1", copy=False).tobytes())
    parts.append(outputs["collisions"].astype("<u4", copy=False).tobytes())
    return b"".join(parts)
