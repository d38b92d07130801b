"""Part 1's networks, frozen, batched and without gradients, for part 2:
the local encoder (`z_e`), the extended encoder (`z_E`, the critic's), the
context encoder (`c`) and the CFM (`z_hat`, K Euler steps as the
runtime integrates), loaded from a published part-1 folder
(`weights/dreamflow-go2-repr-v1/checkpoints`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dreamflow_export.dfw import ModelConfig
from dreamflow_export.models import condition_map, condition_obs

from . import nets
from .settings import Settings


class Frozen:
    def __init__(self, cfg: ModelConfig, folder: Path, s: Settings | None = None):
        s = s or Settings()
        ck = folder / "checkpoints"
        self.cfg = cfg

        def load(m, name):
            m.load_state_dict(torch.load(ck / f"{name}.pt", weights_only=True))
            for p in m.parameters():
                p.requires_grad_(False)
            return m.eval()

        enc = cfg.networks["local_encoder"]
        self.local = load(nets.MapVae(cfg.map_cells, enc, s.vae.decoder), "vae_local")
        self.extended = load(nets.MapVae(60 * 40, enc, s.vae.decoder), "vae_extended")
        self.context = load(
            nets.ContextNet(
                cfg.network_input("context_encoder"), cfg.networks["context_encoder"], cfg.obs_dim, s.context.decoder
            ),
            "context",
        )
        h = s.predictor.hidden
        self.cfm = load(nets.Cfm(cfg.latent_dim, cfg.context_dim, h), "predictor_cfm")

    @torch.no_grad()
    def z_e(self, local_raw: np.ndarray) -> torch.Tensor:
        x = torch.from_numpy(local_raw).reshape(local_raw.shape[0], -1)
        return self.local.encode(condition_map(self.cfg, x))

    @torch.no_grad()
    def z_big(self, extended_raw: np.ndarray) -> torch.Tensor:
        x = torch.from_numpy(extended_raw).reshape(extended_raw.shape[0], -1)
        return self.extended.encode(condition_map(self.cfg, x))

    @torch.no_grad()
    def c(self, history_raw: np.ndarray) -> torch.Tensor:
        h = condition_obs(self.cfg, torch.from_numpy(history_raw))
        return self.context.encode(h.reshape(h.shape[0], -1))

    @torch.no_grad()
    def z_hat(self, c: torch.Tensor, z_e: torch.Tensor) -> torch.Tensor:
        return self.cfm.predict(z_e, c, self.cfg.cfm_steps)
