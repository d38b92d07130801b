"""Data collection in the Rust simulator and the on-disk sample format.

A sample is what the deployed runtime sees at one policy tick, plus the
privileged truth that training needs. A split is a folder of `.npy` files
(`local` float32 `[N, 30, 20]`, m, NaN unknown: the runtime's raw map;
`extended` float16 `[N, 60, 40]`, exact; `history` float32
`[N, H, obs_dim]`, raw, oldest first; `next_obs` float32 `[N, obs_dim]`;
`velocity` float32 `[N, 3]`, the realized body velocity) and a `meta.json`;
docs/training.md has the table.

The maps are raw: the training code applies the weight file's map
conditioning (`dreamflow_export.models.condition_map`) and observation
conditioning (`condition_obs`) exactly as the runtime does.

The observation is assembled as `runtime/control/src/observation.rs` and
the simulator stub (`tools/cli/src/sim_robot.rs`) assemble it:
`base_lin_vel = (vx, vy, 0)`, `base_ang_vel = (0, 0, wz)` (the tracked
velocity the low-level controller reports), `projected_gravity = (0, 0, -1)`,
`goal_position` in the yaw-aligned body frame, `previous_action` the command
last sent (after the runtime's acceleration shaping). The history is pushed
once per policy tick and starts filled with the episode's first observation,
as `Policy::reset_history` does.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .settings import Collect

OBS_DIM = 14
HISTORY = 10
DT = 0.02
# The runtime's default limits (runtime/control/src/config.rs `Limits`).
V_MAX = np.array([1.0, 1.0, 1.0], np.float32)
ACC = np.array([2.0, 2.0, 4.0], np.float32)

FOLLOWER, GOAL_SEEK, RANDOM = 0, 1, 2
BEHAVIOURS = ("follower", "goal_seek", "random")


def shape_command(prev: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The runtime's command shaping (`safety::shape`): clip to the limits,
    slew at most `acc * dt` per tick."""
    t = np.clip(target, -V_MAX, V_MAX)
    step = ACC * DT
    return np.clip(prev + np.clip(t - prev, -step, step), -V_MAX, V_MAX).astype(np.float32)


def observation(state: np.ndarray, prev_cmd: np.ndarray) -> np.ndarray:
    """Raw observations `[N, 14]` from the simulator state `[N, 8]`."""
    n = state.shape[0]
    o = np.zeros((n, OBS_DIM), np.float32)
    o[:, 0:2] = state[:, 3:5]
    o[:, 5] = state[:, 5]
    o[:, 8] = -1.0
    o[:, 9:11] = state[:, 6:8]
    o[:, 11:14] = prev_cmd
    return o


class Behaviours:
    """The documented mixture of drivers (docs/training.md, "Behaviours").

    - follower: the simulator's privileged planner + pure-pursuit driver,
      with Ornstein-Uhlenbeck noise on its command;
    - goal_seek: straight at the goal (heading control), blind to obstacles:
      it runs into things and slides along them;
    - random: smooth random commands (OU process around a forward bias).
    """

    def __init__(self, cfg: Collect, n: int, rng: np.random.Generator, follower_ok: bool):
        self.cfg, self.n, self.rng = cfg, n, rng
        p = np.array([cfg.p_follower if follower_ok else 0.0, cfg.p_goal_seek, cfg.p_random])
        self.p = p / p.sum()
        self.mode = self.rng.choice(3, size=n, p=self.p)
        self.ou = np.zeros((n, 3), np.float32)
        self.rand = np.zeros((n, 3), np.float32)
        self.gain = self.rng.uniform(0.5, 1.0, size=n).astype(np.float32)

    def reset(self, mask: np.ndarray) -> None:
        k = int(mask.sum())
        if k:
            self.mode[mask] = self.rng.choice(3, size=k, p=self.p)
            self.ou[mask] = 0.0
            self.rand[mask] = 0.0
            self.gain[mask] = self.rng.uniform(0.5, 1.0, size=k)

    def targets(self, state: np.ndarray, follower: np.ndarray | None) -> np.ndarray:
        n, rng = self.n, self.rng
        switch = rng.random(n) < self.cfg.switch_prob
        if switch.any():
            self.mode[switch] = rng.choice(3, size=int(switch.sum()), p=self.p)
        # OU noise, time constant ~1 s at 10 Hz
        self.ou += -0.1 * self.ou + rng.normal(0, [0.08, 0.05, 0.12], size=(n, 3)).astype(np.float32)
        self.rand += -0.1 * (self.rand - [0.4, 0.0, 0.0]) + rng.normal(0, [0.15, 0.1, 0.2], size=(n, 3)).astype(
            np.float32
        )
        gx, gy = state[:, 6], state[:, 7]
        err = np.arctan2(gy, gx)
        seek = np.stack(
            [self.gain * np.maximum(np.cos(err), 0.0), 0.2 * np.sin(err) * self.gain, np.clip(2.0 * err, -1, 1)], 1
        )
        out = np.where((self.mode == GOAL_SEEK)[:, None], seek + 0.5 * self.ou, self.rand)
        if follower is not None:
            out = np.where((self.mode == FOLLOWER)[:, None], follower + self.ou, out)
        return np.clip(out, -V_MAX, V_MAX).astype(np.float32)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


def collect(cfg: Collect, split: str, n_samples: int, seed: int, source: str, out: Path, progress=None) -> dict:
    """Runs the simulator and writes `n_samples` samples of `split` to `out`."""
    import dreamflow_sim as ds

    out.mkdir(parents=True, exist_ok=True)
    lo, hi = cfg.density
    env = ds.BatchEnv(envs=cfg.envs, seed=seed, density=lo, source=source)
    n = cfg.envs
    follower_ok = hasattr(env, "follower_commands")
    rng = np.random.default_rng(seed)
    beh = Behaviours(cfg, n, rng, follower_ok)
    mm = {
        "local": np.lib.format.open_memmap(out / "local.npy", "w+", np.float32, (n_samples, 30, 20)),
        "extended": np.lib.format.open_memmap(out / "extended.npy", "w+", np.float16, (n_samples, 60, 40)),
        "history": np.lib.format.open_memmap(out / "history.npy", "w+", np.float32, (n_samples, HISTORY, OBS_DIM)),
        "next_obs": np.lib.format.open_memmap(out / "next_obs.npy", "w+", np.float32, (n_samples, OBS_DIM)),
        "velocity": np.lib.format.open_memmap(out / "velocity.npy", "w+", np.float32, (n_samples, 3)),
    }
    o = env.observations()
    cmd = np.zeros((n, 3), np.float32)
    hist = np.repeat(observation(o["state"], cmd)[:, None], HISTORY, 1)
    fresh = np.zeros(n, bool)  # the episode restarted since the last policy tick
    vel = np.zeros((n, 3), np.float32)
    pending = None  # samples of the last recorded tick, waiting for their next observation
    written, tick = 0, 0
    counts = np.zeros(3, np.int64)
    episodes = 0
    while written < n_samples:
        state = o["state"]
        obs = observation(state, cmd)
        hist = np.concatenate([hist[:, 1:], obs[:, None]], 1)
        hist[fresh] = obs[fresh][:, None]
        if pending is not None:
            keep = ~fresh  # the next observation must belong to the same episode
            k = min(int(keep.sum()), n_samples - written)
            idx = np.flatnonzero(keep)[:k]
            sl = slice(written, written + k)
            for name in ("local", "extended", "history", "velocity"):
                mm[name][sl] = pending[name][idx]
            mm["next_obs"][sl] = obs[idx]
            counts += np.bincount(pending["mode"][idx], minlength=3)
            written += k
            if progress is not None:
                progress(k)
            pending = None
        fresh[:] = False
        if tick % cfg.record_every == 0:
            pending = {
                "local": o["local"].copy(),
                "extended": o["extended"].astype(np.float16),
                "history": hist.copy(),
                "velocity": vel.copy(),
                "mode": beh.mode.copy(),
            }
        f = env.follower_commands() if follower_ok else None
        target = beh.targets(state, f)
        for _ in range(cfg.policy_every):
            cmd = shape_command(cmd, target)
            before = o["state"][:, :3].copy()
            o = env.step(cmd)
            after = o["state"][:, :3]
            done = o["done"].astype(bool)
            c, s = np.cos(before[:, 2]), np.sin(before[:, 2])
            dx, dy = after[:, 0] - before[:, 0], after[:, 1] - before[:, 1]
            vel = np.stack([c * dx + s * dy, -s * dx + c * dy, _wrap(after[:, 2] - before[:, 2])], 1) / DT
            vel = vel.astype(np.float32)
            vel[done] = 0.0  # a new episode starts at rest
            if done.any():
                episodes += int(done.sum())
                fresh |= done
                cmd[done] = 0.0
                beh.reset(done)
        tick += 1
        env.set_density(lo + (hi - lo) * min(1.0, written / max(1, n_samples)))
    for m in mm.values():
        m.flush()
    meta = {
        "split": split,
        "seed": seed,
        "source": source,
        "samples": n_samples,
        "envs": n,
        "episodes_ended": episodes,
        "policy_ticks": tick,
        "behaviour_samples": dict(zip(BEHAVIOURS, counts.tolist(), strict=True)),
        "follower_available": follower_ok,
        "collect": asdict(cfg),
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    return meta


def load(path: Path, mmap: bool = True) -> dict[str, np.ndarray]:
    """A split's arrays (memory-mapped by default)."""
    mode = "r" if mmap else None
    return {
        k: np.load(path / f"{k}.npy", mmap_mode=mode) for k in ("local", "extended", "history", "next_obs", "velocity")
    }
