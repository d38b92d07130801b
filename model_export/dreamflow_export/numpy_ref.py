"""The deployment pipeline in numpy (float64), for quantization reports: the
same stages as the runtime, on float weights or on the dequantized weights
of a converted file, with the runtime's per-vector 15-bit activation
quantization emulated on int8 layers. Batched over the first axis."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dfw import NETWORKS, ModelConfig
from .quantize import Q_MAX_ACT


@dataclass
class Layer:
    """One dense layer: float64 weights `[out, in]`, bias, activation, and
    whether the runtime quantizes its input (int8 layers)."""

    w: np.ndarray
    b: np.ndarray
    act: str
    int8: bool = False


def _act(name: str, x: np.ndarray) -> np.ndarray:
    if name == "identity":
        return x
    if name == "relu":
        return np.maximum(x, 0.0)
    if name == "elu":
        return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))
    if name == "tanh":
        return np.tanh(x)
    if name == "silu":
        return x / (1.0 + np.exp(-x))
    raise ValueError(name)


def _fake_quant(x: np.ndarray) -> np.ndarray:
    """Per-row (per vector) symmetric 15-bit rounding, step by step as the
    runtime's kernels compute it in f32 (docs/weight-file.md, "int8
    activation rounding"): `s = max(max|x|, 1e-30) / 16383`, `inv = 1 / s`,
    `clamp(x * inv, -16383, 16383)` rounded half to even; returns `q * s`."""
    x32 = np.asarray(x, dtype=np.float32)
    f = np.float32
    m = np.maximum(np.abs(x32).max(axis=-1, keepdims=True), f(1e-30))
    s = (m / f(Q_MAX_ACT)).astype(np.float32)
    inv = (f(1.0) / s).astype(np.float32)
    q = np.rint(np.clip((x32 * inv).astype(np.float32), -f(Q_MAX_ACT), f(Q_MAX_ACT)))
    return q.astype(np.float64) * s.astype(np.float64)


def dense(layer: Layer, x: np.ndarray) -> np.ndarray:
    if layer.int8:
        x = _fake_quant(x)
    return x @ layer.w.T + layer.b


def forward(layers: list[Layer], x: np.ndarray) -> np.ndarray:
    for layer in layers:
        x = _act(layer.act, dense(layer, x))
    return x


def tau_code(cfg: ModelConfig, tau: float) -> np.ndarray:
    if cfg.tau_encoding == "scalar":
        return np.array([tau])
    half = cfg.tau_dim // 2
    w = np.float64(cfg.tau_max_period) ** (-np.arange(half) / half)
    return np.concatenate([np.sin(tau * w), np.cos(tau * w)])


def predict(cfg: ModelConfig, cfm: list[Layer], c: np.ndarray, z_e: np.ndarray) -> np.ndarray:
    """K Euler steps. On int8 first layers the runtime quantizes the three
    column groups `[tau | c | z]` separately; so does this."""
    first, rest = cfm[0], cfm[1:]
    td, cd = cfg.tau_dim, cfg.context_dim
    parts = [
        Layer(first.w[:, :td], np.zeros_like(first.b), "identity", first.int8),
        Layer(first.w[:, td : td + cd], first.b, "identity", first.int8),
        Layer(first.w[:, td + cd :], np.zeros_like(first.b), "identity", first.int8),
    ]
    pre = dense(parts[1], c)
    z = z_e.copy()
    k_steps = cfg.cfm_steps
    for k in range(k_steps):
        tau = float(np.float32(k) / np.float32(k_steps))
        t = dense(parts[0], np.broadcast_to(tau_code(cfg, tau), (z.shape[0], td))) + pre
        h = _act(first.act, dense(parts[2], z) + t)
        z = z + forward(rest, h) / k_steps
    return z


def run(cfg: ModelConfig, nets: dict[str, list[Layer]], cond_map: np.ndarray, history: np.ndarray) -> dict:
    """All stage outputs for a batch of conditioned maps and histories."""
    z_e = forward(nets["local_encoder"], cond_map)
    c = forward(nets["context_encoder"], history)
    z_hat = predict(cfg, nets["cfm"], c, z_e)
    parts = [c, z_hat] if cfg.actor_input == "c_zhat" else [c, z_e, z_hat]
    action = forward(nets["actor"], np.concatenate(parts, axis=-1)) * np.asarray(cfg.action_scale)
    return {"z_e": z_e, "c": c, "z_hat": z_hat, "action": action}


def layers_from(cfg: ModelConfig, weights: dict[str, np.ndarray], int8: set[str] | None = None):
    """Networks from `{net}.{i}.weight/bias` float arrays; `int8` names the
    weight tensors stored as int8 (their inputs get quantized)."""
    int8 = int8 or set()
    nets = {}
    for net in NETWORKS:
        nets[net] = [
            Layer(
                np.asarray(weights[f"{net}.{i}.weight"], dtype=np.float64),
                np.asarray(weights[f"{net}.{i}.bias"], dtype=np.float64),
                act,
                f"{net}.{i}.weight" in int8,
            )
            for i, (_, act) in enumerate(cfg.networks[net])
        ]
    return nets
