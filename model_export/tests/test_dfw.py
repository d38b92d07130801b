"""The Python writer and reader against each other and against the Rust
side, in both directions."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from dreamflow_export import dfw
from dreamflow_export.convert import convert


def _weights(cfg, seed=0):
    rng = np.random.default_rng(seed)
    out = {}
    for net in dfw.NETWORKS:
        for i, (o, n) in enumerate(cfg.layer_shapes(net)):
            out[f"{net}.{i}.weight"] = rng.uniform(-0.1, 0.1, (o, n)).astype(np.float32)
            out[f"{net}.{i}.bias"] = rng.uniform(-0.1, 0.1, (o,)).astype(np.float32)
    return out


@pytest.mark.parametrize("dtype", ["f32", "f16", "int8"])
def test_round_trip(paper_cfg, dtype):
    w = _weights(paper_cfg)
    data = convert(paper_cfg, w, dtype).data
    cfg, tensors, header = dfw.read_dfw(data)
    assert header["version"] == (1, 0)
    assert cfg.networks == paper_cfg.networks
    for a, b in zip(cfg.obs_terms, paper_cfg.obs_terms, strict=True):
        assert (a.term, a.scale, a.clip) == (b.term, np.float32(b.scale), np.float32(b.clip))
    assert not cfg.trained
    for name, arr in w.items():
        got = dfw.dequantize(tensors[name])
        tol = {"f32": 0, "f16": 1e-3, "int8": 1e-3}[dtype] if name.endswith("weight") else 0
        assert np.abs(got - arr).max() <= tol, name


def test_crc_agrees_with_rust(tmp_path, paper_cfg, dreamflow_bin):
    import zlib

    assert zlib.crc32(b"123456789") == 0xCBF43926  # the check value the Rust CRC is tested against
    data = convert(paper_cfg, _weights(paper_cfg), "f32").data
    stored = int.from_bytes(data[60:64], "little")
    path = tmp_path / "crc.dfw"
    path.write_bytes(data)
    r = subprocess.run([dreamflow_bin, "inspect", path], capture_output=True, text=True, check=True)
    assert f"crc32 {stored:#010x}" in r.stdout, r.stdout
    bad = bytearray(data)
    bad[-1] ^= 1
    with pytest.raises(dfw.DfwError, match="checksum"):
        dfw.read_dfw(bytes(bad))


def test_python_file_loads_in_rust(tmp_path, paper_cfg, dreamflow_bin):
    for dtype in ("f32", "int8"):
        path = tmp_path / f"py-{dtype}.dfw"
        path.write_bytes(convert(paper_cfg, _weights(paper_cfg), dtype).data)
        r = subprocess.run([dreamflow_bin, "inspect", path], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        assert "integrity     ok" in r.stdout


def test_rust_file_reads_in_python(tmp_path, dreamflow_bin):
    for size, dtype in (("small", "f16"), ("paper", "int8")):
        path = tmp_path / f"rs-{size}.dfw"
        subprocess.run(
            [dreamflow_bin, "fixture", "--size", size, "--dtype", dtype, "--out", path], check=True, capture_output=True
        )
        cfg, tensors, header = dfw.read_dfw(path.read_bytes())
        assert cfg.model_id.startswith("fixture-")
        assert not cfg.trained and header["flags"] == 0
        assert tensors["cfm.0.weight"].dtype == dtype
        assert tensors["cfm.0.bias"].dtype == "f32"


def _corrupt(data: bytes, at: int, value: bytes) -> bytes:
    import zlib

    b = bytearray(data)
    b[at : at + len(value)] = value
    b[60:64] = zlib.crc32(bytes(b[64:]), zlib.crc32(bytes(b[:60]))).to_bytes(4, "little")
    return bytes(b)


@pytest.mark.parametrize(
    "what, at, value, pattern",
    [
        ("unknown flag", 48, b"\x02", "flags"),
        ("bad rank", None, b"\x03", "rank"),
        ("duplicate", "dup", None, "duplicate"),
        ("misaligned data", "misalign", None, "misaligned"),
    ],
)
def test_reader_refuses_what_rust_refuses(paper_cfg, what, at, value, pattern):
    data = convert(paper_cfg, _weights(paper_cfg), "f32").data
    toff = int.from_bytes(data[32:36], "little")
    if at is None:
        data = _corrupt(data, toff + 49, value)
    elif at == "dup":
        data = _corrupt(data, toff + 96, data[toff : toff + 48])
    elif at == "misalign":
        off = int.from_bytes(data[toff + 64 : toff + 72], "little")
        data = _corrupt(data, toff + 64, (off + 4).to_bytes(8, "little"))
    else:
        data = _corrupt(data, at, value)
    with pytest.raises(dfw.DfwError, match=pattern):
        dfw.read_dfw(data)
