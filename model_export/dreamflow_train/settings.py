"""Settings of the training pipeline: every size, seed and hyper-parameter
in one dataclass tree, read from TOML, with a `--smoke` variant of tiny
sizes. Each stage's cache key is the hash of the settings it reads and of
its upstream stages' keys, so a changed setting re-runs exactly the stages
it affects."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import tomllib


@dataclass
class Collect:
    """Data collection in the simulator (see docs/training.md, "Data")."""

    envs: int = 256  # environments stepped together per batch
    policy_every: int = 5  # sim steps (50 Hz) per policy tick: 10 Hz, as `rates.policy_every = 5`
    record_every: int = 2  # policy ticks between recorded samples of one env (decorrelation)
    train_samples: int = 1_000_000
    test_samples: int = 65_536  # per test set (ID and OOD), the paper's 64k
    density: tuple[float, float] = (0.05, 0.5)  # curriculum: boxes per m^2, raised linearly over a split
    # behaviour mixture (drawn per episode, and re-drawn with `switch_prob` per policy tick)
    p_follower: float = 0.5
    p_goal_seek: float = 0.3
    p_random: float = 0.2
    switch_prob: float = 0.02
    seed_train: int = 1_000
    seed_id: int = 2_000
    seed_ood: int = 3_000


@dataclass
class Vae:
    epochs: int = 8
    batch: int = 512
    lr: float = 1e-3
    sigma: float = 0.05  # observation noise (m) of the Gaussian likelihood
    kl_weight: float = 1.0  # beta
    decoder: tuple[int, ...] = (128, 256)  # hidden widths of the decoder


@dataclass
class Context:
    epochs: int = 6
    batch: int = 512
    lr: float = 1e-3
    vel_weight: float = 10.0  # velocity supervision (MSE, (m/s)^2)
    recon_weight: float = 1.0  # next-observation reconstruction (MSE, conditioned units)
    kl_weight: float = 1e-3  # on the 29 latent dims
    decoder: tuple[int, ...] = (64, 128)


@dataclass
class Predictor:
    """CFM and the alternatives; all share these settings."""

    epochs: int = 15
    batch: int = 1024
    lr: float = 2e-3
    hidden: int = 256
    ddpm_steps: int = 10


@dataclass
class Settings:
    model_config: str = "configs/dreamflow-go2.toml"  # relative to model_export/
    seed: int = 0
    threads: int = 2
    collect: Collect = field(default_factory=Collect)
    vae: Vae = field(default_factory=Vae)
    context: Context = field(default_factory=Context)
    predictor: Predictor = field(default_factory=Predictor)
    parity_samples: int = 8_192  # per test set, through `dreamflow stages`
    smoke: bool = False

    def key(self, *parts: str, upstream: tuple[str, ...] = ()) -> str:
        """Cache key of a stage reading the settings `parts` (attribute names)."""
        d = {p: _plain(getattr(self, p)) for p in parts}
        d["upstream"] = list(upstream)
        d["smoke"] = self.smoke
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


def _plain(v):
    if dataclasses.is_dataclass(v):
        return dataclasses.asdict(v)
    return v


def smoke() -> Settings:
    """Tiny sizes: the whole part end to end in about a minute (CI)."""
    s = Settings(smoke=True)
    s.collect = Collect(envs=32, train_samples=4_096, test_samples=1_024)
    s.vae = Vae(epochs=1)
    s.context = Context(epochs=1)
    s.predictor = Predictor(epochs=2)  # hidden stays 256: the weight file fixes the CFM
    s.parity_samples = 256
    return s


def load(path: str | Path | None, smoke_mode: bool) -> Settings:
    """Settings from a TOML file (sections `collect`, `vae`, `context`,
    `predictor`; unknown keys refused), over the defaults or the smoke sizes."""
    s = smoke() if smoke_mode else Settings()
    if path is None:
        return s
    with open(path, "rb") as f:
        d = tomllib.load(f)
    for k, v in d.items():
        if not hasattr(s, k):
            raise ValueError(f"{path}: unknown key `{k}`")
        cur = getattr(s, k)
        if dataclasses.is_dataclass(cur):
            if not isinstance(v, dict):
                raise ValueError(f"{path}: `{k}` must be a table")
            for kk, vv in v.items():
                if not hasattr(cur, kk):
                    raise ValueError(f"{path}: unknown key `{k}.{kk}`")
                old = getattr(cur, kk)
                setattr(cur, kk, tuple(vv) if isinstance(old, tuple) else type(old)(vv))
        else:
            setattr(s, k, type(cur)(v))
    return s


@dataclass
class Ppo:
    """Part 2: PPO (rsl_rl) on the navigation task (docs/training.md, "Part 2")."""

    envs: int = 256
    policy_every: int = 5  # 10 Hz policy at the 50 Hz loop
    iterations: int = 1000
    time_budget_min: float = 55.0  # per policy; the run stops between chunks of `save_interval` iterations
    steps_per_env: int = 32  # rollout length per iteration (3.2 s)
    learning_rate: float = 1e-3
    schedule: str = "adaptive"  # rsl_rl's KL-adaptive learning rate
    desired_kl: float = 0.01
    entropy_coef: float = 0.005
    gamma: float = 0.99
    lam: float = 0.95
    learning_epochs: int = 5
    mini_batches: int = 4
    clip_param: float = 0.2
    value_loss_coef: float = 1.0
    max_grad_norm: float = 1.0
    init_std: float = 0.5
    actor_hidden: tuple[int, ...] = (256, 128)  # the weight file's actor: 256 ELU, 128 ELU, 3 identity
    critic_hidden: tuple[int, ...] = (512, 256, 128)
    critic_obs_normalization: bool = True
    smooth_weight: float = 0.05
    density_start: float = 0.1
    density_step: float = 0.05
    density_max: float = 0.5
    curriculum_sr: float = 0.8  # raise the density when the success rate over the window reaches this
    curriculum_window: int = 256  # episodes
    save_interval: int = 50
    seed_baseline: int = 11
    seed_dreamflow: int = 12
    eval_episodes: int = 1000
    eval_seed: int = 1
    threads_per_policy: int = 1  # the two policies train side by side, one core each


def smoke_ppo() -> Ppo:
    return Ppo(envs=16, iterations=3, steps_per_env=8, eval_episodes=4, save_interval=1, curriculum_window=8)
