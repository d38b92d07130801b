"""`dreamflow-train`: the reference training pipeline's command line.

    dreamflow-train part1 [--smoke] [--settings FILE] [--out DIR] [--publish DIR | --no-publish]

Exit status: 0 on success, 1 when a stage fails or (with `--smoke`) a check
fails, 2 on bad usage.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# OpenMP threads that spin while waiting collapse (20x measured) when a
# compiler or another process holds a core; passive waiting costs little.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

ROOT = Path(__file__).resolve().parents[2]  # the repository


def _summary(res: dict) -> str:
    from .publish import other_tables, parity_table, table1

    return "\n\n".join(
        [
            "Table I (cosine similarity of predicted to true extended latent; R² over the test set)",
            table1(res),
            "Runtime parity",
            parity_table(res),
            other_tables(res),
            f"total this run: {res['total_seconds_this_run']:.0f} s",
        ]
    )


def smoke_checks(res: dict) -> list[str]:
    """What `--smoke` requires of the pipeline (not of the model quality)."""
    bad = []
    for k, v in res["export"]["parity"].items():
        if k.endswith("f32") and v["z_hat_chained_max_abs_err"] > 1e-4:
            bad.append(f"{k}: runtime z_hat differs from PyTorch by {v['z_hat_chained_max_abs_err']:.2e} > 1e-4")
        if k.endswith("int8") and v["z_hat_chained_cos_to_pytorch_min"] < 0.99:
            bad.append(f"{k}: runtime int8 z_hat cosine to PyTorch {v['z_hat_chained_cos_to_pytorch_min']:.4f} < 0.99")
    for name, r in res["table1"].items():
        for sp in ("id", "ood"):
            if not (r[sp]["cos_mean"] == r[sp]["cos_mean"]):
                bad.append(f"{name} {sp}: cosine is NaN")
    return bad


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="dreamflow-train", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p1 = sub.add_parser("part1", help="VAEs, context encoder, CFM and alternatives; Table I; export")
    p1.add_argument("--smoke", action="store_true", help="tiny sizes, end to end with checks (CI)")
    p1.add_argument("--settings", type=Path, help="TOML overriding the defaults (docs/training.md)")
    p1.add_argument("--out", type=Path, help="artifact cache (default: artifacts/part1 or artifacts/smoke)")
    p1.add_argument("--publish", type=Path, help="folder to publish to (default: weights/dreamflow-go2-repr-v1)")
    p1.add_argument("--no-publish", action="store_true", help="do not publish (default with --smoke)")
    p1.add_argument("--docs-img", type=Path, help="where the figure goes (default: docs/img when publishing)")
    p1.add_argument("--binary", type=Path, help="the `dreamflow` CLI (default: $DREAMFLOW_BIN or a release build)")
    p2 = sub.add_parser("part2", help="Baseline and DreamFlow policies by PPO; Table II through the Rust runtime")
    p2.add_argument("--smoke", action="store_true", help="tiny sizes, end to end (CI); needs `part1 --smoke` first")
    p2.add_argument("--settings", type=Path, help="TOML table [ppo] overriding the defaults")
    p2.add_argument("--part1", type=Path, help="published part-1 folder (default: weights/dreamflow-go2-repr-v1)")
    p2.add_argument("--out", type=Path, help="artifact cache (default: artifacts/part2 or artifacts/smoke)")
    p2.add_argument("--publish", type=Path, help="folder of the policy folders (default: weights/)")
    p2.add_argument("--no-publish", action="store_true")
    p2.add_argument("--docs-img", type=Path, help="where the pictures go (default: docs/img when publishing)")
    p2.add_argument("--binary", type=Path, help="the `dreamflow` CLI (default: $DREAMFLOW_BIN or a release build)")
    args = ap.parse_args(argv)
    if args.cmd == "part2":
        return _part2(args)

    from . import part1, settings

    try:
        s = settings.load(args.settings, args.smoke)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = args.out or ROOT / "artifacts" / ("smoke" if args.smoke else "part1")
    publish = None
    if not args.no_publish:
        # a smoke run publishes into its own cache (part 2's smoke reads it), never into weights/
        default = out / "published" if args.smoke else ROOT / "weights" / "dreamflow-go2-repr-v1"
        publish = args.publish or default
    docs_img = args.docs_img or (ROOT / "docs" / "img" if publish is not None and not args.smoke else None)
    res = part1.run(s, out, publish, docs_img, args.binary)
    print(_summary(res))
    if args.smoke:
        bad = smoke_checks(res)
        for b in bad:
            print(f"smoke check failed: {b}", file=sys.stderr)
        if bad:
            return 1
        print("smoke checks passed: collection, training, Table I, export and runtime parity ran end to end")
    return 0


def _part2(args) -> int:
    import tomllib

    from . import part2
    from .part1 import find_binary
    from .settings import Ppo, smoke_ppo

    p = smoke_ppo() if args.smoke else Ppo()
    if args.settings:
        with open(args.settings, "rb") as f:
            table = tomllib.load(f).get("ppo", {})
        for k, v in table.items():
            if not hasattr(p, k):
                print(f"error: {args.settings}: unknown key `ppo.{k}`", file=sys.stderr)
                return 2
            setattr(p, k, tuple(v) if isinstance(getattr(p, k), tuple) else type(getattr(p, k))(v))
    out = args.out or ROOT / "artifacts" / ("smoke" if args.smoke else "part2")
    part1 = args.part1 or (
        ROOT / "artifacts" / "smoke" / "published" if args.smoke else ROOT / "weights" / "dreamflow-go2-repr-v1"
    )
    if not (part1 / "checkpoints" / "deployment.pt").exists():
        print(f"error: {part1}: no part-1 checkpoints (run `dreamflow-train part1` first)", file=sys.stderr)
        return 2
    publish = None if args.no_publish else (args.publish or (out / "published" if args.smoke else ROOT / "weights"))
    docs_img = args.docs_img or (ROOT / "docs" / "img" if publish is not None and not args.smoke else None)
    res = part2.run(p, part1, out, find_binary(args.binary), args.smoke, publish, docs_img)
    from .publish2 import table2

    print("Table II (dreamflow sim eval: the Rust runtime in the Rust simulator)")
    print(table2(res))
    for k, v in res["timings"].items():
        print(f"  {k}: {v['seconds']:.0f} s{' (cached)' if v['cached'] else ''}")
    print(f"total this run: {res['total_seconds_this_run']:.0f} s")
    if args.smoke:
        n = sum(len(v["results"]) for v in res["eval"].values())
        if n != 2 * 2 * len(part2.SCENARIOS):
            print(f"smoke check failed: {n} evaluation results", file=sys.stderr)
            return 1
        print("smoke checks passed: PPO, export and evaluation through the runtime ran end to end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
