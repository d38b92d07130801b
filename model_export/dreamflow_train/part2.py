"""Part 2 of the reference training pipeline: the Baseline and DreamFlow
navigation policies by PPO (rsl_rl), trained side by side (one worker
process and one core each), exported over part 1's frozen networks to
`.dfw` (f32, int8), and judged by the Rust runtime in the Rust simulator
(`dreamflow sim eval`), never by a Python path. Stages are cached and
resumable like part 1's: a worker resumes from the last checkpoint rsl_rl
wrote; export and evaluation are keyed by what they read."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch
from tqdm import tqdm

from .part1 import EXPORT_DIR, ROOT, Stage
from .ppo import latest_checkpoint
from .settings import Ppo

METHODS = ("baseline", "dreamflow")
CONFIGS = {"baseline": "configs/baseline-go2.toml", "dreamflow": "configs/dreamflow-go2-policy.toml"}
NAMES = {"baseline": "baseline-go2-v1", "dreamflow": "dreamflow-go2-v1"}
SCENARIOS = ("maze-easy", "maze-hard", "hallway")


def _key(*parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:12]


class Part2:
    def __init__(self, p: Ppo, part1: Path, out: Path, binary: Path, smoke: bool):
        # absolute: the workers and the CLI run in other working directories
        self.part1, self.out, self.binary = part1.resolve(), out.resolve(), binary.resolve()
        self.p, self.smoke = p, smoke
        self.timings: dict = {}
        h = hashlib.sha256()
        for f in sorted((part1 / "checkpoints").glob("*.pt")):
            h.update(f.read_bytes())
        self.part1_key = h.hexdigest()[:12]

    def train(self) -> dict[str, Path]:
        """Both policies, side by side; returns their final checkpoints."""
        p = self.p
        settings = dataclasses.asdict(p)
        dirs, procs = {}, {}
        t0 = time.time()
        for m in METHODS:
            d = self.out / f"train-{m}-{_key(settings, self.part1_key, m, self.smoke)}"
            dirs[m] = d
            if (d / "done.json").exists():
                tqdm.write(f"[train {m}] cached ({d.name})")
                continue
            d.mkdir(parents=True, exist_ok=True)
            (d / "settings.json").write_text(json.dumps(settings, indent=2))
            cmd = [sys.executable, "-m", "dreamflow_train.ppo", "--method", m, "--part1", str(self.part1)]
            cmd += ["--out", str(d), "--settings", str(d / "settings.json")] + (["--smoke"] if self.smoke else [])
            tqdm.write(f"[train {m}] running -> {d} (log: {d / 'worker.log'})")
            procs[m] = subprocess.Popen(
                cmd, cwd=EXPORT_DIR, stdout=open(d / "worker.log", "a"), stderr=subprocess.STDOUT
            )  # noqa: SIM115
        bars = {m: tqdm(total=p.iterations, desc=f"PPO {m}", position=i, unit="it") for i, m in enumerate(procs)}
        while procs:
            time.sleep(2)
            for m in list(procs):
                prog = dirs[m] / "progress.json"
                if prog.exists():
                    try:
                        j = json.loads(prog.read_text())
                        bars[m].n = j["iteration"]
                        bars[m].set_postfix(sr=f"{j['success_rate']:.2f}", density=f"{j['density']:.2f}")
                        bars[m].refresh()
                    except (json.JSONDecodeError, KeyError):
                        pass
                rc = procs[m].poll()
                if rc is not None:
                    del procs[m]
                    bars[m].close()
                    if rc != 0:
                        tail = (dirs[m] / "worker.log").read_text()[-3000:]
                        raise RuntimeError(f"PPO worker {m} failed with {rc}:\n{tail}")
        self.timings["train (both, side by side)"] = {"seconds": time.time() - t0, "cached": False}
        for m in METHODS:
            self.timings[f"train {m} (worker)"] = {
                "seconds": json.loads((dirs[m] / "done.json").read_text())["seconds"],
                "cached": False,
            }
        self.train_dirs = dirs
        return {m: latest_checkpoint(d)[0] for m, d in dirs.items()}

    def export(self, ckpts: dict[str, Path]) -> dict[str, dict[str, Path]]:
        from dreamflow_export import cli as export_cli

        files: dict[str, dict[str, Path]] = {}
        for m, ck in ckpts.items():
            key = _key(hashlib.sha256(ck.read_bytes()).hexdigest(), self.part1_key, "int8-cfm-f16")
            st = Stage(self.out, f"export_{m}", key, self.timings)

            def run(d: Path, m=m, ck=ck):
                base = torch.load(self.part1 / "checkpoints" / "deployment.pt", weights_only=True)
                if m == "baseline":
                    # z_hat = z_e exactly: the CFM's velocity is 0 (docs/training.md)
                    base = {k: (torch.zeros_like(v) if k.startswith("cfm.") else v) for k, v in base.items()}
                torch.save(base, d / "base.pt")
                out = {}
                for dtype in ("f32", "int8"):
                    f = d / f"{NAMES[m]}-{dtype}.dfw"
                    argv = ["convert", str(ck), "--base", str(d / "base.pt"), "--config", str(EXPORT_DIR / CONFIGS[m])]
                    argv += ["--key-map", str(EXPORT_DIR / "configs/rsl_rl_policy_keymap.toml"), "--out", str(f)]
                    argv += ["--dtype", dtype, "--report", str(d / f"convert-report-{dtype}.json")]
                    if dtype == "int8":
                        # the deployment int8 profile: the CFM, whose error K = 10 steps compound,
                        # stays f16 (docs/training.md, "int8")
                        argv += ["--layer-dtype", "cfm=f16"]
                    if export_cli.main(argv) != 0:
                        raise RuntimeError(f"dreamflow-export convert {m} {dtype} failed")
                    out[dtype] = f.name
                return out

            names = st.run(run)
            files[m] = {dt: st.dir / n for dt, n in names.items()}
        return files

    def evaluate(self, files: dict[str, dict[str, Path]], png_dir: Path | None) -> dict:
        p = self.p
        res = {}
        for dtype in ("f32", "int8"):
            digests = {m: hashlib.sha256(files[m][dtype].read_bytes()).hexdigest() for m in METHODS}
            key = _key(digests, p.eval_episodes, p.eval_seed, p.policy_every)
            st = Stage(self.out, f"eval_{dtype}", key, self.timings)

            def run(d: Path, dtype=dtype):
                cmd = [str(self.binary), "sim", "eval"]
                for m in METHODS:
                    cmd += ["--weights", str(files[m][dtype])]
                for s in SCENARIOS:
                    cmd += ["--scenario", s]
                cmd += ["--episodes", str(p.eval_episodes), "--seed", str(p.eval_seed)]
                cmd += ["--policy-every", str(p.policy_every), "--json", str(d / "eval.json")]
                if dtype == "f32":
                    cmd += ["--png-dir", str(d / "png"), "--png-episodes", "0,1,2"]
                tqdm.write(" ".join(cmd))
                r = subprocess.run(cmd, cwd=ROOT)
                if r.returncode != 0:
                    raise RuntimeError(f"dreamflow sim eval failed with {r.returncode}")
                return json.loads((d / "eval.json").read_text())

            res[dtype] = st.run(run)
            if dtype == "f32" and png_dir is not None and (st.dir / "png").exists():
                png_dir.mkdir(parents=True, exist_ok=True)
                for f in (st.dir / "png").glob("*.png"):
                    shutil.copyfile(f, png_dir / f"part2-{f.name}")
        return res

    def curves(self, path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
        for m in METHODS:
            series: dict[str, list] = {}
            for line in (self.train_dirs[m] / "scalars.jsonl").read_text().splitlines():
                r = json.loads(line)
                series.setdefault(r["tag"], []).append((r["step"], r["value"]))
            for ax, tag, title in zip(
                axes,
                ("Train/mean_reward", "/nav/success_rate", "/nav/density"),
                ("mean episode reward", "training success rate (window)", "obstacle density (curriculum)"),
                strict=True,
            ):
                pts = sorted(dict(series.get(tag, [])).items())
                if pts:
                    ax.plot([a for a, _ in pts], [b for _, b in pts], label=m)
                ax.set_title(title, fontsize=9)
                ax.set_xlabel("PPO iteration", fontsize=8)
        axes[0].legend(fontsize=8)
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=80)
        plt.close(fig)


def run(p: Ppo, part1: Path, out: Path, binary: Path, smoke: bool, publish: Path | None, docs_img: Path | None):
    t_all = time.time()
    w = Part2(p, part1, out, binary, smoke)
    ckpts = w.train()
    files = w.export(ckpts)
    img = docs_img or (out / "img")
    res = {"eval": w.evaluate(files, img)}
    w.curves(img / "part2-training-curves.png")
    res["timings"] = w.timings
    res["total_seconds_this_run"] = time.time() - t_all
    res["checkpoints"] = {m: str(c) for m, c in ckpts.items()}
    res["settings"] = dataclasses.asdict(p)
    res["smoke"] = smoke
    (out / "results-part2.json").write_text(json.dumps(res, indent=2))
    if publish is not None:
        from . import publish2

        publish2.publish(w, ckpts, files, res, publish)
    return res
