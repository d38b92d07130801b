"""PyTorch model -> convert -> Rust runtime, compared on golden vectors for
every stage; and the same Rust outputs against ONNX Runtime running the
reference modules exported with torch.onnx (a second, outside oracle).

Thresholds: f32 within 1e-5 absolute of PyTorch on every output of every
stage; int8 with cosine(z_hat) >= 0.999 and action error <= 0.01; f16 in
between (cosine >= 0.9999, action error <= 0.005). Figures are printed
(run pytest with -s to see them)."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dreamflow_export import cli  # noqa: E402
from dreamflow_export.golden import model_from_weights  # noqa: E402

STAGES = ("map", "history", "z_e", "c", "z_hat", "action")


def _st_load(path):
    from safetensors.numpy import load_file

    return load_file(str(path))


@pytest.fixture(scope="module")
def golden_file(tmp_path_factory, seeded_checkpoint, paper_config_path):
    out = tmp_path_factory.mktemp("golden") / "golden.safetensors"
    assert (
        cli.main(
            [
                "golden",
                str(seeded_checkpoint),
                "--config",
                str(paper_config_path),
                "--out",
                str(out),
                "--cases",
                "32",
                "--seed",
                "5",
            ]
        )
        == 0
    )
    return out


def convert(checkpoint, config, out, *options):
    """Runs `dreamflow-export convert` and requires success."""
    assert cli.main(["convert", str(checkpoint), "--config", str(config), "--out", str(out), *options]) == 0


def rust_stages(tmp_path, dreamflow_bin, seeded_checkpoint, paper_config_path, golden_file, dtype, kernels=None):
    dfw_path = tmp_path / f"model-{dtype}.dfw"
    convert(seeded_checkpoint, paper_config_path, dfw_path, "--dtype", dtype, "--calibration-samples", "64")
    out = tmp_path / f"rust-{dtype}-{kernels}.safetensors"
    cmd = [dreamflow_bin, "stages", dfw_path, golden_file, "--out", out]
    if kernels:
        cmd += ["--kernels", kernels]
    subprocess.run(cmd, check=True, capture_output=True)
    return _st_load(out)


def cosine(a, b):
    return (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))


def figures(rust, ref):
    """Max |err| per stage (each stage on golden inputs), cosine of z_hat,
    and the chained figures (stages fed the runtime's own outputs)."""
    f = {s: float(np.abs(rust[s].astype(np.float64) - ref[s]).max()) for s in STAGES}
    f["cos_min"] = float(cosine(rust["z_hat"].astype(np.float64), ref["z_hat"].astype(np.float64)).min())
    zc = rust["z_hat_chained"].astype(np.float64)
    f["cos_min_chained"] = float(cosine(zc, ref["z_hat"].astype(np.float64)).min())
    f["action_chained"] = float(np.abs(rust["action_chained"].astype(np.float64) - ref["action"]).max())
    return f


def show(label, f):
    print(
        f"\n{label}: "
        + "  ".join(f"{s} {f[s]:.2e}" for s in STAGES)
        + f"  cos(z_hat) min {f['cos_min']:.7f}; chained: cos(z_hat) min {f['cos_min_chained']:.7f}"
        + f" action {f['action_chained']:.2e}"
    )


@pytest.mark.parametrize("kernels", [None, "portable", "reference"])
def test_f32_matches_pytorch(tmp_path, dreamflow_bin, seeded_checkpoint, paper_config_path, golden_file, kernels):
    g = _st_load(golden_file)
    r = rust_stages(tmp_path, dreamflow_bin, seeded_checkpoint, paper_config_path, golden_file, "f32", kernels)
    f = figures(r, g)
    show(f"f32 ({kernels or 'detected'} kernels) vs PyTorch, max |err|", f)
    for s in (*STAGES, "action_chained"):
        assert f[s] <= 1e-5, (s, f[s])


def test_f16_between(tmp_path, dreamflow_bin, seeded_checkpoint, paper_config_path, golden_file):
    g = _st_load(golden_file)
    r = rust_stages(tmp_path, dreamflow_bin, seeded_checkpoint, paper_config_path, golden_file, "f16")
    f = figures(r, g)
    show("f16 vs PyTorch f32, max |err|", f)
    for cos, act in ((f["cos_min"], f["action"]), (f["cos_min_chained"], f["action_chained"])):
        assert cos >= 0.9999
        assert act <= 0.005


def test_int8_within_bounds(tmp_path, dreamflow_bin, seeded_checkpoint, paper_config_path, golden_file):
    g = _st_load(golden_file)
    r = rust_stages(tmp_path, dreamflow_bin, seeded_checkpoint, paper_config_path, golden_file, "int8")
    f = figures(r, g)
    show("int8 vs PyTorch f32, max |err|", f)
    for cos, act in ((f["cos_min"], f["action"]), (f["cos_min_chained"], f["action_chained"])):
        assert cos >= 0.999
        assert act <= 0.01


class _Stage(torch.nn.Module):
    def __init__(self, model, name):
        super().__init__()
        self.model, self.name = model, name

    def forward(self, *args):
        return getattr(self.model, self.name)(*args)


def test_onnx_runtime_is_a_second_oracle(tmp_path, dreamflow_bin, seeded_checkpoint, paper_config_path, golden_file):
    ort = pytest.importorskip("onnxruntime")
    from dreamflow_export import checkpoint, config

    cfg = config.load(paper_config_path)
    weights, _ = checkpoint.map_keys(checkpoint.load_state_dict(seeded_checkpoint), checkpoint.DEFAULT_KEY_MAP)
    model = model_from_weights(cfg, weights).eval()
    g = _st_load(golden_file)
    r = rust_stages(tmp_path, dreamflow_bin, seeded_checkpoint, paper_config_path, golden_file, "f32")
    inputs = {"encode": ("map",), "context": ("history",), "predict": ("c", "z_e"), "act": ("c", "z_e", "z_hat")}
    outputs = {"encode": "z_e", "context": "c", "predict": "z_hat", "act": "action"}
    worst = {}
    for stage, names in inputs.items():
        path = tmp_path / f"{stage}.onnx"
        args = tuple(torch.from_numpy(g[n][:1]) for n in names)
        torch.onnx.export(
            _Stage(model, stage),
            args,
            str(path),
            input_names=list(names),
            output_names=[outputs[stage]],
            dynamic_axes={n: {0: "n"} for n in names},
            dynamo=False,
        )
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        # Unused inputs (z_e for a [c, z_hat] actor) are pruned by the exporter.
        got = sess.run(None, {i.name: g[i.name] for i in sess.get_inputs()})[0]
        out = outputs[stage]
        worst[out] = (float(np.abs(r[out] - got).max()), float(np.abs(g[out] - got).max()))
    print(
        "\nONNX Runtime vs Rust f32 (and vs PyTorch), max |err|: "
        + "  ".join(f"{k} {a:.2e} ({b:.2e})" for k, (a, b) in worst.items())
    )
    for k, (a, _) in worst.items():
        assert a <= 1e-5, (k, a)


def test_quantization_report(tmp_path, seeded_checkpoint, paper_config_path, capsys):
    out = tmp_path / "m.dfw"
    rep = tmp_path / "r.json"
    convert(
        seeded_checkpoint, paper_config_path, out, "--dtype", "int8", "--layer-dtype", "cfm.0=f16", "--report", str(rep)
    )
    text = capsys.readouterr().out
    print(text)
    import json

    report = json.loads(rep.read_text())
    dtypes = {layer["tensor"]: layer["dtype"] for layer in report["layers"]}
    assert dtypes["cfm.0.weight"] == "f16" and dtypes["actor.0.weight"] == "int8"
    assert report["stages"]["samples"] == 256
    assert 0.99 < report["stages"]["z_hat"]["cosine_min"] <= 1.0
    assert "max action error" in text
