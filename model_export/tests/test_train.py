"""The training pipeline's pieces: observation assembly and command shaping
as the runtime does them, the sample format and its determinism, the
predictors' integration against the deployed model, the DDPM schedule."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dreamflow_export import config as model_config
from dreamflow_export.models import DreamFlowModel

ds = pytest.importorskip("dreamflow_sim", reason="the simulator wheel (tools/sim/python) is not installed")

from dreamflow_train import data, nets  # noqa: E402
from dreamflow_train.part1 import EXPORT_DIR, Part1  # noqa: E402
from dreamflow_train.settings import Collect, Settings  # noqa: E402

CFG = model_config.load(EXPORT_DIR / "configs/dreamflow-go2.toml")


def test_observation_layout_is_the_weight_files():
    sizes = [(t.term, t.size) for t in CFG.obs_terms]
    assert sizes == [
        ("base_lin_vel", 3),
        ("base_ang_vel", 3),
        ("projected_gravity", 3),
        ("goal_position", 2),
        ("previous_action", 3),
    ]
    assert CFG.obs_dim == data.OBS_DIM and CFG.history_len == data.HISTORY
    state = np.array([[1.0, 2.0, 0.3, 0.5, -0.1, 0.7, 3.0, -4.0]], np.float32)
    o = data.observation(state, np.array([[0.2, 0.1, -0.3]], np.float32))
    want = np.array([[0.5, -0.1, 0.0, 0.0, 0.0, 0.7, 0.0, 0.0, -1.0, 3.0, -4.0, 0.2, 0.1, -0.3]], np.float32)
    np.testing.assert_array_equal(o, want)


def test_command_shaping_slews_and_clips_like_the_runtime():
    prev = np.zeros((1, 3), np.float32)
    out = data.shape_command(prev, np.array([[5.0, -5.0, 5.0]], np.float32))
    # at most acc * dt per tick: 2 m/s^2 and 4 rad/s^2 at 50 Hz
    np.testing.assert_allclose(out, [[0.04, -0.04, 0.08]], rtol=1e-6)
    cur = prev
    for _ in range(200):
        cur = data.shape_command(cur, np.array([[5.0, -5.0, 5.0]], np.float32))
    np.testing.assert_array_equal(cur, [[1.0, -1.0, 1.0]])


def _collect(tmp_path, name, n=384):
    cfg = Collect(envs=8, test_samples=n, train_samples=n)
    return data.collect(cfg, "id", n, 7, "training", tmp_path / name), data.load(tmp_path / name, mmap=False)


def test_samples_have_the_documented_format_and_are_deterministic(tmp_path):
    meta, a = _collect(tmp_path, "a")
    _, b = _collect(tmp_path, "b")
    assert a["local"].shape == (384, 30, 20) and a["local"].dtype == np.float32
    assert a["extended"].shape == (384, 60, 40) and a["extended"].dtype == np.float16
    assert a["history"].shape == (384, data.HISTORY, data.OBS_DIM)
    assert a["next_obs"].shape == (384, data.OBS_DIM) and a["velocity"].shape == (384, 3)
    assert np.isnan(a["local"]).any(), "occluded cells are NaN"
    assert np.isfinite(a["extended"]).all()
    assert (a["history"][:, :, 8] == -1.0).all(), "projected gravity"
    assert np.abs(a["history"][:, :, 11:14]).max() <= 1.0, "previous action within the runtime's limits"
    assert np.abs(a["velocity"]).max() < 2.5
    for k in a:
        assert a[k].tobytes() == b[k].tobytes(), f"{k}: same seed, same bytes"
    assert sum(meta["behaviour_samples"].values()) == 384
    assert meta["follower_available"]


def test_history_starts_filled_with_the_first_observation(tmp_path):
    _, a = _collect(tmp_path, "h", n=64)
    # the first record of each environment is its episode's first tick
    first = a["history"][:8]
    assert (first == first[:, -1:, :]).all()


def test_cfm_integration_is_the_deployed_models():
    torch.manual_seed(0)
    cfm = nets.Cfm(CFG.latent_dim, CFG.context_dim, 256)
    p = Part1.__new__(Part1)
    p.cfg = CFG
    models = {
        "local": nets.MapVae(CFG.map_cells, CFG.networks["local_encoder"], (128, 256)),
        "context": nets.ContextNet(CFG.network_input("context_encoder"), CFG.networks["context_encoder"], 14, (64,)),
    }
    dm = p.deployment_model(models, cfm)
    assert isinstance(dm, DreamFlowModel)
    z, c = torch.randn(64, CFG.latent_dim), torch.randn(64, CFG.context_dim)
    with torch.no_grad():
        torch.testing.assert_close(cfm.predict(z, c, CFG.cfm_steps), dm.predict(c, z), rtol=0, atol=1e-6)
        h = torch.randn(5, CFG.network_input("context_encoder"))
        torch.testing.assert_close(models["context"].encode(h), dm.context(h), rtol=0, atol=0)
        m = torch.randn(5, CFG.map_cells)
        torch.testing.assert_close(models["local"].encode(m), dm.encode(m), rtol=0, atol=0)
        assert (dm.act(c, z, z) == 0).all(), "part 1 ships no actor: zero commands"


def test_ddpm_schedule_reaches_noise_and_sampling_is_seeded():
    d = nets.Ddpm(8, 4, 32, steps=10)
    assert d.abar[-1] < 1e-3 and (d.abar[1:] < d.abar[:-1]).all()
    z, c = torch.randn(3, 8), torch.randn(3, 4)
    with torch.no_grad():
        a = d.predict(z, c, 10, torch.Generator().manual_seed(5))
        b = d.predict(z, c, 10, torch.Generator().manual_seed(5))
    assert torch.equal(a, b)


def test_settings_keys_change_with_what_a_stage_reads():
    s = Settings()
    k = s.key("vae", "seed")
    s.context.epochs += 1
    assert s.key("vae", "seed") == k
    s.vae.epochs += 1
    assert s.key("vae", "seed") != k
