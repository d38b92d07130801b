"""The `.dfw` weight file: writer and reader, written from docs/weight-file.md.

numpy only (no torch). `write_dfw` produces the exact bytes the Rust runtime
parses; `read_dfw` checks a file the way the runtime does (magic, version,
CRC-32, configuration, tensor table) and returns its contents.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

MAGIC = b"DFWEIGHT"
VERSION = (1, 0)
HEADER_LEN = 64
CONFIG_LEN = 440
ENTRY_LEN = 96
ALIGN = 64
MAX_TENSORS = 64
FLAG_TRAINED = 1

NETWORKS = ("local_encoder", "context_encoder", "cfm", "actor")
ACTIVATIONS = {"identity": 0, "relu": 1, "elu": 2, "tanh": 3, "silu": 4}
DTYPES = {"f32": 0, "f16": 1, "int8": 2}
OBS_TERMS = {
    # name: (code, size)
    "base_lin_vel": (1, 3),
    "base_ang_vel": (2, 3),
    "projected_gravity": (3, 3),
    "goal_position": (4, 2),
    "previous_action": (5, 3),
    "joint_pos": (6, 12),
    "joint_vel": (7, 12),
    "goal_distance": (8, 1),
}
TAU_ENCODINGS = {"scalar": 0, "sinusoidal": 1}
ACTOR_INPUTS = {"c_zhat": 0, "c_ze_zhat": 1}

# Capacities of the Rust core (runtime/core/src/capacity.rs).
CAPACITY = {
    "latent": 256,
    "context": 128,
    "obs_dim": 128,
    "history": 64,
    "history_input": 2048,
    "cfm_steps": 64,
    "tau_dim": 64,
    "map_cells": 4096,
    "layers": 8,
    "width": 1024,
    "obs_terms": 16,
    "int8_input": 1024,
}


class DfwError(ValueError):
    """A weight file or configuration that does not fit the format."""


@dataclass
class ObsTerm:
    """One observation term: `clamp(raw * scale, -clip, clip)`."""

    term: str
    scale: float
    clip: float

    @property
    def size(self) -> int:
        return OBS_TERMS[self.term][1]


@dataclass
class ModelConfig:
    """Everything the configuration block of a `.dfw` file holds."""

    model_id: str
    latent_dim: int
    context_dim: int
    history_len: int
    cfm_steps: int
    tau_encoding: str
    tau_dim: int
    tau_max_period: float
    actor_input: str
    action_scale: tuple[float, float, float]
    map_rows: int
    map_cols: int
    map_resolution: float
    map_center: tuple[float, float]
    unknown_fill: float
    height_clip: tuple[float, float]
    height_scale: float
    obs_terms: list[ObsTerm]
    networks: dict[str, list[tuple[int, str]]]
    trained: bool = False
    unknown_policy: str = "fill"

    @property
    def obs_dim(self) -> int:
        return sum(t.size for t in self.obs_terms)

    @property
    def map_cells(self) -> int:
        return self.map_rows * self.map_cols

    def network_input(self, net: str) -> int:
        if net == "local_encoder":
            return self.map_cells
        if net == "context_encoder":
            return self.obs_dim * self.history_len
        if net == "cfm":
            return self.tau_dim + self.context_dim + self.latent_dim
        latents = 1 if self.actor_input == "c_zhat" else 2
        return self.context_dim + latents * self.latent_dim

    def network_output(self, net: str) -> int:
        return {
            "local_encoder": self.latent_dim,
            "context_encoder": self.context_dim,
            "cfm": self.latent_dim,
            "actor": 3,
        }[net]

    def layer_shapes(self, net: str) -> list[tuple[int, int]]:
        """`(out, in)` of every layer of `net`."""
        shapes, fan_in = [], self.network_input(net)
        for out, _ in self.networks[net]:
            shapes.append((out, fan_in))
            fan_in = out
        return shapes

    def tensor_names(self) -> list[str]:
        names = []
        for net in NETWORKS:
            for i in range(len(self.networks[net])):
                names += [f"{net}.{i}.weight", f"{net}.{i}.bias"]
        return names

    def validate(self) -> None:
        """Raises `DfwError` naming the first field that does not fit."""

        def need(cond: bool, key: str, msg: str) -> None:
            if not cond:
                raise DfwError(f"{key}: {msg}")

        def dim(value: int, key: str, cap: str) -> None:
            need(isinstance(value, int) and value >= 1, key, f"must be a positive integer, got {value!r}")
            need(value <= CAPACITY[cap], key, f"{value} exceeds the runtime capacity {CAPACITY[cap]}")

        need(len(self.model_id.encode("ascii", "replace")) <= 32, "model_id", "at most 32 ASCII bytes")
        dim(self.latent_dim, "dims.latent", "latent")
        dim(self.context_dim, "dims.context", "context")
        dim(self.history_len, "dims.history", "history")
        dim(self.cfm_steps, "dims.cfm_steps", "cfm_steps")
        need(self.tau_encoding in TAU_ENCODINGS, "tau.encoding", f"one of {sorted(TAU_ENCODINGS)}")
        if self.tau_encoding == "scalar":
            need(self.tau_dim == 1, "tau.dim", "must be 1 for the scalar encoding")
        else:
            dim(self.tau_dim, "tau.dim", "tau_dim")
            need(self.tau_dim % 2 == 0, "tau.dim", "must be even for the sinusoidal encoding")
            need(np.isfinite(self.tau_max_period) and self.tau_max_period > 0, "tau.max_period", "must be > 0")
        need(self.actor_input in ACTOR_INPUTS, "actor.input", f"one of {sorted(ACTOR_INPUTS)}")
        need(len(self.action_scale) == 3, "actor.action_scale", "three values")
        for v in self.action_scale:
            need(np.isfinite(v) and v > 0, "actor.action_scale", "values must be finite and > 0")
        dim(self.map_rows, "map.rows", "map_cells")
        dim(self.map_cols, "map.cols", "map_cells")
        need(self.map_cells <= CAPACITY["map_cells"], "map", f"rows*cols exceeds {CAPACITY['map_cells']}")
        need(np.isfinite(self.map_resolution) and self.map_resolution > 0, "map.resolution", "must be > 0")
        need(self.unknown_policy == "fill", "map.unknown", "only 'fill' is defined")
        for key, v in [("map.unknown_fill", self.unknown_fill), ("map.scale", self.height_scale)]:
            need(bool(np.isfinite(v)), key, "must be finite")
        need(all(np.isfinite(self.map_center)) and len(self.map_center) == 2, "map.center", "two finite values")
        lo, hi = self.height_clip
        need(bool(np.isfinite(lo) and np.isfinite(hi) and lo < hi), "map.clip", "finite [lo, hi] with lo < hi")
        need(1 <= len(self.obs_terms) <= CAPACITY["obs_terms"], "observation", "1 to 16 terms")
        for k, t in enumerate(self.obs_terms):
            need(t.term in OBS_TERMS, f"observation[{k}].term", f"unknown term {t.term!r}")
            need(bool(np.isfinite(t.scale)), f"observation[{k}].scale", "must be finite")
            need(bool(np.isfinite(t.clip) and t.clip > 0), f"observation[{k}].clip", "must be > 0")
        need(self.obs_dim <= CAPACITY["obs_dim"], "observation", "total width exceeds 128")
        need(
            self.obs_dim * self.history_len <= CAPACITY["history_input"],
            "dims.history",
            "obs_dim * history exceeds 2048",
        )
        for net in NETWORKS:
            need(net in self.networks, f"networks.{net}", "missing")
            layers = self.networks[net]
            need(1 <= len(layers) <= CAPACITY["layers"], f"networks.{net}.layers", "1 to 8 layers")
            for i, (out, act) in enumerate(layers):
                dim(out, f"networks.{net}.layers[{i}]", "width")
                need(act in ACTIVATIONS, f"networks.{net}.layers[{i}]", f"unknown activation {act!r}")
            need(
                layers[-1][0] == self.network_output(net),
                f"networks.{net}.layers[{len(layers) - 1}]",
                f"output width must be {self.network_output(net)}, got {layers[-1][0]}",
            )
        for net in ("cfm", "actor"):
            need(self.network_input(net) <= CAPACITY["width"], f"networks.{net}", "input wider than 1024")


@dataclass
class Tensor:
    """One tensor to store: float data, or int8 codes with per-row scales."""

    dtype: str  # "f32" | "f16" | "int8"
    data: np.ndarray
    scales: np.ndarray | None = None


def _pad(buf: bytearray) -> None:
    buf.extend(b"\0" * (-len(buf) % ALIGN))


def config_bytes(cfg: ModelConfig) -> bytes:
    """The 440-byte configuration block."""
    b = bytearray(CONFIG_LEN)
    mid = cfg.model_id.encode("ascii")[:32]
    b[0 : len(mid)] = mid
    struct.pack_into(
        "<HHHHHBBHHf",
        b,
        32,
        cfg.latent_dim,
        cfg.context_dim,
        cfg.obs_dim,
        cfg.history_len,
        cfg.cfm_steps,
        TAU_ENCODINGS[cfg.tau_encoding],
        ACTOR_INPUTS[cfg.actor_input],
        cfg.tau_dim,
        3,
        cfg.tau_max_period if cfg.tau_encoding == "sinusoidal" else 0.0,
    )
    struct.pack_into("<HHfff", b, 52, cfg.map_rows, cfg.map_cols, cfg.map_resolution, *cfg.map_center)
    b[68] = 0  # unknown policy: fill
    struct.pack_into("<ffff", b, 72, cfg.unknown_fill, *cfg.height_clip, cfg.height_scale)
    struct.pack_into("<fff", b, 88, *cfg.action_scale)
    struct.pack_into("<H", b, 100, len(cfg.obs_terms))
    for k, t in enumerate(cfg.obs_terms):
        code, size = OBS_TERMS[t.term]
        struct.pack_into("<HHff", b, 104 + 12 * k, code, size, t.scale, t.clip)
    for n, net in enumerate(NETWORKS):
        at = 296 + 36 * n
        layers = cfg.networks[net]
        b[at] = len(layers)
        for i, (out, act) in enumerate(layers):
            struct.pack_into("<HB", b, at + 4 + 4 * i, out, ACTIVATIONS[act])
    return bytes(b)


def write_dfw(cfg: ModelConfig, tensors: dict[str, Tensor]) -> bytes:
    """Serializes a whole file (tensors in configuration order)."""
    cfg.validate()
    names = cfg.tensor_names()
    if sorted(names) != sorted(tensors):
        missing = sorted(set(names) - set(tensors))
        extra = sorted(set(tensors) - set(names))
        raise DfwError(f"tensor set does not match the configuration: missing {missing}, extra {extra}")
    buf = bytearray(HEADER_LEN)
    buf += config_bytes(cfg)
    _pad(buf)
    table_offset = len(buf)
    buf += b"\0" * (ENTRY_LEN * len(names))
    _pad(buf)
    data_offset = len(buf)
    for k, name in enumerate(names):
        t = tensors[name]
        _pad(buf)
        start = len(buf)
        if t.dtype == "f32":
            raw = np.ascontiguousarray(t.data, dtype="<f4").tobytes()
        elif t.dtype == "f16":
            raw = np.ascontiguousarray(t.data, dtype="<f2").tobytes()
        elif t.dtype == "int8":
            raw = np.ascontiguousarray(t.data, dtype=np.int8).tobytes()
        else:
            raise DfwError(f"{name}: unknown dtype {t.dtype!r}")
        buf += raw
        scale_offset = 0
        if t.dtype == "int8":
            _pad(buf)
            scale_offset = len(buf)
            buf += np.ascontiguousarray(t.scales, dtype="<f4").tobytes()
        shape = t.data.shape
        e = table_offset + k * ENTRY_LEN
        nb = name.encode("ascii")
        if len(nb) > 48:
            raise DfwError(f"{name}: name longer than 48 bytes")
        buf[e : e + len(nb)] = nb
        dim1 = shape[1] if len(shape) == 2 else 1
        struct.pack_into("<BB", buf, e + 48, DTYPES[t.dtype], len(shape))
        struct.pack_into("<II", buf, e + 52, shape[0], dim1)
        struct.pack_into("<QQQ", buf, e + 64, start, len(raw), scale_offset)
    struct.pack_into(
        "<8sHHIQIIIIQI",
        buf,
        0,
        MAGIC,
        *VERSION,
        HEADER_LEN,
        len(buf),
        HEADER_LEN,
        CONFIG_LEN,
        table_offset,
        len(names),
        data_offset,
        FLAG_TRAINED if cfg.trained else 0,
    )
    crc = zlib.crc32(bytes(buf[HEADER_LEN:]), zlib.crc32(bytes(buf[:60])))
    struct.pack_into("<I", buf, 60, crc)
    return bytes(buf)


def _parse_config(b: bytes) -> ModelConfig:
    model_id = b[:32].split(b"\0", 1)[0].decode("ascii", "replace")
    latent, context, obs_dim, history, k_steps, tau_enc, actor_in, tau_dim, action_dim, tau_mp = struct.unpack_from(
        "<HHHHHBBHHf", b, 32
    )
    rows, cols, res, cx, cy = struct.unpack_from("<HHfff", b, 52)
    fill, lo, hi, hscale = struct.unpack_from("<ffff", b, 72)
    action_scale = struct.unpack_from("<fff", b, 88)
    (n_terms,) = struct.unpack_from("<H", b, 100)
    by_code = {code: name for name, (code, _) in OBS_TERMS.items()}
    terms = []
    for k in range(min(n_terms, 16)):
        code, size, scale, clip = struct.unpack_from("<HHff", b, 104 + 12 * k)
        if code not in by_code or OBS_TERMS[by_code[code]][1] != size:
            raise DfwError(f"observation term {k}: bad kind {code} or size {size}")
        terms.append(ObsTerm(by_code[code], scale, clip))
    acts = {v: k for k, v in ACTIVATIONS.items()}
    networks = {}
    for n, net in enumerate(NETWORKS):
        at = 296 + 36 * n
        layers = []
        for i in range(b[at]):
            out, act = struct.unpack_from("<HB", b, at + 4 + 4 * i)
            if act not in acts:
                raise DfwError(f"{net} layer {i}: bad activation code {act}")
            layers.append((out, acts[act]))
        networks[net] = layers
    tau_names = {v: k for k, v in TAU_ENCODINGS.items()}
    actor_names = {v: k for k, v in ACTOR_INPUTS.items()}
    if tau_enc not in tau_names or actor_in not in actor_names or action_dim != 3 or b[68] != 0:
        raise DfwError("configuration: bad tau encoding, actor input, action dim or unknown policy")
    cfg = ModelConfig(
        model_id=model_id,
        latent_dim=latent,
        context_dim=context,
        history_len=history,
        cfm_steps=k_steps,
        tau_encoding=tau_names[tau_enc],
        tau_dim=tau_dim,
        tau_max_period=tau_mp,
        actor_input=actor_names[actor_in],
        action_scale=action_scale,
        map_rows=rows,
        map_cols=cols,
        map_resolution=res,
        map_center=(cx, cy),
        unknown_fill=fill,
        height_clip=(lo, hi),
        height_scale=hscale,
        obs_terms=terms,
        networks=networks,
    )
    if cfg.obs_dim != obs_dim:
        raise DfwError(f"obs_dim {obs_dim} does not match the terms ({cfg.obs_dim})")
    cfg.validate()
    return cfg


def read_dfw(data: bytes) -> tuple[ModelConfig, dict[str, Tensor], dict]:
    """Parses and checks a file; returns (config, tensors, header facts)."""
    if len(data) < HEADER_LEN:
        raise DfwError(f"truncated: {len(data)} bytes, header needs {HEADER_LEN}")
    magic, major, minor, hlen, file_len, coff, clen, toff, count, doff, flags = struct.unpack_from(
        "<8sHHIQIIIIQI", data, 0
    )
    if magic != MAGIC:
        raise DfwError("bad magic: not a DreamFlow weight file")
    if (major, minor) != VERSION:
        raise DfwError(f"unsupported version {major}.{minor}")
    if file_len > len(data):
        raise DfwError(f"truncated: header says {file_len} bytes, file has {len(data)}")
    data = data[:file_len]
    (stored,) = struct.unpack_from("<I", data, 60)
    crc = zlib.crc32(data[HEADER_LEN:], zlib.crc32(data[:60]))
    if crc != stored:
        raise DfwError(f"checksum mismatch: stored {stored:#010x}, computed {crc:#010x}")
    if hlen != HEADER_LEN or coff != HEADER_LEN or clen != CONFIG_LEN:
        raise DfwError("bad header lengths")
    if flags & ~FLAG_TRAINED:
        raise DfwError(f"flags: unknown bits {flags:#x}")
    if toff < coff + clen or toff % 8 or doff % ALIGN or doff < toff + count * ENTRY_LEN or count > MAX_TENSORS:
        raise DfwError("bad table_offset, data_offset or tensor_count")
    cfg = _parse_config(data[coff : coff + clen])
    cfg.trained = bool(flags & FLAG_TRAINED)
    tensors = {}
    dtype_names = {v: k for k, v in DTYPES.items()}
    for k in range(count):
        e = toff + k * ENTRY_LEN
        name = data[e : e + 48].split(b"\0", 1)[0].decode("ascii", "replace")
        dt, rank = data[e + 48], data[e + 49]
        d0, d1 = struct.unpack_from("<II", data, e + 52)
        off, length, soff = struct.unpack_from("<QQQ", data, e + 64)
        dtype = dtype_names.get(dt)
        if dtype is None:
            raise DfwError(f"{name}: bad dtype code {dt}")
        if name in tensors:
            raise DfwError(f"{name}: duplicate tensor")
        if rank not in (1, 2) or (rank == 1 and d1 != 1):
            raise DfwError(f"{name}: bad rank {rank} with dims ({d0}, {d1})")
        shape = (d0, d1) if rank == 2 else (d0,)
        size = {"f32": 4, "f16": 2, "int8": 1}[dtype]
        if length != d0 * d1 * size or off % ALIGN or off < doff or off + length > file_len:
            raise DfwError(f"{name}: data at {off} length {length} out of bounds, misaligned or of the wrong size")
        np_dtype = {"f32": "<f4", "f16": "<f2", "int8": np.int8}[dtype]
        arr = np.frombuffer(data, dtype=np_dtype, count=d0 * d1, offset=off).reshape(shape)
        scales = None
        if dtype == "int8":
            if soff % ALIGN or soff < doff or soff + 4 * d0 > file_len:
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
    for net in NETWORKS:
        for i, (out, fan_in) in enumerate(cfg.layer_shapes(net)):
            w, b = tensors[f"{net}.{i}.weight"], tensors[f"{net}.{i}.bias"]
            if w.data.shape != (out, fan_in):
                raise DfwError(f"{net}.{i}.weight: shape {w.data.shape}, configuration implies {(out, fan_in)}")
            if b.data.shape != (out,) or b.dtype != "f32":
                raise DfwError(f"{net}.{i}.bias: must be f32 of shape {(out,)}, is {b.dtype} {b.data.shape}")
    header = {"version": (major, minor), "file_len": file_len, "crc32": stored, "flags": flags}
    return cfg, tensors, header


def dequantize(t: Tensor) -> np.ndarray:
    """The values the runtime computes with, as float64."""
    if t.dtype == "int8":
        return t.data.astype(np.float64) * t.scales.astype(np.float64)[:, None]
    return t.data.astype(np.float64)
