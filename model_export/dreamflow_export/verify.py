"""The check that a written `.dfw` computes what its source computes.

When the source can be executed (ONNX through onnxruntime, TorchScript, a
module object), the written file is run by the runtime itself
(`dreamflow stages FILE golden.safetensors --out OUT.safetensors`, the Rust
CLI) on generated inputs (and on given golden vectors), and every stage's
output is compared twice:

- **against the source**: `action` against the source's own forward (times
  the file's `action_scale`); `z_e`, `c`, `z_hat` (networks from `--base`,
  whose activations come from the configuration) against the float
  pipeline of the base weights. The actor's error must stay within
  `TOLERANCE[dtype] * max(1, max |reference|)` (`dtype` the loosest weight
  dtype of the network). For the base's stages this error is the base's
  quantization cost: enforced for f32 (where it must be arithmetic only),
  reported otherwise (the quantization report's business);
- **against the file**: the same stage evaluated in float64 from the file's
  own (dequantized) weights, with the runtime's int8 activation rounding
  emulated; the difference is the runtime's arithmetic, within
  `FILE_TOLERANCE[dtype] * max(1, max |reference|)` for every stage.

Any enforced comparison beyond its bound fails the conversion.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from . import numpy_ref
from .convert import condition_map, condition_obs
from .sources import ActorSource
from .spec import DfwError, ModelConfig, Tensor, dequantize

#: Source vs file: f32 as the parity tests require; f16 and int8 the action bounds of
#: model_export/README.md (int8 includes the weight rounding and the 15-bit activation rounding).
TOLERANCE = {"f32": 1e-5, "f16": 5e-3, "int8": 1e-2}
#: Runtime vs the file's own weights in float64: f32 arithmetic; int8 adds the runtime's documented
#: bound for its tick against an f64 evaluation of the same dequantized weights (docs/inference-core.md).
FILE_TOLERANCE = {"f32": 1e-5, "f16": 1e-5, "int8": 2e-3}
_ORDER = ["f32", "f16", "int8"]
_STAGE_NET = {"z_e": "local_encoder", "c": "context_encoder", "z_hat": "cfm", "action": "actor"}


class VerificationError(DfwError):
    """The written file does not compute what the source computes."""


def find_runtime(explicit: str | None = None) -> Path:
    """The `dreamflow` binary: `explicit`, `$DREAMFLOW_BIN`, `dreamflow` on
    PATH, or the repository's `target/release/dreamflow`."""
    for cand in (explicit, os.environ.get("DREAMFLOW_BIN"), shutil.which("dreamflow")):
        if cand:
            if not Path(cand).is_file():
                raise DfwError(f"runtime binary {cand}: not found")
            return Path(cand)
    repo = Path(__file__).resolve().parents[2] / "target" / "release" / "dreamflow"
    if repo.is_file():
        return repo
    raise DfwError(
        "the runtime check needs the Rust CLI `dreamflow` (cargo build --release -p dreamflow-cli): set "
        "DREAMFLOW_BIN or --runtime, or pass --no-verify to write the file unchecked"
    )


def generated_inputs(cfg: ModelConfig, weights: dict, n: int = 64, seed: int = 0) -> dict[str, np.ndarray]:
    """Golden-format inputs: raw maps (heights in [-0.3, 0.8) m, 20% unknown)
    and observations (uniform in [-1.5, 1.5)), conditioned; `z_e`, `c`,
    `z_hat` from the float pipeline of the weights (realistic actor inputs)."""
    rng = np.random.default_rng(seed)
    map_raw = rng.uniform(-0.3, 0.8, size=(n, cfg.map_cells))
    map_raw[rng.random(map_raw.shape) < 0.2] = np.nan
    obs_raw = rng.uniform(-1.5, 1.5, size=(n, cfg.history_len, cfg.obs_dim))
    cond = condition_map(cfg, map_raw).astype(np.float32)
    hist = condition_obs(cfg, obs_raw).reshape(n, -1).astype(np.float32)
    ref = numpy_ref.run(cfg, numpy_ref.layers_from(cfg, weights), cond.astype(np.float64), hist.astype(np.float64))
    out = {"map_raw": map_raw, "map": cond, "obs_raw": obs_raw, "history": hist}
    out.update({k: ref[k] for k in ("z_e", "c", "z_hat")})
    return {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in out.items()}


def references(cfg: ModelConfig, nets: dict, source: ActorSource | None, g: dict) -> dict[str, np.ndarray]:
    """Each stage's expected output from that stage's golden inputs (float64):
    `nets` evaluated stage by stage, the actor by `source` when given."""
    f64 = {k: v.astype(np.float64) for k, v in g.items()}
    parts = [g["c"], g["z_hat"]] if cfg.actor_input == "c_zhat" else [g["c"], g["z_e"], g["z_hat"]]
    actor_in = np.concatenate(parts, axis=-1)
    if source is not None:
        action = np.asarray(source.forward(actor_in.astype(np.float32)), dtype=np.float64)
    else:
        action = numpy_ref.forward(nets["actor"], actor_in.astype(np.float64))
    return {
        "z_e": numpy_ref.forward(nets["local_encoder"], f64["map"]),
        "c": numpy_ref.forward(nets["context_encoder"], f64["history"]),
        "z_hat": numpy_ref.predict(cfg, nets["cfm"], f64["c"], f64["z_e"]),
        "action": action * np.asarray(cfg.action_scale),
    }


def run_stages(runtime: Path, data: bytes, g: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    from safetensors.numpy import load_file, save_file

    with tempfile.TemporaryDirectory(prefix="dreamflow-verify-") as tmp:
        dfw, gold, out = Path(tmp) / "model.dfw", Path(tmp) / "golden.safetensors", Path(tmp) / "out.safetensors"
        dfw.write_bytes(data)
        save_file(g, str(gold))
        r = subprocess.run([str(runtime), "stages", str(dfw), str(gold), "--out", str(out)], capture_output=True)
        if r.returncode != 0:
            raise VerificationError(f"`dreamflow stages` failed: {r.stderr.decode(errors='replace').strip()}")
        return load_file(str(out))


def stage_dtype(cfg: ModelConfig, dtypes: dict[str, str], stage: str) -> str:
    net = _STAGE_NET[stage]
    used = [dtypes[f"{net}.{i}.weight"] for i in range(len(cfg.networks[net]))]
    return max(used, key=_ORDER.index)


def verify(
    cfg: ModelConfig,
    data: bytes,
    weights: dict,
    tensors: dict[str, Tensor],
    source: ActorSource,
    dtypes: dict[str, str],
    runtime: Path,
    golden: dict[str, np.ndarray] | None = None,
    n: int = 64,
    seed: int = 0,
) -> dict:
    """Runs the runtime on the written file and compares (see the module
    docstring); returns the report section (per input set, per stage) with
    `ok` and the list of `failures`."""
    sets = {"generated": generated_inputs(cfg, weights, n, seed)}
    if golden is not None:
        keys = ("map_raw", "map", "obs_raw", "history", "z_e", "c", "z_hat")
        missing = [k for k in keys if k not in golden]
        if missing:
            raise DfwError(f"--golden: missing {missing}")
        sets["golden"] = {k: np.ascontiguousarray(golden[k], dtype=np.float32) for k in keys}
    float_nets = numpy_ref.layers_from(cfg, weights)
    int8 = {k for k, v in dtypes.items() if v == "int8"}
    file_nets = numpy_ref.layers_from(cfg, {k: dequantize(t) for k, t in tensors.items()}, int8)
    report: dict = {"runtime": str(runtime), "source": source.describe(), "sets": {}}
    failures = []
    for name, g in sets.items():
        rust = run_stages(runtime, data, g)
        ref = references(cfg, float_nets, source, g)
        ref_file = references(cfg, file_nets, None, g)
        rows = {}
        for stage in ("z_e", "c", "z_hat", "action"):
            got = rust[stage].astype(np.float64)
            dt = stage_dtype(cfg, dtypes, stage)
            err = np.abs(got - ref[stage])
            ferr = np.abs(got - ref_file[stage])
            bound = TOLERANCE[dt] * max(1.0, float(np.abs(ref[stage]).max()))
            fbound = FILE_TOLERANCE[dt] * max(1.0, float(np.abs(ref_file[stage]).max()))
            enforced = stage == "action" or dt == "f32"
            row = {
                "dtype": dt,
                "reference": "source forward" if stage == "action" else "float pipeline of the base",
                "max_abs": float(err.max()),
                "mean_abs": float(err.mean()),
                "bound": bound,
                "enforced": enforced,
                "ok": bool(err.max() <= bound),
                "file_max_abs": float(ferr.max()),
                "file_bound": fbound,
                "file_ok": bool(ferr.max() <= fbound),
            }
            rows[stage] = row
            if enforced and not row["ok"]:
                failures.append(f"{name} {stage}: max |err| {err.max():.3e} > {bound:.3e} ({dt}) vs {row['reference']}")
            if not row["file_ok"]:
                failures.append(
                    f"{name} {stage}: the runtime differs from the file's own weights by {ferr.max():.3e} "
                    f"> {fbound:.3e} ({dt})"
                )
        chained = np.abs(rust["action_chained"].astype(np.float64) - ref["action"])
        rows["action_chained"] = {"max_abs": float(chained.max()), "mean_abs": float(chained.mean())}
        rows["cases"] = int(g["map"].shape[0])
        report["sets"][name] = rows
    report["ok"] = not failures
    if failures:
        report["failures"] = failures
    return report


def format_verification(v: dict) -> str:
    lines = [f"  runtime check ({v['runtime']} stages) against {v['source']}:"]
    for name, rows in v["sets"].items():
        lines.append(f"    {name} inputs, {rows['cases']} cases (max |err| / bound):")
        for stage in ("z_e", "c", "z_hat", "action"):
            r = rows[stage]
            verdict = ("ok" if r["ok"] else "FAIL") if r["enforced"] else ("ok" if r["ok"] else "over") + "(i)"
            lines.append(
                f"      {stage:<7} {r['dtype']:<4} vs {r['reference']:<26} {r['max_abs']:.2e} / {r['bound']:.1e} "
                f"{verdict:<8}  vs the file's weights {r['file_max_abs']:.2e} / {r['file_bound']:.1e} "
                f"{'ok' if r['file_ok'] else 'FAIL'}"
            )
        lines.append(f"      action_chained max |err| {rows['action_chained']['max_abs']:.3e} (not bounded)")
    lines.append(
        "    (i) not enforced: the base's quantization cost (choose dtypes with --layer-dtype); the runtime "
        "against the file's weights is enforced for every stage"
    )
    return "\n".join(lines)
