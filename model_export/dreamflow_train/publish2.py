"""Publishing part 2: per policy, a folder under `weights/` with the `.dfw`
files (f32, int8), the rsl_rl checkpoint as training wrote it, the loop
configuration it was trained for, the evaluation and a model card."""

from __future__ import annotations

import datetime
import json
import platform
import shutil
from pathlib import Path

import torch

PAPER = {  # Table II of the paper: (SR %, SPL, CR) Baseline, DreamFlow
    "maze-easy": ((83.2, 0.23, 3.9), (99.6, 0.35, 0.9)),
    "maze-hard": ((76.5, 0.37, 54.8), (83.1, 0.45, 8.9)),
    "hallway": ((35.8, 0.21, 5.1), (89.8, 0.58, 2.3)),
}
LOOP_TOML = """# The control-loop settings this policy was trained for (dreamflow-train part2):
# the policy runs every 5th tick of the 50 Hz loop (10 Hz), its history at that rate.
[rates]
loop_hz = 50.0
policy_every = 5
"""


def _fmt_ci(v: float, ci: list[float], pct: bool = False) -> str:
    if pct:
        return f"{100 * v:.1f} [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"
    return f"{v:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"


def table2(res: dict) -> str:
    """Table II from `dreamflow sim eval --json` outputs (f32 and int8)."""
    lines = [
        "| scenario | policy | dtype | episodes | SR % [95% CI] | SPL [95% CI] | CR [95% CI] | paper SR / SPL / CR |",
        "|---|---|---|---:|---|---|---|---|",
    ]
    for dtype in ("f32", "int8"):
        for r in res["eval"][dtype]["results"]:
            pol = "DreamFlow" if r["model_id"].startswith("dreamflow") else "Baseline"
            paper = PAPER.get(r["scenario"])
            ps = ""
            if paper:
                sr, spl, cr = paper[1 if pol == "DreamFlow" else 0]
                ps = f"{sr} / {spl} / {cr}"
            lines.append(
                f"| {r['scenario']} | {pol} | {dtype} | {r['episodes']} | {_fmt_ci(r['sr'], r['sr_ci'], True)} | "
                f"{_fmt_ci(r['spl'], r['spl_ci'])} | {_fmt_ci(r['cr'], r['cr_ci'])} | {ps} |"
            )
    return "\n".join(lines)


def publish(w, ckpts: dict, files: dict, res: dict, dest_root: Path) -> None:
    from .part2 import NAMES

    p = w.p
    for m, ck in ckpts.items():
        dest = dest_root / NAMES[m]
        dest.mkdir(parents=True, exist_ok=True)
        for dtype, f in files[m].items():
            shutil.copyfile(f, dest / f.name)
            shutil.copyfile(f.parent / f"convert-report-{dtype}.json", dest / f"convert-report-{dtype}.json")
        shutil.copyfile(ck, dest / f"rsl_rl-{ck.name}")
        (dest / "loop.toml").write_text(LOOP_TOML)
        shutil.copyfile(w.train_dirs[m] / "train_cfg.json", dest / "rsl_rl-train_cfg.json")
        mine = {
            dt: {"results": [r for r in res["eval"][dt]["results"] if r["model_id"] == NAMES[m]]} for dt in res["eval"]
        }
        (dest / "results.json").write_text(json.dumps({"eval": mine, "settings": res["settings"]}, indent=2))
        done = {k: json.loads((w.train_dirs[k] / "done.json").read_text()) for k in w.train_dirs}
        train_s = done[m]["seconds"]
        total = max(d["seconds"] for d in done.values())  # side by side: the longer worker
        its = done[m]["iterations"]
        budget = " (stopped by the time budget)" if done[m].get("stopped_by_time_budget") else ""
        what = (
            "the actor sees `[c, z_hat]`, `z_hat` from part 1's frozen CFM (K = 10)"
            if m == "dreamflow"
            else "the actor sees `[c, z_e]` (no prediction): written with an all-zero CFM, so `z_hat = z_e` exactly"
        )
        card = f"""# Model card: `{NAMES[m]}` ({"DreamFlow" if m == "dreamflow" else "Baseline"} navigation policy)

Written by `dreamflow-train part2` on {datetime.date.today().isoformat()} ({platform.machine()}, torch {torch.__version__}).
Trained weights (the header's trained flag is set). The policy: {what}; the local encoder, context encoder
and CFM are part 1's (`weights/dreamflow-go2-repr-v1`), frozen. The actor is an rsl_rl `MLPModel`
(256 ELU, 128 ELU, 3 linear) trained by PPO with an asymmetric critic (privileged state and `z_E`).

**Run it at 10 Hz**: the policy was trained at `rates.policy_every = 5` of the 50 Hz loop (`loop.toml`
here); at another rate its observation history means something else.

## Files
| file | what |
|---|---|
| `{NAMES[m]}-f32.dfw`, `{NAMES[m]}-int8.dfw` | the weight files, converted from the rsl_rl checkpoint by `dreamflow-export convert --base`; "int8" is every layer int8 except the CFM (f16) |
| `rsl_rl-{ck.name}` | the checkpoint as rsl_rl wrote it (actor, critic, optimizer) |
| `rsl_rl-train_cfg.json` | the runner configuration (every PPO hyper-parameter) |
| `loop.toml` | the loop rates it was trained for |
| `results.json` | this policy's evaluation by `dreamflow sim eval` |

## Training
PPO (rsl_rl {_rsl_version()}), {p.envs} environments, {its} iterations{budget} of {p.steps_per_env} policy steps
({p.envs * p.steps_per_env * its:,} transitions; up to {p.iterations} or {p.time_budget_min:.0f} min), seed {p.seed_dreamflow if m == "dreamflow" else p.seed_baseline};
training worlds with the obstacle-density curriculum from {p.density_start} to {p.density_max} boxes/m²
(+{p.density_step} when the success rate over {p.curriculum_window} episodes reaches {p.curriculum_sr}).
Time on this machine: {train_s:.0f} s for this policy ({total:.0f} s for both, side by side, one core each,
while other jobs also used the machine).
Rewards, observation and every hyper-parameter: docs/training.md, "Part 2".

## Measured (this run, `dreamflow sim eval`, the Rust runtime in the Rust simulator)
{table2({"eval": mine})}

Reproduce: `dreamflow-train part2` (docs/training.md), or only the evaluation:
`cargo run --release -p dreamflow-cli -- sim eval --weights weights/{NAMES[m]}/{NAMES[m]}-f32.dfw --scenario maze-easy --scenario maze-hard --scenario hallway --episodes {p.eval_episodes} --seed {p.eval_seed} --policy-every {p.policy_every}`.
"""
        (dest / "MODEL_CARD.md").write_text(card)


def _rsl_version() -> str:
    try:
        from importlib.metadata import version

        return version("rsl-rl-lib")
    except Exception:  # noqa: BLE001
        return "?"
