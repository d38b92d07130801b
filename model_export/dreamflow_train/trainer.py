"""Training loops of part 1: mini-batch Adam over in-memory tensors, with a
tqdm bar per epoch and a seeded generator per stage (same settings, same
seed: same weights on the same machine and library versions)."""

from __future__ import annotations

import time

import numpy as np
import torch
from tqdm import tqdm

from dreamflow_export.dfw import ModelConfig
from dreamflow_export.models import condition_map, condition_obs

from . import nets
from .settings import Context, Predictor, Vae


def cond_maps(cfg: ModelConfig, raw: np.ndarray, dtype=torch.float32, chunk: int = 65_536) -> torch.Tensor:
    """The runtime's map conditioning, `[N, cells]` (stored as `dtype`)."""
    n = raw.shape[0]
    out = torch.empty(n, int(np.prod(raw.shape[1:])), dtype=dtype)
    for i in range(0, n, chunk):
        x = torch.from_numpy(np.array(raw[i : i + chunk], dtype=np.float32)).reshape(-1, out.shape[1])
        out[i : i + chunk] = condition_map(cfg, x).to(dtype)
    return out


def cond_history(cfg: ModelConfig, raw: np.ndarray) -> torch.Tensor:
    """Conditioned, flattened history `[N, H * obs_dim]`."""
    x = torch.from_numpy(np.asarray(raw, dtype=np.float32))
    return condition_obs(cfg, x).reshape(x.shape[0], -1)


def cond_obs(cfg: ModelConfig, raw: np.ndarray) -> torch.Tensor:
    return condition_obs(cfg, torch.from_numpy(np.asarray(raw, dtype=np.float32)))


def _epochs(model, n: int, epochs: int, batch: int, lr: float, seed: int, step, label: str) -> dict:
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    total = epochs * ((n + batch - 1) // batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=total, pct_start=0.05)
    t0 = time.time()
    history = []
    model.train()
    for ep in range(epochs):
        perm = torch.randperm(n, generator=g)
        bar = tqdm(range(0, n, batch), desc=f"{label} {ep + 1}/{epochs}", leave=False, mininterval=2)
        agg: dict[str, float] = {}
        for i in bar:
            idx = perm[i : i + batch]
            loss, info = step(idx)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            for k, v in info.items():
                agg[k] = agg.get(k, 0.0) + v * len(idx)
        history.append({k: v / n for k, v in agg.items()})
        tqdm.write(f"  {label} epoch {ep + 1}/{epochs}: " + ", ".join(f"{k} {v:.5g}" for k, v in history[-1].items()))
    model.eval()
    return {"seconds": time.time() - t0, "epochs": history}


def train_vae(model: nets.MapVae, x: torch.Tensor, s: Vae, seed: int, label: str) -> dict:
    def step(idx):
        return model.loss(x[idx].float(), s.sigma, s.kl_weight)

    return _epochs(model, x.shape[0], s.epochs, s.batch, s.lr, seed, step, label)


def train_context(model: nets.ContextNet, hist, next_obs, vel, s: Context, seed: int) -> dict:
    def step(idx):
        loss, info = model.loss(hist[idx], next_obs[idx], vel[idx], s.vel_weight, s.recon_weight, s.kl_weight)
        return loss, info

    return _epochs(model, hist.shape[0], s.epochs, s.batch, s.lr, seed, step, "context")


def train_predictor(model, z_e, z_big, c, s: Predictor, seed: int) -> dict:
    def step(idx):
        loss = model.loss(z_e[idx], z_big[idx], c[idx])
        return loss, {"loss": loss.item()}

    return _epochs(model, z_e.shape[0], s.epochs, s.batch, s.lr, seed, step, model.name)


@torch.no_grad()
def encode(fn, x: torch.Tensor, chunk: int = 16_384) -> torch.Tensor:
    return torch.cat([fn(x[i : i + chunk].float()) for i in range(0, x.shape[0], chunk)])
