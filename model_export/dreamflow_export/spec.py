"""The contents of a `.dfw` file as Python objects: the model configuration
(`ModelConfig`, validated against the runtime's capacities from `layout`),
observation terms and stored tensors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .layout import (
    ACTIVATIONS,
    ACTOR_INPUTS,
    CAPACITY,
    MODEL_ID_LEN,
    NETWORKS,
    OBS_TERMS,
    RANGES,
    TAU_ENCODINGS,
    capacity,
    in_range,
)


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
            "actor": capacity.ACTION_DIM,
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

        def ranged(value: float, key: str, field: str) -> None:
            # Finite and within the runtime's plausible range (layout.RANGES).
            need(bool(np.isfinite(value)), key, f"must be finite, got {value!r}")
            need(
                in_range(field, value),
                key,
                f"{value!r} is outside its range {RANGES[field][3]} (the runtime's `{field}`)",
            )

        def dim(value: int, key: str, cap: str) -> None:
            need(isinstance(value, int) and value >= 1, key, f"must be a positive integer, got {value!r}")
            need(value <= CAPACITY[cap], key, f"{value} exceeds the runtime capacity {CAPACITY[cap]}")

        need(
            len(self.model_id.encode("ascii", "replace")) <= MODEL_ID_LEN,
            "model_id",
            f"at most {MODEL_ID_LEN} ASCII bytes",
        )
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
            ranged(self.tau_max_period, "tau.max_period", "tau_max_period")
        need(self.actor_input in ACTOR_INPUTS, "actor.input", f"one of {sorted(ACTOR_INPUTS)}")
        need(len(self.action_scale) == 3, "actor.action_scale", "three values")
        for v in self.action_scale:
            ranged(v, "actor.action_scale", "action_scale")
        dim(self.map_rows, "map.rows", "map_cells")
        dim(self.map_cols, "map.cols", "map_cells")
        need(self.map_cells <= CAPACITY["map_cells"], "map", f"rows*cols exceeds {CAPACITY['map_cells']}")
        ranged(self.map_resolution, "map.resolution", "map_resolution")
        need(self.unknown_policy == "fill", "map.unknown", "only 'fill' is defined")
        ranged(self.unknown_fill, "map.unknown_fill", "unknown_fill")
        ranged(self.height_scale, "map.scale", "height_scale")
        need(len(self.map_center) == 2, "map.center", "two finite values")
        ranged(self.map_center[0], "map.center[0]", "map_center_x")
        ranged(self.map_center[1], "map.center[1]", "map_center_y")
        lo, hi = self.height_clip
        ranged(lo, "map.clip[0]", "height_clip_lo")
        ranged(hi, "map.clip[1]", "height_clip_hi")
        need(bool(np.float32(lo) < np.float32(hi)), "map.clip", "finite [lo, hi] with lo < hi")
        need(1 <= len(self.obs_terms) <= CAPACITY["obs_terms"], "observation", f"1 to {CAPACITY['obs_terms']} terms")
        for k, t in enumerate(self.obs_terms):
            need(t.term in OBS_TERMS, f"observation[{k}].term", f"unknown term {t.term!r}")
            ranged(t.scale, f"observation[{k}].scale", "obs_term.scale")
            ranged(t.clip, f"observation[{k}].clip", "obs_term.clip")
        need(self.obs_dim <= CAPACITY["obs_dim"], "observation", f"total width exceeds {CAPACITY['obs_dim']}")
        need(
            self.obs_dim * self.history_len <= CAPACITY["history_input"],
            "dims.history",
            f"obs_dim * history exceeds {CAPACITY['history_input']}",
        )
        for net in NETWORKS:
            need(net in self.networks, f"networks.{net}", "missing")
            layers = self.networks[net]
            need(1 <= len(layers) <= CAPACITY["layers"], f"networks.{net}.layers", f"1 to {CAPACITY['layers']} layers")
            for i, (out, act) in enumerate(layers):
                dim(out, f"networks.{net}.layers[{i}]", "width")
                need(act in ACTIVATIONS, f"networks.{net}.layers[{i}]", f"unknown activation {act!r}")
            need(
                layers[-1][0] == self.network_output(net),
                f"networks.{net}.layers[{len(layers) - 1}]",
                f"output width must be {self.network_output(net)}, got {layers[-1][0]}",
            )
        for net in ("cfm", "actor"):
            need(
                self.network_input(net) <= CAPACITY["width"], f"networks.{net}", f"input wider than {CAPACITY['width']}"
            )


@dataclass
class Tensor:
    """One tensor to store: float data, or int8 codes with per-row scales."""

    dtype: str  # "f32" | "f16" | "int8"
    data: np.ndarray
    scales: np.ndarray | None = None


def dequantize(t: Tensor) -> np.ndarray:
    """The values the runtime computes with, as float64."""
    if t.dtype == "int8":
        return t.data.astype(np.float64) * t.scales.astype(np.float64)[:, None]
    return t.data.astype(np.float64)
