"""Reference PyTorch modules with exactly the layer semantics the runtime
implements (docs/weight-file.md, "Semantics the runtime applies").

- every network is a chain of `nn.Linear` layers each followed by its
  activation (`identity`, `relu`, `elu`, `tanh`, `silu`);
- the local encoder is a VAE encoder: a trunk, a mean head and a log-variance
  head; deployment (and the weight file) uses trunk + mean head only;
- the CFM velocity field takes `[enc(tau), c, z]`; `predict` integrates K
  Euler steps `z <- z + (1/K) v(k/K, c, z)` from `z_e`;
- the actor takes `[c, z_hat]` or `[c, z_e, z_hat]` and its output is
  multiplied by `action_scale`.
"""

from __future__ import annotations

import torch
from torch import nn

from .dfw import ModelConfig

_ACT = {"identity": nn.Identity, "relu": nn.ReLU, "elu": nn.ELU, "tanh": nn.Tanh, "silu": nn.SiLU}


class MLP(nn.Module):
    """Linear layers, each followed by its activation. State-dict keys:
    `net.{2i}.weight`, `net.{2i}.bias` (activations sit at odd indices)."""

    def __init__(self, fan_in: int, layers: list[tuple[int, str]]):
        super().__init__()
        mods: list[nn.Module] = []
        for out, act in layers:
            mods += [nn.Linear(fan_in, out), _ACT[act]()]
            fan_in = out
        self.net = nn.Sequential(*mods)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def linears(self) -> list[nn.Linear]:
        return [m for m in self.net if isinstance(m, nn.Linear)]


class LocalEncoder(nn.Module):
    """VAE encoder of the local height map. `trunk` holds all layers but the
    last of the configuration, `mu` the last (the mean head), `logvar` a head
    of the same shape used in training only."""

    def __init__(self, fan_in: int, layers: list[tuple[int, str]]):
        super().__init__()
        *hidden, (latent, last_act) = layers
        self.trunk = MLP(fan_in, hidden) if hidden else nn.Identity()
        width = hidden[-1][0] if hidden else fan_in
        self.mu = MLP(width, [(latent, last_act)])
        self.logvar = nn.Linear(width, latent)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The encoder mean (what deployment uses)."""
        return self.mu(self.trunk(x))

    def linears(self) -> list[nn.Linear]:
        trunk = self.trunk.linears() if isinstance(self.trunk, MLP) else []
        return trunk + self.mu.linears()


def tau_encoding(cfg: ModelConfig, tau: torch.Tensor) -> torch.Tensor:
    """`enc(tau)`, shape `[..., tau_dim]`, in float32 like the runtime."""
    tau = tau.to(torch.float32)
    if cfg.tau_encoding == "scalar":
        return tau[..., None]
    half = cfg.tau_dim // 2
    i = torch.arange(half, dtype=torch.float32)
    w = torch.pow(torch.tensor(cfg.tau_max_period, dtype=torch.float32), -i / half)
    arg = tau[..., None] * w
    return torch.cat([torch.sin(arg), torch.cos(arg)], dim=-1)


class DreamFlowModel(nn.Module):
    """The four networks and the deployment pipeline."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.local_encoder = LocalEncoder(cfg.network_input("local_encoder"), cfg.networks["local_encoder"])
        self.context_encoder = MLP(cfg.network_input("context_encoder"), cfg.networks["context_encoder"])
        self.cfm = MLP(cfg.network_input("cfm"), cfg.networks["cfm"])
        self.actor = MLP(cfg.network_input("actor"), cfg.networks["actor"])
        self.register_buffer("action_scale", torch.tensor(cfg.action_scale, dtype=torch.float32))

    def linears(self, net: str) -> list[nn.Linear]:
        return getattr(self, net).linears()

    def encode(self, cond_map: torch.Tensor) -> torch.Tensor:
        return self.local_encoder(cond_map)

    def context(self, history: torch.Tensor) -> torch.Tensor:
        return self.context_encoder(history)

    def velocity(self, tau: torch.Tensor, c: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        enc = tau_encoding(self.cfg, tau).expand(*z.shape[:-1], self.cfg.tau_dim)
        return self.cfm(torch.cat([enc, c, z], dim=-1))

    def predict(self, c: torch.Tensor, z_e: torch.Tensor) -> torch.Tensor:
        k_steps = self.cfg.cfm_steps
        dt = torch.tensor(1.0 / k_steps, dtype=torch.float32)
        z = z_e
        for k in range(k_steps):
            tau = torch.tensor(k, dtype=torch.float32) / torch.tensor(k_steps, dtype=torch.float32)
            z = z + dt * self.velocity(tau, c, z)
        return z

    def act(self, c: torch.Tensor, z_e: torch.Tensor, z_hat: torch.Tensor) -> torch.Tensor:
        parts = [c, z_hat] if self.cfg.actor_input == "c_zhat" else [c, z_e, z_hat]
        return self.actor(torch.cat(parts, dim=-1)) * self.action_scale

    def forward(self, cond_map: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        z_e = self.encode(cond_map)
        c = self.context(history)
        return self.act(c, z_e, self.predict(c, z_e))


def condition_map(cfg: ModelConfig, raw: torch.Tensor) -> torch.Tensor:
    """The runtime's map conditioning (unknown fill, clip, scale)."""
    filled = torch.where(torch.isfinite(raw), raw, torch.tensor(cfg.unknown_fill, dtype=raw.dtype))
    lo, hi = cfg.height_clip
    return cfg.height_scale * torch.clamp(filled, lo, hi)


def condition_obs(cfg: ModelConfig, raw: torch.Tensor) -> torch.Tensor:
    """The runtime's observation conditioning (scale, clip, NaN to 0)."""
    scale = torch.tensor([t.scale for t in cfg.obs_terms for _ in range(t.size)], dtype=torch.float32)
    clip = torch.tensor([t.clip for t in cfg.obs_terms for _ in range(t.size)], dtype=torch.float32)
    raw = torch.where(torch.isfinite(raw), raw, torch.zeros_like(raw))
    return torch.maximum(torch.minimum(raw * scale, clip), -clip)
