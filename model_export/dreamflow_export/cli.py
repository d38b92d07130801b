"""`dreamflow-export`: convert, inspect and golden.

    dreamflow-export convert CHECKPOINT --config C.toml --out M.dfw [--dtype f32|f16|int8]
        [--layer-dtype cfm.0=f32 ...] [--key-map K.toml] [--base BASE.pt] [--calibration CAL.npz]
        [--report R.json] [--golden G.safetensors] [--runtime DREAMFLOW] [--no-verify]

    CHECKPOINT: a state dict, an rsl_rl checkpoint, a TorchScript policy
    (exported/policy.pt) or an ONNX policy (policy.onnx); the last two (and
    rsl_rl checkpoints without --key-map) give the actor, --base the rest.
    dreamflow-export inspect M.dfw
    dreamflow-export golden CHECKPOINT --config C.toml --out G.safetensors [--cases N] [--seed S]

Exit status: 0 on success, 1 on a refused input (one line on stderr naming
the file or the key, no traceback; no output file is written), 2 on bad
usage. Inputs are read only if regular files within a cap (`INPUT_CAPS`);
outputs go to an existing directory, never over a non-regular file, and are
written atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from . import checkpoint, config, convert, sources
from .dfw import DfwError, dequantize, read_dfw

#: Largest input read, by kind (bytes).
INPUT_CAPS = {
    "checkpoint": 4 << 30,
    "configuration": 1 << 20,
    "key map": 1 << 20,
    "base": 4 << 30,
    "calibration": 4 << 30,
    "golden vectors": 4 << 30,
    "weight file": 256 << 20,
}


def _input(path: str | None, kind: str) -> None:
    """Refuses `path` unless it is a regular file within `INPUT_CAPS[kind]`."""
    if path is None:
        return
    p = Path(path)
    if not p.exists():
        raise DfwError(f"{path}: {kind} not found")
    if not p.is_file():
        raise DfwError(f"{path}: {kind} is not a regular file")
    size, cap = p.stat().st_size, INPUT_CAPS[kind]
    if size > cap:
        raise DfwError(f"{path}: {kind} of {size} bytes is larger than the cap of {cap} bytes")


def _output(path: str | None, what: str) -> None:
    """Refuses an output path whose directory does not exist or that exists
    and is not a regular file (checked before any work, so a bad `--report`
    leaves no `--out` behind)."""
    if path is None:
        return
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise DfwError(f"{what} {path}: directory {parent} does not exist")
    if p.exists() and not p.is_file():
        raise DfwError(f"{what} {path}: not a regular file (refused)")


def _overrides(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        if "=" not in item:
            raise DfwError(f"--layer-dtype {item}: expected NET[.LAYER]=DTYPE")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _load(args) -> tuple:
    """(configuration, weights, origin, actor source or None)."""
    cfg = config.load(args.config)
    key_map = checkpoint.load_key_map(args.key_map) if args.key_map else checkpoint.DEFAULT_KEY_MAP
    source = sources.detect(args.checkpoint, cfg)
    if source is not None and source.kind.startswith("rsl_rl") and args.key_map:
        source = None  # an explicit key map reads the checkpoint as a state dict (as before)
    if source is None:
        state = checkpoint.load_state_dict(args.checkpoint)
        if getattr(args, "base", None):
            state = checkpoint.merge(checkpoint.load_state_dict(args.base), state)
        weights, origin = checkpoint.map_keys(state, key_map)
        return cfg, weights, origin, None
    source.check_config(cfg)
    if not getattr(args, "base", None):
        raise DfwError(
            f"{args.checkpoint}: a {source.kind} policy holds only the actor; give the other networks "
            "with --base STATE_DICT (e.g. the part-1 checkpoint)"
        )
    base, base_origin = checkpoint.map_keys(checkpoint.load_state_dict(args.base), checkpoint.without_actor(key_map))
    return cfg, {**base, **source.weights()}, {**base_origin, **source.origin()}, source


def _check_paths(args) -> None:
    _input(getattr(args, "checkpoint", None), "checkpoint")
    _input(getattr(args, "config", None), "configuration")
    _input(getattr(args, "key_map", None), "key map")
    _input(getattr(args, "base", None), "base")
    _input(getattr(args, "calibration", None), "calibration")
    _input(getattr(args, "golden", None), "golden vectors")
    _output(getattr(args, "out", None), "--out")
    _output(getattr(args, "report", None), "--report")


def cmd_convert(args) -> int:
    _check_paths(args)
    cfg, weights, origin, source = _load(args)
    calib = (
        convert.load_calibration(cfg, args.calibration)
        if args.calibration
        else convert.generated_calibration(cfg, n=args.calibration_samples)
    )
    golden = None
    if args.golden:
        from safetensors.numpy import load_file

        golden = load_file(args.golden)
    try:
        result = convert.convert(
            cfg,
            weights,
            args.dtype,
            _overrides(args.layer_dtype),
            calib,
            origin,
            source=source,
            runtime=args.runtime,
            golden=golden,
            no_verify=args.no_verify,
            verify_cases=args.verify_cases,
        )
    except DfwError as e:
        if getattr(e, "report", None) is not None:
            print(convert.format_report(e.report))
            if args.report:
                convert.write_atomic(args.report, json.dumps(e.report, indent=2).encode())
        raise
    print(convert.format_report(result.report))
    if args.report:
        convert.write_atomic(args.report, json.dumps(result.report, indent=2).encode())
    convert.write_atomic(args.out, result.data)
    print(f"wrote {args.out} ({len(result.data)} bytes)")
    return 0


def cmd_inspect(args) -> int:
    _input(args.file, "weight file")
    cfg, tensors, header = read_dfw(Path(args.file).read_bytes())
    print(
        f"format        {header['version'][0]}.{header['version'][1]}  ({header['file_len']} bytes, "
        f"crc32 {header['crc32']:#010x})"
    )
    print(f"model         {cfg.model_id}  ({'trained' if cfg.trained else 'TEST FIXTURE / untrained'})")
    print(
        f"latent {cfg.latent_dim}  context {cfg.context_dim}  K {cfg.cfm_steps}  tau {cfg.tau_encoding} "
        f"(dim {cfg.tau_dim})  actor input {cfg.actor_input}  action scale {list(cfg.action_scale)}"
    )
    print(
        f"map           {cfg.map_rows} x {cfg.map_cols} at {cfg.map_resolution} m, centre "
        f"{list(cfg.map_center)}, unknown fill {cfg.unknown_fill}, clip {list(cfg.height_clip)}, "
        f"scale {cfg.height_scale}"
    )
    print(
        f"observation   {cfg.obs_dim} x history {cfg.history_len}: "
        + ", ".join(f"{t.term}(scale {t.scale:g}, clip {t.clip:g})" for t in cfg.obs_terms)
    )
    for name, t in tensors.items():
        vals = dequantize(t)
        print(f"  {name:<28} {t.dtype:<5} {str(tuple(t.data.shape)):<12} |max| {np.abs(vals).max():.4g}")
        if not np.all(np.isfinite(vals)):
            raise DfwError(f"{name}: non-finite values")
    print("integrity     ok (checksum, configuration, tensor table, shapes, finite values)")
    return 0


def cmd_golden(args) -> int:
    from . import golden

    _check_paths(args)
    cfg, weights, origin, _ = _load(args)
    convert.check_weights(cfg, weights, origin)
    model = golden.model_from_weights(cfg, weights)
    vectors = golden.golden(model, n=args.cases, seed=args.seed)
    from safetensors.numpy import save

    convert.write_atomic(args.out, save(vectors))
    print(f"wrote {args.out}: {args.cases} cases, " + ", ".join(f"{k}{list(v.shape)}" for k, v in vectors.items()))
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dreamflow-export", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("convert", help="checkpoint + configuration -> .dfw, with a quantization report")
    c.add_argument(
        "checkpoint",
        help="state dict (.pt/.safetensors), rsl_rl checkpoint, TorchScript policy (.pt) or ONNX policy (.onnx)",
    )
    c.add_argument("--config", required=True)
    c.add_argument("--out", required=True)
    c.add_argument("--dtype", default="f32", choices=["f32", "f16", "int8"])
    c.add_argument("--layer-dtype", action="append", default=[], metavar="NET[.LAYER]=DTYPE")
    c.add_argument("--key-map")
    c.add_argument("--base", help="state dict with the networks the checkpoint lacks (e.g. part-1 encoders)")
    c.add_argument("--calibration", help=".npz with raw `map` and `history` arrays")
    c.add_argument("--calibration-samples", type=int, default=256)
    c.add_argument("--report", help="also write the report as JSON")
    c.add_argument("--golden", help="golden vectors (safetensors) also run through the source and the runtime")
    c.add_argument("--runtime", help="the Rust `dreamflow` binary for the check (default $DREAMFLOW_BIN, PATH)")
    c.add_argument("--verify-cases", type=int, default=64, help="generated cases of the runtime check")
    c.add_argument("--no-verify", action="store_true", help="skip the runtime check (the report says so)")
    c.set_defaults(func=cmd_convert)
    i = sub.add_parser("inspect", help="summary and integrity check of a .dfw file")
    i.add_argument("file")
    i.set_defaults(func=cmd_inspect)
    g = sub.add_parser("golden", help="stage input/output vectors from the PyTorch reference")
    g.add_argument("checkpoint")
    g.add_argument("--config", required=True)
    g.add_argument("--out", required=True)
    g.add_argument("--key-map")
    g.add_argument("--base", help="state dict with the networks the checkpoint lacks")
    g.add_argument("--cases", type=int, default=16)
    g.add_argument("--seed", type=int, default=0)
    g.set_defaults(func=cmd_golden)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except (DfwError, OSError) as e:
        print(f"error: {_one_line(e)}", file=sys.stderr)
        return 1
    except Exception as e:  # the last line: a library's own error, still one line and exit 1
        print(f"error: {type(e).__name__}: {_one_line(e)}", file=sys.stderr)
        return 1


def _one_line(e: BaseException) -> str:
    lines = [line.strip() for line in str(e).splitlines() if line.strip()]
    return lines[0] if lines else type(e).__name__


if __name__ == "__main__":
    sys.exit(main())
