"""Weight quantization, exactly as docs/weight-file.md defines it, and the
runtime's activation quantization of int8 layers (for reports)."""

from __future__ import annotations

import numpy as np

Q_MAX_ACT = 16383.0


def quantize_rows(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-row symmetric int8: `s = max|w| / 127`, `q = round(w / s)`."""
    w = np.asarray(w, dtype=np.float32)
    m = np.abs(w).max(axis=1)
    s = np.where(m > 0, m / np.float32(127.0), np.float32(1.0)).astype(np.float32)
    q = np.clip(np.rint(w / s[:, None]), -127, 127).astype(np.int8)
    return q, s


def to_f16(w: np.ndarray) -> np.ndarray:
    """IEEE binary16, round to nearest even; refuses values that overflow."""
    with np.errstate(over="ignore"):
        h = np.asarray(w, dtype=np.float32).astype(np.float16)
    if not np.all(np.isfinite(h)):
        raise ValueError("value out of f16 range")
    return h
