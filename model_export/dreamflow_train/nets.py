"""The networks of part 1 and their losses.

- `MapVae`: a 3-layer MLP encoder (the deployed `LocalEncoder` of
  `dreamflow_export.models`: trunk, mean head, log-variance head) and an MLP
  decoder; Gaussian likelihood with fixed noise `sigma` and a KL term.
- `ContextNet` (CENet-style, DreamWaQ): the encoder maps the conditioned
  observation history to `c` (32-d) whose first three components are the
  body-velocity estimate `(vx, vy, wz)` and the other 29 a latent (VAE
  posterior mean in deployment); the decoder reconstructs the next
  conditioned observation from `c`.
- Latent predictors `z_e, c -> z_E`: `Cfm` (the paper's, `v(tau, c, z)`),
  `Fm` (no context: `v(tau, z)`), `MlpRegressor` (deterministic) and
  `Ddpm` (epsilon prediction, T steps, conditioned on `z_e` and `c`).
  Flows integrate K Euler steps exactly as the runtime does
  (`dreamflow_export.models.DreamFlowModel.predict`).
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from dreamflow_export.models import MLP, LocalEncoder

VEL_DIMS = 3


def _decoder(latent: int, hidden: tuple[int, ...], out: int) -> MLP:
    return MLP(latent, [(h, "elu") for h in hidden] + [(out, "identity")])


class MapVae(nn.Module):
    def __init__(self, cells: int, enc_layers: list[tuple[int, str]], dec_hidden: tuple[int, ...]):
        super().__init__()
        self.encoder = LocalEncoder(cells, enc_layers)
        self.latent = enc_layers[-1][0]
        self.decoder = _decoder(self.latent, dec_hidden, cells)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.encoder(x)

    def loss(self, x: torch.Tensor, sigma: float, beta: float) -> tuple[torch.Tensor, dict]:
        h = self.encoder.trunk(x)
        mu, logvar = self.encoder.mu(h), self.encoder.logvar(h).clamp(-12, 6)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        rec = self.decoder(z)
        sse = ((rec - x) ** 2).sum(1)
        kl = 0.5 * (mu**2 + logvar.exp() - 1 - logvar).sum(1)
        loss = (sse / (2 * sigma**2) + beta * kl).mean() / x.shape[1]
        return loss, {"rmse": (sse.mean() / x.shape[1]).sqrt().item(), "kl": kl.mean().item()}


class ContextNet(nn.Module):
    def __init__(self, fan_in: int, enc_layers: list[tuple[int, str]], obs_dim: int, dec_hidden: tuple[int, ...]):
        super().__init__()
        self.encoder = LocalEncoder(fan_in, enc_layers)
        self.dim = enc_layers[-1][0]
        self.decoder = _decoder(self.dim, dec_hidden, obs_dim)

    def encode(self, hist: torch.Tensor) -> torch.Tensor:
        return self.encoder(hist)

    def loss(self, hist, next_obs, vel, w_vel: float, w_rec: float, beta: float) -> tuple[torch.Tensor, dict]:
        h = self.encoder.trunk(hist)
        mu, logvar = self.encoder.mu(h), self.encoder.logvar(h).clamp(-12, 6)
        lat = mu[:, VEL_DIMS:] + torch.randn_like(mu[:, VEL_DIMS:]) * torch.exp(0.5 * logvar[:, VEL_DIMS:])
        c = torch.cat([mu[:, :VEL_DIMS], lat], 1)
        rec = self.decoder(c)
        l_vel = F.mse_loss(mu[:, :VEL_DIMS], vel)
        l_rec = F.mse_loss(rec, next_obs)
        m, lv = mu[:, VEL_DIMS:], logvar[:, VEL_DIMS:]
        kl = 0.5 * (m**2 + lv.exp() - 1 - lv).sum(1).mean()
        loss = w_vel * l_vel + w_rec * l_rec + beta * kl
        return loss, {"vel_mse": l_vel.item(), "rec_mse": l_rec.item(), "kl": kl.item()}


def _mlp(fan_in: int, hidden: int, out: int) -> MLP:
    # the paper's predictor: 3 layers, `hidden` units (SiLU, as the runtime's cfm)
    return MLP(fan_in, [(hidden, "silu"), (hidden, "silu"), (out, "identity")])


def _tau_column(tau: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """`tau` as a `[N, 1]` column (a scalar is broadcast)."""
    return tau.reshape(1, 1).expand(z.shape[0], 1) if tau.numel() == 1 else tau.reshape(-1, 1)


def euler(v, z0: torch.Tensor, steps: int) -> torch.Tensor:
    """K Euler steps `z <- z + (1/K) v(k/K, z)`, in float32 as the runtime."""
    dt = torch.tensor(1.0 / steps, dtype=torch.float32)
    z = z0
    for k in range(steps):
        tau = torch.tensor(k, dtype=torch.float32) / torch.tensor(steps, dtype=torch.float32)
        z = z + dt * v(tau, z)
    return z


class Cfm(nn.Module):
    """`v(tau, c, z)` on `[tau, c, z]` (the runtime's scalar tau encoding)."""

    name = "CFM"

    def __init__(self, latent: int, context: int, hidden: int):
        super().__init__()
        self.net = _mlp(1 + context + latent, hidden, latent)

    def velocity(self, tau, c, z):
        t = _tau_column(tau, z)
        return self.net(torch.cat([t, c, z], 1))

    def loss(self, z_e, z_big, c):
        tau = torch.rand(z_e.shape[0], 1)
        z_t = (1 - tau) * z_e + tau * z_big
        return F.mse_loss(self.velocity(tau, c, z_t), z_big - z_e)

    def predict(self, z_e, c, steps: int, gen=None):
        return euler(lambda tau, z: self.velocity(tau.reshape(1, 1), c, z), z_e, steps)


class Fm(Cfm):
    """Flow matching without the context condition: `v(tau, z)`."""

    name = "FM"

    def __init__(self, latent: int, context: int, hidden: int):
        nn.Module.__init__(self)
        self.net = _mlp(1 + latent, hidden, latent)

    def velocity(self, tau, c, z):
        t = _tau_column(tau, z)
        return self.net(torch.cat([t, z], 1))


class MlpRegressor(nn.Module):
    """Deterministic regression `[z_e, c] -> z_E` (MSE)."""

    name = "MLP"

    def __init__(self, latent: int, context: int, hidden: int):
        super().__init__()
        self.net = _mlp(latent + context, hidden, latent)

    def loss(self, z_e, z_big, c):
        return F.mse_loss(self.net(torch.cat([z_e, c], 1)), z_big)

    def predict(self, z_e, c, steps: int, gen=None):
        return self.net(torch.cat([z_e, c], 1))


class Ddpm(nn.Module):
    """DDPM (Ho et al.) over `z_E`, conditioned on `[z_e, c]`, epsilon
    prediction, `T` steps with the cosine schedule (Nichol & Dhariwal),
    ancestral sampling from seeded Gaussian noise."""

    name = "Diffusion"

    def __init__(self, latent: int, context: int, hidden: int, steps: int = 10):
        super().__init__()
        self.steps = steps
        self.net = _mlp(1 + latent + context + latent, hidden, latent)
        s = 0.008
        t = torch.arange(steps + 1, dtype=torch.float64) / steps
        f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
        abar = f / f[0]
        beta = (1 - abar[1:] / abar[:-1]).clamp(max=0.999)
        alpha = 1 - beta
        self.register_buffer("beta", beta.float())
        self.register_buffer("alpha", alpha.float())
        self.register_buffer("abar", torch.cumprod(alpha, 0).float())

    def eps(self, t, x, z_e, c):
        tt = (t.float() + 1) / self.steps
        return self.net(torch.cat([tt[:, None], z_e, c, x], 1))

    def loss(self, z_e, z_big, c):
        t = torch.randint(0, self.steps, (z_e.shape[0],))
        noise = torch.randn_like(z_big)
        ab = self.abar[t][:, None]
        x = ab.sqrt() * z_big + (1 - ab).sqrt() * noise
        return F.mse_loss(self.eps(t, x, z_e, c), noise)

    def predict(self, z_e, c, steps: int, gen=None):
        n = z_e.shape[0]
        x = torch.randn(z_e.shape, generator=gen)
        for i in reversed(range(self.steps)):
            t = torch.full((n,), i, dtype=torch.long)
            e = self.eps(t, x, z_e, c)
            a, ab, b = self.alpha[i], self.abar[i], self.beta[i]
            x = (x - b / (1 - ab).sqrt() * e) / a.sqrt()
            if i > 0:
                var = b * (1 - self.abar[i - 1]) / (1 - ab)
                x = x + var.sqrt() * torch.randn(z_e.shape, generator=gen)
        return x


PREDICTORS = {"mlp": MlpRegressor, "fm": Fm, "ddpm": Ddpm, "cfm": Cfm}
