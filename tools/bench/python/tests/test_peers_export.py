"""The peers benchmark's ONNX graph against the runtime: the small fixture
(sinusoidal tau, actor on [c, z_e, z_hat], every activation, map clip and
scale) exported by `peers.py export`, run by ONNX Runtime, compared with
`dreamflow stages` on golden inputs; and the int8 graph quantizes every
linear layer."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parents[1]
ROOT = HERE.parents[2]
sys.path[:0] = [str(HERE), str(ROOT / "model_export")]

torch = pytest.importorskip("torch")
ort = pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")

from dreamflow_export.golden import from_inputs, inputs  # noqa: E402

import peers  # noqa: E402


@pytest.fixture(scope="module")
def dreamflow_bin() -> Path:
    path = Path(os.environ.get("DREAMFLOW_BIN", ROOT / "target" / "release" / "dreamflow"))
    if not path.exists():
        pytest.fail(f"the dreamflow binary is missing at {path} (build it or set DREAMFLOW_BIN)")
    return path


@pytest.fixture(scope="module")
def exported(tmp_path_factory, dreamflow_bin):
    d = tmp_path_factory.mktemp("peers")
    dfw = d / "small.dfw"
    subprocess.run([dreamflow_bin, "fixture", "--size", "small", "--out", dfw], check=True, capture_output=True)
    facts = peers.export(dfw, d)
    return d, dfw, facts


def test_onnx_tick_matches_the_runtime(exported, dreamflow_bin):
    from safetensors.numpy import load_file, save_file

    d, dfw, facts = exported
    cfg, tick = peers.load_model(dfw)
    map_raw, obs_raw = inputs(cfg, 16, seed=3)
    g = from_inputs(tick.model, map_raw, obs_raw)
    save_file(g, str(d / "golden.safetensors"))
    subprocess.run(
        [dreamflow_bin, "stages", dfw, d / "golden.safetensors", "--out", d / "rust.safetensors"],
        check=True,
        capture_output=True,
    )
    rust = load_file(str(d / "rust.safetensors"))
    sess = ort.InferenceSession(str(d / "tick-f32.onnx"), providers=["CPUExecutionProvider"])
    dim = cfg.obs_dim
    worst_action, worst_history = 0.0, 0.0
    for i in range(16):
        # The history before the tick: the golden one shifted back by one
        # observation (its oldest slot is dropped by the tick).
        before = np.concatenate([np.zeros(dim, np.float32), g["history"][i, :-dim]])[None]
        action, hist = sess.run(
            None, {"map_raw": g["map_raw"][i : i + 1], "obs_raw": g["obs_raw"][i, -1:], "history": before}
        )
        worst_action = max(worst_action, float(np.abs(action[0] - rust["action_chained"][i]).max()))
        worst_history = max(worst_history, float(np.abs(hist[0] - rust["history"][i]).max()))
    print(f"\nONNX tick vs dreamflow stages: action {worst_action:.2e}, history {worst_history:.2e}; export {facts}")
    assert worst_action <= 1e-5
    assert worst_history <= 1e-6


def test_int8_graph_quantizes_every_linear_layer(exported):
    d, dfw, _ = exported
    cfg, _ = peers.load_model(dfw)
    f32_ops = [n.op_type for n in onnx.load(str(d / "tick-f32.onnx")).graph.node]
    assert "Cast" not in f32_ops  # the f64 casts before IsInf are gone (tract runs IsInf on f32 only)
    ops = [n.op_type for n in onnx.load(str(d / "tick-int8.onnx")).graph.node]
    layers = {net: len(cfg.networks[net]) for net in ("local_encoder", "context_encoder", "cfm", "actor")}
    uses = layers["local_encoder"] + layers["context_encoder"] + cfg.cfm_steps * layers["cfm"] + layers["actor"]
    assert ops.count("MatMulInteger") == uses
    assert "Gemm" not in ops and "MatMul" not in ops
