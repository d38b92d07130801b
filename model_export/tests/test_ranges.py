"""The plausible ranges of the floating-point configuration fields: the
exporter's table (`layout.RANGES`) is the runtime's
(`runtime/core/src/weight_file/config.rs`, `mod ranges`), the exporter
refuses a configuration with a value outside it (one line naming the key and
the range), and a file carrying such a value is refused alike by the Python
reader and by the Rust runtime."""

from __future__ import annotations

import copy
import re
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest
import tomllib

from dreamflow_export import config, dfw, layout
from dreamflow_export.config import ConfigError
from dreamflow_export.convert import convert

CONFIG_RS = Path(__file__).resolve().parents[2] / "runtime" / "core" / "src" / "weight_file" / "config.rs"
PAPER = Path(__file__).resolve().parents[2] / "model_export" / "configs" / "paper.toml"

_RANGE = re.compile(
    r"pub const (\w+): FloatRange\s*=\s*(closed|open_min)\("
    r'\s*"([^"]+)",\s*([-\d.e]+),\s*([-\d.e]+),\s*"([^"]+)",?\s*\);'
)


def rust_ranges(text: str) -> dict[str, tuple]:
    return {m[3]: (float(m[4]), m[2] == "open_min", float(m[5]), m[6]) for m in _RANGE.finditer(text)}


def test_the_exporter_ranges_are_the_runtime_ranges():
    text = CONFIG_RS.read_text()
    rust = rust_ranges(text)
    assert len(rust) == 11, rust
    assert rust == layout.RANGES
    # A changed bound in a copy is caught.
    changed = rust_ranges(text.replace('"map_resolution", 0.01, 1.0', '"map_resolution", 0.02, 1.0'))
    assert changed != layout.RANGES


def _paper() -> dict:
    with open(PAPER, "rb") as f:
        return tomllib.load(f)


def _sinusoidal(d: dict) -> dict:
    d["tau"] = {"encoding": "sinusoidal", "dim": 16, "max_period": 100.0}
    return d


# (runtime field, exporter key, setter on the parsed TOML)
def _setters():
    def at(path, idx=None):
        def set_(d, v):
            t = d
            for k in path[:-1]:
                t = t[k]
            if idx is None:
                t[path[-1]] = v
            else:
                t[path[-1]][idx] = v
            return d

        return set_

    return [
        ("tau_max_period", "tau.max_period", lambda d, v: _sinusoidal(d) and at(["tau", "max_period"])(d, v)),
        ("map_resolution", "map.resolution", at(["map", "resolution"])),
        ("map_center_x", "map.center[0]", at(["map", "center"], 0)),
        ("map_center_y", "map.center[1]", at(["map", "center"], 1)),
        ("unknown_fill", "map.unknown_fill", at(["map", "unknown_fill"])),
        ("height_clip_lo", "map.clip[0]", at(["map", "clip"], 0)),
        ("height_clip_hi", "map.clip[1]", at(["map", "clip"], 1)),
        ("height_scale", "map.scale", at(["map", "scale"])),
        ("action_scale", "actor.action_scale", at(["actor", "action_scale"], 1)),
        ("obs_term.scale", "observation[0].scale", lambda d, v: d["observation"][0].__setitem__("scale", v) or d),
        ("obs_term.clip", "observation[2].clip", lambda d, v: d["observation"][2].__setitem__("clip", v) or d),
    ]


def _outside(field):
    lo, lo_open, hi, _ = layout.RANGES[field]
    span = hi - lo
    out = [hi + 0.01 * span, lo - 0.01 * span, 1e30, -1e30]
    return out + ([lo] if lo_open else [])


@pytest.mark.parametrize("field, key, setter", _setters(), ids=[s[0] for s in _setters()])
def test_a_value_outside_its_range_is_refused_naming_the_key_and_the_range(field, key, setter):
    text = layout.RANGES[field][3]
    for v in _outside(field):
        d = setter(copy.deepcopy(_paper()), v)
        with pytest.raises(ConfigError) as e:
            config.from_dict(d)
        msg = str(e.value)
        assert msg.startswith(key) and text in msg and "\n" not in msg, msg
    lo, lo_open, hi, _ = layout.RANGES[field]
    for v in [hi] + ([] if lo_open else [lo]):
        d = setter(copy.deepcopy(_paper()), v)
        if field == "height_clip_lo" and v == hi or field == "height_clip_hi" and v == lo:
            with pytest.raises(ConfigError, match="lo < hi"):
                config.from_dict(d)
        else:
            config.from_dict(d)


def _weights(cfg, seed=0):
    rng = np.random.default_rng(seed)
    out = {}
    for net in dfw.NETWORKS:
        for i, (o, n) in enumerate(cfg.layer_shapes(net)):
            out[f"{net}.{i}.weight"] = rng.uniform(-0.1, 0.1, (o, n)).astype(np.float32)
            out[f"{net}.{i}.bias"] = rng.uniform(-0.1, 0.1, (o,)).astype(np.float32)
    return out


@pytest.mark.parametrize(
    "field, offset, value",
    [
        ("map_resolution", layout.config.MAP_RESOLUTION, 5.0),
        ("map_center_x", layout.config.MAP_CENTER_X, -50.0),
        ("height_scale", layout.config.HEIGHT_SCALE, 1e4),
        ("action_scale", layout.config.ACTION_SCALE + 4, 20.0),
        ("obs_term.clip", layout.config.OBS_TERMS + 8, 1e5),
    ],
)
def test_a_file_outside_the_ranges_is_refused_by_both_readers(tmp_path, paper_cfg, dreamflow_bin, field, offset, value):
    b = bytearray(convert(paper_cfg, _weights(paper_cfg), "f32").data)
    at = layout.HEADER_LEN + offset
    b[at : at + 4] = struct.pack("<f", value)
    b[60:64] = zlib.crc32(bytes(b[64:]), zlib.crc32(bytes(b[:60]))).to_bytes(4, "little")
    text = layout.RANGES[field][3]
    with pytest.raises(dfw.DfwError, match=re.escape(text)):
        dfw.read_dfw(bytes(b))
    path = tmp_path / "out-of-range.dfw"
    path.write_bytes(bytes(b))
    r = subprocess.run([dreamflow_bin, "inspect", path], capture_output=True, text=True)
    assert r.returncode != 0
    assert f"`{field}`" in r.stderr and text in r.stderr, r.stderr
