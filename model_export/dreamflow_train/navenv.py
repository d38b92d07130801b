"""rsl_rl `VecEnv` around `dreamflow_sim.BatchEnv` for the navigation
policies of part 2 (docs/training.md, "Part 2").

One env step is one policy tick (10 Hz): the action `(vx, vy, wz)` in
[-1, 1] (clipped) times the runtime's limits is the target; each of the
five 50 Hz simulator steps sends it through the runtime's command shaping
(`data.shape_command`), as the control loop does between policy ticks.
The frozen part-1 networks run here, batched and without gradients:

- actor observation `policy`: `[c, z_hat]` (DreamFlow, `z_hat` from the
  CFM, K = 10) or `[c, z_e]` (Baseline), exactly the runtime actor's input;
- critic observation `critic` (privileged, asymmetric): `[c, z_E, goal_x/5,
  goal_y/5, distance/5, vx, vy, wz, previous command (3), time/20 s]`, with
  `z_E` the extended VAE's latent of the exact 6 m x 4 m map.

Reward per policy tick: the simulator's reference reward summed over the
five steps (+1 per m of progress, +10 on success, -1 per counted collision,
-0.01 per step) plus `-smooth_weight * |a_t - a_{t-1}|²`. An episode ends
on success or at the 20 s limit only; the limit is reported as a time-out
(`extras["time_outs"]`) so PPO bootstraps it.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from . import data
from .frozen import Frozen


class NavEnv(VecEnv):
    def __init__(self, frozen: Frozen, method: str, envs: int, seed: int, p, device: str = "cpu"):
        import dreamflow_sim as ds

        if method not in ("dreamflow", "baseline"):
            raise ValueError(f"method must be dreamflow or baseline, got {method!r}")
        self.frozen, self.method, self.p = frozen, method, p
        self.density = p.density_start
        self.sim = ds.BatchEnv(envs=envs, seed=seed, density=self.density, source="training")
        self.num_envs = envs
        self.num_actions = 3
        self.max_episode_length = int(round(ds.TIME_LIMIT_S / (data.DT * p.policy_every)))
        self.episode_length_buf = torch.zeros(envs, dtype=torch.long)
        self.device = device
        self.cfg = {"method": method, "envs": envs, "seed": seed}
        self.cmd = np.zeros((envs, 3), np.float32)
        self.prev_action = np.zeros((envs, 3), np.float32)
        self.outcomes: deque[int] = deque(maxlen=p.curriculum_window)
        self.episodes = 0
        self.successes = 0
        self.out = self.sim.observations()
        self.hist = np.repeat(data.observation(self.out["state"], self.cmd)[:, None], data.HISTORY, 1)
        self._obs = self._observe(np.ones(envs, bool))

    def _observe(self, fresh: np.ndarray) -> TensorDict:
        o = self.out
        obs = data.observation(o["state"], self.cmd)
        self.hist = np.concatenate([self.hist[:, 1:], obs[:, None]], 1)
        self.hist[fresh] = obs[fresh][:, None]
        f = self.frozen
        c = f.c(self.hist)
        z_e = f.z_e(o["local"])
        z = f.z_hat(c, z_e) if self.method == "dreamflow" else z_e
        st = o["state"]
        dist = np.hypot(st[:, 6], st[:, 7])[:, None]
        t = (self.episode_length_buf.numpy()[:, None] / self.max_episode_length).astype(np.float32)
        priv = np.concatenate([st[:, 6:8] / 5.0, dist / 5.0, st[:, 3:6], self.cmd, t], 1).astype(np.float32)
        critic = torch.cat([c, f.z_big(o["extended"]), torch.from_numpy(priv)], 1)
        return TensorDict({"policy": torch.cat([c, z], 1), "critic": critic}, batch_size=[self.num_envs])

    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor):
        a = actions.detach().clamp(-1.0, 1.0).cpu().numpy().astype(np.float32)
        target = a * data.V_MAX
        n = self.num_envs
        reward = np.zeros(n, np.float32)
        ended = np.zeros(n, bool)
        success = np.zeros(n, bool)
        for _ in range(self.p.policy_every):
            self.cmd = data.shape_command(self.cmd, target)
            self.cmd[ended] = 0.0
            self.out = self.sim.step(self.cmd)
            reward += np.where(ended, 0.0, self.out["reward"])
            new = self.out["done"].astype(bool) & ~ended
            success |= new & self.out["success"].astype(bool)
            ended |= new
            self.cmd[new] = 0.0
            target[new] = 0.0
        reward -= self.p.smooth_weight * ((a - self.prev_action) ** 2).sum(1)
        self.prev_action = np.where(ended[:, None], 0.0, a).astype(np.float32)
        self.episode_length_buf += 1
        done_t = torch.from_numpy(ended)
        self.episode_length_buf[done_t] = 0
        for i in np.flatnonzero(ended):
            self.outcomes.append(int(success[i]))
        self.episodes += int(ended.sum())
        self.successes += int(success.sum())
        self._curriculum()
        self._obs = self._observe(ended)
        extras = {
            "time_outs": torch.from_numpy(ended & ~success),
            "log": {
                "/nav/success_rate": float(np.mean(self.outcomes)) if self.outcomes else 0.0,
                "/nav/density": self.density,
                "/nav/episodes": float(self.episodes),
            },
        }
        return self._obs, torch.from_numpy(reward), done_t.to(torch.long), extras

    def _curriculum(self) -> None:
        p = self.p
        if len(self.outcomes) == self.outcomes.maxlen and np.mean(self.outcomes) >= p.curriculum_sr:
            new = min(p.density_max, self.density + p.density_step)
            if new > self.density:
                self.density = new
                self.sim.set_density(new)
                self.outcomes.clear()
