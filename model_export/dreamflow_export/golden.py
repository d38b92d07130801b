"""Golden vectors: inputs and outputs of every stage computed by the PyTorch
reference (`models.DreamFlowModel`, float32), stored as safetensors.

Format (all float32, `N` cases), documented in model_export/README.md:

| name | shape | what |
|---|---|---|
| `map_raw` | `[N, rows*cols]` | raw heights (m), NaN = unknown |
| `map` | `[N, rows*cols]` | conditioned map (encoder input) |
| `obs_raw` | `[N, history, obs_dim]` | raw observations, oldest first |
| `history` | `[N, history*obs_dim]` | conditioned, flattened history (context input) |
| `z_e` | `[N, latent]` | encoder mean of `map` |
| `c` | `[N, context]` | context of `history` |
| `z_hat` | `[N, latent]` | K Euler steps from (`c`, `z_e`) |
| `action` | `[N, 3]` | actor on (`c`, `z_e`, `z_hat`), scaled |

Each stage's output is computed from the golden inputs of that stage, so a
consumer can check every stage on its own.
"""

from __future__ import annotations

import numpy as np
import torch

from .dfw import ModelConfig
from .models import DreamFlowModel, condition_map, condition_obs


def inputs(cfg: ModelConfig, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Seeded raw inputs: heights uniform in [-0.3, 0.8) m with 20% unknown
    cells, a few extreme heights, and observations uniform in [-1.5, 1.5)."""
    g = torch.Generator().manual_seed(seed)
    maps = torch.rand(n, cfg.map_cells, generator=g) * 1.1 - 0.3
    unknown = torch.rand(n, cfg.map_cells, generator=g) < 0.2
    maps[unknown] = float("nan")
    maps[:, :3] = torch.tensor([5.0, -5.0, float("inf")])
    obs = torch.rand(n, cfg.history_len, cfg.obs_dim, generator=g) * 3.0 - 1.5
    return maps, obs


@torch.no_grad()
def golden(model: DreamFlowModel, n: int = 16, seed: int = 0) -> dict[str, np.ndarray]:
    map_raw, obs_raw = inputs(model.cfg, n, seed)
    return from_inputs(model, map_raw, obs_raw)


@torch.no_grad()
def from_inputs(model: DreamFlowModel, map_raw: torch.Tensor, obs_raw: torch.Tensor) -> dict[str, np.ndarray]:
    """The golden vectors of given raw inputs: `map_raw` `[N, rows*cols]`,
    `obs_raw` `[N, history, obs_dim]`."""
    cfg = model.cfg
    model = model.eval().to(torch.float32)
    n = map_raw.shape[0]
    cond = condition_map(cfg, map_raw)
    history = condition_obs(cfg, obs_raw).reshape(n, -1)
    z_e = model.encode(cond)
    c = model.context(history)
    z_hat = model.predict(c, z_e)
    action = model.act(c, z_e, z_hat)
    out = {
        "map_raw": map_raw,
        "map": cond,
        "obs_raw": obs_raw,
        "history": history,
        "z_e": z_e,
        "c": c,
        "z_hat": z_hat,
        "action": action,
    }
    return {k: v.detach().cpu().numpy().astype(np.float32) for k, v in out.items()}


def model_from_weights(cfg: ModelConfig, weights: dict[str, np.ndarray]) -> DreamFlowModel:
    """A reference model holding converted-file-named float weights."""
    model = DreamFlowModel(cfg)
    with torch.no_grad():
        for net in ("local_encoder", "context_encoder", "cfm", "actor"):
            for i, lin in enumerate(model.linears(net)):
                lin.weight.copy_(torch.from_numpy(np.asarray(weights[f"{net}.{i}.weight"], np.float32)))
                lin.bias.copy_(torch.from_numpy(np.asarray(weights[f"{net}.{i}.bias"], np.float32)))
    return model
