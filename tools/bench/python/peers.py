"""The Python side of the peers benchmark (`cargo bench -p dreamflow-bench
--bench peers`, docs/benchmarks.md "peers").

- `export`: builds the full DreamFlow tick from model_export's reference
  PyTorch modules fed with the weights of an f32 `.dfw` file and writes it as
  ONNX (`tick-f32.onnx`; the f64 casts torch.onnx puts before `IsInf`
  removed) and as ONNX Runtime's dynamic int8 quantization of that graph
  (`tick-int8.onnx`; its `Gemm` nodes rewritten as `MatMul` + `Add` first,
  since quantize_dynamic handles MatMul only). The graph is the runtime's data flow:
  inputs `map_raw [1, cells]` (m, NaN unknown), `obs_raw [1, obs_dim]` and
  `history [1, history_len * obs_dim]` (the conditioned history before the
  tick, oldest first); outputs `action [1, 3]` and `history_out` (the
  history the tick used: shifted by one observation, the new one last).
- `torch`: times PyTorch eager and TorchScript (jit.trace + freeze) on that
  module, one thread, pinned, in alternating rounds, and writes the samples
  and the actions of a fixed input sequence for the bench to read. With
  `--serve` the bench drives the rounds over stdin/stdout, between its own.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT / "model_export"))

import torch  # noqa: E402
from dreamflow_export.golden import model_from_weights  # noqa: E402
from dreamflow_export.models import DreamFlowModel, condition_map, condition_obs  # noqa: E402
from dreamflow_export.reader import read_dfw  # noqa: E402
from dreamflow_export.spec import ModelConfig, dequantize  # noqa: E402
from torch import nn  # noqa: E402

INPUT_NAMES = ["map_raw", "obs_raw", "history"]
OUTPUT_NAMES = ["action", "history_out"]


class Tick(nn.Module):
    """One control tick of the runtime (`Policy::tick`) on the reference
    modules: condition the map and the observation, push the observation
    into the history, run the four networks."""

    def __init__(self, model: DreamFlowModel):
        super().__init__()
        self.model = model
        self.cfg = model.cfg

    def forward(self, map_raw: torch.Tensor, obs_raw: torch.Tensor, history: torch.Tensor):
        cfg = self.cfg
        cond = condition_map(cfg, map_raw)
        obs = condition_obs(cfg, obs_raw)
        hist = torch.cat([history[:, cfg.obs_dim :], obs], dim=-1)
        return self.model(cond, hist), hist


def load_model(dfw: Path) -> tuple[ModelConfig, Tick]:
    """The reference model holding the (dequantized) weights of a `.dfw`."""
    cfg, tensors, _ = read_dfw(dfw.read_bytes())
    weights = {name: dequantize(t).astype(np.float32) for name, t in tensors.items()}
    return cfg, Tick(model_from_weights(cfg, weights).eval())


def example_inputs(cfg: ModelConfig) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(0)
    return (
        torch.rand(1, cfg.map_cells, generator=g),
        torch.rand(1, cfg.obs_dim, generator=g),
        torch.rand(1, cfg.history_len * cfg.obs_dim, generator=g),
    )


def drop_f64_isinf_casts(model):
    """Removes the `Cast(to=double)` torch.onnx puts before every `IsInf`
    (its `isfinite`): widening keeps infinities infinite, so `IsInf` of the
    f32 input is the same, and tract implements `IsInf` for f16/f32 only."""
    from onnx import TensorProto

    consumers: dict[str, list] = {}
    for node in model.graph.node:
        for i in node.input:
            consumers.setdefault(i, []).append(node)
    drop = []
    for node in model.graph.node:
        to = next((a.i for a in node.attribute if a.name == "to"), None)
        users = consumers.get(node.output[0], []) if node.output else []
        if node.op_type == "Cast" and to == TensorProto.DOUBLE and users and all(u.op_type == "IsInf" for u in users):
            for u in users:
                u.input[0] = node.input[0]
            drop.append(node)
    for node in drop:
        model.graph.node.remove(node)
    return model


def gemm_to_matmul(model):
    """Rewrites every `Gemm(x, W, b, transB=1)` as `MatMul(x, W^T) + b`:
    ONNX Runtime's dynamic quantization handles MatMul, not Gemm."""
    from onnx import helper, numpy_helper

    inits = {i.name: i for i in model.graph.initializer}
    transposed: dict[str, str] = {}  # the CFM's weights serve K Gemm nodes
    nodes = []
    for node in model.graph.node:
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        plain = not attrs.get("transA", 0) and attrs.get("alpha", 1.0) == 1.0 and attrs.get("beta", 1.0) == 1.0
        if node.op_type != "Gemm" or not plain or len(node.input) != 3 or node.input[1] not in inits:
            nodes.append(node)
            continue
        x, w, b = node.input
        key = f"{w}:{attrs.get('transB', 0)}"
        if key not in transposed:
            w_arr = numpy_helper.to_array(inits[w])
            if attrs.get("transB", 0):
                w_arr = w_arr.T
            name = f"{w}_kn" if attrs.get("transB", 0) else w
            if name != w:
                model.graph.initializer.append(numpy_helper.from_array(np.ascontiguousarray(w_arr), name))
            transposed[key] = name
        mid = node.output[0] + "_mm"
        nodes.append(helper.make_node("MatMul", [x, transposed[key]], [mid], name=node.name + "_matmul"))
        nodes.append(helper.make_node("Add", [mid, b], list(node.output), name=node.name + "_add"))
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    used = {i for n in model.graph.node for i in n.input}
    for init in [i for i in model.graph.initializer if i.name not in used]:
        model.graph.initializer.remove(init)
    return model


def export(dfw: Path, out: Path) -> dict:
    """Writes `tick-f32.onnx` and `tick-int8.onnx` into `out` and checks
    ONNX Runtime's f32 outputs against PyTorch's; returns the facts."""
    import onnx
    import onnxruntime as ort
    from onnxruntime.quantization import QuantType, quantize_dynamic

    out.mkdir(parents=True, exist_ok=True)
    # The trace bakes the configuration's constants in, as intended.
    warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
    cfg, tick = load_model(dfw)
    args = example_inputs(cfg)
    f32 = out / "tick-f32.onnx"
    torch.onnx.export(
        tick, args, str(f32), input_names=INPUT_NAMES, output_names=OUTPUT_NAMES, opset_version=17, dynamo=False
    )
    onnx.save(drop_f64_isinf_casts(onnx.load(str(f32))), str(f32))
    matmul = out / "tick-f32-matmul.onnx"
    onnx.save(gemm_to_matmul(onnx.load(str(f32))), str(matmul))
    int8 = out / "tick-int8.onnx"
    quantize_dynamic(str(matmul), str(int8), weight_type=QuantType.QInt8)
    with torch.no_grad():
        want = [t.numpy() for t in tick(*args)]
    feeds = {n: a.numpy() for n, a in zip(INPUT_NAMES, args, strict=True)}
    facts = {"onnx_opset": 17, "torch": torch.__version__, "onnx": onnx.__version__, "onnxruntime": ort.__version__}
    for name, path in (("f32", f32), ("int8", int8)):
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        got = sess.run(None, feeds)
        facts[f"ort_{name}_vs_torch_action"] = float(np.abs(got[0] - want[0]).max())
        facts[f"ort_{name}_vs_torch_history"] = float(np.abs(got[1] - want[1]).max())
        facts[f"{name}_nodes"] = sorted({n.op_type for n in onnx.load(str(path)).graph.node})
    (out / "export.json").write_text(json.dumps(facts, indent=1))
    return facts


def read_inputs(path: Path, cfg: ModelConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bench's inputs file (little-endian f32): `n` rows of `[map_raw,
    obs_raw]`, then the initial conditioned history."""
    flat = np.fromfile(path, dtype="<f4")
    h = cfg.history_len * cfg.obs_dim
    row = cfg.map_cells + cfg.obs_dim
    rows = flat[:-h].reshape(-1, row)
    return rows[:, : cfg.map_cells].copy(), rows[:, cfg.map_cells :].copy(), flat[-h:].copy()


def time_torch(dfw: Path, inputs: Path, out: Path, rounds: int, per_round: int, cpu: int, serve: bool = False) -> None:
    """Eager and TorchScript in alternating rounds; writes `out` as lines
    `samples NAME ns...` and `actions NAME a...` (the actions of the input
    sequence run once from the initial history).

    With `serve`, the rounds are the caller's: after warming up it prints
    `ready`, then runs one round per `round` line read from stdin and
    answers `done`, until `end` (or end of input). The bench interleaves
    these rounds with its own, so PyTorch meets the same machine as the
    other runtimes."""
    torch.set_num_threads(1)
    pinned = "not pinned"
    try:
        os.sched_setaffinity(0, {cpu})
        pinned = f"pinned to CPU {cpu}"
    except OSError as e:
        pinned = f"not pinned ({e})"
    cfg, tick = load_model(dfw)
    maps, obs, hist0 = read_inputs(inputs, cfg)
    maps_t = [torch.from_numpy(m[None]) for m in maps]
    obs_t = [torch.from_numpy(o[None]) for o in obs]
    hist0_t = torch.from_numpy(hist0[None])
    warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
    with torch.inference_mode():
        traced = torch.jit.freeze(torch.jit.trace(tick, (maps_t[0], obs_t[0], hist0_t)).eval())
    configs = {"PyTorch eager": tick, "TorchScript": traced}
    samples: dict[str, list[int]] = {k: [] for k in configs}
    actions: dict[str, list[float]] = {}
    n = len(maps_t)
    with torch.inference_mode():
        for name, fn in configs.items():
            hist = hist0_t
            acts = []
            for i in range(n):
                a, hist = fn(maps_t[i], obs_t[i], hist)
                acts.extend(float(v) for v in a[0])
            actions[name] = acts
            for i in range(200):
                fn(maps_t[i % n], obs_t[i % n], hist)

        def one_round() -> None:
            for name, fn in configs.items():
                hist = hist0_t
                s = samples[name]
                for i in range(per_round):
                    t0 = time.perf_counter_ns()
                    _, hist = fn(maps_t[i % n], obs_t[i % n], hist)
                    s.append(time.perf_counter_ns() - t0)

        if serve:
            print("ready", flush=True)
            for line in sys.stdin:
                if line.strip() != "round":
                    break
                one_round()
                print("done", flush=True)
        else:
            for _ in range(rounds):
                one_round()
    lines = [f"info torch {torch.__version__}, {pinned}, {torch.get_num_threads()} thread"]
    for name in configs:
        key = name.replace(" ", "_")
        lines.append(f"samples {key} " + " ".join(map(str, samples[name])))
        lines.append(f"actions {key} " + " ".join(f"{v:.9e}" for v in actions[name]))
    out.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export", help="write tick-f32.onnx and tick-int8.onnx")
    e.add_argument("dfw", type=Path)
    e.add_argument("--out", type=Path, required=True)
    t = sub.add_parser("torch", help="time PyTorch eager and TorchScript")
    t.add_argument("dfw", type=Path)
    t.add_argument("--inputs", type=Path, required=True)
    t.add_argument("--out", type=Path, required=True)
    t.add_argument("--rounds", type=int, default=10)
    t.add_argument("--per-round", type=int, default=200)
    t.add_argument("--cpu", type=int, default=1)
    t.add_argument(
        "--serve",
        action="store_true",
        help="run one round per 'round' line on stdin (answering 'done') until 'end'",
    )
    a = ap.parse_args(argv)
    if a.cmd == "export":
        print(json.dumps(export(a.dfw, a.out)))
    else:
        time_torch(a.dfw, a.inputs, a.out, a.rounds, a.per_round, a.cpu, a.serve)
    return 0


if __name__ == "__main__":
    sys.exit(main())
