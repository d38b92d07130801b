"""Shared fixtures: the paper configuration, a seeded reference model (a test
fixture, not trained weights) and the Rust command line."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "model_export" / "configs"


@pytest.fixture(scope="session")
def paper_config_path() -> Path:
    return CONFIGS / "paper.toml"


@pytest.fixture(scope="session")
def paper_cfg(paper_config_path):
    from dreamflow_export import config

    return config.load(paper_config_path)


@pytest.fixture(scope="session")
def dreamflow_bin() -> Path:
    """The Rust `dreamflow` binary: `$DREAMFLOW_BIN` if set, else built once (release)."""
    env = os.environ.get("DREAMFLOW_BIN")
    if env:
        return Path(env)
    cargo = shutil.which("cargo")
    if cargo is None:
        pytest.fail("cargo is needed to build the Rust runtime for the parity tests")
    subprocess.run([cargo, "build", "--release", "-q", "-p", "dreamflow-cli"], cwd=ROOT, check=True)
    return ROOT / "target" / "release" / "dreamflow"


@pytest.fixture(scope="session")
def seeded_checkpoint(tmp_path_factory, paper_cfg) -> Path:
    """A `DreamFlowModel` state dict from torch.manual_seed(0): a test
    fixture with PyTorch's default init, not trained weights."""
    torch = pytest.importorskip("torch")
    from dreamflow_export.models import DreamFlowModel

    torch.manual_seed(0)
    model = DreamFlowModel(paper_cfg)
    path = tmp_path_factory.mktemp("ckpt") / "seeded.pt"
    torch.save(model.state_dict(), path)
    return path
