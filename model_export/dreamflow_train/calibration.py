"""A calibration set for `dreamflow-export convert --calibration` from a
collected split: every `--every`-th sample's raw local map and raw history.

    python -m dreamflow_train.calibration SPLIT_DIR --every 64 --out cal.npz
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from . import data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("split", type=Path, help="a split folder of `dreamflow-train part1` (e.g. .../collect-KEY/id)")
    ap.add_argument("--every", type=int, default=64)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    d = data.load(a.split)
    idx = np.arange(0, d["local"].shape[0], max(1, a.every))
    maps = np.asarray(d["local"][idx], np.float32).reshape(len(idx), -1)
    np.savez(a.out, map=maps, history=np.asarray(d["history"][idx], np.float32))
    print(f"wrote {a.out}: {len(idx)} samples")


if __name__ == "__main__":
    main()
