"""Every bad input is refused with a message naming the key, a non-zero
exit, and no output file."""

from __future__ import annotations

import re

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dreamflow_export import cli  # noqa: E402
from dreamflow_export.models import DreamFlowModel  # noqa: E402


@pytest.fixture()
def state(paper_cfg):
    torch.manual_seed(1)
    return DreamFlowModel(paper_cfg).state_dict()


def run_convert(tmp_path, state, config, capsys, dtype="f32"):
    ckpt = tmp_path / "ckpt.pt"
    torch.save(state, ckpt)
    out = tmp_path / "out.dfw"
    code = cli.main(
        [
            "convert",
            str(ckpt),
            "--config",
            str(config),
            "--out",
            str(out),
            "--dtype",
            dtype,
            "--calibration-samples",
            "8",
        ]
    )
    err = capsys.readouterr().err
    return code, err, out


def expect_refused(tmp_path, state, config, capsys, pattern, dtype="f32"):
    code, err, out = run_convert(tmp_path, state, config, capsys, dtype)
    assert code == 1, err
    assert re.search(pattern, err), err
    assert not out.exists()
    assert not list(tmp_path.glob(".out.dfw.*")), "temporary file left behind"


def test_valid_checkpoint_converts(tmp_path, state, paper_config_path, capsys):
    code, err, out = run_convert(tmp_path, state, paper_config_path, capsys, "int8")
    assert code == 0, err
    assert out.exists()


def test_missing_tensor(tmp_path, state, paper_config_path, capsys):
    del state["cfm.net.2.bias"]
    expect_refused(tmp_path, state, paper_config_path, capsys, r"missing tensor `cfm\.net\.2\.bias`")


def test_unexpected_tensor(tmp_path, state, paper_config_path, capsys):
    state["critic.0.weight"] = torch.zeros(4, 4)
    expect_refused(tmp_path, state, paper_config_path, capsys, r"unexpected tensor `critic\.0\.weight`")


def test_wrong_shape(tmp_path, state, paper_config_path, capsys):
    state["actor.net.2.weight"] = torch.zeros(128, 255)
    expect_refused(tmp_path, state, paper_config_path, capsys, r"`actor\.net\.2\.weight`.*\(128, 255\).*\(128, 256\)")


def test_non_float_dtype(tmp_path, state, paper_config_path, capsys):
    state["actor.net.0.bias"] = torch.zeros(256, dtype=torch.int64)
    expect_refused(tmp_path, state, paper_config_path, capsys, r"actor\.net\.0\.bias.*not a float")


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_weight(tmp_path, state, paper_config_path, capsys, bad):
    state["context_encoder.net.0.weight"][3, 7] = bad
    expect_refused(
        tmp_path,
        state,
        paper_config_path,
        capsys,
        r"`context_encoder\.net\.0\.weight`.*non-finite value at flat index " + str(3 * 140 + 7),
    )


def test_f16_overflow(tmp_path, state, paper_config_path, capsys):
    state["cfm.net.0.weight"][0, 0] = 1e6
    expect_refused(tmp_path, state, paper_config_path, capsys, r"cfm\.net\.0\.weight.*overflow f16", "f16")


@pytest.mark.parametrize(
    "edit, pattern",
    [
        (lambda t: t.replace('[3, "tanh"]', '[3, "gelu"]'), r"networks\.actor\.layers\[2\].*unknown activation"),
        (lambda t: t.replace('[3, "tanh"]', '[4, "tanh"]'), r"networks\.actor\.layers\[2\].*output width must be 3"),
        (lambda t: t.replace("cfm_steps = 10", "cfm_steps = 100"), r"dims\.cfm_steps.*capacity 64"),
        (lambda t: t.replace("latent = 128", "latent = 128\nwidth = 3"), r"dims\.width: unknown key"),
        (lambda t: t.replace('term = "goal_position"', 'term = "goal_yaw"'), r"observation\[3\]\.term"),
        (lambda t: t.replace("clip = [-1.0, 1.0]", "clip = [1.0, -1.0]"), r"map\.clip"),
        (lambda t: t.replace('model_id = "dreamflow-go2-paper"', 'model_id = "x"\nbogus = 1'), r"bogus: unknown key"),
        (lambda t: t.replace("dim = 1", "dim = 2"), r"tau\.dim: must be 1 for the scalar encoding"),
        (lambda t: t.replace("resolution = 0.1", "resolution = 0.0"), r"map\.resolution: 0\.0 is outside its range"),
    ],
)
def test_inconsistent_configuration(tmp_path, state, paper_config_path, capsys, edit, pattern):
    text = paper_config_path.read_text()
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(edit(text))
    expect_refused(tmp_path, state, cfg, capsys, pattern)


def test_int8_input_limit(tmp_path, paper_config_path, capsys):
    text = paper_config_path.read_text().replace("rows = 30", "rows = 60")
    cfg_path = tmp_path / "wide.toml"
    cfg_path.write_text(text)
    from dreamflow_export import config

    torch.manual_seed(2)
    st = DreamFlowModel(config.load(cfg_path)).state_dict()
    expect_refused(tmp_path, st, cfg_path, capsys, r"local_encoder\.0\.weight.*at most 1024 inputs", "int8")


def test_key_map_for_rsl_rl_style_checkpoint(tmp_path, paper_cfg, capsys):
    """An rsl_rl-style checkpoint (`model_state_dict`, Sequential indices,
    critic and std present) converts through configs/rsl_rl_keymap.toml."""
    from conftest import CONFIGS

    torch.manual_seed(3)
    m = DreamFlowModel(paper_cfg)
    sd = {}
    enc = m.local_encoder
    sd.update({f"vae.encoder.{k}": v for k, v in enc.trunk.net.state_dict().items()})
    sd.update({f"vae.fc_mu.{k[len('net.0.') :]}": v for k, v in enc.mu.state_dict().items()})
    sd.update({f"vae.fc_logvar.{k}": v for k, v in enc.logvar.state_dict().items()})
    sd.update({f"cenet.encoder.{k[len('net.') :]}": v for k, v in m.context_encoder.state_dict().items()})
    sd.update({f"cfm.net.{k[len('net.') :]}": v for k, v in m.cfm.state_dict().items()})
    sd.update({f"actor.{k[len('net.') :]}": v for k, v in m.actor.state_dict().items()})
    sd["critic.0.weight"] = torch.zeros(1, 1)
    sd["std"] = torch.ones(3)
    ckpt = tmp_path / "rsl.pt"
    torch.save({"model_state_dict": sd, "iter": 100}, ckpt)
    out = tmp_path / "rsl.dfw"
    code = cli.main(
        [
            "convert",
            str(ckpt),
            "--config",
            str(CONFIGS / "paper.toml"),
            "--out",
            str(out),
            "--key-map",
            str(CONFIGS / "rsl_rl_keymap.toml"),
            "--calibration-samples",
            "8",
        ]
    )
    assert code == 0, capsys.readouterr().err
    from dreamflow_export.dfw import read_dfw

    _, tensors, _ = read_dfw(out.read_bytes())
    np.testing.assert_array_equal(tensors["actor.2.weight"].data, m.actor.net[4].weight.detach().numpy())
    np.testing.assert_array_equal(tensors["local_encoder.2.weight"].data, enc.mu.net[0].weight.detach().numpy())
