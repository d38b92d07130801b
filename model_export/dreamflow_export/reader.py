"""The `.dfw` reader: checks a file the way the runtime does (magic,
version, CRC-32, configuration, tensor table), every field read at its
named offset from `layout`, and returns its contents."""

from __future__ import annotations

import struct
import zlib

import numpy as np

from . import layout as L
from .spec import DfwError, ModelConfig, ObsTerm, Tensor

_NP_DTYPES = {"f32": "<f4", "f16": "<f2", "int8": np.int8}


def _u(fmt: str, b: bytes, off: int):
    return struct.unpack_from(fmt, b, off)[0]


def parse_config(b: bytes) -> ModelConfig:
    """The configuration block -> a validated `ModelConfig`."""
    c = L.config
    model_id = b[c.MODEL_ID : c.MODEL_ID + L.MODEL_ID_LEN].split(b"\0", 1)[0].decode("ascii", "replace")
    n_terms = _u("<H", b, c.N_OBS_TERMS)
    by_code = {code: name for name, (code, _) in L.OBS_TERMS.items()}
    terms = []
    for k in range(min(n_terms, L.capacity.MAX_OBS_TERMS)):
        code, size, scale, clip = struct.unpack_from("<HHff", b, c.OBS_TERMS + c.OBS_TERM_LEN * k)
        if code not in by_code or L.OBS_TERMS[by_code[code]][1] != size:
            raise DfwError(f"observation term {k}: bad kind {code} or size {size}")
        terms.append(ObsTerm(by_code[code], scale, clip))
    acts = {v: k for k, v in L.ACTIVATIONS.items()}
    networks = {}
    for n, net in enumerate(L.NETWORKS):
        at = c.NETWORKS + c.NET_DESC_LEN * n
        layers = []
        for i in range(b[at]):
            out, act = struct.unpack_from("<HB", b, at + 4 + c.LAYER_LEN * i)
            if act not in acts:
                raise DfwError(f"{net} layer {i}: bad activation code {act}")
            layers.append((out, acts[act]))
        networks[net] = layers
    tau_names = {v: k for k, v in L.TAU_ENCODINGS.items()}
    actor_names = {v: k for k, v in L.ACTOR_INPUTS.items()}
    policies = {v: k for k, v in L.UNKNOWN_POLICIES.items()}
    tau_enc, actor_in = b[c.TAU_ENCODING], b[c.ACTOR_INPUT]
    action_dim, policy = _u("<H", b, c.ACTION_DIM), b[c.UNKNOWN_POLICY]
    if (
        tau_enc not in tau_names
        or actor_in not in actor_names
        or action_dim != L.capacity.ACTION_DIM
        or policy not in policies
    ):
        raise DfwError("configuration: bad tau encoding, actor input, action dim or unknown policy")
    cfg = ModelConfig(
        model_id=model_id,
        latent_dim=_u("<H", b, c.LATENT_DIM),
        context_dim=_u("<H", b, c.CONTEXT_DIM),
        history_len=_u("<H", b, c.HISTORY_LEN),
        cfm_steps=_u("<H", b, c.CFM_STEPS),
        tau_encoding=tau_names[tau_enc],
        tau_dim=_u("<H", b, c.TAU_DIM),
        tau_max_period=_u("<f", b, c.TAU_MAX_PERIOD),
        actor_input=actor_names[actor_in],
        action_scale=struct.unpack_from("<fff", b, c.ACTION_SCALE),
        map_rows=_u("<H", b, c.MAP_ROWS),
        map_cols=_u("<H", b, c.MAP_COLS),
        map_resolution=_u("<f", b, c.MAP_RESOLUTION),
        map_center=(_u("<f", b, c.MAP_CENTER_X), _u("<f", b, c.MAP_CENTER_Y)),
        unknown_policy=policies[policy],
        unknown_fill=_u("<f", b, c.UNKNOWN_FILL),
        height_clip=(_u("<f", b, c.HEIGHT_CLIP_LO), _u("<f", b, c.HEIGHT_CLIP_HI)),
        height_scale=_u("<f", b, c.HEIGHT_SCALE),
        obs_terms=terms,
        networks=networks,
    )
    obs_dim = _u("<H", b, c.OBS_DIM)
    if cfg.obs_dim != obs_dim:
        raise DfwError(f"obs_dim {obs_dim} does not match the terms ({cfg.obs_dim})")
    cfg.validate()
    return cfg


def read_dfw(data: bytes) -> tuple[ModelConfig, dict[str, Tensor], dict]:
    """Parses and checks a file; returns (config, tensors, header facts)."""
    h = L.header
    if len(data) < L.HEADER_LEN:
        raise DfwError(f"truncated: {len(data)} bytes, header needs {L.HEADER_LEN}")
    magic = data[h.MAGIC : h.MAGIC + len(L.MAGIC)]
    major, minor = _u("<H", data, h.VERSION_MAJOR), _u("<H", data, h.VERSION_MINOR)
    hlen, file_len = _u("<I", data, h.HEADER_LEN), _u("<Q", data, h.FILE_LEN)
    coff, clen = _u("<I", data, h.CONFIG_OFFSET), _u("<I", data, h.CONFIG_LEN)
    toff, count = _u("<I", data, h.TABLE_OFFSET), _u("<I", data, h.TENSOR_COUNT)
    doff, flags = _u("<Q", data, h.DATA_OFFSET), _u("<I", data, h.FLAGS)
    if magic != L.MAGIC:
        raise DfwError("bad magic: not a DreamFlow weight file")
    if (major, minor) != (L.VERSION_MAJOR, L.VERSION_MINOR):
        raise DfwError(f"unsupported version {major}.{minor}")
    if file_len > len(data):
        raise DfwError(f"truncated: header says {file_len} bytes, file has {len(data)}")
    data = data[:file_len]
    stored = _u("<I", data, h.CRC32)
    crc = zlib.crc32(data[L.HEADER_LEN :], zlib.crc32(data[: h.CRC32]))
    if crc != stored:
        raise DfwError(f"checksum mismatch: stored {stored:#010x}, computed {crc:#010x}")
    if hlen != L.HEADER_LEN or coff != L.HEADER_LEN or clen != L.CONFIG_LEN:
        raise DfwError("bad header lengths")
    if flags & ~L.FLAG_TRAINED:
        raise DfwError(f"flags: unknown bits {flags:#x}")
    if (
        toff < coff + clen
        or toff % 8
        or doff % L.DATA_ALIGN
        or doff < toff + count * L.TENSOR_ENTRY_LEN
        or count > L.MAX_TENSORS
    ):
        raise DfwError("bad table_offset, data_offset or tensor_count")
    cfg = parse_config(data[coff : coff + clen])
    cfg.trained = bool(flags & L.FLAG_TRAINED)
    tensors = {}
    dtype_names = {v: k for k, v in L.DTYPES.items()}
    e_ = L.entry
    for k in range(count):
        e = toff + k * L.TENSOR_ENTRY_LEN
        name = data[e + e_.NAME : e + e_.NAME + L.NAME_LEN].split(b"\0", 1)[0].decode("ascii", "replace")
        dt, rank = data[e + e_.DTYPE], data[e + e_.RANK]
        d0, d1 = _u("<I", data, e + e_.DIM0), _u("<I", data, e + e_.DIM1)
        off, length = _u("<Q", data, e + e_.DATA_OFFSET), _u("<Q", data, e + e_.DATA_LEN)
        soff = _u("<Q", data, e + e_.SCALE_OFFSET)
        dtype = dtype_names.get(dt)
        if dtype is None:
            raise DfwError(f"{name}: bad dtype code {dt}")
        if name in tensors:
            raise DfwError(f"{name}: duplicate tensor")
        if rank not in (1, 2) or (rank == 1 and d1 != 1):
            raise DfwError(f"{name}: bad rank {rank} with dims ({d0}, {d1})")
        shape = (d0, d1) if rank == 2 else (d0,)
        size = L.DTYPE_SIZES[dtype]
        if length != d0 * d1 * size or off % L.DATA_ALIGN or off < doff or off + length > file_len:
            raise DfwError(f"{name}: data at {off} length {length} out of bounds, misaligned or of the wrong size")
        arr = np.frombuffer(data, dtype=_NP_DTYPES[dtype], count=d0 * d1, offset=off).reshape(shape)
        scales = None
        if dtype == "int8":
            if soff % L.DATA_ALIGN or soff < doff or soff + 4 * d0 > file_len:
                raise DfwError(f"{name}: scales at {soff} out of bounds or misaligned")
            scales = np.frombuffer(data, dtype="<f4", count=d0, offset=soff)
            if not np.all(np.isfinite(scales) & (scales > 0)):
                raise DfwError(f"{name}: int8 scales must be finite and > 0")
            if np.any(arr == -128):
                raise DfwError(f"{name}: int8 value -128 is outside [-127, 127]")
        elif soff != 0:
            raise DfwError(f"{name}: scale_offset must be 0 for {dtype}")
        elif not np.all(np.isfinite(arr)):
            raise DfwError(f"{name}: non-finite values")
        tensors[name] = Tensor(dtype, arr, scales)
    expected = cfg.tensor_names()
    if sorted(expected) != sorted(tensors):
        raise DfwError(
            f"tensor table does not match the configuration: missing "
            f"{sorted(set(expected) - set(tensors))}, extra {sorted(set(tensors) - set(expected))}"
        )
    for net in L.NETWORKS:
        for i, (out, fan_in) in enumerate(cfg.layer_shapes(net)):
            w, b = tensors[f"{net}.{i}.weight"], tensors[f"{net}.{i}.bias"]
            if w.data.shape != (out, fan_in):
                raise DfwError(f"{net}.{i}.weight: shape {w.data.shape}, configuration implies {(out, fan_in)}")
            if b.data.shape != (out,) or b.dtype != "f32":
                raise DfwError(f"{net}.{i}.bias: must be f32 of shape {(out,)}, is {b.dtype} {b.data.shape}")
    header_facts = {"version": (major, minor), "file_len": file_len, "crc32": stored, "flags": flags}
    return cfg, tensors, header_facts
