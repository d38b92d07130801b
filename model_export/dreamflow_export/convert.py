"""Checkpoint -> `.dfw` conversion with validation and a quantization report.

Every failure raises a `DfwError` subclass whose message names the key; the
CLI turns it into a non-zero exit and writes no file (the output is written
to a temporary file in the same directory, then renamed).
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import numpy_ref
from .checkpoint import CheckpointError
from .layout import CAPACITY, DTYPES, NETWORKS
from .quantize import quantize_rows, to_f16
from .spec import DfwError, ModelConfig, Tensor, dequantize
from .writer import write_dfw


def layer_dtypes(cfg: ModelConfig, default: str, overrides: dict[str, str]) -> dict[str, str]:
    """dtype of every weight tensor: `overrides` keys are a network (`cfm`)
    or a layer (`cfm.0`); the layer wins over the network."""
    if default not in DTYPES:
        raise DfwError(f"--dtype: unknown dtype {default!r} (one of {sorted(DTYPES)})")
    valid = {net for net in NETWORKS} | {f"{net}.{i}" for net in NETWORKS for i in range(len(cfg.networks[net]))}
    for k, v in overrides.items():
        if k not in valid:
            raise DfwError(f"--layer-dtype {k}={v}: no such network or layer")
        if v not in DTYPES:
            raise DfwError(f"--layer-dtype {k}={v}: unknown dtype")
    out = {}
    for net in NETWORKS:
        for i in range(len(cfg.networks[net])):
            out[f"{net}.{i}.weight"] = overrides.get(f"{net}.{i}", overrides.get(net, default))
    return out


#: Largest |weight| or |bias| accepted: far above any trained policy's (the
#: shipped ones stay below 10; an rsl_rl normalizer fold multiplies by at
#: most 1 / eps = 100); a larger value is a damaged or untrained file.
MAX_ABS_WEIGHT = 1e6


def check_weights(cfg: ModelConfig, weights: dict[str, np.ndarray], origin: dict[str, str]) -> None:
    """Presence, shape, finiteness and a plausible magnitude
    (`MAX_ABS_WEIGHT`) of every tensor the config implies."""
    for net in NETWORKS:
        for i, (out, fan_in) in enumerate(cfg.layer_shapes(net)):
            for name, shape in ((f"{net}.{i}.weight", (out, fan_in)), (f"{net}.{i}.bias", (out,))):
                key = origin.get(name, name)
                if name not in weights:
                    raise CheckpointError(f"missing tensor `{key}` (for {name})")
                arr = weights[name]
                if tuple(arr.shape) != shape:
                    raise CheckpointError(
                        f"tensor `{key}` (for {name}): shape {tuple(arr.shape)}, configuration implies {shape}"
                    )
                bad = np.flatnonzero(~np.isfinite(arr))
                if bad.size:
                    raise CheckpointError(f"tensor `{key}` (for {name}): non-finite value at flat index {int(bad[0])}")
                big = np.flatnonzero(np.abs(arr) > MAX_ABS_WEIGHT)
                if big.size:
                    i = int(big[0])
                    raise CheckpointError(
                        f"tensor `{key}` (for {name}): |value| {float(np.abs(arr.reshape(-1)[i])):.3g} at flat index "
                        f"{i} exceeds {MAX_ABS_WEIGHT:g} (not a trained weight)"
                    )


@dataclass
class Converted:
    """A conversion's bytes and its report."""

    data: bytes
    tensors: dict[str, Tensor]
    report: dict


def convert(
    cfg: ModelConfig,
    weights: dict[str, np.ndarray],
    dtype: str = "f32",
    overrides: dict[str, str] | None = None,
    calibration: tuple[np.ndarray, np.ndarray] | None = None,
    origin: dict[str, str] | None = None,
    source=None,
    runtime: str | Path | None = None,
    golden: dict[str, np.ndarray] | None = None,
    no_verify: bool = False,
    verify_cases: int = 64,
) -> Converted:
    """Validates, quantizes and serializes; reports the quantization error.
    `weights` are keyed by weight-file names; `origin` maps them back to the
    checkpoint's keys for messages. `source` (a `sources.ActorSource`) is
    where the actor came from: when it can be executed, the written file is
    run by the runtime (`runtime`, see `verify.find_runtime`) on generated
    inputs and on `golden` and compared (`verify.verify`); beyond the
    tolerance a `verify.VerificationError` is raised (`no_verify` skips)."""
    cfg.validate()
    origin = origin or {}
    check_weights(cfg, weights, origin)
    dtypes = layer_dtypes(cfg, dtype, overrides or {})
    tensors: dict[str, Tensor] = {}
    layers = []
    for name, dt in dtypes.items():
        w = np.asarray(weights[name], dtype=np.float32)
        if dt == "int8":
            fan_in = w.shape[1]
            if fan_in > CAPACITY["int8_input"]:
                raise DfwError(f"{name}: int8 layers take at most {CAPACITY['int8_input']} inputs, this one {fan_in}")
            q, s = quantize_rows(w)
            t = Tensor("int8", q, s)
        elif dt == "f16":
            try:
                t = Tensor("f16", to_f16(w))
            except ValueError:
                raise DfwError(f"tensor `{origin.get(name, name)}`: values overflow f16") from None
        else:
            t = Tensor("f32", w)
        tensors[name] = t
        err = np.abs(dequantize(t) - w.astype(np.float64))
        layers.append({"tensor": name, "dtype": dt, "max_abs": float(err.max()), "mean_abs": float(err.mean())})
        bias = name[: -len("weight")] + "bias"
        tensors[bias] = Tensor("f32", np.asarray(weights[bias], dtype=np.float32))
    data = write_dfw(cfg, tensors)
    report = {"model_id": cfg.model_id, "default_dtype": dtype, "layers": layers}
    report["source"] = source_report(cfg, source)
    if calibration is not None:
        report["stages"] = stage_report(cfg, weights, tensors, dtypes, *calibration)
    if source is not None and source.forward is not None:
        if no_verify:
            report["verification"] = {"ok": None, "skipped": "--no-verify: the runtime's output was not compared"}
        else:
            from . import verify as verify_mod

            rt = verify_mod.find_runtime(runtime)
            v = verify_mod.verify(cfg, data, weights, tensors, source, dtypes, rt, golden, n=verify_cases)
            report["verification"] = v
            if not v["ok"]:
                err = verify_mod.VerificationError(
                    f"runtime check failed: {v['failures'][0]}"
                    + (f" (and {len(v['failures']) - 1} more)" if len(v["failures"]) > 1 else "")
                )
                err.report = report
                raise err
    return Converted(data, tensors, report)


def source_report(cfg: ModelConfig, source) -> dict:
    """Where the networks and their activations come from."""
    config_acts = {net: [act for _, act in cfg.networks[net]] for net in NETWORKS}
    if source is None:
        return {
            "kind": "state dict",
            "executable": False,
            "activations_from": "configuration",
            "activations": config_acts,
            "note": "a state dict holds no activations: they come from the configuration, as listed",
        }
    out = {
        "kind": source.kind,
        "path": source.path,
        "executable": source.forward is not None,
        "actor_activations_from": source.activations_from,
        "activations": config_acts,
        "notes": list(source.notes),
    }
    if source.activations_from == "configuration":
        out["note"] = "the checkpoint holds no activations: they come from the configuration, as listed"
    else:
        out["note"] = (
            "actor activations read from the graph (they agree with the configuration); "
            "the other networks' from the configuration"
        )
    return out


def stage_report(cfg, weights, tensors, dtypes, cond_map, history) -> dict:
    """Stage errors of the converted model against the float model on a
    calibration set (conditioned maps and histories)."""
    exact = numpy_ref.run(cfg, numpy_ref.layers_from(cfg, weights), cond_map, history)
    deq = {k: dequantize(t) for k, t in tensors.items()}
    int8 = {k for k, v in dtypes.items() if v == "int8"}
    conv = numpy_ref.run(cfg, numpy_ref.layers_from(cfg, deq, int8), cond_map, history)
    out = {}
    for stage in ("z_e", "c", "z_hat", "action"):
        e = np.abs(conv[stage] - exact[stage])
        out[stage] = {"max_abs": float(e.max()), "mean_abs": float(e.mean())}
    a, b = conv["z_hat"], exact["z_hat"]
    cos = (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + 1e-30)
    out["z_hat"]["cosine_min"] = float(cos.min())
    out["z_hat"]["cosine_mean"] = float(cos.mean())
    out["samples"] = int(cond_map.shape[0])
    return out


def generated_calibration(cfg: ModelConfig, n: int = 256, seed: int = 0):
    """A generated calibration set: heights uniform in [-0.3, 0.8) m with 20%
    unknown cells, observations uniform in [-1, 1), both conditioned as the
    runtime does."""
    rng = np.random.default_rng(seed)
    maps = rng.uniform(-0.3, 0.8, size=(n, cfg.map_cells))
    maps[rng.random(maps.shape) < 0.2] = np.nan
    obs = rng.uniform(-1, 1, size=(n, cfg.history_len, cfg.obs_dim))
    return condition_map(cfg, maps), condition_obs(cfg, obs).reshape(n, -1)


def condition_map(cfg: ModelConfig, raw: np.ndarray) -> np.ndarray:
    filled = np.where(np.isfinite(raw), raw, cfg.unknown_fill)
    return cfg.height_scale * np.clip(filled, *cfg.height_clip)


def condition_obs(cfg: ModelConfig, raw: np.ndarray) -> np.ndarray:
    scale = np.array([t.scale for t in cfg.obs_terms for _ in range(t.size)])
    clip = np.array([t.clip for t in cfg.obs_terms for _ in range(t.size)])
    raw = np.where(np.isfinite(raw), raw, 0.0)
    return np.clip(raw * scale, -clip, clip)


def load_calibration(cfg: ModelConfig, path: str | Path):
    """A recorded calibration set: an `.npz` with `map` `[N, rows*cols]`
    (raw heights in m, NaN unknown) and `history` `[N, history, obs_dim]`
    (raw observations)."""
    with np.load(path) as z:
        if "map" not in z or "history" not in z:
            raise DfwError(f"{path}: calibration needs arrays `map` and `history`")
        maps, hist = z["map"], z["history"]
    n = maps.shape[0]
    if maps.shape != (n, cfg.map_cells) or hist.shape != (n, cfg.history_len, cfg.obs_dim):
        raise DfwError(
            f"{path}: shapes map {maps.shape}, history {hist.shape}; expected "
            f"(N, {cfg.map_cells}) and (N, {cfg.history_len}, {cfg.obs_dim})"
        )
    return condition_map(cfg, maps), condition_obs(cfg, hist).reshape(n, -1)


def write_atomic(path: str | Path, data: bytes) -> None:
    """Writes `data` to a temporary file beside `path`, then renames it."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def format_report(report: dict) -> str:
    lines = [
        f"quantization report for {report['model_id']} (default dtype {report['default_dtype']})",
        f"  {'weight tensor':<28} {'dtype':<5} {'max |err|':>11} {'mean |err|':>11}",
    ]
    for layer in report["layers"]:
        lines.append(
            f"  {layer['tensor']:<28} {layer['dtype']:<5} {layer['max_abs']:>11.3e} {layer['mean_abs']:>11.3e}"
        )
    src = report.get("source")
    if src:
        lines.append(f"  source: {src['kind']}{' ' + src['path'] if src.get('path') else ''}; {src['note']}")
        for net, acts in src["activations"].items():
            lines.append(f"    {net:<16} {', '.join(acts)}")
        for note in src.get("notes", []):
            lines.append(f"    {note}")
    if "stages" in report:
        st = report["stages"]
        lines.append(f"  stages vs the float model on {st['samples']} calibration samples:")
        for stage in ("z_e", "c", "z_hat", "action"):
            s = st[stage]
            extra = ""
            if stage == "z_hat":
                extra = f"  cosine min {s['cosine_min']:.6f} mean {s['cosine_mean']:.6f}"
            lines.append(f"    {stage:<7} max |err| {s['max_abs']:.3e}  mean |err| {s['mean_abs']:.3e}{extra}")
        lines.append(f"  max action error: {st['action']['max_abs']:.3e} (m/s or rad/s)")
    v = report.get("verification")
    if v is not None:
        if v.get("skipped"):
            lines.append(f"  runtime check: NOT RUN ({v['skipped']})")
        else:
            from .verify import format_verification

            lines.append(format_verification(v))
    elif src and not src.get("executable"):
        lines.append("  runtime check: not applicable (the source cannot be executed)")
    return "\n".join(lines)
