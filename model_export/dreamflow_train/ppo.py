"""One navigation policy trained by rsl_rl's PPO (`OnPolicyRunner`) on
`NavEnv`, resumable from the last checkpoint rsl_rl wrote. Run as a worker
process (`python -m dreamflow_train.ppo ...`) so that the two policies
train side by side, one core each; progress goes to `progress.json`."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402
from rsl_rl.utils.log_writer import LogWriter  # noqa: E402

from dreamflow_export import config as model_config  # noqa: E402

from .frozen import Frozen  # noqa: E402
from .settings import Ppo, smoke_ppo  # noqa: E402


class JsonlWriter(LogWriter):
    """Scalars to `scalars.jsonl` (the training curves), nothing uploaded."""

    def __init__(self, log_dir: str):
        self.path = Path(log_dir) / "scalars.jsonl"
        self.f = open(self.path, "a")  # noqa: SIM115

    def add_scalar(self, tag: str, scalar_value: float, global_step: int) -> None:
        self.f.write(json.dumps({"tag": tag, "value": float(scalar_value), "step": int(global_step)}) + "\n")

    def add_image(self, *args, **kwargs) -> None:
        pass

    def store_config(self, env_cfg, train_cfg) -> None:
        (self.path.parent / "train_cfg.json").write_text(json.dumps(train_cfg, indent=2, default=str))

    def save_model(self, model_path: str, it: int) -> None:
        pass

    def save_file(self, path: str) -> None:
        pass

    def save_video(self, *args, **kwargs) -> None:
        pass

    def stop(self) -> None:
        self.f.close()


def train_cfg(p: Ppo) -> dict:
    """The rsl_rl runner configuration (every hyper-parameter is in `Ppo`)."""
    return {
        "num_steps_per_env": p.steps_per_env,
        "save_interval": p.save_interval,
        "check_for_nan": True,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "logger": {"class_name": "dreamflow_train.ppo:JsonlWriter"},
        "algorithm": {
            "class_name": "PPO",
            "num_learning_epochs": p.learning_epochs,
            "num_mini_batches": p.mini_batches,
            "clip_param": p.clip_param,
            "gamma": p.gamma,
            "lam": p.lam,
            "value_loss_coef": p.value_loss_coef,
            "entropy_coef": p.entropy_coef,
            "learning_rate": p.learning_rate,
            "max_grad_norm": p.max_grad_norm,
            "schedule": p.schedule,
            "desired_kl": p.desired_kl,
        },
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": list(p.actor_hidden),
            "activation": "elu",
            "obs_normalization": False,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": p.init_std, "std_type": "log"},
        },
        "critic": {
            "class_name": "MLPModel",
            "hidden_dims": list(p.critic_hidden),
            "activation": "elu",
            "obs_normalization": p.critic_obs_normalization,
        },
    }


def latest_checkpoint(d: Path) -> tuple[Path | None, int]:
    best, it = None, -1
    for f in d.glob("model_*.pt"):
        m = re.fullmatch(r"model_(\d+)\.pt", f.name)
        if m and int(m.group(1)) > it:
            best, it = f, int(m.group(1))
    return best, it


def train(method: str, part1: Path, out: Path, p: Ppo, seed: int, threads: int) -> Path:
    from rsl_rl.runners import OnPolicyRunner

    from .navenv import NavEnv
    from .part1 import EXPORT_DIR

    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    out.mkdir(parents=True, exist_ok=True)
    cfg = model_config.load(EXPORT_DIR / "configs/dreamflow-go2.toml")
    env = NavEnv(Frozen(cfg, part1), method, p.envs, seed, p)
    runner = OnPolicyRunner(env, train_cfg(p), log_dir=str(out), device="cpu")
    ck, it = latest_checkpoint(out)
    if ck is not None:
        runner.load(str(ck))
        extra = json.loads((out / "env_state.json").read_text()) if (out / "env_state.json").exists() else {}
        if "density" in extra:
            env.density = extra["density"]
            env.sim.set_density(env.density)
    done_its = it + 1 if ck is not None else 0
    t0 = time.time()

    def progress(runner, it, loss, stats):
        (out / "progress.json").write_text(
            json.dumps(
                {
                    "iteration": it + 1,
                    "of": p.iterations,
                    "success_rate": float(sum(env.outcomes) / max(1, len(env.outcomes))),
                    "density": env.density,
                    "episodes": env.episodes,
                    "seconds": time.time() - t0,
                }
            )
        )
        (out / "env_state.json").write_text(json.dumps({"density": env.density}))

    runner.iteration_callbacks.append(progress)
    # in chunks, so that a time budget can end the run between two chunks
    stopped_by_budget = False
    while done_its < p.iterations:
        if time.time() - t0 > 60.0 * p.time_budget_min:
            stopped_by_budget = True
            break
        n = min(p.save_interval, p.iterations - done_its)
        runner.learn(n)
        done_its += n
    final, last = latest_checkpoint(out)
    assert final is not None
    info = {
        "checkpoint": final.name,
        "iterations": last + 1,
        "stopped_by_time_budget": stopped_by_budget,
        "seconds": time.time() - t0,
        "settings": dataclasses.asdict(p),
    }
    (out / "done.json").write_text(json.dumps(info, indent=2))
    return final


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--method", required=True, choices=["baseline", "dreamflow"])
    ap.add_argument("--part1", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--settings", type=Path)
    ap.add_argument("--smoke", action="store_true")
    a = ap.parse_args()
    p = smoke_ppo() if a.smoke else Ppo()
    if a.settings:
        d = json.loads(a.settings.read_text())
        for k, v in d.items():
            setattr(p, k, tuple(v) if isinstance(getattr(p, k), tuple) else v)
    seed = p.seed_dreamflow if a.method == "dreamflow" else p.seed_baseline
    train(a.method, a.part1, a.out, p, seed, p.threads_per_policy)


if __name__ == "__main__":
    main()
