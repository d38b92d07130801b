"""The `.dfw` writer: the exact bytes the Rust runtime parses, every field
at its named offset from `layout` (docs/weight-file.md)."""

from __future__ import annotations

import struct
import zlib

import numpy as np

from . import layout as L
from .spec import DfwError, ModelConfig, Tensor

_NP_DTYPES = {"f32": "<f4", "f16": "<f2", "int8": np.int8}


def _pad(buf: bytearray) -> None:
    buf.extend(b"\0" * (-len(buf) % L.DATA_ALIGN))


def config_bytes(cfg: ModelConfig) -> bytes:
    """The configuration block (`layout.CONFIG_LEN` bytes)."""
    c = L.config
    b = bytearray(L.CONFIG_LEN)
    mid = cfg.model_id.encode("ascii")[: L.MODEL_ID_LEN]
    b[c.MODEL_ID : c.MODEL_ID + len(mid)] = mid
    for off, fmt, value in [
        (c.LATENT_DIM, "<H", cfg.latent_dim),
        (c.CONTEXT_DIM, "<H", cfg.context_dim),
        (c.OBS_DIM, "<H", cfg.obs_dim),
        (c.HISTORY_LEN, "<H", cfg.history_len),
        (c.CFM_STEPS, "<H", cfg.cfm_steps),
        (c.TAU_ENCODING, "<B", L.TAU_ENCODINGS[cfg.tau_encoding]),
        (c.ACTOR_INPUT, "<B", L.ACTOR_INPUTS[cfg.actor_input]),
        (c.TAU_DIM, "<H", cfg.tau_dim),
        (c.ACTION_DIM, "<H", L.capacity.ACTION_DIM),
        (c.TAU_MAX_PERIOD, "<f", cfg.tau_max_period if cfg.tau_encoding == "sinusoidal" else 0.0),
        (c.MAP_ROWS, "<H", cfg.map_rows),
        (c.MAP_COLS, "<H", cfg.map_cols),
        (c.MAP_RESOLUTION, "<f", cfg.map_resolution),
        (c.MAP_CENTER_X, "<f", cfg.map_center[0]),
        (c.MAP_CENTER_Y, "<f", cfg.map_center[1]),
        (c.UNKNOWN_POLICY, "<B", L.UNKNOWN_POLICIES[cfg.unknown_policy]),
        (c.UNKNOWN_FILL, "<f", cfg.unknown_fill),
        (c.HEIGHT_CLIP_LO, "<f", cfg.height_clip[0]),
        (c.HEIGHT_CLIP_HI, "<f", cfg.height_clip[1]),
        (c.HEIGHT_SCALE, "<f", cfg.height_scale),
        (c.N_OBS_TERMS, "<H", len(cfg.obs_terms)),
    ]:
        struct.pack_into(fmt, b, off, value)
    struct.pack_into("<fff", b, c.ACTION_SCALE, *cfg.action_scale)
    for k, t in enumerate(cfg.obs_terms):
        code, size = L.OBS_TERMS[t.term]
        struct.pack_into("<HHff", b, c.OBS_TERMS + c.OBS_TERM_LEN * k, code, size, t.scale, t.clip)
    for n, net in enumerate(L.NETWORKS):
        at = c.NETWORKS + c.NET_DESC_LEN * n
        layers = cfg.networks[net]
        b[at] = len(layers)
        for i, (out, act) in enumerate(layers):
            struct.pack_into("<HB", b, at + 4 + c.LAYER_LEN * i, out, L.ACTIVATIONS[act])
    return bytes(b)


def write_dfw(cfg: ModelConfig, tensors: dict[str, Tensor]) -> bytes:
    """Serializes a whole file (tensors in configuration order)."""
    cfg.validate()
    names = cfg.tensor_names()
    if sorted(names) != sorted(tensors):
        missing = sorted(set(names) - set(tensors))
        extra = sorted(set(tensors) - set(names))
        raise DfwError(f"tensor set does not match the configuration: missing {missing}, extra {extra}")
    if len(names) > L.MAX_TENSORS:
        raise DfwError(f"{len(names)} tensors, the format holds at most {L.MAX_TENSORS}")
    buf = bytearray(L.HEADER_LEN)
    buf += config_bytes(cfg)
    _pad(buf)
    table_offset = len(buf)
    buf += b"\0" * (L.TENSOR_ENTRY_LEN * len(names))
    _pad(buf)
    data_offset = len(buf)
    e_ = L.entry
    for k, name in enumerate(names):
        t = tensors[name]
        if t.dtype not in _NP_DTYPES:
            raise DfwError(f"{name}: unknown dtype {t.dtype!r}")
        _pad(buf)
        start = len(buf)
        raw = np.ascontiguousarray(t.data, dtype=_NP_DTYPES[t.dtype]).tobytes()
        buf += raw
        scale_offset = 0
        if t.dtype == "int8":
            _pad(buf)
            scale_offset = len(buf)
            buf += np.ascontiguousarray(t.scales, dtype="<f4").tobytes()
        shape = t.data.shape
        e = table_offset + k * L.TENSOR_ENTRY_LEN
        nb = name.encode("ascii")
        if len(nb) > L.NAME_LEN:
            raise DfwError(f"{name}: name longer than {L.NAME_LEN} bytes")
        buf[e + e_.NAME : e + e_.NAME + len(nb)] = nb
        dim1 = shape[1] if len(shape) == 2 else 1
        struct.pack_into("<B", buf, e + e_.DTYPE, L.DTYPES[t.dtype])
        struct.pack_into("<B", buf, e + e_.RANK, len(shape))
        struct.pack_into("<I", buf, e + e_.DIM0, shape[0])
        struct.pack_into("<I", buf, e + e_.DIM1, dim1)
        struct.pack_into("<Q", buf, e + e_.DATA_OFFSET, start)
        struct.pack_into("<Q", buf, e + e_.DATA_LEN, len(raw))
        struct.pack_into("<Q", buf, e + e_.SCALE_OFFSET, scale_offset)
    h = L.header
    buf[h.MAGIC : h.MAGIC + len(L.MAGIC)] = L.MAGIC
    for off, fmt, value in [
        (h.VERSION_MAJOR, "<H", L.VERSION_MAJOR),
        (h.VERSION_MINOR, "<H", L.VERSION_MINOR),
        (h.HEADER_LEN, "<I", L.HEADER_LEN),
        (h.FILE_LEN, "<Q", len(buf)),
        (h.CONFIG_OFFSET, "<I", L.HEADER_LEN),
        (h.CONFIG_LEN, "<I", L.CONFIG_LEN),
        (h.TABLE_OFFSET, "<I", table_offset),
        (h.TENSOR_COUNT, "<I", len(names)),
        (h.DATA_OFFSET, "<Q", data_offset),
        (h.FLAGS, "<I", L.FLAG_TRAINED if cfg.trained else 0),
    ]:
        struct.pack_into(fmt, buf, off, value)
    crc = zlib.crc32(bytes(buf[L.HEADER_LEN :]), zlib.crc32(bytes(buf[: h.CRC32])))
    struct.pack_into("<I", buf, h.CRC32, crc)
    return bytes(buf)
